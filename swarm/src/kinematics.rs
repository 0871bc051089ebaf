//! Planar robots: omnidirectional (mecanum-wheeled, like the paper's RoboMasters) with
//! speed, turn-rate and acceleration limits like a small ground robot; the leader's
//! reference trajectories; formation offsets.
//!
//! One frame convention everywhere (the oracle's, `docs/models.md`): world x and z in the
//! plane, Y up; a robot's heading is its rotation about +Y, 0 looking along world -Z, positive
//! turning left. A point `b` in a robot's body frame (x right, z backwards) lies at
//! `p + R(heading) b` in the world, with `R(h) (x, z) = (x cos h + z sin h, -x sin h + z cos h)`.

use std::f64::consts::PI;

pub use covis_inference::oracle::PlanarPose;

/// Wraps an angle to `(-pi, pi]`.
pub fn wrap(a: f64) -> f64 {
    let w = (a + PI).rem_euclid(2.0 * PI) - PI;
    if w <= -PI {
        w + 2.0 * PI
    } else {
        w
    }
}

/// `b` (body frame of a robot with `heading`) rotated into the world frame.
pub fn body_to_world(heading: f64, b: (f64, f64)) -> (f64, f64) {
    let (s, c) = heading.sin_cos();
    (c * b.0 + s * b.1, -s * b.0 + c * b.1)
}

/// World vector `w` seen in the body frame of a robot with `heading`.
pub fn world_to_body(heading: f64, w: (f64, f64)) -> (f64, f64) {
    let (s, c) = heading.sin_cos();
    (c * w.0 - s * w.1, s * w.0 + c * w.1)
}

/// The heading whose forward direction is the world vector `(dx, dz)`.
pub fn heading_of(dx: f64, dz: f64) -> f64 {
    (-dx).atan2(-dz)
}

/// The pose at body-frame offset `(x, z)` from `base`, with `base`'s heading.
pub fn offset_pose(base: PlanarPose, offset: (f64, f64)) -> PlanarPose {
    let (wx, wz) = body_to_world(base.heading, offset);
    PlanarPose::new(base.x + wx, base.z + wz, base.heading)
}

/// A small ground robot's limits.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limits {
    /// Fastest translation in any direction, m/s.
    pub max_speed: f64,
    /// Fastest turn, rad/s.
    pub max_turn_rate: f64,
    /// Largest change of velocity, m/s^2.
    pub max_accel: f64,
    /// Largest change of turn rate, rad/s^2.
    pub max_turn_accel: f64,
}

impl Default for Limits {
    /// A small mecanum-wheeled robot: 0.8 m/s (the paper's fastest runs).
    fn default() -> Limits {
        Limits {
            max_speed: 0.8,
            max_turn_rate: 2.0,
            max_accel: 1.5,
            max_turn_accel: 6.0,
        }
    }
}

/// A commanded velocity in the robot's body frame and turn rate.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Command {
    /// Forward speed, m/s.
    pub forward: f64,
    /// Speed to the left, m/s.
    pub left: f64,
    /// Turn rate, rad/s (positive: left).
    pub turn_rate: f64,
}

impl Command {
    /// The command that moves with world velocity `v` and `turn_rate`, for a robot with
    /// `heading`.
    pub fn from_world(heading: f64, v: (f64, f64), turn_rate: f64) -> Command {
        let (bx, bz) = world_to_body(heading, v);
        Command {
            forward: -bz,
            left: -bx,
            turn_rate,
        }
    }
}

/// A robot: its true pose and current velocities.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Robot {
    /// True pose in the world.
    pub pose: PlanarPose,
    /// Current world velocity (dx/dt, dz/dt), m/s.
    pub velocity: (f64, f64),
    /// Current turn rate, rad/s.
    pub turn_rate: f64,
}

impl Robot {
    /// A robot at rest at `pose`.
    pub fn at(pose: PlanarPose) -> Robot {
        Robot {
            pose,
            velocity: (0.0, 0.0),
            turn_rate: 0.0,
        }
    }

