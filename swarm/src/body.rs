//! A simulated robot's body and its controller, and the record of how it moved.
//!
//! Invariants: the leader steers by its true pose along the reference (like the paper's,
//! driven with motion capture); a follower's controller sees only the estimates it is
//! handed. Ground truth here is used to move the body and to measure it, never to steer a
//! follower.

use std::collections::HashMap;

use crate::controller::{ControllerConfig, Estimate, Follower, Mode};
use crate::kinematics::{offset_pose, wrap, Command, Limits, PlanarPose, Robot};

/// A robot's kinematic body and, for a follower, its formation controller.
#[derive(Clone, Debug)]
pub(crate) struct Body {
    /// The true pose and motion.
    pub(crate) robot: Robot,
    /// None for the leader.
    follower: Option<Follower>,
    /// The controller's mode at the latest step (the leader's: tracking).
    pub(crate) mode: Mode,
}

impl Body {
    /// At `pose`; a follower holding formation `offset` (None: the leader).
    pub(crate) fn new(pose: PlanarPose, offset: Option<(f64, f64)>) -> Body {
        Body {
            robot: Robot::at(pose),
            follower: offset.map(|o| Follower::new(ControllerConfig::default(), o)),
            mode: Mode::Holding,
        }
    }

    /// The true pose.
    pub(crate) fn pose(&self) -> PlanarPose {
        self.robot.pose
    }

    /// The true pose `since_step_s` after the latest step, extrapolated at its velocity.
    pub(crate) fn pose_after(&self, since_step_s: f64) -> PlanarPose {
        let b = &self.robot;
        PlanarPose::new(
            b.pose.x + b.velocity.0 * since_step_s,
            b.pose.z + b.velocity.1 * since_step_s,
            wrap(b.pose.heading + b.turn_rate * since_step_s),
        )
    }

    /// Hands a follower's controller an estimate of the leader (the leader ignores it).
    pub(crate) fn on_estimate(&mut self, estimate: &Estimate) {
        if let Some(f) = self.follower.as_mut() {
            f.on_estimate(estimate);
        }
    }

    /// Moves by `dt` at `t`: the leader along `reference` (fed forward by `feed`), a
    /// follower by its controller.
    pub(crate) fn step(
        &mut self,
        t: f64,
        (reference, feed): (PlanarPose, Command),
        limits: &Limits,
        dt: f64,
    ) {
        let (cmd, mode) = match &self.follower {
            None => (
                leader_command(self.robot.pose, reference, feed),
                Mode::Tracking,
            ),
            Some(f) => f.command(t, self.robot.pose),
        };
        self.mode = mode;
        self.robot.step(cmd, limits, dt);
    }
}

/// The leader's trajectory tracking: the reference's velocity and turn rate plus
/// proportional feedback on the pose error. The leader knows its true pose, like the
/// paper's, whose reference was driven with motion capture.
fn leader_command(pose: PlanarPose, reference: PlanarPose, feed: Command) -> Command {
    let h = reference.heading;
    let v_ref = (-feed.forward * h.sin(), -feed.forward * h.cos());
    Command::from_world(
        pose.heading,
        (
            v_ref.0 + 1.5 * (reference.x - pose.x),
            v_ref.1 + 1.5 * (reference.z - pose.z),
        ),
        feed.turn_rate + 2.0 * wrap(h - pose.heading),
    )
}

/// How far a follower at `pose` is from its place at formation `offset` from `leader`:
/// (the place, distance m, heading difference from the leader's deg).
pub(crate) fn formation_error(
    leader: PlanarPose,
    offset: (f64, f64),
    pose: PlanarPose,
) -> (PlanarPose, f64, f64) {
    let want = offset_pose(leader, offset);
    let e = (want.x - pose.x).hypot(want.z - pose.z);
    let h = wrap(leader.heading - pose.heading).abs().to_degrees();
    (want, e, h)
}

/// What was sampled of one robot's motion every tick.
#[derive(Clone, Debug, Default)]
pub(crate) struct Trace {
    /// (t, x, z) true.
    pub(crate) truth: Vec<(f64, f64, f64)>,
    /// (t, x, z) of a follower's place.
    pub(crate) desired: Vec<(f64, f64, f64)>,
    /// (t, distance to its place m) of a follower.
    pub(crate) error: Vec<(f64, f64)>,
    /// (t, position error m, heading error deg) of a follower, after settling.
    pub(crate) tracking: Vec<(f64, f64, f64)>,
    /// A follower's ticks per controller mode, after settling.
    pub(crate) modes: HashMap<Mode, u64>,
}

