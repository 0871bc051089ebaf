//! The follower's uncertainty-aware PD controller (after the paper's): it sees the leader
//! only through its own daemon's pose estimates and drives to its formation place.
//!
//! Each estimate is the leader's pose in the follower's frame *at the capture time of the
//! follower's own embedding*; the follower maps it into its odometry frame with its own pose
//! at that time (odometry is exact here: the robots' true poses), which removes its own
//! motion since. The place to be is the leader's pose composed with the formation offset.
//! Its velocity is estimated from successive estimates (a first-order low-pass on their
//! differences over the leader's capture times) and the place is extrapolated by the
//! estimate's age.
//!
//! Command: translate with world velocity `u = gain (kp e + kd v_place)`, e the position
//! error, v_place the place's estimated velocity (the derivative term: with the follower's
//! own velocity it is the error's rate), and turn towards the leader's heading, as the
//! paper's followers (omnidirectional robots) hold a fixed orientation relative to it.
//!
//! Uncertainty (the estimate's predicted position variance, mean over x and z):
//! - at or below `variance_soft_m2`: full gains ([`Mode::Tracking`]);
//! - above it: gains scaled by `variance_soft_m2 / variance` ([`Mode::Cautious`]);
//! - above `variance_stop_m2`: no translation; the robot turns to the leader's heading, which
//!   restores view overlap (parallel views overlap fully), until estimates are reliable
//!   again ([`Mode::Turning`]);
//! - no estimate for `stale_after_s`: it stops translating and keeps turning to the last
//!   known leader heading ([`Mode::Holding`]).

use crate::kinematics::{body_to_world, offset_pose, wrap, Command, PlanarPose};

/// Gains and thresholds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ControllerConfig {
    /// Proportional gain on the position error, 1/s.
    pub kp: f64,
    /// Derivative gain on the place's estimated velocity (1: full feed-forward).
    pub kd: f64,
    /// Turn gain, 1/s.
    pub k_turn: f64,
    /// Low-pass time constant of the place's velocity estimate, seconds.
    pub velocity_filter_s: f64,
    /// Predicted position variance above which gains are lowered, m^2.
    pub variance_soft_m2: f64,
    /// Predicted position variance above which the robot stops translating, m^2.
    pub variance_stop_m2: f64,
    /// Age of the newest usable estimate after which the robot holds, seconds.
    pub stale_after_s: f64,
}

impl Default for ControllerConfig {
    fn default() -> ControllerConfig {
        ControllerConfig {
            kp: 1.2,
            kd: 1.0,
            k_turn: 4.0,
            velocity_filter_s: 0.4,
            // sigma 0.2 m and 0.5 m.
            variance_soft_m2: 0.04,
            variance_stop_m2: 0.25,
            stale_after_s: 0.6,
        }
    }
}

/// What the controller is doing.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Mode {
    /// No estimate yet, or the latest is older than `stale_after_s`: not translating.
    Holding,
    /// Full gains.
    Tracking,
    /// Gains lowered by the estimate's variance.
    Cautious,
    /// Variance too high: turning to restore view overlap, not translating.
    Turning,
}

impl Mode {
    /// Every mode, in report order.
    pub const ALL: [Mode; 4] = [Mode::Tracking, Mode::Cautious, Mode::Turning, Mode::Holding];

    /// Its name in reports.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Holding => "holding",
            Mode::Tracking => "tracking",
            Mode::Cautious => "cautious",
            Mode::Turning => "turning",
        }
    }
}

/// One pose estimate of the leader, as the follower's daemon reported it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Estimate {
    /// The follower's own pose (odometry) when its own embedding was captured.
    pub own_at_capture: PlanarPose,
    /// The leader's position in the follower's frame (x right, z back), metres.
    pub position: (f64, f64),
    /// The leader's heading minus the follower's, radians.
    pub relative_heading: f64,
    /// Predicted position variance, mean over x and z, m^2.
    pub position_var: f64,
    /// When the leader's embedding was captured, seconds on the swarm's clock.
    pub leader_capture_s: f64,
}

impl Estimate {
    /// The leader's pose in the world (odometry) frame this estimate implies.
    pub fn leader_in_world(&self) -> PlanarPose {
        let own = self.own_at_capture;
        let (dx, dz) = body_to_world(own.heading, self.position);
        PlanarPose::new(
            own.x + dx,
            own.z + dz,
            wrap(own.heading + self.relative_heading),
        )
    }
}

