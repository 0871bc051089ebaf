//! `--bev`'s simulated environment: obstacles on the ground plane, what a robot's camera sees
//! of them, and the true occupancy around a robot.
//!
//! Obstacles are axis-aligned rectangles in the world frame (x, z metres, `docs/models.md`):
//! the walls of a room around the area the team covers, boxes along the walls, and pillars
//! inside the area wherever no robot's place passes. A camera sees, along [`RAYS`] rays spread
//! evenly over its [`FIELD_OF_VIEW_DEG`] field of view, the first obstacle surface within
//! [`RANGE_M`] (nearer obstacles occlude farther ones; robots occlude nothing); each hit, taken
//! [`SURFACE_DEPTH_M`] behind the surface so that it lies inside the obstacle, is a point
//! (x, z) in the robot's own frame, what the oracle view encoding carries
//! (`covis_inference::oracle::encode_view`). The truth around a robot is, for each cell of the
//! BEV grid (60 x 60 cells of 0.1 m centred on it, row 0 forward), whether the cell's centre is
//! inside an obstacle.
//!
//! Invariants: deterministic per seed; a camera inside an obstacle does not see that obstacle
//! (a robot passing through a box is not blinded); no hit lies beyond [`RANGE_M`].

use covis_inference::contract::{BEV_CELLS, BEV_CELL_M};
use covis_inference::oracle::FIELD_OF_VIEW_DEG;
use covis_protocol::rng::Rng;

use crate::kinematics::PlanarPose;

/// Rays per camera frame (at most the 1524 view points a 128 x 24 embedding carries).
pub const RAYS: usize = 481;
/// How far a camera sees, metres (the grid's corners are 4.24 m from its centre).
pub const RANGE_M: f64 = 4.5;
/// How far behind the surface a hit is placed, metres (less than any obstacle is thick).
pub const SURFACE_DEPTH_M: f64 = 0.05;
/// Wall thickness, metres.
const WALL_M: f64 = 0.3;
/// Room walls this far outside the covered area, metres.
const WALL_MARGIN_M: f64 = 1.2;
/// Pillars keep this far from every robot's place, metres.
const PILLAR_CLEARANCE_M: f64 = 0.8;
/// Most pillars inside the area.
const MAX_PILLARS: usize = 6;

/// An axis-aligned rectangle, world metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Obstacle {
    /// Smallest x.
    pub x0: f64,
    /// Smallest z.
    pub z0: f64,
    /// Largest x.
    pub x1: f64,
    /// Largest z.
    pub z1: f64,
}

impl Obstacle {
    fn square(x: f64, z: f64, side: f64) -> Obstacle {
        Obstacle {
            x0: x - side / 2.0,
            z0: z - side / 2.0,
            x1: x + side / 2.0,
            z1: z + side / 2.0,
        }
    }

    fn contains(&self, x: f64, z: f64) -> bool {
        (self.x0..=self.x1).contains(&x) && (self.z0..=self.z1).contains(&z)
    }

    /// Distance along the ray from (x, z) in direction (dx, dz) to where it enters the
    /// rectangle; None if it misses or starts inside.
    fn entry(&self, (x, z): (f64, f64), (dx, dz): (f64, f64)) -> Option<f64> {
        if self.contains(x, z) {
            return None;
        }
        let (mut near, mut far) = (0.0f64, f64::INFINITY);
        for (o, d, lo, hi) in [(x, dx, self.x0, self.x1), (z, dz, self.z0, self.z1)] {
            if d.abs() < 1e-12 {
                if o < lo || o > hi {
                    return None;
                }
                continue;
            }
            let (a, b) = ((lo - o) / d, (hi - o) / d);
            near = near.max(a.min(b));
            far = far.min(a.max(b));
        }
        (near <= far).then_some(near)
    }
}

/// The environment.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct World {
    /// Every obstacle.
    pub obstacles: Vec<Obstacle>,
}

