//! The run's report: JSON (`--json`) and the text printed at the end, both from the same
//! numbers.
//!
//! Definitions (the paper's table, and the metrics of `docs/simulator.md`):
//! - tracking error: distance from a follower's true position to its place (the leader's
//!   true pose composed with its formation offset), and the absolute difference of its
//!   heading from the leader's, sampled every tick after `--settle`;
//! - estimate error: a leader pose estimate against the true relative pose at the two
//!   capture times it was computed from (the model's error, not the embedding's age);
//! - age: network time at arrival of a pose event minus the capture time of the peer's
//!   embedding it was computed from;
//! - goodput G = (1 / (N - 1)) x (embeddings received by all daemons per second), E = G / B(N);
//!   per robot, its received rate against its share, B(N) (N - 1) / N;
//! - drops: the daemons' counters by reason over the whole run (killed daemons included),
//!   but `redundant`, reported as surplus parity: fragments that arrived once their message
//!   was complete, which it did not need (no loss, no fault);
//! - loss: of the datagrams the robot's peers sent it (their counters, `docs/protocol.md`
//!   "Link quality"), the fraction its daemons never accepted, in the window:
//!   missed / (missed + accepted), summed over its daemons' lifetimes;
//! - with `--hostile` or `--insider`, the verdict: every honest robot keeps at least
//!   [`KEPT_RATE`] of its clean-run received rate and none is isolated. The clean-run rate
//!   is the robot's received rate in the `--baseline` report if one is given, else its
//!   share of the bound, B(N) (N - 1) / N, which no clean run exceeds (so that check is the
//!   stricter one). A robot killed during the run is judged on its rate while its daemon
//!   was up (received over the window less its downtime). Isolated: a robot
//!   whose daemon reported receiving nothing for [`ISOLATED_AFTER_S`] or longer, after the
//!   settle time and outside the first seconds after its own restart;
//! - with `--bev`, per robot the IoU of its own view alone and of its daemon's grid (its
//!   neighbours' views added) against the true occupancy around it, pooled over its grids
//!   (`crate::bev`), and how long after its own embedding's last pose event each grid came.

use std::collections::BTreeMap;

use covis_contract::api::{Peer, Status};
use covis_sim_net::medium::Receiver;
use covis_sim_net::swarm::DeliveryBound;
use covis_sim_net::Propagation;
use serde_json::{json, Map, Value};

use crate::insider::{INSIDER_NODE_ID, SYBIL_FIRST_ID, SYBIL_IDS};
use crate::kinematics::{Crossing, CROSSING_LANE_M, CROSSING_SPEED_M_S};
use crate::launch::HubFrames;
use crate::options::Options;
use crate::run::CAMERA_HZ;

/// The fraction of its clean-run received rate every honest robot must keep under attack.
pub const KEPT_RATE: f64 = 0.9;
/// A robot that received nothing for this long is isolated, seconds.
pub const ISOLATED_AFTER_S: f64 = 2.0;

/// True for the node ids the insider speaks as itself (its own and the Sybil burst's).
fn is_insider_id(id: u64) -> bool {
    id == u64::from(INSIDER_NODE_ID)
        || (u64::from(SYBIL_FIRST_ID)..u64::from(SYBIL_FIRST_ID) + u64::from(SYBIL_IDS))
            .contains(&id)
}
use crate::stats::{fixed, mean, median, number, quantile};

