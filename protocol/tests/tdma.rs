//! The TDMA scheduler's time sync and slot assignment over an ideal broadcast channel (every
//! datagram reaches every other node after its airtime plus a random host delay; no
//! collisions), with drifting clocks at arbitrary origins. The medium with contention is in
//! `sim-net`; this checks the protocol's own invariants, deterministically.

mod common;

use core::time::Duration;
use std::collections::BTreeSet;

use common::team::{beacon, tdma, Node, Team, PERIOD_US};
use common::*;
use covis_protocol::wire::{ScheduleBlock, NO_SLOT};
use covis_protocol::{Endpoint, EndpointConfig, Instant, SchedulerKind, SchedulerState};

/// Runs `n` TDMA endpoints for `secs` of true time; node i runs once `active(t, i)` and hears
/// node j while `linked(t, i, j)`. Returns the nodes and the largest network time
/// disagreement seen over the last second.
fn run(
    n: usize,
    secs: u64,
    seed: u64,
    active: impl Fn(u64, usize) -> bool + Copy,
    linked: impl Fn(u64, usize, usize) -> bool,
) -> (Vec<Node>, u64) {
    let mut team = Team::new(n, seed, |_| tdma());
    let mut worst = 0u64;
    let end = secs * 1_000_000;
    team.run(end, active, linked, |team| {
        let t = team.t;
        if t + 1_000_000 >= end && t.is_multiple_of(10_000) {
            let times: Vec<u64> = (0..n)
                .filter(|&i| active(t, i))
                .map(|i| team.nodes[i].network_time(t))
                .collect();
            let spread = times.iter().max().unwrap() - times.iter().min().unwrap();
            worst = worst.max(spread);
        }
    });
    (team.nodes, worst)
}

fn slots(nodes: &[Node], t: u64, members: impl Iterator<Item = usize>) -> Vec<Option<u16>> {
    members
        .map(|i| nodes[i].ep.scheduler_status(nodes[i].local(t)).slot)
        .collect()
}

#[test]
fn time_sync_agrees_within_300_us_despite_drift_jitter_and_origins() {
    let (nodes, spread) = run(6, 4, 11, |_, _| true, |_, _, _| true);
    eprintln!("time sync: network times of 6 nodes agree within {spread} us");
    assert!(spread < 300, "network times disagree by {spread} us");
    let s = slots(&nodes, 4_000_000, 0..6);
    let unique: BTreeSet<_> = s.iter().flatten().collect();
    assert_eq!(unique.len(), 6, "every node holds its own slot: {s:?}");
}

#[test]
fn the_teams_time_runs_no_faster_than_its_fastest_clock() {
    // A burst's first frame leaves at once when the medium is idle (the harness, like
    // 802.11): a least delay taken above its airtime makes samples exceed the true offset,
    // and max consensus then runs the team's time fast (it ran 80-500 ppm ahead in the
    // simulator with DIFS added). Clocks drift by at most +-20 ppm.
    let n = 8;
    let mut team = Team::new(n, 17, |_| tdma());
    let mut times = Vec::new();
    team.run(
        10_000_000,
        |_, _| true,
        |_, _, _| true,
        |team| {
            if team.t == 4_000_000 || team.t == 10_000_000 - 1_000 {
                times.push((team.t, team.nodes[0].network_time(team.t)));
            }
        },
    );
    let [(t0, net0), (t1, net1)] = times[..] else {
        panic!("sampled twice: {times:?}");
    };
    let fastest = team.nodes.iter().map(|x| x.drift).fold(f64::MIN, f64::max);
    let rate = (net1 - net0) as f64 / (t1 - t0) as f64 - 1.0;
    eprintln!(
        "time sync: the team's time ran {:.1} ppm, the fastest clock {:.1} ppm",
        rate * 1e6,
        fastest * 1e6
    );
    assert!(
        rate < fastest + 10e-6,
        "{:.1} ppm against {:.1}",
        rate * 1e6,
        fastest * 1e6
    );
}

#[test]
fn a_late_joiner_is_scheduled_and_two_groups_merge() {
    // Nodes 0-3 run from the start; 4-7 start at 0.5 s and form their own group; the two
    // groups hear each other from 2 s on (a partition that heals) and must become one.
    let active = |t: u64, i: usize| i < 4 || t >= 500_000;
    let linked = |t: u64, i: usize, j: usize| (i < 4) == (j < 4) || t >= 2_000_000;
    let (nodes, spread) = run(8, 5, 12, active, linked);
    eprintln!("time sync: merged groups agree within {spread} us");
    assert!(spread < 300, "merged groups disagree by {spread} us");
    let s = slots(&nodes, 5_000_000, 0..8);
    let unique: BTreeSet<_> = s.iter().flatten().collect();
    assert_eq!(unique.len(), 8, "{s:?}");
    for n in &nodes {
        let st = n.ep.scheduler_status(n.local(5_000_000));
        assert_eq!(st.state, SchedulerState::Active);
        assert_eq!(st.cycle_slots, 8);
    }
}

