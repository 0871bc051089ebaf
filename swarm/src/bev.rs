//! `--bev`: each robot's `bev` events scored against the true occupancy around it.
//!
//! With the oracle BEV pair (`docs/models.md`) a daemon's grid paints what its own camera and
//! every contributing peer's camera saw, moved into its frame through the estimated relative
//! poses. For each grid, at the robot's true pose at the grid's own capture time:
//!
//! - truth: the cells inside an obstacle ([`World::truth_cells`]);
//! - own view: what the robot's own camera saw, painted alone (the self term,
//!   `oracle::view_logits(oracle::view_feature(..))`, the same cells its daemon's self term
//!   paints);
//! - with neighbours: the daemon's grid, occupied where its logit is above 0.
//!
//! IoU = |predicted and true| / |predicted or true|, pooled over the robot's grids (the sums of
//! intersections over the sums of unions). This checks the pipeline (the worker's
//! aggregation, the frames, the estimated poses, the timing), not a learned model: the oracle
//! paints exactly what was seen. Also measured: how long after the last `pose` event of the
//! same own embedding the `bev` event reached covis-swarm.

use std::collections::VecDeque;

use covis_inference::embedding::EmbeddingShape;
use covis_inference::oracle::{encode_pose, encode_view, view_feature, view_logits};
use covis_inference::RAW_LEN;

use crate::kinematics::PlanarPose;
use crate::link::{BevFrame, PoseEvent};
use crate::world::World;

/// Own captures whose latest pose arrival is remembered.
const POSE_ARRIVALS: usize = 64;

/// Intersection and union cell counts, summed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Iou {
    /// Cells predicted and true.
    pub intersection: u64,
    /// Cells predicted or true.
    pub union: u64,
}

impl Iou {
    fn add(&mut self, predicted: &[bool], truth: &[bool]) {
        for (p, t) in predicted.iter().zip(truth) {
            self.intersection += u64::from(*p && *t);
            self.union += u64::from(*p || *t);
        }
    }

    /// The pooled IoU (NaN before any cell was predicted or true).
    pub fn value(&self) -> f64 {
        self.intersection as f64 / self.union as f64
    }
}

/// One scored grid, for the plot.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Scored {
    /// Run seconds when it was scored.
    pub t: f64,
    /// The contributing peers.
    pub peers: Vec<u32>,
    /// 60 x 60 cells, row-major, row 0 forward: truth, own view, with neighbours.
    pub truth: Vec<bool>,
    /// Own view only.
    pub own: Vec<bool>,
    /// The daemon's grid.
    pub team: Vec<bool>,
}

/// A robot's BEV figures.
#[derive(Clone, Debug, Default)]
pub struct BevScore {
    /// Grids scored (after `--settle`).
    pub grids: u64,
    /// Contributing peers, summed over the scored grids.
    pub peers: u64,
    /// Own view against the truth.
    pub own: Iou,
    /// The daemon's grid against the truth.
    pub team: Iou,
    /// Per grid: its arrival minus the arrival of its own embedding's last pose event, ms.
    pub after_pose_ms: Vec<f64>,
    /// Grids whose own capture was no longer in the history, or whose payload was not a
    /// 60 x 60 grid.
    pub unmatched: u64,
    /// The latest scored grid.
    pub latest: Option<Scored>,
    /// (own capture time, latest pose event arrival), newest last.
    pose_arrivals: VecDeque<(u64, u64)>,
}

impl BevScore {
    /// Remembers when the pose events of each own capture arrived.
    pub fn record_poses(&mut self, poses: &[PoseEvent]) {
        for p in poses {
            match self
                .pose_arrivals
                .iter_mut()
                .find(|a| a.0 == p.own_capture_us)
            {
                Some(a) => a.1 = a.1.max(p.received_us),
                None => {
                    if self.pose_arrivals.len() == POSE_ARRIVALS {
                        self.pose_arrivals.pop_front();
                    }
                    self.pose_arrivals
                        .push_back((p.own_capture_us, p.received_us));
                }
            }
        }
    }