/// What was measured about one robot.
#[derive(Clone, Debug, Default)]
pub struct RobotMeasures {
    /// Robot number (1 = leader) and node id.
    pub number: usize,
    /// True for the leader.
    pub role_leader: bool,
    /// Formation offset (x right, z behind) in the leader's frame; None for the leader.
    pub offset: Option<(f64, f64)>,
    /// Its formation (0, or with `--crossing` 0 or 1).
    pub formation: usize,
    /// When each tracking sample was taken, run seconds.
    pub tracking_s: Vec<f64>,
    /// Tracking position error samples, metres.
    pub tracking_m: Vec<f64>,
    /// Tracking heading error samples, degrees.
    pub tracking_deg: Vec<f64>,
    /// Estimate position errors, metres.
    pub estimate_m: Vec<f64>,
    /// Estimate heading errors, degrees.
    pub estimate_deg: Vec<f64>,
    /// Age of the leader's embedding behind each scored estimate, ms.
    pub leader_age_ms: Vec<f64>,
    /// Age of every peer embedding behind this robot's pose events, ms.
    pub ages_ms: Vec<f64>,
    /// Embeddings its daemon received per second in the window.
    pub received_per_s: Option<f64>,
    /// Embeddings its daemon sent per second in the window.
    pub sent_per_s: Option<f64>,
    /// Drops by reason (not `redundant`: that is [`RobotMeasures::surplus_parity`]).
    pub drops: BTreeMap<String, u64>,
    /// Fragments that arrived once their message was complete (the daemons' `redundant`
    /// counter, whole run): parity the message did not need, no drop.
    pub surplus_parity: u64,
    /// Datagrams of its peers its daemons missed and accepted in the window (`None`: its
    /// daemon did not answer at the end, or the window never opened).
    pub datagrams: Option<(u64, u64)>,
    /// Controller ticks per mode after settling.
    pub modes: Vec<(&'static str, u64)>,
    /// Embeddings that could not be published.
    pub publish_errors: u64,
    /// Pose events whose own capture time was no longer in the history.
    pub unmatched_poses: u64,
    /// (events the daemon dropped for the swarm's reader, events that did not parse).
    pub lost_events: (u64, u64),
    /// Times its daemon was killed (`--kill-at`, `--kill-every`).
    pub kills: u32,
    /// The longest time its daemon reported receiving nothing (watched after settling,
    /// not right after its own restart), seconds.
    pub longest_silence_s: f64,
    /// Time its daemon was down inside the measured window (killed, not yet restarted),
    /// seconds.
    pub down_s: f64,
    /// `--kill-at`: when its daemon was killed, seconds.
    pub killed_s: Option<f64>,
    /// `--kill-at`: when it was restarted, seconds.
    pub restarted_s: Option<f64>,
    /// `--kill-at`: restart to scheduled, seconds.
    pub scheduled_after_s: Option<f64>,
    /// `--kill-at`: restart to pose estimates of the leader flowing again, seconds.
    pub tracking_after_s: Option<f64>,
    /// `--bev`: its BEV grids scored.
    pub bev: crate::bev::BevScore,
    /// Its frames on covis-air's medium in the window (None: the hub did not answer).
    pub frames: Option<HubFrames>,
    /// Embeddings its daemon received per second in the window from the rest of its
    /// formation (None: the window never opened).
    pub received_from_formation_per_s: Option<f64>,
}

/// Everything the report is built from.
pub struct Inputs<'a> {
    /// The run's options.
    pub options: &'a Options,
    /// Per robot.
    pub robots: &'a [RobotMeasures],
    /// Length of the measured window, seconds.
    pub window_s: f64,
    /// How much larger than the paper's the reference trajectory was drawn.
    pub trajectory_scale: f64,
    /// The channel's bound.
    pub bound: DeliveryBound,
    /// Each daemon's final peer list (empty if it could not be read).
    pub peer_lists: &'a [Vec<Peer>],
    /// Every peer each daemon reported joining or restarting during the run.
    pub peers_seen: &'a [std::collections::BTreeSet<u32>],
    /// Each daemon's final status.
    pub finals: &'a [Option<Status>],
    /// The injectors' reports, by mode (`hostile`, `insider`).
    pub injectors: BTreeMap<&'static str, Value>,
    /// Each robot's received rate in a clean run (`--baseline`), per second.
    pub baseline: Option<Vec<f64>>,
    /// Stopped by a signal before the end.
    pub interrupted: bool,
    /// How long it ran, seconds.
    pub duration_run_s: f64,
}

/// Inserts `median_<what>_<unit>` and `mean_<what>_<unit>`.
fn errors(prefix: &str, unit: &str, v: &[f64], out: &mut Map<String, Value>) {
    out.insert(format!("median_{prefix}_{unit}"), number(median(v), 3));
    out.insert(format!("mean_{prefix}_{unit}"), number(mean(v), 3));
}

/// When a robot's daemon was killed and restarted, and how long it took to come back.
fn restart_json(r: &RobotMeasures) -> Value {
    json!({
        "killed_s": r.killed_s.map(|x| number(x, 2)),
        "restarted_s": r.restarted_s.map(|x| number(x, 2)),
        "scheduled_after_s": r.scheduled_after_s.map(|x| number(x, 3)),
        "tracking_after_s": r.tracking_after_s.map(|x| number(x, 3)),
    })
}

fn robot_json(r: &RobotMeasures, n: usize, bound: f64) -> Value {
    let mut o = Map::new();
    o.insert("robot".into(), json!(r.number));
    o.insert(
        "role".into(),
        json!(if r.role_leader { "leader" } else { "follower" }),
    );
    o.insert(
        "offset_m".into(),
        r.offset.map_or(Value::Null, |(x, z)| json!([x, z])),
    );
    errors("tracking_error", "m", &r.tracking_m, &mut o);
    errors("heading_error", "deg", &r.tracking_deg, &mut o);
    errors("estimate_error", "m", &r.estimate_m, &mut o);
    errors("estimate_heading_error", "deg", &r.estimate_deg, &mut o);
    o.insert("estimates".into(), json!(r.estimate_m.len()));
    o.insert(
        "median_leader_age_ms".into(),
        number(median(&r.leader_age_ms), 1),
    );
    o.insert("median_age_ms".into(), number(median(&r.ages_ms), 1));
    o.insert("p99_age_ms".into(), number(quantile(&r.ages_ms, 0.99), 1));
    o.insert(
        "received_per_s".into(),
        number(r.received_per_s.unwrap_or(f64::NAN), 2),
    );
    o.insert(
        "sent_per_s".into(),
        number(r.sent_per_s.unwrap_or(f64::NAN), 2),
    );
    let share = bound * (n - 1) as f64 / n as f64;
    o.insert(
        "efficiency".into(),
        number(r.received_per_s.unwrap_or(f64::NAN) / share, 3),
    );
    link_json(std::slice::from_ref(r), &mut o);
    o.insert("drops".into(), json!(r.drops));
    o.insert("longest_silence_s".into(), number(r.longest_silence_s, 1));
    let ticks: u64 = r.modes.iter().map(|m| m.1).sum();
    if !r.role_leader {
        let modes: Map<String, Value> = r
            .modes
            .iter()
            .map(|(name, k)| (name.to_string(), number(*k as f64 / ticks.max(1) as f64, 3)))
            .collect();
        o.insert("mode_fractions".into(), Value::Object(modes));
    }
    o.insert("publish_errors".into(), json!(r.publish_errors));
    o.insert("unmatched_poses".into(), json!(r.unmatched_poses));
    o.insert(
        "api_events_lost".into(),
        json!(r.lost_events.0 + r.lost_events.1),
    );
    if r.killed_s.is_some() {
        let mut restart = restart_json(r);
        restart["kills"] = json!(r.kills);
        o.insert("restart".into(), restart);
    }
    Value::Object(o)
}