#[test]
fn a_newcomer_to_a_full_stretched_cycle_gets_a_slot() {
    // Eight nodes fill a cycle stretched past the camera period (S = 5); a ninth starts at
    // 3 s, long after their picks: a newcomer, given no room. It sees the cycle one slot
    // longer than the holders do, picks that slot, and its claim makes all of them count it.
    let active = |t: u64, i: usize| i < 8 || t >= 3_000_000;
    let (nodes, spread) = run(9, 6, 14, active, |_, _, _| true);
    assert!(spread < 300, "{spread} us");
    let s = slots(&nodes, 6_000_000, 0..9);
    let unique: BTreeSet<_> = s.iter().flatten().collect();
    assert_eq!(unique.len(), 9, "{s:?}");
    for n in &nodes {
        let st = n.ep.scheduler_status(n.local(6_000_000));
        assert_eq!(st.cycle_slots, 9, "{st:?}");
    }
}

#[test]
fn a_stale_embedding_is_never_sent() {
    // Publish faster than the slots come: only the newest goes out, the rest are counted.
    // 12 robots share a stretched cycle: each sends about every 125 ms but publishes
    // every 67 ms, so about half of what is published must be superseded, never queued.
    let (nodes, _) = run(12, 3, 13, |_, _| true, |_, _, _| true);
    let published = 3_000_000u64.div_ceil(66_667);
    for n in &nodes {
        let s = n.ep.stats();
        let accounted = s.embeddings_sent + s.embeddings_superseded;
        assert!(
            accounted == published || accounted + 1 == published,
            "each publish is sent or superseded by a newer one (one may be pending): {s:?}"
        );
        assert!(s.embeddings_superseded > published / 3, "{s:?}");
    }
}

#[test]
fn a_late_wakeup_in_the_middle_of_a_message_does_not_silence_a_node() {
    // One node alone: after its first second it is preempted after the first datagram of a
    // message, past the end of its slot. It must keep sending afterwards.
    let mut ep = endpoint_with(
        1,
        1,
        key(2),
        EndpointConfig {
            scheduler: SchedulerKind::Tdma,
            ..EndpointConfig::default()
        },
    );
    let mut buf = vec![0u8; 1400];
    let mut preempted = false;
    let mut t = 0u64;
    let mut sent_after = None;
    while t < 3_000_000 {
        let now = Instant::from_micros(t);
        if t % 66_667 < 100 {
            ep.publish(now, covis_embedding(t / 66_667))
                .expect("publish");
        }
        if ep.poll_timeout().is_some_and(|d| d <= now) {
            ep.handle_timeout(now);
        }
        if !preempted && t > 1_000_000 && ep.poll_transmit(now, &mut buf).is_some() {
            preempted = true;
            sent_after = Some(ep.stats().embeddings_sent);
            t += 40_000; // longer than a slot
            continue;
        }
        while ep.poll_transmit(now, &mut buf).is_some() {}
        t += 100;
    }
    let before = sent_after.expect("the node sent after its first second");
    let after = ep.stats().embeddings_sent - before;
    assert!(
        after >= 20,
        "only {after} embeddings in the 2 s after a late wakeup"
    );
}

/// Runs a lone endpoint's timeouts and transmissions up to `until`.
fn run_alone(ep: &mut Endpoint, until: Instant) {
    let mut now = Instant::ZERO;
    while now < until {
        ep.handle_timeout(now);
        transmit_all(ep, now);
        now = ep
            .poll_timeout()
            .map_or(until, |t| t.max(now + Duration::from_micros(1)).min(until));
    }
}