    /// Scores `grid`, received at run second `t`, against the world seen from `truth` (the
    /// robot's true pose at the grid's own capture time; None: not kept, counted).
    pub fn score(&mut self, world: &World, grid: &BevFrame, truth: Option<PlanarPose>, t: f64) {
        let Some(truth) = truth.filter(|_| grid.logits.len() == 60 * 60) else {
            self.unmatched += 1;
            return;
        };
        let cells = world.truth_cells(truth);
        let own = own_view_cells(world, truth);
        let team: Vec<bool> = grid.logits.iter().map(|l| *l > 0.0).collect();
        self.own.add(&own, &cells);
        self.team.add(&team, &cells);
        self.grids += 1;
        self.peers += grid.peers.len() as u64;
        if let Some(&(_, at)) = self
            .pose_arrivals
            .iter()
            .find(|a| a.0 == grid.own_capture_us)
        {
            self.after_pose_ms
                .push(grid.received_us.saturating_sub(at) as f64 / 1e3);
        }
        self.latest = Some(Scored {
            t,
            peers: grid.peers.clone(),
            truth: cells,
            own,
            team,
        });
    }
}

/// What the robot's own camera at `truth` saw, painted as its daemon's self term paints it.
fn own_view_cells(world: &World, truth: PlanarPose) -> Vec<bool> {
    let shape = EmbeddingShape::DEPLOYED;
    let Ok(embedding) = encode_pose(PlanarPose::new(0.0, 0.0, 0.0), shape)
        .and_then(|e| encode_view(&e, &world.view(truth)))
    else {
        return vec![false; 60 * 60];
    };
    view_logits(&view_feature(&embedding, &[0.0; RAW_LEN]))
        .iter()
        .map(|l| *l > 0.0)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::Obstacle;

    fn frame(own_capture_us: u64, peers: Vec<u32>, logits: Vec<f32>, received_us: u64) -> BevFrame {
        BevFrame {
            own_capture_us,
            peers,
            logits,
            received_us,
        }
    }

    #[test]
    fn own_view_and_grid_are_scored_against_the_truth_and_timed_after_the_poses() {
        let world = World {
            obstacles: vec![Obstacle {
                x0: -0.3,
                z0: -2.3,
                x1: 0.3,
                z1: -1.8,
            }],
        };
        let pose = PlanarPose::new(0.0, 0.0, 0.0);
        let mut s = BevScore::default();
        s.record_poses(&[PoseEvent {
            peer: 2,
            position: [0.0; 3],
            position_var: [0.0; 3],
            rotation: [0.0, 0.0, 0.0, 1.0],
            own_capture_us: 7,
            peer_capture_us: 5,
            received_us: 1_000,
        }]);
        // A grid that paints exactly the truth: IoU 1; the own view sees the box's near face.
        let truth = world.truth_cells(pose);
        let perfect = truth.iter().map(|&o| if o { 5.0 } else { -5.0 }).collect();
        s.score(&world, &frame(7, vec![2], perfect, 3_500), Some(pose), 12.0);
        assert_eq!(s.team.value(), 1.0);
        let own = s.own.value();
        assert!(own > 0.1 && own < 1.0, "own view IoU {own}");
        assert_eq!(s.after_pose_ms, vec![2.5]);
        assert_eq!((s.grids, s.peers), (1, 1));
        // An empty grid adds the truth to the union only.
        s.score(
            &world,
            &frame(8, vec![], vec![-5.0; 3600], 4_000),
            Some(pose),
            12.1,
        );
        assert!((s.team.value() - 0.5).abs() < 1e-12);
        assert_eq!(s.after_pose_ms.len(), 1, "no poses of capture 8");
        s.score(
            &world,
            &frame(9, vec![], vec![-5.0; 3600], 4_000),
            None,
            12.2,
        );
        s.score(
            &world,
            &frame(9, vec![], vec![-5.0; 10], 4_000),
            Some(pose),
            12.2,
        );
        assert_eq!((s.unmatched, s.grids), (2, 2));
        assert_eq!(s.latest.as_ref().map(|l| l.t), Some(12.1));
    }
}