/// Inserts the link figures of `robots` pooled: `loss_rate`, the datagrams of their peers
/// their daemons missed over those missed and accepted in the window (null when unknown),
/// and `surplus_parity`.
fn link_json(robots: &[RobotMeasures], out: &mut Map<String, Value>) {
    let datagrams: Option<(u64, u64)> = robots
        .iter()
        .map(|r| r.datagrams)
        .try_fold((0, 0), |(m, a), d| d.map(|(dm, da)| (m + dm, a + da)));
    let loss = datagrams.map_or(f64::NAN, |(m, a)| m as f64 / (m + a).max(1) as f64);
    out.insert("loss_rate".into(), number(loss, 4));
    let surplus: u64 = robots.iter().map(|r| r.surplus_parity).sum();
    out.insert("surplus_parity".into(), json!(surplus));
}

/// Every robot's figures, with `--bev` theirs too.
fn robots_json(inputs: &Inputs) -> Value {
    let robot = |(r, fin): (&RobotMeasures, &Option<Status>)| {
        let mut v = robot_json(r, inputs.options.robots, inputs.bound.bound);
        if inputs.options.bev {
            v["bev"] = bev_json(&r.bev);
        }
        // Its daemon's scheduler at the end (null when it did not answer).
        v["scheduler"] = json!(fin.as_ref().map(|s| &s.scheduler));
        v
    };
    Value::Array(inputs.robots.iter().zip(inputs.finals).map(robot).collect())
}

/// A robot's `--bev` figures.
fn bev_json(b: &crate::bev::BevScore) -> Value {
    json!({
        "grids": b.grids,
        "mean_peers": number(b.peers as f64 / b.grids as f64, 2),
        "iou_own_view": number(b.own.value(), 3),
        "iou_with_neighbours": number(b.team.value(), 3),
        "median_after_pose_ms": number(median(&b.after_pose_ms), 2),
        "p99_after_pose_ms": number(quantile(&b.after_pose_ms, 0.99), 2),
        "max_after_pose_ms": number(b.after_pose_ms.iter().copied().fold(f64::NAN, f64::max), 2),
        "unmatched": b.unmatched,
    })
}

/// The team's `--bev` figures: IoU pooled over every robot's grids, the latency over all.
fn bev_team_json(robots: &[RobotMeasures]) -> Value {
    let mut pooled = crate::bev::BevScore::default();
    for r in robots {
        let b = &r.bev;
        pooled.grids += b.grids;
        pooled.peers += b.peers;
        pooled.unmatched += b.unmatched;
        for (to, from) in [(&mut pooled.own, &b.own), (&mut pooled.team, &b.team)] {
            to.intersection += from.intersection;
            to.union += from.union;
        }
        pooled.after_pose_ms.extend(&b.after_pose_ms);
    }
    let raised = robots
        .iter()
        .filter(|r| r.bev.grids > 0 && r.bev.team.value() > r.bev.own.value())
        .map(|r| r.number)
        .collect::<Vec<_>>();
    let mut v = bev_json(&pooled);
    v["raised"] = json!(raised);
    v["scored_robots"] = json!(robots.iter().filter(|r| r.bev.grids > 0).count());
    v["model"] =
        json!("oracle BEV pair: checks the pipeline, frames and timing, not a learned model");
    v
}

/// Checks what the daemons accepted against what the team sent: no peer outside the team
/// (in any daemon's peer events during the run or its final table), and no (receiver, sender) pair with more accepted datagrams than the sender sent
/// (senders restarted during the run are not checked: their counters restarted).
fn hostile_json(inputs: &Inputs, drops: &BTreeMap<String, u64>) -> Value {
    let team: Vec<u64> = inputs.robots.iter().map(|r| r.number as u64).collect();
    let sent: BTreeMap<u64, u64> = inputs
        .robots
        .iter()
        .zip(inputs.finals)
        .filter(|(r, _)| r.killed_s.is_none())
        .filter_map(|(r, f)| Some((r.number as u64, f.as_ref()?.stats.endpoint.datagrams_sent)))
        .collect();
    let mut foreign = Vec::new();
    let mut over = Vec::new();
    for (r, seen) in inputs.robots.iter().zip(inputs.peers_seen) {
        let stranger = |id: &&u32| {
            let id = u64::from(**id);
            let insiders = inputs.options.insider && is_insider_id(id);
            !(team.contains(&id) || insiders)
        };
        for id in seen.iter().filter(stranger) {
            foreign.push(json!({"receiver": r.number, "peer": id}));
        }
    }
    for (r, peers) in inputs.robots.iter().zip(inputs.peer_lists) {
        for p in peers {
            let id = u64::from(p.node_id);
            if inputs.options.insider && is_insider_id(id) {
                continue;
            }
            if !team.contains(&id) {
                // Already listed if it joined while the subscription was open.
                let entry = json!({"receiver": r.number, "peer": p.node_id});
                if !foreign.contains(&entry) {
                    foreign.push(entry);
                }
                continue;
            }
            let accepted = p.datagrams_accepted;
            if let Some(&s) = sent.get(&id) {
                if accepted > s {
                    over.push(json!({"receiver": r.number, "sender": id, "accepted": accepted, "sent": s}));
                }
            }
        }
    }
    let rejected: BTreeMap<&str, u64> = [
        "auth_failed",
        "replayed",
        "stale_epoch",
        "auth_mode_mismatch",
        "bad_magic",
        "truncated",
        "unsupported_version",
        "unknown_kind",
        "bad_flags",
        "bad_fragment_fields",
        "oversized",
        // The injector replays a daemon's own datagrams back to it too.
        "own_datagram",
    ]
    .into_iter()
    .map(|k| (k, drops.get(k).copied().unwrap_or(0)))
    .collect();
    json!({
        "injector": inputs.injectors.get("hostile").cloned().unwrap_or(Value::Null),
        "rejected_by_reason": rejected,
        "rejected_total": rejected.values().sum::<u64>(),
        "foreign_peers": foreign,
        "over_accepted_pairs": over,
        "forged_or_replayed_accepted": !(foreign.is_empty() && over.is_empty()),
    })
}