#[test]
fn a_lone_node_listens_then_holds_a_slot_of_the_camera_period() {
    for camera_rate_hz in [15, 10] {
        let config = EndpointConfig {
            scheduler: SchedulerKind::Tdma,
            camera_rate_hz,
            ..EndpointConfig::default()
        };
        let mut ep = endpoint_with(1, 1, key(2), config);
        let st = ep.scheduler_status(Instant::ZERO);
        assert_eq!((st.state, st.slot), (SchedulerState::Listening, None));
        assert_eq!(st.state.as_str(), "listening");
        // Listening lasts 100 ms plus up to one camera period.
        run_alone(&mut ep, at(300));
        let st = ep.scheduler_status(at(300));
        assert_eq!(st.state, SchedulerState::Active);
        assert_eq!(st.state.as_str(), "active");
        assert!(st.slot.is_some_and(|s| s < st.cycle_slots), "{st:?}");
        assert_eq!(st.slot_picks, 1);
        // One cycle is one camera period: the camera rate set in the endpoint config.
        let cycle_us = st.slot_us * u64::from(st.cycle_slots);
        assert!(
            cycle_us.abs_diff(1_000_000 / u64::from(camera_rate_hz)) < 20,
            "{st:?}"
        );
        assert!(
            (st.rate_hz - f64::from(camera_rate_hz)).abs() < 0.01,
            "{st:?}"
        );
    }
}

#[test]
fn limeric_starts_at_half_the_camera_rate() {
    for camera_rate_hz in [15, 10] {
        let config = EndpointConfig {
            scheduler: SchedulerKind::Limeric,
            camera_rate_hz,
            ..EndpointConfig::default()
        };
        let ep = endpoint_with(1, 1, key(2), config);
        let st = ep.scheduler_status(Instant::ZERO);
        assert_eq!(st.state, SchedulerState::RateControlled);
        assert!(
            (st.rate_hz - f64::from(camera_rate_hz) / 2.0).abs() < 1e-9,
            "{st:?}"
        );
    }
}

#[test]
fn the_minimal_slot_budgets_the_mean_backoff() {
    // At 6 Mbit/s with parity 1 a slot holds 5 datagrams of 1282 bytes (1820 us each) and one
    // of 1397 (1972 us, with the schedule block), each with DIFS and the mean backoff (101.5
    // us), plus the 300 us guard: 11 981 us. With the largest backoff (169 us) it would be
    // 12 386 us. A 41 Hz camera period (24 390 us) fits two of the first, one of the second.
    let config = EndpointConfig {
        scheduler: SchedulerKind::Tdma,
        camera_rate_hz: 41,
        ..EndpointConfig::default()
    };
    let mut ep = endpoint_with(1, 1, key(2), config);
    run_alone(&mut ep, at(300));
    let st = ep.scheduler_status(at(300));
    assert_eq!(st.state, SchedulerState::Active, "{st:?}");
    assert_eq!(st.cycle_slots, 2, "{st:?}");
    assert!(st.slot_us >= 11_981, "{st:?}");
}

/// The true time (ms) at which each member of `team` first holds a slot, running it for
/// `secs` seconds from a boot together; `each_ms` runs once a millisecond before the check.
fn first_picks(team: &mut Team, secs: u64, mut each_ms: impl FnMut(&mut Team)) -> Vec<u64> {
    team.boot_together(|_| tdma());
    let mut picked: Vec<Option<u64>> = vec![None; team.nodes.len()];
    team.run(
        secs * 1_000_000,
        |_, _| true,
        |_, _, _| true,
        |team| {
            each_ms(team);
            for (i, node) in team.nodes.iter().enumerate() {
                let state = node.ep.scheduler_status(node.local(team.t)).state;
                if state == SchedulerState::Active && picked[i].is_none() {
                    picked[i] = Some(team.t / 1000);
                }
            }
        },
    );
    picked
        .into_iter()
        .map(|p| p.expect("every node picks"))
        .collect()
}

#[test]
fn a_cold_start_after_listening_gives_every_node_its_own_slot() {
    // A regression guard for a real cold start (the team tests above pick at their first
    // timeout): 32 nodes that listen first, on a channel without collisions, end in their
    // own slots within a second.
    let mut team = Team::new(32, 21, |_| tdma());
    let picks = first_picks(&mut team, 1, |_| {});
    assert!(picks.iter().all(|&p| p < 800), "first picks {picks:?}");
    let s = slots(&team.nodes, 1_000_000, 0..32);
    let unique: BTreeSet<_> = s.iter().flatten().collect();
    assert_eq!(unique.len(), 32, "{s:?}");
}