impl Trace {
    /// Samples `body` at `t` (a follower's against its place at `offset` from `leader`);
    /// the tracking errors and modes count only once `settled`.
    pub(crate) fn record(
        &mut self,
        t: f64,
        body: &Body,
        offset: Option<(f64, f64)>,
        leader: PlanarPose,
        settled: bool,
    ) {
        let pose = body.pose();
        self.truth.push((t, pose.x, pose.z));
        let Some(offset) = offset else {
            return;
        };
        let (want, e, h) = formation_error(leader, offset, pose);
        self.desired.push((t, want.x, want.z));
        self.error.push((t, e));
        if settled {
            self.tracking.push((t, e, h));
            *self.modes.entry(body.mode).or_default() += 1;
        }
    }

    /// Ticks in `mode` after settling.
    pub(crate) fn ticks_in(&self, mode: Mode) -> u64 {
        self.modes.get(&mode).copied().unwrap_or(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_leader_follows_its_reference_and_a_body_extrapolates() {
        let start = PlanarPose::new(0.0, 0.0, 0.0);
        let mut leader = Body::new(start, None);
        // Reference 1 m ahead (-z is forward at heading 0), fed forward at 0.5 m/s.
        let reference = PlanarPose::new(0.0, -1.0, 0.0);
        let feed = Command {
            forward: 0.5,
            left: 0.0,
            turn_rate: 0.0,
        };
        for k in 0..50 {
            leader.step(
                f64::from(k) * 0.02,
                (reference, feed),
                &Limits::default(),
                0.02,
            );
        }
        assert_eq!(leader.mode, Mode::Tracking);
        let p = leader.pose();
        assert!(
            p.z < -0.3 && p.x.abs() < 1e-9 && p.heading.abs() < 1e-9,
            "{p:?}"
        );
        let (vx, vz) = leader.robot.velocity;
        assert!(vz < 0.0);
        let ahead = leader.pose_after(0.1);
        assert!((ahead.x - (p.x + 0.1 * vx)).abs() < 1e-12);
        assert!((ahead.z - (p.z + 0.1 * vz)).abs() < 1e-12);
    }

    #[test]
    fn a_follower_without_estimates_holds() {
        let mut f = Body::new(PlanarPose::new(1.0, 1.0, 0.0), Some((1.0, 1.0)));
        let reference = (
            PlanarPose::new(0.0, -5.0, 0.0),
            Command::from_world(0.0, (0.0, -1.0), 0.0),
        );
        f.step(0.0, reference, &Limits::default(), 0.02);
        assert_eq!(f.mode, Mode::Holding);
        assert_eq!(f.pose(), PlanarPose::new(1.0, 1.0, 0.0));
    }

    #[test]
    fn tracking_is_measured_against_the_place_and_counted_once_settled() {
        let leader = PlanarPose::new(0.0, 0.0, 0.0);
        let place = offset_pose(leader, (1.0, 2.0));
        let mut body = Body::new(
            PlanarPose::new(place.x + 0.3, place.z + 0.4, 0.1),
            Some((1.0, 2.0)),
        );
        body.mode = Mode::Cautious;
        let mut trace = Trace::default();
        trace.record(1.0, &body, Some((1.0, 2.0)), leader, false);
        trace.record(2.0, &body, Some((1.0, 2.0)), leader, true);
        assert_eq!(trace.truth.len(), 2);
        assert_eq!(
            trace.desired,
            vec![(1.0, place.x, place.z), (2.0, place.x, place.z)]
        );
        assert_eq!(trace.error.len(), 2);
        assert!((trace.error[0].1 - 0.5).abs() < 1e-12);
        let [(t, e, h)] = trace.tracking[..] else {
            panic!("{:?}", trace.tracking);
        };
        assert_eq!(t, 2.0);
        assert!((e - 0.5).abs() < 1e-12 && (h - 0.1f64.to_degrees()).abs() < 1e-9);
        assert_eq!(
            (
                trace.ticks_in(Mode::Cautious),
                trace.ticks_in(Mode::Tracking)
            ),
            (1, 0)
        );
        // The leader has no place: only its path is traced.
        let mut lead = Trace::default();
        lead.record(2.0, &Body::new(leader, None), None, leader, true);
        assert_eq!(
            (lead.truth.len(), lead.desired.len(), lead.tracking.len()),
            (1, 0, 0)
        );
        assert!(lead.modes.is_empty());
    }
}