impl World {
    /// A room around `places` (positions robots are meant to pass: the leader's reference and
    /// the formation places along it), seeded: four walls `WALL_MARGIN_M` outside their
    /// bounding box, two boxes along each wall, and pillars inside where no place comes within
    /// `PILLAR_CLEARANCE_M`.
    pub fn around(places: &[(f64, f64)], seed: u64) -> World {
        let mut rng = Rng::new(seed);
        let (mut x0, mut z0, mut x1, mut z1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for &(x, z) in places {
            (x0, z0, x1, z1) = (x0.min(x), z0.min(z), x1.max(x), z1.max(z));
        }
        if x0 > x1 {
            (x0, z0, x1, z1) = (0.0, 0.0, 0.0, 0.0);
        }
        let m = WALL_MARGIN_M;
        let (wx0, wz0, wx1, wz1) = (x0 - m, z0 - m, x1 + m, z1 + m);
        let t = WALL_M;
        let mut obstacles = vec![
            Obstacle {
                x0: wx0 - t,
                z0: wz0 - t,
                x1: wx1 + t,
                z1: wz0,
            },
            Obstacle {
                x0: wx0 - t,
                z0: wz1,
                x1: wx1 + t,
                z1: wz1 + t,
            },
            Obstacle {
                x0: wx0 - t,
                z0: wz0,
                x1: wx0,
                z1: wz1,
            },
            Obstacle {
                x0: wx1,
                z0: wz0,
                x1: wx1 + t,
                z1: wz1,
            },
        ];
        // Boxes against the walls, in the band between the area and the walls.
        for side in 0..4 {
            for _ in 0..2 {
                let size = 0.5 + 0.4 * rng.f64();
                let along = rng.f64();
                let inset = size / 2.0 + 0.05;
                let (x, z) = match side {
                    0 => (x0 + along * (x1 - x0), wz0 + inset),
                    1 => (x0 + along * (x1 - x0), wz1 - inset),
                    2 => (wx0 + inset, z0 + along * (z1 - z0)),
                    _ => (wx1 - inset, z0 + along * (z1 - z0)),
                };
                obstacles.push(Obstacle::square(x, z, size));
            }
        }
        // Pillars inside, away from every place.
        let mut candidates = Vec::new();
        let step = 0.5;
        let (nx, nz) = (((x1 - x0) / step) as usize, ((z1 - z0) / step) as usize);
        for i in 0..=nx {
            for k in 0..=nz {
                let (x, z) = (x0 + i as f64 * step, z0 + k as f64 * step);
                let clear = places
                    .iter()
                    .all(|&(px, pz)| (px - x).hypot(pz - z) > PILLAR_CLEARANCE_M);
                if clear {
                    candidates.push((x, z));
                }
            }
        }
        for _ in 0..MAX_PILLARS.min(candidates.len()) {
            let (x, z) = candidates.swap_remove(rng.below_u64(candidates.len() as u64) as usize);
            let far = obstacles[4..]
                .iter()
                .all(|o| ((o.x0 + o.x1) / 2.0 - x).hypot((o.z0 + o.z1) / 2.0 - z) > 1.0);
            if far {
                obstacles.push(Obstacle::square(x, z, 0.3 + 0.2 * rng.f64()));
            }
        }
        World { obstacles }
    }

    /// Whether (x, z) is inside an obstacle.
    pub fn occupied(&self, x: f64, z: f64) -> bool {
        self.obstacles.iter().any(|o| o.contains(x, z))
    }

    /// What a camera at `pose` sees: the first obstacle hit along each ray, as (x, z) in the
    /// robot's frame (x right, z backward).
    pub fn view(&self, pose: PlanarPose) -> Vec<[f32; 2]> {
        let fov = FIELD_OF_VIEW_DEG.to_radians();
        (0..RAYS)
            .filter_map(|k| {
                // theta > 0 turns left, as the heading does.
                let theta = fov * (k as f64 / (RAYS - 1) as f64 - 0.5);
                let a = pose.heading + theta;
                let world_dir = (-a.sin(), -a.cos());
                let t = self
                    .obstacles
                    .iter()
                    .filter_map(|o| o.entry((pose.x, pose.z), world_dir))
                    .fold(f64::INFINITY, f64::min);
                let d = t + SURFACE_DEPTH_M;
                (t <= RANGE_M).then(|| [(-theta.sin() * d) as f32, (-theta.cos() * d) as f32])
            })
            .collect()
    }

    /// The true occupancy of the BEV grid around `pose`: 60 x 60 cells, row-major, row 0
    /// forward, column 0 left (`docs/local-api.md`).
    pub fn truth_cells(&self, pose: PlanarPose) -> Vec<bool> {
        let (s, c) = pose.heading.sin_cos();
        let half = BEV_CELLS as f64 * f64::from(BEV_CELL_M) / 2.0;
        let cell = f64::from(BEV_CELL_M);
        (0..BEV_CELLS * BEV_CELLS)
            .map(|i| {
                let bx = -half + ((i % BEV_CELLS) as f64 + 0.5) * cell;
                let bz = -half + ((i / BEV_CELLS) as f64 + 0.5) * cell;
                // Body to world: R_y(h) (bx, bz) + p.
                self.occupied(pose.x + c * bx + s * bz, pose.z - s * bx + c * bz)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 0.5 m box, x in [-0.23, 0.27], z in [-2.27, -1.77] (off the cell edges).
    fn one_box() -> World {
        World {
            obstacles: vec![Obstacle::square(0.02, -2.02, 0.5)],
        }
    }

    /// The z of a hit on a face `at` metres straight ahead (the point lies behind it).
    fn hit_z(at: f32) -> f32 {
        -(at + SURFACE_DEPTH_M as f32)
    }

    #[test]
    fn a_camera_sees_the_near_face_of_a_box_ahead_and_nothing_behind() {
        let w = one_box();
        // Along a ray at angle theta the point is the depth behind the face along the ray:
        // its z lies between the face and the depth behind it, its x within the face's span.
        let on_face = |[x, z]: [f32; 2], lo: f32, hi: f32| {
            (hit_z(1.77) - 1e-4..=-1.77).contains(&z) && (lo..=hi).contains(&x)
        };
        // At the origin facing -z (heading 0): the box's near face is 1.77 m ahead.
        let view = w.view(PlanarPose::new(0.0, 0.0, 0.0));
        assert!(view.len() > 10);
        assert!(view.iter().all(|p| on_face(*p, -0.25, 0.29)), "{view:?}");
        // Facing +z: the box is behind, unseen.
        assert!(w
            .view(PlanarPose::new(0.0, 0.0, std::f64::consts::PI))
            .is_empty());
        // Turned 90 degrees left (heading +90: looking along -x), right of the box at
        // (2.04, -2.02): its near face (x = 0.27) is 1.77 m straight ahead again.
        let view = w.view(PlanarPose::new(2.04, -2.02, std::f64::consts::FRAC_PI_2));
        assert!(view.len() > 10);
        assert!(view.iter().all(|p| on_face(*p, -0.27, 0.27)), "{view:?}");
        // Out of range: nothing.
        assert!(w.view(PlanarPose::new(0.0, 5.0, 0.0)).is_empty());
    }

    #[test]
    fn nearer_obstacles_occlude_and_a_camera_inside_a_box_sees_out() {
        let mut w = one_box();
        w.obstacles.push(Obstacle::square(0.0, -1.0, 0.2));
        let view = w.view(PlanarPose::new(0.0, 0.0, 0.0));
        // Straight ahead the small box (face at 0.9 m) hides the far one.
        let ahead: Vec<_> = view.iter().filter(|p| p[0].abs() < 0.05).collect();
        assert!(!ahead.is_empty());
        assert!(
            ahead.iter().all(|p| (p[1] - hit_z(0.9)).abs() < 1e-3),
            "{ahead:?}"
        );
        // Inside the small box the camera sees the far box's face, 0.77 m ahead.
        let inside = w.view(PlanarPose::new(0.0, -1.0, 0.0));
        assert!(!inside.is_empty());
        assert!(
            inside.iter().all(|p| (p[1] - hit_z(0.77)).abs() < 1e-2),
            "{inside:?}"
        );
    }

    #[test]
    fn truth_is_in_the_robots_frame_row_0_forward_column_0_left() {
        let w = one_box();
        let cell = |cells: &[bool], x: f64, z: f64| {
            let (c, r) = (((x + 3.0) / 0.1) as usize, ((z + 3.0) / 0.1) as usize);
            cells[r * 60 + c]
        };
        // Heading 0 at the origin: the box 2 m ahead, at z = -2 in the robot's frame.
        let t = w.truth_cells(PlanarPose::new(0.0, 0.0, 0.0));
        assert!(cell(&t, 0.0, -2.0) && !cell(&t, 0.0, 2.0));
        let cells = t.iter().filter(|&&o| o).count();
        assert_eq!(cells, 25, "0.5 m square, 0.1 m cells");
        // Heading +90 degrees (looking along world -x) at (2, -2): the box ahead again.
        let t = w.truth_cells(PlanarPose::new(2.0, -2.0, std::f64::consts::FRAC_PI_2));
        assert!(cell(&t, 0.0, -2.0) && !cell(&t, 0.0, 2.0) && !cell(&t, 2.0, 0.0));
        // Heading 0 at (1, -2): the box 1 m to the left (x = -1).
        let t = w.truth_cells(PlanarPose::new(1.0, -2.0, 0.0));
        assert!(cell(&t, -1.0, 0.0) && !cell(&t, 1.0, 0.0));
    }

    #[test]
    fn the_room_keeps_clear_of_every_place() {
        let places: Vec<(f64, f64)> = (0..200)
            .map(|k| {
                let a = k as f64 / 200.0 * std::f64::consts::TAU;
                (2.5 * a.sin(), 1.25 * (2.0 * a).sin())
            })
            .collect();
        let w = World::around(&places, 3);
        assert_eq!(w, World::around(&places, 3), "deterministic");
        assert!(w.obstacles.len() >= 12, "{}", w.obstacles.len());
        for &(x, z) in &places {
            assert!(
                !w.occupied(x, z),
                "a place at ({x}, {z}) is inside an obstacle"
            );
        }
    }
}
