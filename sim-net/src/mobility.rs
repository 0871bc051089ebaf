//! Node movement for `covis-sim sweep --mobility`: random waypoint, or two halves of the team
//! driving through each other and back. Positions are stepped at a fixed interval
//! ([`MOBILITY_STEP_US`]) by the swarm driver, which hands them to the medium.
//!
//! Invariants: every position stays inside the [`Area`] (clamped to it); the motion depends
//! only on the starting positions, the area, the speed and the seed, so the same inputs give
//! the same trajectories.

use crate::channel::Position;
use crate::rng::{splitmix64, Rng};

/// Interval at which positions are updated in the medium, microseconds (100 ms).
pub const MOBILITY_STEP_US: u64 = 100_000;

/// An axis-aligned rectangle, metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Area {
    /// South-west corner.
    pub min: Position,
    /// North-east corner.
    pub max: Position,
}

impl Area {
    /// The bounding box of `points` (a point at the origin for none).
    pub fn bounding(points: &[Position]) -> Area {
        let fold = |f: fn(f64, f64) -> f64, init: f64, axis: fn(&Position) -> f64| {
            points.iter().map(axis).fold(init, f)
        };
        if points.is_empty() {
            return Area {
                min: Position::default(),
                max: Position::default(),
            };
        }
        Area {
            min: Position::new(
                fold(f64::min, f64::INFINITY, |p| p.x),
                fold(f64::min, f64::INFINITY, |p| p.y),
            ),
            max: Position::new(
                fold(f64::max, f64::NEG_INFINITY, |p| p.x),
                fold(f64::max, f64::NEG_INFINITY, |p| p.y),
            ),
        }
    }

    /// Whether `p` lies inside (edges included).
    pub fn contains(&self, p: &Position) -> bool {
        (self.min.x..=self.max.x).contains(&p.x) && (self.min.y..=self.max.y).contains(&p.y)
    }

    fn clamp(&self, p: Position) -> Position {
        Position::new(
            p.x.clamp(self.min.x, self.max.x),
            p.y.clamp(self.min.y, self.max.y),
        )
    }

    fn uniform(&self, rng: &mut Rng) -> Position {
        Position::new(
            self.min.x + rng.f64() * (self.max.x - self.min.x),
            self.min.y + rng.f64() * (self.max.y - self.min.y),
        )
    }
}

/// How nodes move.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Mobility {
    /// They stand still (the default).
    Static,
    /// Random waypoint without pauses: each node drives at `speed` m/s in a straight line to
    /// a destination drawn uniformly in the area, then draws the next one.
    Waypoint {
        /// Metres per second.
        speed: f64,
    },
    /// The western half of the team (by starting x, ties by index) drives east and the
    /// eastern half west, at `speed` m/s, until each half stands where the other's centroid
    /// was (they have passed through each other and are apart again); then back, and so on.
    Cross {
        /// Metres per second.
        speed: f64,
    },
}

impl Mobility {
    /// Parses `static`, `waypoint:SPEED` or `cross:SPEED` (m/s); the error is one line.
    pub fn parse(s: &str) -> Result<Mobility, String> {
        let speed = |v: &str| {
            v.parse::<f64>()
                .ok()
                .filter(|x| x.is_finite() && *x > 0.0)
                .ok_or_else(|| format!("mobility `{s}`: `{v}` is not a positive speed in m/s"))
        };
        match s.split_once(':') {
            None if s == "static" => Ok(Mobility::Static),
            Some(("waypoint", v)) => speed(v).map(|speed| Mobility::Waypoint { speed }),
            Some(("cross", v)) => speed(v).map(|speed| Mobility::Cross { speed }),
            _ => Err(format!(
                "mobility `{s}`: want static, waypoint:SPEED or cross:SPEED (m/s)"
            )),
        }
    }
}

impl std::fmt::Display for Mobility {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Mobility::Static => f.write_str("static"),
            Mobility::Waypoint { speed } => write!(f, "waypoint:{speed}"),
            Mobility::Cross { speed } => write!(f, "cross:{speed}"),
        }
    }
}

/// Per node: where it is and where it heads.
#[derive(Clone, Copy, Debug)]
struct Leg {
    at: Position,
    to: Position,
}

/// The trajectories of one run, stepped forward in time.
#[derive(Clone, Debug)]
pub struct Motion {
    mobility: Mobility,
    area: Area,
    start: Vec<Position>,
    /// Waypoint legs (empty for the other kinds).
    legs: Vec<Leg>,
    /// Cross: +1 for the western half, -1 for the eastern; and the distance each drives.
    sides: Vec<f64>,
    cross_m: f64,
    rng: Rng,
    /// Microseconds the waypoint legs have been stepped to.
    now_us: u64,
}