    /// Moves the robot for `dt` seconds towards `command`, within `limits`.
    pub fn step(&mut self, command: Command, limits: &Limits, dt: f64) {
        // The wanted world velocity, capped in speed, reached within the acceleration limit.
        let (wx, wz) = body_to_world(self.pose.heading, (-command.left, -command.forward));
        let (wx, wz) = cap((wx, wz), limits.max_speed);
        let (dx, dz) = cap(
            (wx - self.velocity.0, wz - self.velocity.1),
            limits.max_accel * dt,
        );
        self.velocity = (self.velocity.0 + dx, self.velocity.1 + dz);
        let turn = command
            .turn_rate
            .clamp(-limits.max_turn_rate, limits.max_turn_rate);
        let step = limits.max_turn_accel * dt;
        self.turn_rate += (turn - self.turn_rate).clamp(-step, step);
        self.pose.x += self.velocity.0 * dt;
        self.pose.z += self.velocity.1 * dt;
        self.pose.heading = wrap(self.pose.heading + self.turn_rate * dt);
    }
}

/// `v` shortened to at most `length`.
fn cap(v: (f64, f64), length: f64) -> (f64, f64) {
    let n = v.0.hypot(v.1);
    if n > length && n > 0.0 {
        (v.0 * length / n, v.1 * length / n)
    } else {
        v
    }
}

/// The leader's reference trajectory.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Trajectory {
    /// A figure-8 (lemniscate of Gerono), 5 m by 2.5 m, one lap in 45 s (peak 0.5 m/s).
    Figure8,
    /// A 4 m by 3 m rectangle with rounded corners (0.5 m radius) at 0.4 m/s.
    Rectangle,
    /// Standing still at the origin.
    Static,
}

impl Trajectory {
    /// Parses `figure8`, `rectangle` or `static`.
    pub fn parse(name: &str) -> Option<Trajectory> {
        match name {
            "figure8" => Some(Trajectory::Figure8),
            "rectangle" => Some(Trajectory::Rectangle),
            "static" => Some(Trajectory::Static),
            _ => None,
        }
    }

    /// Its name on the command line and in reports.
    pub fn name(self) -> &'static str {
        match self {
            Trajectory::Figure8 => "figure8",
            Trajectory::Rectangle => "rectangle",
            Trajectory::Static => "static",
        }
    }

    /// The reference position at time `t` seconds, at the paper's size.
    fn position(self, t: f64) -> (f64, f64) {
        match self {
            Trajectory::Figure8 => {
                const HALF_WIDTH: f64 = 2.5;
                let w = 2.0 * PI / 45.0;
                let (s, c) = (w * t).sin_cos();
                (HALF_WIDTH * s, HALF_WIDTH * s * c)
            }
            Trajectory::Rectangle => rounded_rectangle(0.4 * t),
            Trajectory::Static => (0.0, 0.0),
        }
    }

    /// The reference pose and its speed and turn rate at time `t` seconds, from central
    /// differences of the position (heading along the velocity), with the path `scale`
    /// times as large and as long in time: the same speeds, turn rates divided by `scale`.
    pub fn reference(self, t: f64, scale: f64) -> (PlanarPose, Command) {
        const H: f64 = 1e-3;
        let scaled = |t: f64| {
            let (x, z) = self.position(t / scale);
            (x * scale, z * scale)
        };
        let (x, z) = scaled(t);
        if self == Trajectory::Static {
            return (PlanarPose::new(x, z, 0.0), Command::default());
        }
        let (xa, za) = scaled(t - H);
        let (xb, zb) = scaled(t + H);
        let heading_at = |t: f64| {
            let (xa, za) = scaled(t - H);
            let (xb, zb) = scaled(t + H);
            heading_of(xb - xa, zb - za)
        };
        let speed = (xb - xa).hypot(zb - za) / (2.0 * H);
        let turn_rate = wrap(heading_at(t + H) - heading_at(t - H)) / (2.0 * H);
        (
            PlanarPose::new(x, z, heading_of(xb - xa, zb - za)),
            Command {
                forward: speed,
                left: 0.0,
                turn_rate,
            },
        )
    }
}

/// `--crossing`: two formations, each behind its own leader, on parallel lanes
/// [`CROSSING_LANE_M`] apart. Formation 0's leader starts at x = -gap / 2 and drives along +x,
/// formation 1's at x = +gap / 2 along -x, both at [`CROSSING_SPEED_M_S`]: they close in,
/// pass side by side through each other's radio neighbourhood (closest at gap / (2 speed)
/// seconds) and drive apart again at the same speed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Crossing {
    /// The leaders' distance along x at the start, metres.
    pub gap_m: f64,
}

/// The leaders' speed in `--crossing`, m/s (the followers need the rest of the robots'
/// 0.8 m/s to catch up).
pub const CROSSING_SPEED_M_S: f64 = 0.6;
/// The distance between the two lanes of `--crossing`, metres: more than the widest default
/// formation (the grid's 3.6 m), so that the formations pass each other without meeting.
pub const CROSSING_LANE_M: f64 = 6.0;