/// A follower's controller state.
#[derive(Clone, Debug)]
pub struct Follower {
    config: ControllerConfig,
    offset: (f64, f64),
    /// The place to be at the latest estimate's leader capture time, and that time.
    place: Option<(PlanarPose, f64)>,
    place_velocity: (f64, f64),
    variance: f64,
}

impl Follower {
    /// A follower holding `offset` (leader body frame, x right, z back) from the leader.
    pub fn new(config: ControllerConfig, offset: (f64, f64)) -> Follower {
        Follower {
            config,
            offset,
            place: None,
            place_velocity: (0.0, 0.0),
            variance: f64::INFINITY,
        }
    }

    /// Takes a new estimate. Estimates of leader frames no newer than the last one used are
    /// ignored (they carry no new information about the leader's motion).
    pub fn on_estimate(&mut self, estimate: &Estimate) {
        if !estimate.position_var.is_finite() {
            return;
        }
        let place = offset_pose(estimate.leader_in_world(), self.offset);
        let t = estimate.leader_capture_s;
        if let Some((last, last_t)) = self.place {
            let dt = t - last_t;
            if dt <= 0.0 {
                return;
            }
            // Differences over more than a second say little about the present motion.
            if dt < 1.0 {
                let a = dt / (self.config.velocity_filter_s + dt);
                let v = ((place.x - last.x) / dt, (place.z - last.z) / dt);
                self.place_velocity.0 += a * (v.0 - self.place_velocity.0);
                self.place_velocity.1 += a * (v.1 - self.place_velocity.1);
            }
        }
        self.place = Some((place, t));
        self.variance = estimate.position_var;
    }

    /// Where the follower believes its place is at `now_s` (extrapolated), if it has one.
    pub fn believed_place(&self, now_s: f64) -> Option<PlanarPose> {
        let (place, t) = self.place?;
        let age = (now_s - t).clamp(0.0, self.config.stale_after_s);
        Some(PlanarPose::new(
            place.x + self.place_velocity.0 * age,
            place.z + self.place_velocity.1 * age,
            place.heading,
        ))
    }