/// What the insider got in: each daemon's final count of the insider's identities among
/// its peers, and its final network offset and cycle length.
fn insider_json(inputs: &Inputs) -> Value {
    let robots: Vec<Value> = inputs
        .robots
        .iter()
        .zip(inputs.peer_lists)
        .zip(inputs.finals)
        .map(|((r, peers), fin)| {
            let admitted = peers
                .iter()
                .filter(|p| is_insider_id(u64::from(p.node_id)))
                .count();
            json!({
                "robot": r.number,
                "insider_peers": admitted,
                "network_offset_s": fin.as_ref().map(|s| number(s.scheduler.network_offset_us as f64 / 1e6, 3)),
                "cycle_slots": fin.as_ref().map(|s| s.scheduler.cycle_slots),
            })
        })
        .collect();
    json!({
        "injector": inputs.injectors.get("insider").cloned().unwrap_or(Value::Null),
        "robots": robots,
    })
}

/// The verdict under attack (see the module docs): per robot its received rate against its
/// clean-run rate, and whether every robot kept [`KEPT_RATE`] of it and none was isolated.
fn verdict_json(inputs: &Inputs) -> Value {
    let n = inputs.options.robots;
    let share = inputs.bound.bound * (n - 1) as f64 / n as f64;
    let reference = match &inputs.options.baseline {
        Some(path) => format!("the clean run {}", path.display()),
        None => "the share of the bound, B(N) (N - 1) / N".to_string(),
    };
    let mut below = Vec::new();
    let mut isolated = Vec::new();
    let mut lowest: Option<(usize, f64)> = None;
    let mut robots = Vec::new();
    for (i, r) in inputs.robots.iter().enumerate() {
        let clean = inputs
            .baseline
            .as_ref()
            .and_then(|b| b.get(i).copied())
            .unwrap_or(share);
        let up_s = inputs.window_s - r.down_s;
        let received = r.received_per_s.unwrap_or(0.0) * inputs.window_s / up_s.max(1e-9);
        let ratio = received / clean;
        if ratio.is_nan() || ratio < KEPT_RATE {
            below.push(r.number);
        }
        if lowest.is_none_or(|(_, low)| ratio < low) {
            lowest = Some((r.number, ratio));
        }
        if r.longest_silence_s >= ISOLATED_AFTER_S {
            isolated.push(r.number);
        }
        robots.push(json!({
            "robot": r.number,
            "clean_per_s": number(clean, 2),
            "received_while_up_per_s": number(received, 2),
            "down_s": number(r.down_s, 1),
            "kept": number(ratio, 3),
            "longest_silence_s": number(r.longest_silence_s, 1),
        }));
    }
    json!({
        "reference": reference,
        "kept_at_least": KEPT_RATE,
        "lowest": lowest.map(|(robot, kept)| json!({"robot": robot, "kept": number(kept, 3)})),
        "below": below,
        "isolated": isolated,
        "holds": below.is_empty() && isolated.is_empty(),
        "robots": robots,
    })
}

