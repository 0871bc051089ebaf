//! A robot's bookkeeping of the pose estimates its daemon reports: the ages of the peer
//! embeddings behind them, and, for a follower, its estimates of the leader scored against
//! ground truth (the definitions are the report's, `report.rs`).
//!
//! Invariants: pose events carry network times (the daemon's clock, synchronised across the
//! team) while the swarm reads CLOCK_MONOTONIC; the two are converted by the daemon's latest
//! reported offset only, here. An age is never negative (a peer capture time ahead of the
//! arrival counts as 0).

use std::collections::VecDeque;

use covis_inference::oracle::relative_pose;

use crate::controller::Estimate;
use crate::kinematics::{wrap, PlanarPose};
use crate::link::PoseEvent;

/// Pose-event ages the live table takes its median over.
pub(crate) const RECENT_AGES: usize = 200;

/// One estimate the follower received, scored.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct ScoredEstimate {
    /// Against the true relative pose at the two capture times, metres and degrees.
    pub(crate) error_m: f64,
    pub(crate) error_deg: f64,
    /// Age of the leader's embedding when the estimate arrived, ms.
    pub(crate) age_ms: f64,
}

/// What one robot measured of its daemon's pose events.
#[derive(Clone, Debug, Default)]
pub(crate) struct Estimates {
    /// Network time minus CLOCK_MONOTONIC, µs: the daemon's sync offset.
    network_offset_us: i64,
    /// Age of every peer embedding behind its pose events, after settling, ms.
    pub(crate) ages_ms: Vec<f64>,
    /// The latest [`RECENT_AGES`] of them, settled or not, for the live table.
    recent_ages_ms: VecDeque<f64>,
    /// The follower's estimates of the leader, scored (after settling).
    pub(crate) scored: Vec<ScoredEstimate>,
    /// (t, x, z) of the leader where each estimate puts it, in the world.
    pub(crate) trace: Vec<(f64, f64, f64)>,
    /// Pose events whose own capture time was no longer in the history.
    pub(crate) unmatched: u64,
}

impl Estimates {
    /// Takes the daemon's sync offset (from its latest status).
    pub(crate) fn set_network_offset(&mut self, network_offset_us: i64) {
        self.network_offset_us = network_offset_us;
    }

    /// Network time at CLOCK_MONOTONIC `local_us`, by the daemon's sync offset.
    pub(crate) fn now_network_us(&self, local_us: u64) -> u64 {
        local_us.saturating_add_signed(self.network_offset_us)
    }

    /// CLOCK_MONOTONIC at network time `network_us`.
    pub(crate) fn local_us(&self, network_us: u64) -> u64 {
        network_us.saturating_add_signed(-self.network_offset_us)
    }

    /// Network time `network_us` as the run's time: seconds since `start_us`
    /// (CLOCK_MONOTONIC), negative before it.
    pub(crate) fn run_s(&self, network_us: u64, start_us: u64) -> f64 {
        (self.local_us(network_us) as f64 - start_us as f64) / 1e6
    }

    /// Age of the peer embedding behind `p` when the event arrived, ms (network time then,
    /// not when a tick read it).
    pub(crate) fn age_ms(&self, p: &PoseEvent) -> f64 {
        self.now_network_us(p.received_us)
            .saturating_sub(p.peer_capture_us) as f64
            / 1e3
    }

    /// Records the ages of `poses` (towards the report only once `settled`).
    pub(crate) fn record_ages(&mut self, poses: &[PoseEvent], settled: bool) {
        for p in poses {
            let age = self.age_ms(p);
            if settled {
                self.ages_ms.push(age);
            }
            if self.recent_ages_ms.len() == RECENT_AGES {
                self.recent_ages_ms.pop_front();
            }
            self.recent_ages_ms.push_back(age);
        }
    }

    /// The median of the latest [`RECENT_AGES`] ages, ms (NaN when none).
    pub(crate) fn recent_age_ms(&self) -> f64 {
        crate::stats::median(&self.recent_ages_ms.iter().copied().collect::<Vec<_>>())
    }

    /// Traces where `estimate`, received at `t`, puts the leader.
    pub(crate) fn trace(&mut self, t: f64, estimate: &Estimate) {
        let seen = estimate.leader_in_world();
        self.trace.push((t, seen.x, seen.z));
    }
}

/// The controller's view of pose event `p`: its own pose `own_then` when its embedding was
/// captured, and the leader's capture time in run seconds.
pub(crate) fn to_estimate(p: &PoseEvent, own_then: PlanarPose, leader_capture_s: f64) -> Estimate {
    Estimate {
        own_at_capture: own_then,
        position: (p.position[0], p.position[2]),
        relative_heading: p.relative_heading(),
        position_var: 0.5 * (p.position_var[0] + p.position_var[2]),
        leader_capture_s,
    }
}

