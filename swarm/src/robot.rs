//! One simulated robot of a swarm run: its body and controller ([`Body`]), its camera feed
//! ([`CameraFeed`]), its bookkeeping of pose estimates ([`Estimates`]), the record of how it
//! moved ([`Trace`]), its BEV grids scored ([`BevScore`], `--bev`), and its daemon: how it is
//! started, the process and link while it
//! runs, and the counts that outlive it when it is killed (`--kill-at`, `--kill-every`);
//! and how long it heard nothing (isolation).
//!
//! Invariant: a follower's controller is handed nothing but its own daemon's pose events of
//! its formation's leader; the truth at their capture times is looked up only to score them.

use std::collections::BTreeMap;
use std::path::PathBuf;

use covis_protocol::rng::splitmix64;

use crate::bev::BevScore;
use crate::body::{formation_error, Body, Trace};
use crate::camera::Camera;
use crate::capture::CameraFeed;
use crate::children::Child;
use crate::counters::WindowCounts;
use crate::estimates::{score, to_estimate, Estimates};
use crate::kinematics::PlanarPose;
use crate::link::{Link, PoseEvent};
use crate::options::Options;
use crate::run::Restart;
use crate::table::Row;

/// A robot and everything measured about it.
pub(crate) struct RobotSim {
    /// Its number (1: the leader; with `--crossing`, formation 1's leader is robot
    /// robots / 2 + 1).
    pub(crate) number: usize,
    /// Its formation (0, or with `--crossing` 0 or 1).
    pub(crate) formation: usize,
    /// Index (in the run's robots) of its formation's leader; its own for a leader.
    pub(crate) leader: usize,
    /// Its daemon's node id.
    pub(crate) node: u32,
    /// Its place in the formation (x right, z behind, in the leader's frame); None for the
    /// leader.
    pub(crate) offset: Option<(f64, f64)>,
    /// Where it truly is, and how it steers.
    pub(crate) body: Body,
    /// Its camera, and what its daemon took of it.
    pub(crate) camera: CameraFeed,
    /// Its daemon's pose events: ages, and estimates of the leader scored.
    pub(crate) estimates: Estimates,
    /// How it moved.
    pub(crate) trace: Trace,
    /// Its daemon's BEV grids, scored (`--bev`).
    pub(crate) bev: BevScore,
    /// Its daemon's command line (`covisd run --config FILE`, or the ssh that runs it on
    /// another host) and the local API socket (here, or ssh's forward of it).
    pub(crate) daemon_command: (PathBuf, Vec<String>),
    pub(crate) socket: PathBuf,
    /// Its daemon and the link to it, while it runs.
    pub(crate) daemon: Option<Child>,
    pub(crate) link: Option<Link>,
    pub(crate) restart: Restart,
    /// Its daemons' counters in the measured window, over lifetimes.
    pub(crate) counts: WindowCounts,
    /// Each peer's `embeddings_received` at its daemon when the window opened.
    pub(crate) peers_at_open: BTreeMap<u32, u64>,
    /// Drop counters of daemons that were killed, by reason.
    pub(crate) earlier_drops: BTreeMap<String, u64>,
    /// Arrival (CLOCK_MONOTONIC us) of the first status of the current run of statuses
    /// saying it received nothing in the last second, while watched.
    pub(crate) silent_since_us: Option<u64>,
    /// Arrival of the latest status looked at.
    pub(crate) last_status_us: u64,
    /// The longest such run, seconds (status arrival to status arrival, plus the second
    /// the first one covers).
    pub(crate) longest_silence_s: f64,
    /// Time its daemon was down (killed, not yet restarted) inside the measured window.
    pub(crate) down_in_window_s: f64,
}

impl RobotSim {
    /// Robot `number` (its node id) at `pose`, its daemon not started yet.
    pub(crate) fn new(
        number: usize,
        offset: Option<(f64, f64)>,
        pose: PlanarPose,
        options: &Options,
        first_capture_s: f64,
        daemon_command: (PathBuf, Vec<String>),
        socket: PathBuf,
    ) -> RobotSim {
        let node = number as u32;
        let camera = Camera::new(
            options.error_model,
            splitmix64(options.seed ^ u64::from(node)),
        );
        RobotSim {
            number,
            formation: 0,
            leader: 0,
            node,
            offset,
            body: Body::new(pose, offset),
            camera: CameraFeed::new(camera, first_capture_s),
            estimates: Estimates::default(),
            trace: Trace::default(),
            bev: BevScore::default(),
            daemon_command,
            socket,
            daemon: None,
            link: None,
            restart: Restart::default(),
            counts: WindowCounts::default(),
            peers_at_open: BTreeMap::new(),
            earlier_drops: BTreeMap::new(),
            silent_since_us: None,
            last_status_us: 0,
            longest_silence_s: 0.0,
            down_in_window_s: 0.0,
        }
    }