#[test]
fn a_cold_start_counts_every_listener_that_started_with_it() {
    // 48 nodes that listen together and pick over the stagger's spread (48 minimal slots,
    // about 0.6 s): each node's cycle has room for all 48 at its first pick, and keeps it
    // until the last has picked, so no pick crowds a cycle sized for the holders so far.
    // (With room for a quarter of the holders heard, at least 8, the first pickers counted
    // themselves, the holders before them and 8 more: cycles of 9 to 20.) The first pick
    // comes after the least listening time and the stagger alone: before anyone holds a
    // slot there is no cycle of holders to hear, and a cycle that counts the 48 listeners
    // (0.58 s) would hold every pick back for nothing.
    let n = 48;
    let mut team = Team::new(n, 5, |_| tdma());
    team.boot_together(|_| tdma());
    let mut at_pick: Vec<Option<u16>> = vec![None; n];
    let mut first_pick_at = None;
    let mut last_pick_at = 0;
    let mut least_until_all_picked = u16::MAX;
    team.run(
        2_000_000,
        |_, _| true,
        |_, _, _| true,
        |team| {
            let status: Vec<_> = team
                .nodes
                .iter()
                .map(|node| node.ep.scheduler_status(node.local(team.t)))
                .collect();
            let all_picked = at_pick.iter().all(Option::is_some);
            for (i, st) in status.iter().enumerate() {
                if st.state == SchedulerState::Active {
                    if at_pick[i].is_none() {
                        last_pick_at = team.t;
                    }
                    at_pick[i].get_or_insert(st.cycle_slots);
                    first_pick_at.get_or_insert(team.t);
                    if !all_picked {
                        least_until_all_picked = least_until_all_picked.min(st.cycle_slots);
                    }
                }
            }
        },
    );
    let at_pick: Vec<u16> = at_pick.into_iter().map(|c| c.expect("picks")).collect();
    assert!(at_pick.iter().all(|&c| c >= n as u16), "{at_pick:?}");
    assert!(
        first_pick_at.is_some_and(|t| t < 300_000),
        "{first_pick_at:?}"
    );
    // Nor does any later pick wait a cycle of the holders: each was heard listening, so its
    // claim came while the others listened. All picks end with the stagger's spread (48
    // minimal slots, 0.58 s, after 0.1 s), not a cycle of 48 after that.
    assert!(last_pick_at < 750_000, "{last_pick_at}");
    assert!(
        least_until_all_picked >= n as u16,
        "{least_until_all_picked}"
    );
    let s = slots(&team.nodes, 2_000_000, 0..n);
    let unique: BTreeSet<_> = s.iter().flatten().collect();
    assert_eq!(unique.len(), n, "{s:?}");
}

/// What `count` listening peers (ids 1000 on) send: a presence beacon each, every camera
/// period, with node 0's network time (run once a millisecond).
fn fake_listeners(count: u32) -> impl FnMut(&mut Team) {
    move |team: &mut Team| {
        if team.t % PERIOD_US < 1000 {
            let node = &team.nodes[0];
            let block = ScheduleBlock {
                network_time_us: node.network_time(team.t),
                slot: NO_SLOT,
                cycle_in_use: 5,
                cycle_slots: 5,
                rate_centihertz: 1500,
                flags: 0,
                reports: Vec::new(),
            };
            let counter = team.t / PERIOD_US + 1;
            for id in 0..count {
                team.broadcast(team.t + 100, &beacon(1000 + id, counter, &block));
            }
        }
    }
}

#[test]
fn a_crowded_cold_start_paces_its_presence_beacons() {
    // One presence beacon a camera period from each of 200 listeners is more than the whole
    // channel at 6 Mbit/s (about 420 us each with its access, 3000 a second). A listener
    // hearing 100 others spaces its own so that 101 of them take a tenth of the channel:
    // 0.5 to 1.5 of 101 x 420 us x 10, about 0.21 to 0.64 s (66.7 ms before); hearing
    // four, it beacons once a camera period, as small teams always did.
    let gaps = |count: u32, seed: u64| -> Vec<u64> {
        let mut team = Team::new(1, seed, |_| tdma());
        let mut sent = Vec::new();
        let mut fakes = fake_listeners(count);
        let mut last = 0;
        first_picks(&mut team, 2, |team| {
            fakes(team);
            let node = &team.nodes[0];
            let listening =
                node.ep.scheduler_status(node.local(team.t)).state == SchedulerState::Listening;
            let beacons = node.ep.stats().beacons_sent;
            if listening && beacons > last {
                sent.push(team.t / 1000);
            }
            last = beacons;
        });
        sent.windows(2).map(|w| w[1] - w[0]).collect()
    };
    // The first gap follows a beacon sent before the crowd was heard.
    let crowded: Vec<u64> = (1..=12)
        .flat_map(|seed| gaps(100, seed).into_iter().skip(1))
        .collect();
    assert!(crowded.len() >= 3, "{crowded:?}");
    assert!(
        crowded.iter().all(|&g| (200..=700).contains(&g)),
        "{crowded:?}"
    );
    let few: Vec<u64> = (1..=4).flat_map(|seed| gaps(4, seed)).collect();
    assert!(!few.is_empty(), "{few:?}");
    assert!(few.iter().all(|&g| g.abs_diff(67) <= 1), "{few:?}");
}