impl Crossing {
    /// Formations in the scenario.
    pub const FORMATIONS: usize = 2;

    /// Formation `formation`'s (0 or 1) leader reference at `t` seconds: its pose and the
    /// feed-forward (the lane's direction at constant speed).
    pub fn reference(self, formation: usize, t: f64) -> (PlanarPose, Command) {
        let dir = if formation == 0 { 1.0 } else { -1.0 };
        let x = -dir * self.gap_m / 2.0 + dir * CROSSING_SPEED_M_S * t;
        let z = -dir * CROSSING_LANE_M / 2.0;
        (
            PlanarPose::new(x, z, heading_of(dir, 0.0)),
            Command {
                forward: CROSSING_SPEED_M_S,
                left: 0.0,
                turn_rate: 0.0,
            },
        )
    }

    /// The two references' distance at `t` seconds, metres.
    pub fn leader_distance_m(self, t: f64) -> f64 {
        (self.gap_m - 2.0 * CROSSING_SPEED_M_S * t).hypot(CROSSING_LANE_M)
    }
}

/// The point at arc length `s` along a 4 m x 3 m rectangle centred on the origin with
/// 0.5 m corner radii, driven anticlockwise seen from +Y (turning left).
fn rounded_rectangle(s: f64) -> (f64, f64) {
    const W: f64 = 4.0;
    const H: f64 = 3.0;
    const R: f64 = 0.5;
    let (sx, sz) = (W - 2.0 * R, H - 2.0 * R);
    let arc = 0.5 * PI * R;
    let perimeter = 2.0 * (sx + sz) + 4.0 * arc;
    let mut s = s.rem_euclid(perimeter);
    // Edges in driving order: (start, direction, length, centre of the corner after it). The
    // interior is on the left of each direction d, left(d) = (d.z, -d.x).
    let (hx, hz) = (W / 2.0 - R, H / 2.0 - R);
    let edges = [
        ((-hx, H / 2.0), (1.0, 0.0), sx, (hx, hz)),
        ((W / 2.0, hz), (0.0, -1.0), sz, (hx, -hz)),
        ((hx, -H / 2.0), (-1.0, 0.0), sx, (-hx, -hz)),
        ((-W / 2.0, -hz), (0.0, 1.0), sz, (-hx, hz)),
    ];
    for (start, dir, len, centre) in edges {
        if s <= len {
            return (start.0 + dir.0 * s, start.1 + dir.1 * s);
        }
        s -= len;
        if s <= arc {
            // Around the corner's centre, from the radius vector u = -left(dir) towards dir.
            let a = s / R;
            let (ux, uz) = (-dir.1, dir.0);
            let (sin, cos) = a.sin_cos();
            return (
                centre.0 + R * (ux * cos + dir.0 * sin),
                centre.1 + R * (uz * cos + dir.1 * sin),
            );
        }
        s -= arc;
    }
    (-hx, H / 2.0)
}

/// The followers' places in the leader's body frame (x right, z behind, metres).
#[derive(Clone, Debug, PartialEq)]
pub enum Formation {
    /// A V behind the leader, rows 1 m apart and 1.2 m wide per side step.
    Wedge,
    /// Side by side with the leader, 1.2 m apart, alternating left and right.
    Line,
    /// One behind the other, 1.2 m apart.
    Column,
    /// Rows of up to four behind the leader, 1.2 m apart across and 1 m between rows:
    /// compact for large teams.
    Grid,
    /// Explicit offsets `x,z;x,z;...`.
    Custom(Vec<(f64, f64)>),
}

impl Formation {
    /// The default for a team of `robots`: the paper's wedge for small teams, the compact
    /// grid beyond five robots.
    pub fn default_for(robots: usize) -> Formation {
        if robots <= 5 {
            Formation::Wedge
        } else {
            Formation::Grid
        }
    }

