//! A robot's camera feed: when its frames are due, the embedding each frame becomes, and
//! the history of what was captured when (the truth its estimates are scored against).
//!
//! Invariants: frames come at the camera's own phase, every 1 / [`CAMERA_HZ`] from its
//! first capture time, whatever the times it is asked at (a frame that is late is taken
//! once, and the ones missed entirely are skipped, never taken in a burst). The history
//! holds only frames the daemon accepted, keyed by the capture time the daemon gave them.

use std::collections::VecDeque;

use covis_inference::embedding::{Dtype, EmbeddingShape};
use covis_inference::oracle::{encode_pose, encode_view};

use crate::camera::Camera;
use crate::kinematics::PlanarPose;
use crate::run::CAMERA_HZ;

/// Own capture history kept per robot (about 13 s at 15 Hz).
pub(crate) const HISTORY: usize = 200;

/// One robot's camera and what it published.
#[derive(Clone, Debug)]
pub(crate) struct CameraFeed {
    camera: Camera,
    next_capture_s: f64,
    /// (capture time the daemon gave, true pose then), newest last.
    history: VecDeque<(u64, PlanarPose)>,
    /// Frames that could not be encoded or published.
    pub(crate) publish_errors: u64,
}

impl CameraFeed {
    /// `camera`, its first frame at `first_capture_s` (cameras are not synchronised: each
    /// has its own phase).
    pub(crate) fn new(camera: Camera, first_capture_s: f64) -> CameraFeed {
        CameraFeed {
            camera,
            next_capture_s: first_capture_s,
            history: VecDeque::with_capacity(HISTORY),
            publish_errors: 0,
        }
    }

    /// When the next frame is due, run seconds.
    pub(crate) fn next_capture_s(&self) -> f64 {
        self.next_capture_s
    }

    /// Whether a frame is due at `t`; if so, the next one is scheduled after `t`.
    pub(crate) fn due(&mut self, t: f64) -> bool {
        if t < self.next_capture_s {
            return false;
        }
        while self.next_capture_s <= t {
            self.next_capture_s += 1.0 / CAMERA_HZ;
        }
        true
    }

    /// The embedding of a frame taken at `t` (its true pose `truth`, the leader's
    /// `leader`, and `view`, what the camera saw: empty without `--bev`), as the bytes to
    /// publish; None (counted) if it cannot be encoded.
    pub(crate) fn frame(
        &mut self,
        t: f64,
        truth: PlanarPose,
        leader: PlanarPose,
        view: &[[f32; 2]],
    ) -> Option<Vec<u8>> {
        let seen = self.camera.capture(t, truth, leader);
        let bytes = encode_pose(seen, EmbeddingShape::DEPLOYED)
            .and_then(|e| {
                if view.is_empty() {
                    Ok(e)
                } else {
                    encode_view(&e, view)
                }
            })
            .and_then(|e| e.to_le_bytes(Dtype::F16));
        if bytes.is_err() {
            self.publish_errors += 1;
        }
        bytes.ok()
    }

    /// The daemon took the frame of true pose `truth` as captured at `capture_us`.
    pub(crate) fn published(&mut self, capture_us: u64, truth: PlanarPose) {
        if self.history.len() == HISTORY {
            self.history.pop_front();
        }
        self.history.push_back((capture_us, truth));
    }

    /// The true pose of the frame the daemon captured at `capture_us`, if still kept.
    pub(crate) fn truth_at(&self, capture_us: u64) -> Option<PlanarPose> {
        self.history
            .iter()
            .rev()
            .find(|(t, _)| *t == capture_us)
            .map(|(_, p)| *p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::ErrorModel;

    fn feed(first_capture_s: f64) -> CameraFeed {
        CameraFeed::new(
            Camera::new(ErrorModel::default().scaled(0.0), 1),
            first_capture_s,
        )
    }

    #[test]
    fn frames_come_at_the_cameras_own_phase() {
        let period = 1.0 / CAMERA_HZ;
        for phase in [0.0, 0.013, period * 0.99] {
            let mut f = feed(phase);
            // Asked every millisecond for 2 s: each frame is due within a millisecond of
            // its own time, phase + k / 15, and only once.
            let due: Vec<f64> = (0..2000)
                .map(|ms| f64::from(ms) / 1e3)
                .filter(|&t| f.due(t))
                .collect();
            let frames = (0..)
                .take_while(|&k| phase + f64::from(k) * period <= 1.999)
                .count();
            assert_eq!(due.len(), frames, "{phase}");
            for (k, t) in due.iter().enumerate() {
                let want = phase + k as f64 * period;
                assert!(
                    (-1e-9..1e-3 + 1e-9).contains(&(t - want)),
                    "{phase}: {t} vs {want}"
                );
            }
        }
    }

    #[test]
    fn a_late_frame_is_taken_once_and_missed_ones_are_skipped() {
        let mut f = feed(0.01);
        assert!(!f.due(0.0));
        assert!(f.due(0.01));
        assert!(!f.due(0.01));
        // A stall of about 5 frame periods: one frame, then the grid goes on from there.
        assert!(f.due(0.35));
        assert!(!f.due(0.35));
        let next = f.next_capture_s();
        assert!(next > 0.35 && next - 0.35 <= 1.0 / CAMERA_HZ, "{next}");
        assert!(((next - 0.01) * CAMERA_HZ - ((next - 0.01) * CAMERA_HZ).round()).abs() < 1e-9);
    }

    #[test]
    fn frames_are_embeddings_and_published_ones_are_remembered_by_capture_time() {
        let mut f = feed(0.0);
        let truth = PlanarPose::new(1.0, 2.0, 0.5);
        let bytes = f
            .frame(0.0, truth, PlanarPose::new(0.0, 0.0, 0.0), &[])
            .unwrap();
        let seen = f
            .frame(0.1, truth, PlanarPose::new(0.0, 0.0, 0.0), &[[0.5, -1.0]])
            .unwrap();
        // The view point sits in row 1, features 0 and 1, as f16.
        let row1 = 24 * 2;
        assert_eq!(seen[row1..row1 + 4], [0x00, 0x38, 0x00, 0xbc]);
        let shape = EmbeddingShape::DEPLOYED;
        assert_eq!(bytes.len(), shape.rows * shape.features * 2);
        assert_eq!(f.publish_errors, 0);
        assert_eq!(f.truth_at(7), None);
        for k in 0..HISTORY as u64 + 10 {
            f.published(1000 + k, PlanarPose::new(k as f64, 0.0, 0.0));
        }
        assert_eq!(f.truth_at(1000 + 20).map(|p| p.x), Some(20.0));
        // Only the latest HISTORY are kept.
        assert_eq!(f.truth_at(1000 + 9), None);
        assert_eq!(f.truth_at(1000 + 10).map(|p| p.x), Some(10.0));
    }
}