/// Builds the JSON report.
pub fn build(inputs: &Inputs) -> Value {
    let o = inputs.options;
    let n = o.robots;
    let followers: Vec<&RobotMeasures> = inputs.robots.iter().filter(|r| !r.role_leader).collect();
    let pooled = |f: fn(&RobotMeasures) -> &Vec<f64>| -> Vec<f64> {
        followers
            .iter()
            .flat_map(|r| f(r).iter().copied())
            .collect()
    };
    let all_ages: Vec<f64> = inputs
        .robots
        .iter()
        .flat_map(|r| r.ages_ms.iter().copied())
        .collect();
    let received: Option<f64> = inputs.robots.iter().map(|r| r.received_per_s).sum();
    let goodput = received.map_or(f64::NAN, |r| r / (n - 1) as f64);
    let mut drops: BTreeMap<String, u64> = BTreeMap::new();
    for r in inputs.robots {
        for (k, v) in &r.drops {
            *drops.entry(k.clone()).or_default() += v;
        }
    }
    let mut top = Map::new();
    top.insert("config".into(), config_json(inputs));
    errors("tracking_error", "m", &pooled(|r| &r.tracking_m), &mut top);
    errors(
        "heading_error",
        "deg",
        &pooled(|r| &r.tracking_deg),
        &mut top,
    );
    errors("estimate_error", "m", &pooled(|r| &r.estimate_m), &mut top);
    errors(
        "estimate_heading_error",
        "deg",
        &pooled(|r| &r.estimate_deg),
        &mut top,
    );
    top.insert(
        "median_leader_age_ms".into(),
        number(median(&pooled(|r| &r.leader_age_ms)), 1),
    );
    top.insert("median_age_ms".into(), number(median(&all_ages), 1));
    top.insert("p99_age_ms".into(), number(quantile(&all_ages, 0.99), 1));
    rates_json(goodput, &inputs.bound, &mut top);
    top.insert("measured_s".into(), number(inputs.window_s, 2));
    top.insert("ran_s".into(), number(inputs.duration_run_s, 2));
    top.insert("interrupted".into(), json!(inputs.interrupted));
    link_json(inputs.robots, &mut top);
    top.insert("drops".into(), json!(drops));
    if let Some(k) = o.kill_at {
        let mut restart = restart_json(&inputs.robots[k.robot - 1]);
        restart["robot"] = json!(k.robot);
        top.insert("kill_at".into(), restart);
    }
    if o.hostile {
        top.insert("hostile".into(), hostile_json(inputs, &drops));
    }
    if o.insider {
        top.insert("insider".into(), insider_json(inputs));
    }
    if o.hostile || o.insider {
        top.insert("verdict".into(), verdict_json(inputs));
    }
    let kills: u32 = inputs.robots.iter().map(|r| r.kills).sum();
    top.insert("kills".into(), json!(kills));
    if o.bev {
        top.insert("bev".into(), bev_team_json(inputs.robots));
    }
    top.insert("frames".into(), frames_json(inputs.robots.iter()));
    if let Some(c) = o.crossing {
        top.insert("crossing".into(), crossing_json(inputs, c));
    }
    top.insert("robots".into(), robots_json(inputs));
    Value::Object(top)
}

/// The run's settings, as the report's `config`.
fn config_json(inputs: &Inputs) -> Value {
    let o = inputs.options;
    let m = &o.error_model;
    json!({
        "robots": o.robots,
        "duration_s": o.duration_s,
        "settle_s": o.settle_s,
        "rate_mbps": o.rate_mbps,
        "scheduler": o.scheduler.as_str(),
        "dtype": o.dtype.name(),
        "max_datagram_payload": o.max_datagram_payload,
        "trajectory": o.path_name(),
        "trajectory_scale": number(inputs.trajectory_scale, 3),
        "formation": o.formation.name(),
        "seed": o.seed,
        "estimate_noise": {
            "position_sigma_m": m.position_sigma_m,
            "heading_sigma_deg": number(m.heading_sigma_rad.to_degrees(), 3),
            "no_overlap_gain": m.no_overlap_gain,
            "correlation_s": m.correlation_s,
        },
        "hostile": o.hostile,
        "insider": o.insider,
        "insider_attacks": o.insider_attacks,
        "baseline": o.baseline.as_ref().map(|p| p.display().to_string()),
        "kill_every": o.kill_every.map(|k| json!({"every_s": k.every_s, "down_s": k.down_s})),
        "kill_at": o.kill_at.map(|k| json!({"robot": k.robot, "at_s": k.at_s, "down_s": k.down_s})),
    })
}

/// The goodput per robot and what it is measured against: the bound and capacity of
/// today's scheme and of the channel itself, and the efficiencies.
fn rates_json(goodput: f64, bound: &DeliveryBound, top: &mut Map<String, Value>) {
    top.insert("goodput_per_s".into(), number(goodput, 2));
    top.insert("bound_per_s".into(), number(bound.bound, 2));
    top.insert("capacity_per_s".into(), number(bound.capacity, 2));
    top.insert("efficiency".into(), number(goodput / bound.bound, 3));
    top.insert("bound_phys_per_s".into(), number(bound.bound_phys, 2));
    top.insert("capacity_phys_per_s".into(), number(bound.capacity_phys, 2));
    top.insert(
        "efficiency_phys".into(),
        number(goodput / bound.bound_phys, 3),
    );
}

/// `robots`' frames on the medium in the window, pooled: transmitted, collided and the
/// collided share (null when the hub did not answer).
fn frames_json<'r>(robots: impl Iterator<Item = &'r RobotMeasures>) -> Value {
    let total: Option<HubFrames> =
        robots
            .map(|r| r.frames)
            .try_fold(HubFrames::default(), |a, f| {
                f.map(|f| HubFrames {
                    transmitted: a.transmitted + f.transmitted,
                    collided: a.collided + f.collided,
                })
            });
    match total {
        Some(f) => json!({
            "transmitted": f.transmitted,
            "collided": f.collided,
            "collided_share": number(f.collided as f64 / f.transmitted.max(1) as f64, 4),
        }),
        None => Value::Null,
    }
}