    /// True for the leader.
    pub(crate) fn is_leader(&self) -> bool {
        self.offset.is_none()
    }

    /// The pose events that arrived since the last call, their ages recorded; also takes
    /// the daemon's sync offset from its latest status.
    pub(crate) fn drain_poses(&mut self, settled: bool) -> Vec<PoseEvent> {
        let Some(link) = self.link.as_mut() else {
            return Vec::new();
        };
        if let Some((_, s)) = link.latest_status() {
            self.estimates
                .set_network_offset(s.scheduler.network_offset_us);
        }
        let poses = link.drain_poses();
        self.estimates.record_ages(&poses, settled);
        self.bev.record_poses(&poses);
        poses
    }

    /// Scores the BEV grids that arrived since the last call against `world` (`--bev`),
    /// once `settled`; `t` is now in run seconds.
    pub(crate) fn score_bevs(&mut self, world: &crate::world::World, t: f64, settled: bool) {
        let Some(link) = self.link.as_mut() else {
            return;
        };
        for grid in link.drain_bevs() {
            if settled {
                let truth = self.camera.truth_at(grid.own_capture_us);
                self.bev.score(world, &grid, truth, t);
            }
        }
    }

    /// Looks at its latest status, if new, for a receive rate of zero (isolation); `watched`
    /// says whether now counts (settled, and not just restarted).
    pub(crate) fn watch_isolation(&mut self, watched: bool) {
        let Some((at_us, status)) = self.link.as_ref().and_then(Link::latest_status) else {
            self.silent_since_us = None;
            return;
        };
        if at_us == self.last_status_us {
            return;
        }
        self.last_status_us = at_us;
        if !watched || status.receive_rate_hz > 0.0 {
            self.silent_since_us = None;
            return;
        }
        let since = *self.silent_since_us.get_or_insert(at_us);
        let silence_s = 1.0 + at_us.saturating_sub(since) as f64 / 1e6;
        self.longest_silence_s = self.longest_silence_s.max(silence_s);
    }

    /// Hands the controller the estimate of the leader in `p`, received by `t`, and once
    /// `settled` scores it against the truth at its two capture times (the leader's from
    /// `leader`, the leader's camera feed). Returns the leader's capture time in run
    /// seconds (the run started at CLOCK_MONOTONIC `start_us`); None, counted as
    /// unmatched, when this robot's own capture is no longer in its history.
    pub(crate) fn take_estimate(
        &mut self,
        p: &PoseEvent,
        leader: &CameraFeed,
        t: f64,
        settled: bool,
        start_us: u64,
    ) -> Option<f64> {
        let Some(own_then) = self.camera.truth_at(p.own_capture_us) else {
            self.estimates.unmatched += 1;
            return None;
        };
        let leader_capture_s = self.estimates.run_s(p.peer_capture_us, start_us);
        let estimate = to_estimate(p, own_then, leader_capture_s);
        self.body.on_estimate(&estimate);
        self.estimates.trace(t, &estimate);
        if let (Some(leader_then), true) = (leader.truth_at(p.peer_capture_us), settled) {
            let age_ms = self.estimates.age_ms(p);
            let scored = score(&estimate, own_then, leader_then, age_ms);
            self.estimates.scored.push(scored);
        }
        Some(leader_capture_s)
    }