#[test]
fn listeners_paced_at_a_crowded_cold_start_lose_no_peer() {
    // Eight robots start beside 200 listening ids, whose presence beacons each robot hears
    // every camera period: the robots pace theirs to 0.4-1.3 s. A listener judges its
    // peers' silence by its own cycle, which counts the listeners (2.4 s, so 9.6 s): none
    // reports a live robot lost (with one camera period's four cycles, 1 s with the
    // endpoint's floor, three of them did, 13 times in this seed).
    let mut team = Team::new(8, 3, |_| tdma());
    first_picks(&mut team, 4, fake_listeners(200));
    let lost: Vec<u64> = team.nodes.iter().map(|n| n.peers_lost).collect();
    assert!(lost.iter().all(|&l| l == 0), "{lost:?}");
}

#[test]
fn a_restarting_robot_paces_its_presence_beacons_within_its_reservation() {
    // A robot restarting into a running team of six while 200 made-up listening ids beacon
    // counts a room of eight of them (it joined a running team), a cycle of about 14 slots
    // (0.17 s, a reservation of 0.68 s at its peers), yet hears 200 listeners, whose share
    // of the channel alone would space its beacons 0.42-1.27 s: its peers would let it
    // lapse. A quarter of its reservation is the most: every gap is at most 0.25 s.
    let mut team = Team::new(6, 1, |_| tdma());
    team.run(2_000_000, |_, _| true, |_, _, _| true, |_| {});
    team.restart(0, tdma());
    let mut fakes = fake_listeners(200);
    let (mut sent, mut last) = (Vec::new(), 0);
    team.run(
        4_000_000,
        |_, _| true,
        |_, _, _| true,
        |team| {
            fakes(team);
            let node = &team.nodes[0];
            let st = node.ep.scheduler_status(node.local(team.t));
            let beacons = node.ep.stats().beacons_sent;
            if st.state == SchedulerState::Listening && beacons > last {
                sent.push(team.t / 1000);
            }
            last = beacons;
        },
    );
    let gaps: Vec<u64> = sent.windows(2).map(|w| w[1] - w[0]).collect();
    assert!(gaps.len() >= 2, "{sent:?}");
    assert!(gaps.iter().all(|&g| (66..=250).contains(&g)), "{gaps:?}");
}

#[test]
fn a_newcomer_to_a_running_team_listens_a_whole_cycle_of_it() {
    // Sixteen robots hold a cycle of 16 minimal slots (0.19 s); one restarts. It hears them
    // all holding, none listening first, so it listens their whole cycle before it picks,
    // not just the least listening time (0.1 s) and its stagger (under a camera period).
    let n = 16;
    let mut team = Team::new(n, 7, |_| tdma());
    team.run(3_000_000, |_, _| true, |_, _, _| true, |_| {});
    team.restart(n - 1, tdma());
    let mut picked = None;
    team.run(
        4_000_000,
        |_, _| true,
        |_, _, _| true,
        |team| {
            let node = &team.nodes[n - 1];
            let st = node.ep.scheduler_status(node.local(team.t));
            if st.state == SchedulerState::Active {
                picked.get_or_insert(team.t);
            }
        },
    );
    let waited = picked.expect("the newcomer picks") - 3_000_000;
    assert!(waited >= 190_000, "{waited} us");
}

#[test]
fn a_node_hearing_many_listeners_spreads_its_first_pick_over_a_slot_each() {
    // A node that hears 100 listening peers (a presence beacon from each every camera
    // period) at its cold start picks at its own random fraction of 100 minimal slots
    // (12 ms each at 6 Mbit/s), not of one camera period: a crowded cold start then picks
    // about one node per slot, each claim heard before the next pick. (Without the spread
    // every pick came after the least listening time or a short cycle, whichever is longer,
    // plus a fraction of a camera period: 111-172 ms in these seeds.) With four listeners
    // the spread is the camera period, and made-up ids beyond 256 delay nothing more.
    let picks = |count: u32, seeds: u64, secs: u64| -> Vec<u64> {
        (1..=seeds)
            .map(|seed| {
                first_picks(
                    &mut Team::new(1, seed, |_| tdma()),
                    secs,
                    fake_listeners(count),
                )[0]
            })
            .collect()
    };
    let crowded = picks(100, 12, 2);
    let (first, last) = (crowded.iter().min().unwrap(), crowded.iter().max().unwrap());
    assert!(*last > 600 && last - first > 500, "{crowded:?}");
    assert!(*last < 1_500, "{crowded:?}");
    let few = picks(4, 12, 2);
    assert!(few.iter().all(|&p| p < 200), "{few:?}");
    // A key holder's 600 made-up listening ids: the pick comes after a short cycle and at
    // most 256 minimal slots (3.1 s), never later. (Here the admission burst already holds
    // the newcomers to 256 and 4 a second; the spread's own cap holds the bound for any
    // peer table.)
    let sybil = picks(600, 4, 4);
    assert!(sybil.iter().all(|&p| p < 3_400), "{sybil:?}");
}

