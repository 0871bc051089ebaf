//! The simulated camera: what each robot's embedding says about where it is.
//!
//! The oracle model (`covis_inference::oracle`) computes the exact relative pose of two
//! embeddings that carry true poses. To make its estimates look like the real model's, each
//! robot encodes its true pose plus an error that is correlated in time (consecutive frames
//! of a real camera see nearly the same scene, so the real model's errors persist for a
//! while): a first-order Gauss-Markov process per coordinate with time constant
//! [`ErrorModel::correlation_s`]. Its size grows when the robot's view does not overlap the
//! leader's, as the paper reports (median about 33 cm and 6 degrees with overlap, about 1 m
//! without): the standard deviations are multiplied by `1 + no_overlap_gain (1 - overlap)`,
//! overlap as the oracle defines it. An estimate's error is the combination of both robots'
//! errors; the defaults are calibrated so the followers' median estimate error in the 3-robot
//! figure-8 lands near the paper's (measured in `docs/benchmarks.md`).
//!
//! Invariant: deterministic per seed; the error process is stationary (its variance does not
//! depend on the frame rate).

use covis_inference::oracle::{view_overlap, PlanarPose};
use covis_protocol::rng::Rng;

/// The size and memory of the injected estimate error.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ErrorModel {
    /// Standard deviation of each position coordinate with full overlap, metres.
    pub position_sigma_m: f64,
    /// Standard deviation of the heading with full overlap, radians.
    pub heading_sigma_rad: f64,
    /// How much larger both get with no overlap at all (0: no growth).
    pub no_overlap_gain: f64,
    /// Correlation time of the error, seconds.
    pub correlation_s: f64,
}

impl Default for ErrorModel {
    fn default() -> ErrorModel {
        ErrorModel {
            position_sigma_m: 0.15,
            heading_sigma_rad: 0.11,
            no_overlap_gain: 2.0,
            correlation_s: 0.5,
        }
    }
}

impl ErrorModel {
    /// This model with every standard deviation multiplied by `scale` (0: exact poses).
    pub fn scaled(self, scale: f64) -> ErrorModel {
        ErrorModel {
            position_sigma_m: self.position_sigma_m * scale,
            heading_sigma_rad: self.heading_sigma_rad * scale,
            ..self
        }
    }
}

/// One robot's camera: its error process.
#[derive(Clone, Debug)]
pub struct Camera {
    model: ErrorModel,
    rng: Rng,
    /// Unit-variance Gauss-Markov states for x, z and heading.
    state: [f64; 3],
    last_s: Option<f64>,
}

impl Camera {
    /// A camera with `model`, seeded.
    pub fn new(model: ErrorModel, seed: u64) -> Camera {
        let mut rng = Rng::new(seed);
        let state = [0; 3].map(|_| rng.normal());
        Camera {
            model,
            rng,
            state,
            last_s: None,
        }
    }

    /// The pose this robot's embedding carries for a frame taken at `t_s` seconds, given
    /// its true pose and the leader's (the error grows as their views stop overlapping).
    pub fn capture(&mut self, t_s: f64, truth: PlanarPose, leader: PlanarPose) -> PlanarPose {
        let dt = self.last_s.map_or(0.0, |last| (t_s - last).max(0.0));
        self.last_s = Some(t_s);
        // Exact discretisation of the unit Ornstein-Uhlenbeck process over dt.
        let keep = (-dt / self.model.correlation_s.max(1e-6)).exp();
        let fresh = (1.0 - keep * keep).sqrt();
        for s in &mut self.state {
            *s = keep * *s + fresh * self.rng.normal();
        }
        let growth = 1.0 + self.model.no_overlap_gain * (1.0 - view_overlap(truth, leader));
        let p = self.model.position_sigma_m * growth;
        let h = self.model.heading_sigma_rad * growth;
        PlanarPose::new(
            truth.x + p * self.state[0],
            truth.z + p * self.state[1],
            crate::kinematics::wrap(truth.heading + h * self.state[2]),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spread(model: ErrorModel, leader: PlanarPose) -> (f64, f64) {
        let mut cam = Camera::new(model, 3);
        let truth = PlanarPose::new(1.0, 2.0, 0.0);
        let n = 20_000;
        let (mut sx, mut sh) = (0.0, 0.0);
        for k in 0..n {
            let p = cam.capture(k as f64 / 15.0, truth, leader);
            sx += (p.x - truth.x).powi(2);
            sh += (p.heading - truth.heading).powi(2);
        }
        ((sx / n as f64).sqrt(), (sh / n as f64).sqrt())
    }

    #[test]
    fn error_has_the_configured_size_and_grows_without_overlap() {
        let m = ErrorModel::default();
        let (px, ph) = spread(m, PlanarPose::new(0.0, 0.0, 0.0));
        assert!((px / m.position_sigma_m - 1.0).abs() < 0.1, "{px}");
        assert!((ph / m.heading_sigma_rad - 1.0).abs() < 0.1, "{ph}");
        // Facing away from the leader: no overlap, 1 + gain times larger.
        let (qx, _) = spread(m, PlanarPose::new(0.0, 0.0, std::f64::consts::PI));
        let ratio = qx / px;
        assert!((ratio - (1.0 + m.no_overlap_gain)).abs() < 0.35, "{ratio}");
    }

    #[test]
    fn error_is_correlated_in_time_and_zero_scale_is_exact() {
        let m = ErrorModel::default();
        let mut cam = Camera::new(m, 5);
        let truth = PlanarPose::new(0.0, 0.0, 0.0);
        let errors: Vec<f64> = (0..20_000)
            .map(|k| cam.capture(f64::from(k) / 15.0, truth, truth).x)
            .collect();
        // Lag-1 autocorrelation of the Gauss-Markov process at 15 Hz: exp(-(1/15) / 0.5).
        let mean = errors.iter().sum::<f64>() / errors.len() as f64;
        let var: f64 = errors.iter().map(|e| (e - mean).powi(2)).sum();
        let lag1: f64 = errors
            .windows(2)
            .map(|w| (w[0] - mean) * (w[1] - mean))
            .sum();
        let want = (-1.0f64 / 15.0 / m.correlation_s).exp();
        assert!((lag1 / var - want).abs() < 0.02, "{} vs {want}", lag1 / var);
        let mut exact = Camera::new(m.scaled(0.0), 5);
        assert_eq!(exact.capture(0.0, truth, truth), truth);
    }
}