    /// The command for the robot at `own` at time `now_s`, and the mode it came from.
    pub fn command(&self, now_s: f64, own: PlanarPose) -> (Command, Mode) {
        let c = &self.config;
        let Some((place, t)) = self.place else {
            return (Command::default(), Mode::Holding);
        };
        let turn_to = |heading: f64| Command {
            turn_rate: c.k_turn * wrap(heading - own.heading),
            ..Command::default()
        };
        if now_s - t > c.stale_after_s {
            return (turn_to(place.heading), Mode::Holding);
        }
        if self.variance > c.variance_stop_m2 {
            return (turn_to(place.heading), Mode::Turning);
        }
        let (gain, mode) = if self.variance > c.variance_soft_m2 {
            (c.variance_soft_m2 / self.variance, Mode::Cautious)
        } else {
            (1.0, Mode::Tracking)
        };
        let target = self.believed_place(now_s).unwrap_or(place);
        let e = (target.x - own.x, target.z - own.z);
        let u = (
            gain * (c.kp * e.0 + c.kd * self.place_velocity.0),
            gain * (c.kp * e.1 + c.kd * self.place_velocity.1),
        );
        let turn_rate = c.k_turn * wrap(target.heading - own.heading);
        (Command::from_world(own.heading, u, turn_rate), mode)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::{world_to_body, Limits, Robot, Trajectory};

    /// The estimate a perfect, instant camera would give.
    fn exact(own: PlanarPose, leader: PlanarPose, t: f64, var: f64) -> Estimate {
        Estimate {
            own_at_capture: own,
            position: world_to_body(own.heading, (leader.x - own.x, leader.z - own.z)),
            relative_heading: wrap(leader.heading - own.heading),
            position_var: var,
            leader_capture_s: t,
        }
    }

    /// Final error, mean position and heading error after 10 s, and the modes used.
    fn run(traj: Trajectory, var: f64, secs: f64) -> (f64, f64, f64, Vec<Mode>) {
        let limits = Limits::default();
        let offset = (-1.2, 1.0);
        let mut leader = Robot::at(traj.reference(0.0, 1.0).0);
        let start = offset_pose(leader.pose, offset);
        let mut follower = Robot::at(PlanarPose::new(start.x + 0.6, start.z - 0.4, 0.3));
        let mut ctl = Follower::new(ControllerConfig::default(), offset);
        let dt = 0.02;
        let mut err = 0.0;
        let mut modes = Vec::new();
        let (mut sum, mut hsum, mut count) = (0.0, 0.0, 0.0);
        for k in 0..(secs / dt) as usize {
            let t = k as f64 * dt;
            let (r, _) = traj.reference(t, 1.0);
            leader.pose = r;
            if k % 3 == 0 {
                ctl.on_estimate(&exact(follower.pose, leader.pose, t, var));
            }
            let (cmd, mode) = ctl.command(t, follower.pose);
            modes.push(mode);
            follower.step(cmd, &limits, dt);
            let want = offset_pose(leader.pose, offset);
            err = (want.x - follower.pose.x).hypot(want.z - follower.pose.z);
            if t > 10.0 {
                sum += err;
                hsum += wrap(want.heading - follower.pose.heading).abs();
                count += 1.0;
            }
        }
        (err, sum / count, (hsum / count).to_degrees(), modes)
    }

    #[test]
    fn converges_to_its_place_behind_a_static_leader() {
        let (err, _, _, modes) = run(Trajectory::Static, 0.01, 20.0);
        assert!(err < 0.05, "error {err}");
        assert!(modes.iter().all(|m| *m == Mode::Tracking));
    }

    #[test]
    fn tracks_a_moving_leader_closely_with_exact_estimates() {
        // The rectangle's 0.5 m corners turn the leader at 0.8 rad/s: harder to follow.
        for (traj, limit_m) in [(Trajectory::Figure8, 0.1), (Trajectory::Rectangle, 0.2)] {
            let (_, mean_m, mean_deg, _) = run(traj, 0.01, 60.0);
            assert!(
                mean_m < limit_m && mean_deg < 4.0,
                "{traj:?}: {mean_m} m, {mean_deg} deg"
            );
        }
    }

    #[test]
    fn high_variance_stops_translation_and_turns_to_the_leaders_heading() {
        let mut ctl = Follower::new(ControllerConfig::default(), (0.0, 1.0));
        let own = PlanarPose::new(3.0, 3.0, 1.0);
        let leader = PlanarPose::new(0.0, 0.0, 0.0);
        ctl.on_estimate(&exact(own, leader, 0.0, 1.0));
        let (cmd, mode) = ctl.command(0.1, own);
        assert_eq!(mode, Mode::Turning);
        assert_eq!((cmd.forward, cmd.left), (0.0, 0.0));
        assert!(cmd.turn_rate < 0.0, "turns right towards heading 0");
        // Moderately uncertain: moves, with lower gains than when certain.
        let mut sure = Follower::new(ControllerConfig::default(), (0.0, 1.0));
        sure.on_estimate(&exact(own, leader, 0.0, 0.01));
        let mut unsure = Follower::new(ControllerConfig::default(), (0.0, 1.0));
        unsure.on_estimate(&exact(own, leader, 0.0, 0.1));
        let (a, ma) = sure.command(0.1, own);
        let (b, mb) = unsure.command(0.1, own);
        assert_eq!((ma, mb), (Mode::Tracking, Mode::Cautious));
        let speed = |c: Command| c.forward.hypot(c.left);
        assert!(speed(b) < speed(a) && speed(b) > 0.0);
    }

    #[test]
    fn stale_estimates_hold_position() {
        let mut ctl = Follower::new(ControllerConfig::default(), (0.0, 1.0));
        let own = PlanarPose::new(3.0, 3.0, 0.0);
        assert_eq!(ctl.command(0.0, own).1, Mode::Holding);
        ctl.on_estimate(&exact(own, PlanarPose::new(0.0, 0.0, 0.0), 0.0, 0.01));
        assert_eq!(ctl.command(0.3, own).1, Mode::Tracking);
        let (cmd, mode) = ctl.command(5.0, own);
        assert_eq!((cmd.forward, cmd.left, mode), (0.0, 0.0, Mode::Holding));
    }
}