/// A beacon from `node_id` holding `slot` of a cycle of `cycle` slots, in node 0's network
/// time now (run within `each_ms`).
fn claim(team: &Team, node_id: u32, counter: u64, slot: u16, cycle: u16) -> Vec<u8> {
    let block = ScheduleBlock {
        network_time_us: team.nodes[0].network_time(team.t),
        slot,
        cycle_in_use: cycle,
        cycle_slots: cycle,
        rate_centihertz: 1500,
        flags: 0,
        reports: Vec::new(),
    };
    beacon(node_id, counter, &block)
}

#[test]
fn a_holder_answers_a_claim_on_its_slot_at_once_once_a_camera_period() {
    // A robot holds its slot when a higher id announces the same one (it missed our claim).
    // The lower id keeps the slot and sends its claim at once, so that the other hears it
    // and yields within milliseconds, not at our next slot instance. Claimed again 10 ms
    // later it stays quiet (one answer a camera period, whatever a peer sends); claimed
    // again 100 ms later it answers again.
    let mut team = Team::new(1, 3, |_| tdma());
    first_picks(&mut team, 1, |_| {});
    let node = &team.nodes[0];
    let st = node.ep.scheduler_status(node.local(team.t));
    let (slot, cycle) = (st.slot.expect("holds a slot"), st.cycle_slots);
    let start = team.t;
    let mut answers = Vec::new();
    let mut last = team.nodes[0].ep.stats().beacons_sent;
    team.run(
        start + 300_000,
        |_, _| true,
        |_, _, _| true,
        |team| {
            let at = (team.t - start) / 1000;
            if [10, 20, 110].contains(&at) {
                let claim = claim(team, 1000, at, slot, cycle);
                team.broadcast(team.t + 100, &claim);
            }
            let beacons = team.nodes[0].ep.stats().beacons_sent;
            if beacons > last {
                answers.push(at);
            }
            last = beacons;
        },
    );
    assert_eq!(answers, vec![11, 111], "beacons sent at (ms)");
    let node = &team.nodes[0];
    let st = node.ep.scheduler_status(node.local(team.t));
    assert_eq!(st.slot, Some(slot), "the lower id keeps its slot");
}

#[test]
fn holders_that_a_shrinking_cycle_moves_pick_about_one_a_slot() {
    // Eight robots start beside 100 listening ids that never pick: while those are about to
    // pick the robots' cycles count them (108 slots), and the robots pick among them. When
    // they stop counting, the cycle shrinks to 8 in one moment, and every robot whose slot
    // lies beyond it moves. Each draws its move over one minimal slot per holder beyond and
    // itself: the moves come about one a slot, each claim heard before the next, instead of
    // all in one instant among the same free slots. They end in slots of their own.
    let n = 8;
    let mut team = Team::new(n, 31, |_| tdma());
    let mut fakes = fake_listeners(100);
    let mut moves: Vec<u64> = Vec::new();
    let mut picks = vec![0; n];
    first_picks(&mut team, 6, |team| {
        fakes(team);
        for (i, node) in team.nodes.iter().enumerate() {
            let st = node.ep.scheduler_status(node.local(team.t));
            if st.slot_picks > picks[i] && picks[i] > 0 {
                moves.push(team.t / 1000);
            }
            picks[i] = st.slot_picks;
        }
    });
    let node = &team.nodes[0];
    let st = node.ep.scheduler_status(node.local(team.t));
    assert_eq!(st.cycle_slots, n as u16, "{st:?}");
    assert!(moves.len() >= 3, "moves at (ms) {moves:?}");
    let span = moves.iter().max().unwrap() - moves.iter().min().unwrap();
    assert!(span >= 2 * st.slot_us / 1000, "moves at (ms) {moves:?}");
    let s = slots(&team.nodes, team.t, 0..n);
    let unique: BTreeSet<_> = s.iter().flatten().collect();
    assert_eq!(unique.len(), n, "{s:?}");
}