/// `--crossing`: the scenario's geometry and each formation's figures, its followers'
/// tracking error split by whether the two formations were within detection range of each
/// other (leaders at most [`together_range_m`] apart) or not.
fn crossing_json(inputs: &Inputs, c: Crossing) -> Value {
    let range = together_range_m();
    let size = inputs.options.robots / Crossing::FORMATIONS;
    let bound = (CAMERA_HZ * size as f64).min(inputs.bound.capacity);
    let share = bound * (size - 1) as f64 / size as f64;
    let formations: Vec<Value> = inputs
        .robots
        .chunks(size)
        .enumerate()
        .map(|(k, members)| {
            let tracking = |keep: &dyn Fn(f64) -> bool| -> Vec<f64> {
                members
                    .iter()
                    .filter(|r| !r.role_leader)
                    .flat_map(|r| r.tracking_s.iter().zip(&r.tracking_m))
                    .filter(|(t, _)| keep(c.leader_distance_m(**t)))
                    .map(|(_, e)| *e)
                    .collect()
            };
            let received: Option<f64> = members
                .iter()
                .map(|r| r.received_from_formation_per_s)
                .sum();
            let mean_received = received.map_or(f64::NAN, |x| x / size as f64);
            json!({
                "formation": k,
                "leader": members[0].number,
                "robots": members.iter().map(|r| r.number).collect::<Vec<_>>(),
                "median_tracking_error_m": number(median(&tracking(&|_| true)), 3),
                "median_tracking_error_m_together": number(median(&tracking(&|d| d <= range)), 3),
                "median_tracking_error_m_apart": number(median(&tracking(&|d| d > range)), 3),
                "received_from_formation_per_s": number(mean_received, 2),
                "bound_per_s": number(bound, 2),
                "efficiency": number(mean_received / share, 3),
                "frames": frames_json(members.iter()),
            })
        })
        .collect();
    json!({
        "gap_m": c.gap_m,
        "speed_m_s": CROSSING_SPEED_M_S,
        "lane_m": CROSSING_LANE_M,
        "together_range_m": number(range, 1),
        "closest_s": number(c.gap_m / (2.0 * CROSSING_SPEED_M_S), 1),
        "formations": formations,
    })
}

/// The leaders' distance within which the formations count as together: where covis-air's
/// indoor propagation (without shadowing) puts a frame at the receivers' detection threshold.
pub fn together_range_m() -> f64 {
    Propagation::indoor_5ghz().median_range_m(Receiver::default().detect_dbm)
}

fn cell(v: &Value, decimals: usize) -> String {
    fixed(v.as_f64().unwrap_or(f64::NAN), decimals)
}

/// The text report printed at the end of a run.
pub fn text(report: &Value) -> String {
    let c = &report["config"];
    let mut out = format!(
        "covis-swarm report: {} robots, {} formation, {}, {} at {} Mbit/s, seed {}; measured {} s after {} s\n",
        c["robots"], c["formation"].as_str().unwrap_or("?"), c["trajectory"].as_str().unwrap_or("?"),
        c["scheduler"].as_str().unwrap_or("?"), c["rate_mbps"], c["seed"],
        cell(&report["measured_s"], 1), c["settle_s"],
    );
    out.push_str(&format!(
        "{:<7} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>7} {:>6} {:>6} {:>8}  drops\n",
        "robot",
        "trk med",
        "trk mean",
        "hdg med",
        "est med",
        "est deg",
        "age med",
        "age p99",
        "rx/s",
        "E",
        "loss %",
        "surplus"
    ));
    for r in report["robots"].as_array().into_iter().flatten() {
        let name = if r["role"] == "leader" {
            format!("{}L", r["robot"])
        } else {
            r["robot"].to_string()
        };
        out.push_str(&row(name, r));
    }
    out.push_str(&row("all".into(), report));
    out.push_str(&format!(
        "goodput {} /s of B(N) {} /s (capacity {} /s): efficiency {}; of B_phys(N) {} /s (C_phys {} /s): efficiency_phys {}\n",
        cell(&report["goodput_per_s"], 1),
        cell(&report["bound_per_s"], 1),
        cell(&report["capacity_per_s"], 1),
        cell(&report["efficiency"], 3),
        cell(&report["bound_phys_per_s"], 1),
        cell(&report["capacity_phys_per_s"], 1),
        cell(&report["efficiency_phys"], 3)
    ));
    out.push_str(&disturbance_lines(report));
    if let Some(v) = report.get("verdict") {
        out.push_str(&verdict_text(v));
    }
    if let Some(b) = report.get("bev") {
        out.push_str(&bev_text(report, b));
    }
    out
}

/// `{"a": 1, "b": 2}` as `a 1, b 2`, leaving out zero counts when `skip_zero`.
fn counts(v: &Value, skip_zero: bool) -> String {
    v.as_object()
        .map(|d| {
            d.iter()
                .filter(|(_, n)| !(skip_zero && n.as_u64() == Some(0)))
                .map(|(k, n)| format!("{k} {n}"))
                .collect::<Vec<_>>()
                .join(", ")
        })
        .unwrap_or_default()
}

/// One robot's (or the team's) row of the final table.
fn row(name: String, r: &Value) -> String {
    let drops = counts(&r["drops"], false);
    format!(
        "{:<7} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>7} {:>6} {:>6} {:>8}  {}\n",
        name,
        cell(&r["median_tracking_error_m"], 3),
        cell(&r["mean_tracking_error_m"], 3),
        cell(&r["median_heading_error_deg"], 1),
        cell(&r["median_estimate_error_m"], 3),
        cell(&r["median_estimate_heading_error_deg"], 1),
        cell(&r["median_age_ms"], 0),
        cell(&r["p99_age_ms"], 0),
        cell(&r.get("received_per_s").cloned().unwrap_or(Value::Null), 1),
        cell(&r["efficiency"], 3),
        cell(
            &(r["loss_rate"].as_f64().unwrap_or(f64::NAN) * 100.0).into(),
            1
        ),
        r["surplus_parity"].to_string(),
        if drops.is_empty() {
            "none".into()
        } else {
            drops
        }
    )
}