impl Motion {
    /// The motion of nodes starting at `start` inside `area`.
    pub fn new(mobility: Mobility, area: Area, start: Vec<Position>, seed: u64) -> Motion {
        let mut rng = Rng::new(splitmix64(seed ^ 0x000B_111E));
        let legs = match mobility {
            Mobility::Waypoint { .. } => start
                .iter()
                .map(|&p| Leg {
                    at: area.clamp(p),
                    to: area.uniform(&mut rng),
                })
                .collect(),
            _ => Vec::new(),
        };
        let mut order: Vec<usize> = (0..start.len()).collect();
        order.sort_by(|&a, &b| start[a].x.total_cmp(&start[b].x).then(a.cmp(&b)));
        let mut sides = vec![0.0; start.len()];
        let half = start.len() / 2;
        for (rank, &i) in order.iter().enumerate() {
            sides[i] = if rank < half { 1.0 } else { -1.0 };
        }
        let centroid = |sign: f64| {
            let xs: Vec<f64> = (0..start.len())
                .filter(|&i| sides[i] == sign)
                .map(|i| start[i].x)
                .collect();
            xs.iter().sum::<f64>() / xs.len().max(1) as f64
        };
        let cross_m = (centroid(-1.0) - centroid(1.0)).max(0.0);
        Motion {
            mobility,
            area,
            start,
            legs,
            sides,
            cross_m,
            rng,
            now_us: 0,
        }
    }

    /// The positions at `t_us` microseconds from the start (calls must not go back in time:
    /// an earlier `t_us` returns the latest positions).
    pub fn positions(&mut self, t_us: u64) -> Vec<Position> {
        match self.mobility {
            Mobility::Static => self.start.clone(),
            Mobility::Waypoint { speed } => {
                let metres = speed * t_us.saturating_sub(self.now_us) as f64 / 1e6;
                self.now_us = self.now_us.max(t_us);
                for leg in &mut self.legs {
                    let mut left = metres;
                    // Drive the distance, drawing a new destination at each arrival.
                    while left > 0.0 {
                        let d = leg.at.distance(&leg.to);
                        if d > left {
                            let f = left / d;
                            leg.at = Position::new(
                                leg.at.x + f * (leg.to.x - leg.at.x),
                                leg.at.y + f * (leg.to.y - leg.at.y),
                            );
                            break;
                        }
                        left -= d;
                        leg.at = leg.to;
                        leg.to = self.area.uniform(&mut self.rng);
                        if d == 0.0 && leg.at.distance(&leg.to) == 0.0 {
                            break;
                        }
                    }
                }
                self.legs.iter().map(|l| l.at).collect()
            }
            Mobility::Cross { speed } => {
                let d = self.cross_m;
                let travelled = speed * t_us as f64 / 1e6;
                let offset = if d > 0.0 {
                    let phase = travelled % (2.0 * d);
                    phase.min(2.0 * d - phase)
                } else {
                    0.0
                };
                self.start
                    .iter()
                    .zip(&self.sides)
                    .map(|(p, side)| self.area.clamp(Position::new(p.x + side * offset, p.y)))
                    .collect()
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(side: f64) -> Area {
        Area {
            min: Position::new(0.0, 0.0),
            max: Position::new(side, side),
        }
    }

    #[test]
    fn waypoint_stays_inside_moves_at_its_speed_and_repeats() {
        let area = square(100.0);
        let mut rng = Rng::new(5);
        let start: Vec<Position> = (0..50).map(|_| area.uniform(&mut rng)).collect();
        let run = || {
            let mut m = Motion::new(Mobility::Waypoint { speed: 3.0 }, area, start.clone(), 9);
            let mut prev = start.clone();
            let mut all = Vec::new();
            for step in 1..=3000u64 {
                let now = m.positions(step * MOBILITY_STEP_US);
                for (a, b) in prev.iter().zip(&now) {
                    assert!(area.contains(b), "{b:?} left the area");
                    // 0.3 m per step at most (a turn at a waypoint only shortens it).
                    assert!(a.distance(b) <= 0.3 + 1e-9, "{a:?} -> {b:?}");
                }
                all.extend(now.iter().map(|p| (p.x.to_bits(), p.y.to_bits())));
                prev = now;
            }
            all
        };
        let a = run();
        assert_eq!(a, run(), "same seed, same trajectories");
        assert_ne!(a[..100], a[a.len() - 100..], "they moved");
    }

    #[test]
    fn cross_swaps_the_halves_and_comes_back() {
        // Two groups of two, 40 m apart.
        let start = vec![
            Position::new(0.0, 0.0),
            Position::new(0.0, 5.0),
            Position::new(40.0, 0.0),
            Position::new(40.0, 5.0),
        ];
        let area = Area::bounding(&start);
        let mut m = Motion::new(Mobility::Cross { speed: 2.0 }, area, start.clone(), 1);
        let at = |m: &mut Motion, s: u64| m.positions(s * 1_000_000);
        assert_eq!(at(&mut m, 10)[0].x, 20.0, "half way, they meet");
        let swapped = at(&mut m, 20);
        assert_eq!((swapped[0].x, swapped[2].x), (40.0, 0.0));
        assert_eq!(at(&mut m, 40), start, "and back");
        for s in 0..200 {
            assert!(m
                .positions(s * MOBILITY_STEP_US)
                .iter()
                .all(|p| area.contains(p)));
        }
    }

    #[test]
    fn parses_and_prints() {
        assert_eq!(Mobility::parse("static"), Ok(Mobility::Static));
        assert_eq!(
            Mobility::parse("waypoint:1.5"),
            Ok(Mobility::Waypoint { speed: 1.5 })
        );
        assert_eq!(
            Mobility::parse("cross:2"),
            Ok(Mobility::Cross { speed: 2.0 })
        );
        assert_eq!(Mobility::Waypoint { speed: 1.0 }.to_string(), "waypoint:1");
    }
}