#[test]
fn a_holder_beyond_a_shrunken_cycle_sends_nothing_until_it_moves() {
    // The shrink above: a robot whose slot lies beyond the new cycle waits for its drawn
    // move, and in that time sends nothing at all (its slot never comes round; sending in
    // what it would wrap onto is another holder's slot). Every millisecond of every wait
    // is checked, while the harness offers each node a transmit every step. (Two rules
    // hold it, each alone: the waiting node's wake-up is its move, and its slot has no
    // instance beyond the cycle; with both undone it sends 18 datagrams here.)
    let n = 8;
    let mut team = Team::new(n, 31, |_| tdma());
    let mut fakes = fake_listeners(100);
    // Per node: (slot picks, datagrams sent) at the last millisecond it was waiting.
    let mut waiting: Vec<Option<(u64, u64)>> = vec![None; n];
    let (mut waited_ms, mut sent_while_waiting) = (0, 0);
    first_picks(&mut team, 6, |team| {
        fakes(team);
        for (i, node) in team.nodes.iter().enumerate() {
            let st = node.ep.scheduler_status(node.local(team.t));
            let sent = node.ep.stats().datagrams_sent;
            if let Some((picks, before)) = waiting[i] {
                if st.slot_picks == picks {
                    sent_while_waiting += sent - before;
                }
            }
            let beyond = st.slot.is_some_and(|s| s >= st.cycle_slots);
            waiting[i] = beyond.then_some((st.slot_picks, sent));
            waited_ms += u64::from(beyond);
        }
    });
    assert!(waited_ms >= 10, "waited {waited_ms} ms");
    assert_eq!(sent_while_waiting, 0);
}

#[test]
fn a_holder_heard_only_in_its_slot_holds_no_cold_start_back_a_cycle() {
    // A node starts beside 100 listening ids and a slot holder first heard at 105 ms, after
    // its least listening time, announcing a cycle of 128 slots (1.5 s) and no listening
    // before. At a cold start every holder picked while we listened and announced its claim
    // at once (one lost in a collision is caught by waiting no likelier than after the
    // wait), so the node picks at its stagger over the peers it heard, not after a cycle of
    // the holder: over 12 seeds some pick within 0.6 s. (With the wait every pick after
    // the holder was heard came after 1.3 s, the node's own count of 102 slots capping the
    // holder's cycle.)
    let picks: Vec<u64> = (1..=12)
        .map(|seed| {
            let mut team = Team::new(1, seed, |_| tdma());
            let mut fakes = fake_listeners(100);
            first_picks(&mut team, 3, |team| {
                fakes(team);
                if team.t == 105_000 {
                    let claim = claim(team, 2000, 1, 7, 128);
                    team.broadcast(team.t + 100, &claim);
                }
            })[0]
        })
        .collect();
    let after_holder = picks.iter().filter(|&&p| p > 105);
    assert!(after_holder.clone().count() >= 10, "{picks:?}");
    assert!(after_holder.min().is_some_and(|&p| p < 600), "{picks:?}");
}

#[test]
fn a_crowded_cold_start_fills_its_cycle_in_the_order_it_runs() {
    // 48 robots start together; their cycle (48 minimal slots, 0.58 s) is longer than a
    // camera period. Each picks among the eight free slots that start soonest after two
    // slots from its pick, so its first message follows the pick soon, not anywhere up to
    // a whole cycle later: the median wait is under 0.3 of the cycle (half of it with
    // uniform picks; 0.24 here, the last picks finding their soonest free slots
    // scattered). And the stagger spreads the picks over the whole cohort, holders and
    // listeners, so that they do not crowd together as the listeners pick.
    let n = 48;
    let mut team = Team::new(n, 5, |_| tdma());
    let mut picked: Vec<Option<u64>> = vec![None; n];
    let mut first_sent: Vec<Option<u64>> = vec![None; n];
    first_picks(&mut team, 2, |team| {
        for (i, node) in team.nodes.iter().enumerate() {
            let st = node.ep.scheduler_status(node.local(team.t));
            if st.state == SchedulerState::Active {
                picked[i].get_or_insert(team.t / 1000);
            }
            if node.ep.stats().embeddings_sent > 0 {
                first_sent[i].get_or_insert(team.t / 1000);
            }
        }
    });
    let mut waits: Vec<u64> = picked
        .iter()
        .zip(&first_sent)
        .map(|(p, s)| s.expect("sends") - p.expect("picks"))
        .collect();
    waits.sort_unstable();
    let node = &team.nodes[0];
    let cycle_ms = node.ep.scheduler_status(node.local(team.t)).slot_us * n as u64 / 1000;
    assert!(
        waits[n / 2] * 10 < cycle_ms * 3,
        "{waits:?}, cycle {cycle_ms} ms"
    );
    // The picks run to the end of the spread, 0.1 s + 48 minimal slots (0.68 s): the last
    // after 90 % of it. (Spread over the listeners left, which shrank as they picked, the
    // last came at 0.52 s, the later picks crowding.)
    let last = picked.iter().flatten().max().expect("picks");
    assert!(*last >= 100 + cycle_ms * 9 / 10, "{picked:?}");
    let s = slots(&team.nodes, team.t, 0..n);
    let unique: BTreeSet<_> = s.iter().flatten().collect();
    assert_eq!(unique.len(), n, "{s:?}");
}