/// `estimate` scored against the true relative pose of `leader_then` seen from `own_then`
/// (the true poses at the two capture times); `age_ms` is the leader embedding's age.
pub(crate) fn score(
    estimate: &Estimate,
    own_then: PlanarPose,
    leader_then: PlanarPose,
    age_ms: f64,
) -> ScoredEstimate {
    let truth = relative_pose(own_then, leader_then);
    let (ex, ez) = (
        estimate.position.0 - f64::from(truth.position[0]),
        estimate.position.1 - f64::from(truth.position[2]),
    );
    let true_heading = wrap(leader_then.heading - own_then.heading);
    ScoredEstimate {
        error_m: ex.hypot(ez),
        error_deg: wrap(estimate.relative_heading - true_heading)
            .abs()
            .to_degrees(),
        age_ms,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn event(received_us: u64, peer_capture_us: u64) -> PoseEvent {
        PoseEvent {
            peer: 1,
            position: [1.0, 0.3, -2.0],
            position_var: [0.01, 0.5, 0.03],
            rotation: [0.0, 0.2f64.sin(), 0.0, 0.2f64.cos()],
            own_capture_us: 0,
            peer_capture_us,
            received_us,
        }
    }

    #[test]
    fn ages_are_network_time_at_arrival_minus_the_peer_capture_time() {
        let mut e = Estimates::default();
        // The daemon's network time runs 5 ms ahead of the local clock.
        e.set_network_offset(5_000);
        assert_eq!(e.now_network_us(1_000_000), 1_005_000);
        assert_eq!(e.local_us(1_005_000), 1_000_000);
        // Received at local 1.000 s = network 1.005 s; captured at network 0.990 s.
        assert_eq!(e.age_ms(&event(1_000_000, 990_000)), 15.0);
        // Behind instead: the same event is 5 ms younger.
        e.set_network_offset(-5_000);
        assert_eq!(e.age_ms(&event(1_000_000, 990_000)), 5.0);
        // A capture "after" the arrival is age 0, not negative.
        assert_eq!(e.age_ms(&event(1_000_000, 999_000)), 0.0);
        // Network 2.495 s is local 2.500 s: 0.5 s into a run started at local 2 s.
        assert_eq!(e.run_s(2_495_000, 2_000_000), 0.5);
        assert_eq!(e.run_s(1_495_000, 2_000_000), -0.5);
    }

    #[test]
    fn only_settled_ages_are_reported_and_the_table_sees_the_latest() {
        let mut e = Estimates::default();
        assert!(e.recent_age_ms().is_nan());
        let early = vec![event(1_000_000, 900_000); RECENT_AGES];
        e.record_ages(&early, false);
        assert!(e.ages_ms.is_empty());
        assert_eq!(e.recent_age_ms(), 100.0);
        // As many 20 ms ages again, settled: the 100 ms ones leave the table's window.
        let late = vec![event(1_000_000, 980_000); RECENT_AGES];
        e.record_ages(&late, true);
        assert_eq!(e.ages_ms, vec![20.0; RECENT_AGES]);
        assert_eq!(e.recent_age_ms(), 20.0);
    }

    #[test]
    fn an_event_becomes_the_controllers_estimate() {
        let own = PlanarPose::new(1.0, 2.0, 0.3);
        let est = to_estimate(&event(0, 0), own, 4.5);
        assert_eq!(est.own_at_capture, own);
        // The ground plane's x and z; the variance is their mean.
        assert_eq!(est.position, (1.0, -2.0));
        assert!((est.position_var - 0.02).abs() < 1e-12);
        assert!((est.relative_heading - 0.4).abs() < 1e-12);
        assert_eq!(est.leader_capture_s, 4.5);
    }

    #[test]
    fn estimates_are_scored_against_the_truth_at_both_capture_times() {
        let own = PlanarPose::new(0.5, 1.0, 0.2);
        let leader = PlanarPose::new(-1.0, -2.0, 0.5);
        let truth = relative_pose(own, leader);
        let exact = Estimate {
            own_at_capture: own,
            position: (f64::from(truth.position[0]), f64::from(truth.position[2])),
            relative_heading: 0.3,
            position_var: 0.01,
            leader_capture_s: 0.0,
        };
        let s = score(&exact, own, leader, 42.0);
        assert!(s.error_m < 1e-6 && s.error_deg < 1e-9, "{s:?}");
        assert_eq!(s.age_ms, 42.0);
        let off = Estimate {
            position: (exact.position.0 + 0.3, exact.position.1 - 0.4),
            relative_heading: 0.3 - 10f64.to_radians(),
            ..exact
        };
        let s = score(&off, own, leader, 0.0);
        assert!((s.error_m - 0.5).abs() < 1e-6, "{s:?}");
        assert!((s.error_deg - 10.0).abs() < 1e-9, "{s:?}");
        // The leader having moved since is the estimate's error, not the truth's.
        let moved = PlanarPose::new(leader.x + 1.0, leader.z, leader.heading);
        assert!(score(&exact, own, moved, 0.0).error_m > 0.9);
    }
}