/// The lines of what disturbed the run, where it was: `--kill-at`, `--hostile`, `--insider`.
fn disturbance_lines(report: &Value) -> String {
    let mut out = String::new();
    if let Some(k) = report.get("kill_at") {
        out.push_str(&format!(
            "kill-at: robot {} killed at {} s, restarted at {} s; scheduled {} s and tracking {} s after the restart\n",
            k["robot"], cell(&k["killed_s"], 1), cell(&k["restarted_s"], 1),
            cell(&k["scheduled_after_s"], 2), cell(&k["tracking_after_s"], 2)
        ));
    }
    if let Some(h) = report.get("hostile") {
        out.push_str(&format!(
            "hostile: injector sent {} datagrams; daemons rejected {} ({}); forged or replayed accepted: {}\n",
            h["injector"]["sent"],
            h["rejected_total"],
            counts(&h["rejected_by_reason"], true),
            if h["forged_or_replayed_accepted"] == true { "YES" } else { "none" }
        ));
    }
    if let Some(i) = report.get("insider") {
        let offsets: Vec<String> = i["robots"]
            .as_array()
            .into_iter()
            .flatten()
            .map(|r| format!("{} s", cell(&r["network_offset_s"], 3)))
            .collect();
        out.push_str(&format!(
            "insider: sent {} datagrams ({}); network offsets at the end: {}\n",
            i["injector"]["sent"],
            counts(&i["injector"]["by_attack"], false),
            offsets.join(", ")
        ));
    }
    out
}

/// The `--bev` lines: per robot and pooled, IoU with the own view and with the neighbours'.
fn bev_text(report: &Value, team: &Value) -> String {
    let mut out = format!(
        "bev ({}):\n{:<7} {:>6} {:>6} {:>9} {:>9} {:>10} {:>10}\n",
        team["model"].as_str().unwrap_or_default(),
        "robot",
        "grids",
        "peers",
        "IoU own",
        "IoU team",
        "after ms",
        "p99 ms"
    );
    let row = |name: String, b: &Value| {
        format!(
            "{:<7} {:>6} {:>6} {:>9} {:>9} {:>10} {:>10}\n",
            name,
            b["grids"],
            cell(&b["mean_peers"], 1),
            cell(&b["iou_own_view"], 3),
            cell(&b["iou_with_neighbours"], 3),
            cell(&b["median_after_pose_ms"], 2),
            cell(&b["p99_after_pose_ms"], 2)
        )
    };
    for r in report["robots"].as_array().into_iter().flatten() {
        out.push_str(&row(r["robot"].to_string(), &r["bev"]));
    }
    out.push_str(&row("all".into(), team));
    out.push_str(&format!(
        "neighbours raised the IoU above the own view's at {} of {} robots\n",
        team["raised"].as_array().map_or(0, Vec::len),
        team["scored_robots"]
    ));
    out
}