#[test]
fn a_move_out_of_a_shrunken_cycle_is_called_off_when_it_grows_back() {
    // A node holds slot 20 beside 20 holders of slots 0-19 (made up: beacons every 50 ms).
    // Ten of them fall silent until their reservations lapse and the cycle shrinks to 11:
    // the node's slot lies beyond it, and it draws a move. The ten come back at once, the
    // cycle grows back to 21 before the move is due, and the node stays in slot 20: no
    // move, no conflict. (With the move carried out it took a held slot, as nothing was
    // free, and conflicted about twenty times before it came back.)
    for seed in 1..=3u64 {
        let mut team = Team::new(1, seed, |_| tdma());
        let (mut silent, mut shrunk, mut picks_then) = (false, false, 0);
        first_picks(&mut team, 4, |team| {
            let ms = team.t / 1000;
            let node = &team.nodes[0];
            let st = node.ep.scheduler_status(node.local(team.t));
            if ms == 1500 {
                assert_eq!(st.slot, Some(20), "seed {seed}: {st:?}");
                silent = true;
            }
            let resume = silent && st.cycle_slots < 21;
            if resume {
                (silent, shrunk, picks_then) = (false, true, st.slot_picks);
            }
            if ms % 50 == 0 || resume {
                for s in (0..20u16).filter(|&s| !silent || s >= 10) {
                    let claim = claim(team, 2000 + u32::from(s), ms + 1, s, 21);
                    team.broadcast(team.t + 100, &claim);
                }
            }
        });
        let node = &team.nodes[0];
        let st = node.ep.scheduler_status(node.local(team.t));
        assert!(shrunk, "seed {seed}: the cycle never shrank");
        assert_eq!(
            (st.slot, st.slot_picks, st.conflicts, st.cycle_slots),
            (Some(20), picks_then, 0, 21),
            "seed {seed}"
        );
    }
}

#[test]
fn a_node_that_yields_to_a_claim_does_not_answer_it() {
    // A lower id announces our slot: we yield, and after our random delay (up to 20 ms) pick
    // again and claim the new slot. We never answer the claim with our old one, which
    // would only make the keeper, whose slot it is, see a conflict of its own.
    for seed in 1..=3u64 {
        let mut team = Team::new(1, seed, |_| tdma());
        first_picks(&mut team, 1, |_| {});
        let node = &team.nodes[0];
        let st = node.ep.scheduler_status(node.local(team.t));
        let (old, cycle) = (st.slot.expect("holds a slot"), st.cycle_slots);
        let start = team.t;
        let mut last = team.nodes[0].ep.stats().beacons_sent;
        let mut beacons_in_old_slot = 0;
        team.run(
            start + 100_000,
            |_, _| true,
            |_, _, _| true,
            |team| {
                if team.t == start + 10_000 {
                    let claim = claim(team, 0, 1, old, cycle);
                    team.broadcast(team.t + 100, &claim);
                }
                let node = &team.nodes[0];
                let beacons = node.ep.stats().beacons_sent;
                let slot = node.ep.scheduler_status(node.local(team.t)).slot;
                if beacons > last && slot == Some(old) {
                    beacons_in_old_slot += 1;
                }
                last = beacons;
            },
        );
        let node = &team.nodes[0];
        let st = node.ep.scheduler_status(node.local(team.t));
        assert_ne!(st.slot, Some(old), "seed {seed}: the higher id yields");
        assert_eq!(beacons_in_old_slot, 0, "seed {seed}: answered");
    }
}