    /// Parses `wedge`, `line`, `column`, `grid` or `x,z;x,z;...`.
    pub fn parse(text: &str) -> Result<Formation, String> {
        match text {
            "wedge" => return Ok(Formation::Wedge),
            "line" => return Ok(Formation::Line),
            "column" => return Ok(Formation::Column),
            "grid" => return Ok(Formation::Grid),
            _ => {}
        }
        let offsets = text
            .split(';')
            .map(|pair| {
                let (x, z) = pair
                    .split_once(',')
                    .ok_or_else(|| format!("--formation: `{pair}` is not x,z"))?;
                let parse = |v: &str| {
                    v.trim()
                        .parse::<f64>()
                        .ok()
                        .filter(|v| v.is_finite())
                        .ok_or_else(|| format!("--formation: `{v}` is not a number"))
                };
                Ok((parse(x)?, parse(z)?))
            })
            .collect::<Result<Vec<_>, String>>()?;
        Ok(Formation::Custom(offsets))
    }

    /// Its name in reports.
    pub fn name(&self) -> String {
        match self {
            Formation::Wedge => "wedge".into(),
            Formation::Line => "line".into(),
            Formation::Column => "column".into(),
            Formation::Grid => "grid".into(),
            Formation::Custom(o) => o
                .iter()
                .map(|(x, z)| format!("{x},{z}"))
                .collect::<Vec<_>>()
                .join(";"),
        }
    }

    /// Offsets of `followers` followers, in order.
    pub fn offsets(&self, followers: usize) -> Result<Vec<(f64, f64)>, String> {
        let side = |k: usize| if k.is_multiple_of(2) { -1.0 } else { 1.0 };
        Ok(match self {
            Formation::Wedge => (0..followers)
                .map(|k| {
                    let row = (k / 2 + 1) as f64;
                    (side(k) * 1.2 * row, 1.0 * row)
                })
                .collect(),
            Formation::Line => (0..followers)
                .map(|k| (side(k) * 1.2 * (k / 2 + 1) as f64, 0.0))
                .collect(),
            Formation::Column => (0..followers)
                .map(|k| (0.0, 1.2 * (k + 1) as f64))
                .collect(),
            Formation::Grid => (0..followers)
                .map(|k| {
                    let (row, col) = (k / 4, k % 4);
                    let in_row = (followers - 4 * row).min(4);
                    let x = 1.2 * (col as f64 - (in_row as f64 - 1.0) / 2.0);
                    (x, 1.0 * (row + 1) as f64)
                })
                .collect(),
            Formation::Custom(o) => {
                if o.len() != followers {
                    return Err(format!(
                        "--formation gives {} offsets for {followers} followers",
                        o.len()
                    ));
                }
                o.clone()
            }
        })
    }
}

/// Radius of the paper's formation (two followers 1.2 m to the sides and 1 m behind), the
/// size the trajectories are drawn for.
pub const PAPER_FORMATION_RADIUS_M: f64 = 1.56;