/// The verdict as one line.
fn verdict_text(v: &Value) -> String {
    let list = |key: &str| {
        v[key]
            .as_array()
            .map(|a| {
                a.iter()
                    .map(|x| x.to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            })
            .unwrap_or_default()
    };
    let lowest = format!(
        "lowest {} % (robot {})",
        cell(
            &(v["lowest"]["kept"].as_f64().unwrap_or(f64::NAN) * 100.0).into(),
            1
        ),
        v["lowest"]["robot"]
    );
    let reference = v["reference"].as_str().unwrap_or("?");
    if v["holds"] == true {
        format!(
            "verdict: HOLDS: every honest robot kept >= {} % of its clean-run received rate ({lowest}; reference: {reference}) and none was isolated\n",
            KEPT_RATE * 100.0
        )
    } else {
        format!(
            "verdict: FAILS: robots below {} % of their clean-run received rate: [{}] ({lowest}; reference: {reference}); isolated (nothing received for {} s or more): [{}]\n",
            KEPT_RATE * 100.0,
            list("below"),
            ISOLATED_AFTER_S,
            list("isolated")
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use covis_protocol::{Dtype, EndpointConfig};

    fn robot(number: usize, received: f64, down_s: f64, silence_s: f64) -> RobotMeasures {
        RobotMeasures {
            number,
            received_per_s: Some(received),
            down_s,
            longest_silence_s: silence_s,
            ..RobotMeasures::default()
        }
    }

    fn verdict(robots: &[RobotMeasures], baseline: Option<Vec<f64>>) -> Value {
        report(robots, baseline)["verdict"].clone()
    }

    fn report(robots: &[RobotMeasures], baseline: Option<Vec<f64>>) -> Value {
        let options = Options {
            robots: robots.len(),
            insider: true,
            baseline: baseline.as_ref().map(|_| "clean.json".into()),
            ..Options::default()
        };
        let bound = DeliveryBound::new(&EndpointConfig::default(), robots.len(), Dtype::F16)
            .unwrap_or_else(|e| panic!("{e}"));
        let none = vec![Vec::new(); robots.len()];
        let seen = vec![std::collections::BTreeSet::new(); robots.len()];
        let finals = vec![None; robots.len()];
        let inputs = Inputs {
            options: &options,
            robots,
            window_s: 20.0,
            trajectory_scale: 1.0,
            bound,
            peer_lists: &none,
            peers_seen: &seen,
            finals: &finals,
            injectors: BTreeMap::new(),
            baseline,
            interrupted: false,
            duration_run_s: 25.0,
        };
        build(&inputs)
    }

    #[test]
    fn efficiency_is_reported_against_both_bounds() {
        let robots: Vec<RobotMeasures> = (1..=3).map(|k| robot(k, 20.0, 0.0, 0.1)).collect();
        let r = report(&robots, None);
        // B(3) = B_phys(3) = 45 (both below capacity); the physical capacity has no parity.
        assert_eq!(r["bound_per_s"], json!(45.0));
        assert_eq!(r["bound_phys_per_s"], json!(45.0));
        let (c, c_phys) = (&r["capacity_per_s"], &r["capacity_phys_per_s"]);
        assert!(c_phys.as_f64() > c.as_f64(), "{c} {c_phys}");
        assert_eq!(r["efficiency_phys"], r["efficiency"]);
        assert!(text(&r).contains("efficiency_phys"));
    }

    #[test]
    fn surplus_parity_is_no_drop_and_loss_is_per_robot() {
        let mut robots: Vec<RobotMeasures> = (1..=3).map(|k| robot(k, 20.0, 0.0, 0.1)).collect();
        robots[0].datagrams = Some((50, 950));
        robots[0].surplus_parity = 7;
        robots[1].datagrams = Some((0, 1000));
        robots[1].drops = [("stale".to_owned(), 2)].into();
        robots[2].datagrams = Some((150, 850));
        let r = report(&robots, None);
        let per: Vec<(Value, Value)> = (0..3)
            .map(|i| {
                (
                    r["robots"][i]["loss_rate"].clone(),
                    r["robots"][i]["surplus_parity"].clone(),
                )
            })
            .collect();
        assert_eq!(
            per,
            [
                (json!(0.05), json!(7)),
                (json!(0.0), json!(0)),
                (json!(0.15), json!(0))
            ]
        );
        assert_eq!(
            (r["loss_rate"].clone(), r["surplus_parity"].clone()),
            (json!(0.0667), json!(7))
        );
        assert!(r["robots"][0]["drops"].as_object().unwrap().is_empty());
        let text = text(&r);
        let rows: Vec<&str> = text.lines().collect();
        assert!(rows[1].ends_with("loss %  surplus  drops"), "{text}");
        assert!(rows[2].ends_with("   5.0        7  none"), "{text}");
        assert!(rows[3].ends_with("   0.0        0  stale 2"), "{text}");
        // A robot whose daemon did not answer: its loss and the team's are unknown.
        robots[2].datagrams = None;
        let r = report(&robots, None);
        assert_eq!(
            (r["robots"][2]["loss_rate"].clone(), r["loss_rate"].clone()),
            (Value::Null, Value::Null)
        );
    }

    #[test]
    fn the_verdict_judges_each_robot_against_its_clean_run() {
        let clean = Some(vec![40.0, 40.0, 40.0]);
        // Robot 2 at 35/40 = 87.5 %; robot 3 was down 2 s of 20 and received 36 x 18 / 20
        // on average, so 36/s while up: 90 %.
        let v = verdict(
            &[
                robot(1, 39.0, 0.0, 0.0),
                robot(2, 35.0, 0.0, 0.0),
                robot(3, 32.4, 2.0, 0.0),
            ],
            clean.clone(),
        );
        assert_eq!(v["below"], json!([2]), "{v}");
        assert_eq!(v["isolated"], json!([]));
        assert_eq!(v["holds"], false);
        assert_eq!(v["lowest"]["robot"], 2);
        assert_eq!(v["robots"][2]["kept"], 0.9);
        assert!(verdict_text(&v).starts_with("verdict: FAILS: robots below 90 %"));
        let v = verdict(
            &[
                robot(1, 39.0, 0.0, 0.0),
                robot(2, 37.0, 0.0, 2.5),
                robot(3, 38.0, 0.0, 1.9),
            ],
            clean.clone(),
        );
        assert_eq!(
            (v["below"].clone(), v["isolated"].clone()),
            (json!([]), json!([2]))
        );
        let v = verdict(
            &[
                robot(1, 39.0, 0.0, 0.0),
                robot(2, 37.0, 0.0, 0.0),
                robot(3, 38.0, 0.0, 1.0),
            ],
            clean,
        );
        assert_eq!(v["holds"], true, "{v}");
        assert!(
            verdict_text(&v).starts_with("verdict: HOLDS"),
            "{}",
            verdict_text(&v)
        );
        // Without a baseline, the share of the bound: B(3) = 45, so 30/s per robot.
        let v = verdict(
            &[
                robot(1, 27.0, 0.0, 0.0),
                robot(2, 26.0, 0.0, 0.0),
                robot(3, 30.0, 0.0, 0.0),
            ],
            None,
        );
        assert_eq!(v["robots"][0]["clean_per_s"], 30.0, "{v}");
        assert_eq!(v["below"], json!([2]));
    }
}
