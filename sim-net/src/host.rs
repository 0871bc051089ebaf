//! Host effects: the delay between a node's scheduler deciding to send and the frame reaching
//! the driver queue (user-space timer and syscall jitter), and the drift of each node's clock.
//!
//! Invariants: a [`NodeClock`] is strictly increasing in true time and [`NodeClock::to_true`]
//! is its least inverse, so a driver that wakes a node at `to_true(deadline)` never wakes it
//! before `deadline` on the node's own clock.

use crate::rng::Rng;
use covis_protocol::Instant;

/// Host timing parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HostConfig {
    /// Mean transmit jitter, microseconds: each wakeup's datagrams reach the queue after an
    /// exponentially distributed delay with this mean (0 disables jitter).
    pub jitter_mean_us: f64,
    /// Cap on the transmit jitter, microseconds.
    pub jitter_max_us: u64,
    /// Each node's clock runs fast or slow by a rate drawn uniformly in +-this, ppm.
    pub drift_ppm_max: f64,
}

impl Default for HostConfig {
    /// 200 us mean jitter capped at 2 ms (user-space timers on a loaded Linux host), +-20 ppm.
    fn default() -> Self {
        HostConfig {
            jitter_mean_us: 200.0,
            jitter_max_us: 2_000,
            drift_ppm_max: 20.0,
        }
    }
}

impl HostConfig {
    /// No jitter and no drift (the real-time hub, whose daemons bring their own).
    pub fn ideal() -> HostConfig {
        HostConfig {
            jitter_mean_us: 0.0,
            jitter_max_us: 0,
            drift_ppm_max: 0.0,
        }
    }

    /// One transmit jitter sample, whole microseconds.
    pub fn jitter_us(&self, rng: &mut Rng) -> u64 {
        if self.jitter_mean_us <= 0.0 {
            return 0;
        }
        (rng.exponential(self.jitter_mean_us) as u64).min(self.jitter_max_us)
    }

    /// A clock for one node: a random origin (so that clocks of different nodes are not
    /// comparable) and a rate error drawn uniformly in +-`drift_ppm_max`.
    pub fn draw_clock(&self, rng: &mut Rng) -> NodeClock {
        let ppb = if self.drift_ppm_max > 0.0 {
            ((rng.f64() * 2.0 - 1.0) * self.drift_ppm_max * 1000.0).round() as i64
        } else {
            0
        };
        NodeClock {
            origin_us: 1_000_000 + rng.below_u64(1_000_000_000),
            drift_ppb: ppb.clamp(-100_000, 100_000),
        }
    }
}

/// The clock one node's endpoint sees: local = origin + t (1 + drift), t in true microseconds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NodeClock {
    /// Local reading at true time zero, microseconds.
    pub origin_us: u64,
    /// Rate error in parts per billion (positive: the clock runs fast); within +-10 %.
    pub drift_ppb: i64,
}

impl NodeClock {
    /// The local reading at true time `t`.
    pub fn local(&self, t: Instant) -> Instant {
        let t = i128::from(t.as_micros());
        let local = i128::from(self.origin_us) + t + t * i128::from(self.drift_ppb) / 1_000_000_000;
        Instant::from_micros(u64::try_from(local.max(0)).unwrap_or(u64::MAX))
    }

    /// The earliest true time at which the local reading is at least `local`.
    pub fn to_true(&self, local: Instant) -> Instant {
        let l = i128::from(local.as_micros()) - i128::from(self.origin_us);
        if l <= 0 {
            return Instant::ZERO;
        }
        let mut t = l * 1_000_000_000 / (1_000_000_000 + i128::from(self.drift_ppb));
        let t_of = |t: i128| {
            self.local(Instant::from_micros(t.max(0) as u64))
                .as_micros()
        };
        while t > 0 && i128::from(t_of(t - 1)) >= i128::from(local.as_micros()) {
            t -= 1;
        }
        while i128::from(t_of(t)) < i128::from(local.as_micros()) {
            t += 1;
        }
        Instant::from_micros(u64::try_from(t).unwrap_or(u64::MAX))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clock_inverse_is_least_and_drift_applies() {
        let mut rng = Rng::new(5);
        let cfg = HostConfig::default();
        for _ in 0..50 {
            let c = cfg.draw_clock(&mut rng);
            assert!(c.drift_ppb.abs() <= 20_000);
            for t in [0u64, 1, 999, 1_000_000, 60_000_000, 3_600_000_000] {
                let l = c.local(Instant::from_micros(t));
                let back = c.to_true(l);
                assert!(back.as_micros() <= t);
                assert!(c.local(back) >= l);
                if back.as_micros() > 0 {
                    assert!(c.local(Instant::from_micros(back.as_micros() - 1)) < l);
                }
            }
        }
        let fast = NodeClock {
            origin_us: 0,
            drift_ppb: 20_000,
        };
        assert_eq!(
            fast.local(Instant::from_micros(1_000_000)).as_micros(),
            1_000_020
        );
        assert_eq!(fast.to_true(Instant::ZERO), Instant::ZERO);
        let j = HostConfig::default();
        assert!((0..1000).all(|_| j.jitter_us(&mut rng) <= 2_000));
        assert_eq!(HostConfig::ideal().jitter_us(&mut rng), 0);
    }
}