    /// Its line of the live table, the leader now at `leader`.
    pub(crate) fn table_row(&self, leader: PlanarPose) -> Row {
        // Now, from the true poses: the place's distance and the heading difference.
        let (error_m, heading_deg) = match self.offset {
            Some(o) => {
                let (_, e, h) = formation_error(leader, o, self.body.pose());
                (e, h)
            }
            None => (f64::NAN, f64::NAN),
        };
        Row {
            number: self.number,
            leader: self.is_leader(),
            error_m,
            heading_deg,
            mode: if self.is_leader() {
                "leader"
            } else {
                self.body.mode.name()
            },
            age_ms: self.estimates.recent_age_ms(),
            status: self
                .link
                .as_ref()
                .and_then(Link::latest_status)
                .map(|(_, s)| s),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::Mode;
    use crate::kinematics::offset_pose;

    fn robot(number: usize, offset: Option<(f64, f64)>, pose: PlanarPose) -> RobotSim {
        let options = Options {
            error_model: crate::camera::ErrorModel::default().scaled(0.0),
            ..Options::default()
        };
        RobotSim::new(
            number,
            offset,
            pose,
            &options,
            0.0,
            ("covisd".into(), Vec::new()),
            "s.sock".into(),
        )
    }

    /// An estimate of the leader (robot 1) at `position`, heading 0, received 30 ms after
    /// the leader's capture.
    fn event_of_leader(own_capture_us: u64, peer_capture_us: u64, position: [f64; 3]) -> PoseEvent {
        PoseEvent {
            peer: 1,
            position,
            position_var: [0.01; 3],
            rotation: [0.0, 0.0, 0.0, 1.0],
            own_capture_us,
            peer_capture_us,
            received_us: peer_capture_us + 30_000,
        }
    }

    #[test]
    fn estimates_are_looked_up_at_their_capture_times_and_scored_once_settled() {
        let mut leader = robot(1, None, PlanarPose::new(0.0, 0.0, 0.0));
        let mut f = robot(2, Some((1.0, 1.0)), PlanarPose::new(1.0, 1.0, 0.0));
        // The follower at (1, 1) then; the leader at (0, 0) at its capture 1 ms earlier.
        f.camera
            .published(5_001_000, PlanarPose::new(1.0, 1.0, 0.0));
        f.camera
            .published(5_067_000, PlanarPose::new(9.0, 9.0, 0.0));
        leader
            .camera
            .published(5_000_000, PlanarPose::new(0.0, 0.0, 0.0));
        leader
            .camera
            .published(5_066_000, PlanarPose::new(7.0, 7.0, 0.0));
        // Exactly where the leader was, seen from where the follower was: error 0.
        let exact = event_of_leader(5_001_000, 5_000_000, [-1.0, 0.0, -1.0]);
        let start_us = 4_000_000;
        let leader_s = f.take_estimate(&exact, &leader.camera, 6.0, true, start_us);
        assert_eq!(leader_s, Some(1.0));
        let [s] = f.estimates.scored[..] else {
            panic!("{:?}", f.estimates.scored);
        };
        assert!(s.error_m < 1e-6 && s.error_deg < 1e-9, "{s:?}");
        assert_eq!(s.age_ms, 30.0);
        assert_eq!(f.estimates.trace, vec![(6.0, 0.0, 0.0)]);
        // Before settling: handed over and traced, not scored.
        let early = event_of_leader(5_067_000, 5_066_000, [-2.0, 0.0, -2.0]);
        assert!(f
            .take_estimate(&early, &leader.camera, 1.0, false, start_us)
            .is_some());
        assert_eq!((f.estimates.scored.len(), f.estimates.trace.len()), (1, 2));
        // Its own capture forgotten: unmatched, neither handed over nor scored.
        let lost = event_of_leader(4_000_000, 5_000_000, [0.0; 3]);
        assert_eq!(
            f.take_estimate(&lost, &leader.camera, 7.0, true, start_us),
            None
        );
        assert_eq!((f.estimates.unmatched, f.estimates.trace.len()), (1, 2));
        // The leader's capture unknown: handed over, not scored.
        let unknown = event_of_leader(5_001_000, 1_000, [0.0; 3]);
        assert!(f
            .take_estimate(&unknown, &leader.camera, 8.0, true, start_us)
            .is_some());
        assert_eq!(f.estimates.scored.len(), 1);
    }

    #[test]
    fn a_table_row_is_the_robots_state_now() {
        let leader_pose = PlanarPose::new(0.0, 0.0, 0.0);
        let place = offset_pose(leader_pose, (1.0, 1.0));
        let mut f = robot(
            3,
            Some((1.0, 1.0)),
            PlanarPose::new(place.x, place.z + 0.5, 0.0),
        );
        f.body.mode = Mode::Turning;
        let row = f.table_row(leader_pose);
        assert_eq!((row.number, row.leader, row.mode), (3, false, "turning"));
        assert!((row.error_m - 0.5).abs() < 1e-12 && row.heading_deg == 0.0);
        assert!(row.age_ms.is_nan() && row.status.is_none());
        let leader = robot(1, None, leader_pose).table_row(leader_pose);
        assert_eq!((leader.leader, leader.mode), (true, "leader"));
        assert!(leader.error_m.is_nan() && leader.heading_deg.is_nan());
    }
}