/// How much to scale the reference for `offsets`: 1 up to the paper's formation radius,
/// beyond it in proportion, so that the fastest place moves no faster than in the paper's
/// setup (a rigid formation's outer places move at the leader's speed plus turn rate x
/// radius, and the robots top out at 0.8 m/s).
pub fn trajectory_scale(offsets: &[(f64, f64)]) -> f64 {
    let radius = offsets.iter().map(|(x, z)| x.hypot(*z)).fold(0.0, f64::max);
    (radius / PAPER_FORMATION_RADIUS_M).max(1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_crossing_leaders_close_in_pass_and_part_at_their_speed() {
        let c = Crossing { gap_m: 100.0 };
        let (a, fa) = c.reference(0, 0.0);
        let (b, _) = c.reference(1, 0.0);
        assert_eq!((a.x, b.x), (-50.0, 50.0));
        assert!(((a.z - b.z).abs() - CROSSING_LANE_M).abs() < 1e-12);
        // Formation 0 heads along +x (heading -90 degrees), formation 1 along -x.
        assert!((a.heading + PI / 2.0).abs() < 1e-12 && (b.heading - PI / 2.0).abs() < 1e-12);
        assert_eq!(fa.forward, CROSSING_SPEED_M_S);
        let meet = 50.0 / CROSSING_SPEED_M_S;
        assert!((c.leader_distance_m(meet) - CROSSING_LANE_M).abs() < 1e-9);
        assert!((c.leader_distance_m(0.0) - 100.0f64.hypot(CROSSING_LANE_M)).abs() < 1e-9);
        assert!((c.leader_distance_m(2.0 * meet) - c.leader_distance_m(0.0)).abs() < 1e-9);
        let (a, _) = c.reference(0, meet);
        let (b, _) = c.reference(1, meet);
        assert!(a.x.abs() < 1e-9 && b.x.abs() < 1e-9);
    }

    #[test]
    fn frames_round_trip_and_forward_is_minus_z() {
        let h = 0.7;
        let b = (0.3, -1.2);
        let w = body_to_world(h, b);
        let back = world_to_body(h, w);
        assert!((back.0 - b.0).abs() < 1e-12 && (back.1 - b.1).abs() < 1e-12);
        // Heading 0 looks along -Z; heading +90 degrees (a left turn) along -X.
        assert!((heading_of(0.0, -1.0)).abs() < 1e-12);
        assert!((heading_of(-1.0, 0.0) - PI / 2.0).abs() < 1e-12);
        let mut r = Robot::at(PlanarPose::new(0.0, 0.0, PI / 2.0));
        let limits = Limits {
            max_accel: 1e9,
            ..Limits::default()
        };
        let forward = Command {
            forward: 0.5,
            ..Command::default()
        };
        r.step(forward, &limits, 1.0);
        assert!((r.pose.x + 0.5).abs() < 1e-9 && r.pose.z.abs() < 1e-9);
        // Sideways: left of heading 90 degrees is +Z.
        let mut r = Robot::at(PlanarPose::new(0.0, 0.0, PI / 2.0));
        let left = Command {
            left: 0.5,
            ..Command::default()
        };
        r.step(left, &limits, 1.0);
        assert!(
            r.pose.x.abs() < 1e-9 && (r.pose.z - 0.5).abs() < 1e-9,
            "{r:?}"
        );
        let c = Command::from_world(0.3, (0.2, -0.1), 0.0);
        let mut r = Robot::at(PlanarPose::new(0.0, 0.0, 0.3));
        r.step(c, &limits, 1.0);
        assert!((r.pose.x - 0.2).abs() < 1e-9 && (r.pose.z + 0.1).abs() < 1e-9);
    }

    #[test]
    fn limits_hold() {
        let limits = Limits::default();
        let mut r = Robot::at(PlanarPose::new(0.0, 0.0, 0.0));
        let wild = Command {
            forward: 50.0,
            left: 20.0,
            turn_rate: -50.0,
        };
        r.step(wild, &limits, 0.02);
        let speed = |r: &Robot| r.velocity.0.hypot(r.velocity.1);
        assert!((speed(&r) - limits.max_accel * 0.02).abs() < 1e-12);
        for _ in 0..500 {
            r.step(wild, &limits, 0.02);
        }
        assert!(speed(&r) <= limits.max_speed + 1e-12 && speed(&r) > 0.9 * limits.max_speed);
        assert_eq!(r.turn_rate, -limits.max_turn_rate);
    }

    #[test]
    fn trajectories_stay_within_the_robots_limits_and_are_continuous() {
        let limits = Limits::default();
        for traj in [Trajectory::Figure8, Trajectory::Rectangle] {
            let mut last = traj.reference(0.0, 1.0).0;
            let mut t = 0.0;
            while t < 120.0 {
                t += 0.02;
                let (pose, cmd) = traj.reference(t, 1.0);
                assert!(cmd.forward <= 0.6, "{traj:?} speed {} at {t}", cmd.forward);
                assert!(
                    cmd.turn_rate.abs() <= limits.max_turn_rate,
                    "{traj:?} at {t}"
                );
                let step = (pose.x - last.x).hypot(pose.z - last.z);
                assert!(step < 0.02, "{traj:?} jumps {step} m at {t}");
                assert!(
                    wrap(pose.heading - last.heading).abs() < 0.05,
                    "{traj:?} at {t}"
                );
                last = pose;
            }
        }
    }

    #[test]
    fn formations_give_distinct_offsets_and_custom_is_checked() {
        for f in [
            Formation::Wedge,
            Formation::Line,
            Formation::Column,
            Formation::Grid,
        ] {
            let o = f.offsets(15).unwrap();
            for (i, a) in o.iter().enumerate() {
                assert!(
                    a.0.hypot(a.1) >= 1.0,
                    "{f:?} offset {a:?} too close to the leader"
                );
                for b in &o[..i] {
                    assert!((a.0 - b.0).hypot(a.1 - b.1) >= 1.0, "{f:?}: {a:?} vs {b:?}");
                }
            }
        }
        let c = Formation::parse("-1,1;1,1").unwrap();
        assert_eq!(c.offsets(2).unwrap(), vec![(-1.0, 1.0), (1.0, 1.0)]);
        assert!(c.offsets(3).is_err());
        assert!(Formation::parse("1;2").is_err());
        assert!(Formation::parse("a,b").is_err());
        assert!(Formation::parse("inf,1").is_err());
    }
}
