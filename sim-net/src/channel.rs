//! Link quality: received power from positions (log-distance path loss with per-link
//! shadowing) and the optional random loss processes (i.i.d. and Gilbert-Elliott bursts).
//!
//! Invariants: links are symmetric (the same power both ways); a link's shadowing depends only
//! on the seed and the two node indices, never on the order in which nodes were added or moved,
//! so moving a node changes only its own links' path loss.

use crate::rng::{splitmix64, Rng};

/// A node's position in the plane, in metres.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Position {
    /// East, metres.
    pub x: f64,
    /// North, metres.
    pub y: f64,
}

impl Position {
    /// The point (x, y).
    pub fn new(x: f64, y: f64) -> Position {
        Position { x, y }
    }

    /// Euclidean distance to `other`, metres (NaN coordinates give NaN).
    pub fn distance(&self, other: &Position) -> f64 {
        (self.x - other.x).hypot(self.y - other.y)
    }
}

/// How received power is computed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Propagation {
    /// Every link has the same received power, whatever the positions: one collision domain
    /// in which overlapping frames always collide (equal powers never capture). The default.
    Uniform {
        /// Received power on every link, dBm.
        rx_dbm: f64,
    },
    /// Log-distance path loss PL(d) = PL(1 m) + 10 n log10(d) + X, with X ~ N(0, sigma) drawn
    /// once per link. Distances below 1 m count as 1 m (near field).
    LogDistance {
        /// Transmit power, dBm.
        tx_dbm: f64,
        /// Path loss at 1 m, dB (46.7 at 5.15 GHz, 40.1 at 2.412 GHz).
        pl_1m_db: f64,
        /// Path-loss exponent n (about 2 in line of sight, 3-4 indoors).
        exponent: f64,
        /// Shadowing standard deviation, dB (4-8 indoors; 0 for none).
        shadowing_sigma_db: f64,
    },
}

impl Default for Propagation {
    fn default() -> Self {
        Propagation::Uniform { rx_dbm: -50.0 }
    }
}

impl Propagation {
    /// Log-distance at 5.15 GHz: 16 dBm transmit power, PL(1 m) 46.7 dB, n = 3, sigma 4 dB.
    /// Carrier-sense range (-82 dBm, no shadowing) is about 51 m.
    pub fn indoor_5ghz() -> Propagation {
        Propagation::LogDistance {
            tx_dbm: 16.0,
            pl_1m_db: 46.7,
            exponent: 3.0,
            shadowing_sigma_db: 4.0,
        }
    }

    /// The distance at which the median received power (no shadowing) falls to
    /// `threshold_dbm`, metres (at least 1 m, the near field); infinite for `Uniform`, whose
    /// power does not fall with distance.
    pub fn median_range_m(&self, threshold_dbm: f64) -> f64 {
        match *self {
            Propagation::Uniform { .. } => f64::INFINITY,
            Propagation::LogDistance {
                tx_dbm,
                pl_1m_db,
                exponent,
                ..
            } => 10f64
                .powf((tx_dbm - pl_1m_db - threshold_dbm) / (10.0 * exponent))
                .max(1.0),
        }
    }

    /// Received power in dBm from node `a` at `pa` to node `b` at `pb` (symmetric).
    pub fn rx_dbm(&self, seed: u64, a: usize, b: usize, pa: &Position, pb: &Position) -> f64 {
        match *self {
            Propagation::Uniform { rx_dbm } => rx_dbm,
            Propagation::LogDistance {
                tx_dbm,
                pl_1m_db,
                exponent,
                shadowing_sigma_db,
            } => {
                let d = pa.distance(pb);
                let d = if d.is_nan() {
                    f64::INFINITY
                } else {
                    d.max(1.0)
                };
                let shadow = if shadowing_sigma_db > 0.0 {
                    let (lo, hi) = (a.min(b) as u64, a.max(b) as u64);
                    let link_seed = splitmix64(seed ^ splitmix64((lo << 32) | hi));
                    shadowing_sigma_db * Rng::new(link_seed).normal()
                } else {
                    0.0
                };
                tx_dbm - pl_1m_db - 10.0 * exponent * d.log10() - shadow
            }
        }
    }
}

/// dBm to milliwatts.
pub fn dbm_to_mw(dbm: f64) -> f64 {
    10f64.powf(dbm / 10.0)
}

/// Milliwatts to dBm (zero gives -inf).
pub fn mw_to_dbm(mw: f64) -> f64 {
    10.0 * mw.log10()
}

/// A two-state Markov (Gilbert-Elliott) loss process per directed link, stepped once per
/// frame on that link: Good -> Bad with probability `p`, Bad -> Good with probability `r`;
/// frames are lost with probability `loss_bad` in Bad and never in Good.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GilbertElliott {
    /// P(Good -> Bad) per frame.
    pub p: f64,
    /// P(Bad -> Good) per frame; the mean burst is 1 / r frames.
    pub r: f64,
    /// Loss probability in the Bad state.
    pub loss_bad: f64,
}

impl GilbertElliott {
    /// The process with stationary loss `mean_loss` (= p / (p + r) with `loss_bad` = 1) and a
    /// mean burst of `mean_burst` frames. Out-of-range inputs are clamped.
    pub fn from_mean(mean_loss: f64, mean_burst: f64) -> GilbertElliott {
        let r = 1.0 / mean_burst.max(1.0);
        let m = mean_loss.clamp(0.0, 0.999);
        GilbertElliott {
            p: (m * r / (1.0 - m)).min(1.0),
            r,
            loss_bad: 1.0,
        }
    }
}

/// Random frame loss on top of the PHY, applied to frames the PHY decoded.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LossConfig {
    /// Independent loss probability per (frame, receiver).
    pub iid: f64,
    /// Burst loss per directed link, if any.
    pub bursts: Option<GilbertElliott>,
}

impl LossConfig {
    /// True if no random loss is configured.
    pub fn is_none(&self) -> bool {
        self.iid <= 0.0 && self.bursts.is_none()
    }

    /// Steps the link's burst state (`bad`) and decides whether this frame is lost.
    pub fn lose(&self, bad: &mut bool, rng: &mut Rng) -> bool {
        let mut lost = false;
        if let Some(ge) = self.bursts {
            *bad = if *bad {
                !rng.chance(ge.r)
            } else {
                rng.chance(ge.p)
            };
            lost = *bad && rng.chance(ge.loss_bad);
        }
        if self.iid > 0.0 && rng.chance(self.iid) {
            lost = true;
        }
        lost
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_distance_is_symmetric_and_decreasing() {
        let p = Propagation::indoor_5ghz();
        let a = Position::new(0.0, 0.0);
        let b = Position::new(10.0, 0.0);
        assert_eq!(p.rx_dbm(1, 0, 1, &a, &b), p.rx_dbm(1, 1, 0, &b, &a));
        let flat = Propagation::LogDistance {
            tx_dbm: 16.0,
            pl_1m_db: 46.7,
            exponent: 3.0,
            shadowing_sigma_db: 0.0,
        };
        let at10 = flat.rx_dbm(1, 0, 1, &a, &b);
        assert!((at10 - (16.0 - 46.7 - 30.0)).abs() < 1e-9);
        let at51 = flat.rx_dbm(1, 0, 1, &a, &Position::new(51.0, 0.0));
        assert!((at51 + 82.0).abs() < 0.3, "{at51}");
        let range = flat.median_range_m(-82.0);
        assert!((range - 51.3).abs() < 0.1, "{range}");
        let at_range = flat.rx_dbm(1, 0, 1, &a, &Position::new(range, 0.0));
        assert!((at_range + 82.0).abs() < 1e-9, "{at_range}");
        assert_eq!(flat.median_range_m(100.0), 1.0);
        assert_eq!(Propagation::default().median_range_m(-82.0), f64::INFINITY);
        let nan = flat.rx_dbm(1, 0, 1, &a, &Position::new(f64::NAN, 0.0));
        assert_eq!(nan, f64::NEG_INFINITY);
        assert!((mw_to_dbm(dbm_to_mw(-62.0)) + 62.0).abs() < 1e-9);
    }

    #[test]
    fn gilbert_elliott_mean_and_bursts() {
        let loss = LossConfig {
            iid: 0.0,
            bursts: Some(GilbertElliott::from_mean(0.05, 3.0)),
        };
        let mut rng = Rng::new(3);
        let mut bad = false;
        let (mut lost, mut bursts, mut prev) = (0u32, 0u32, false);
        let n = 200_000;
        for _ in 0..n {
            let l = loss.lose(&mut bad, &mut rng);
            lost += u32::from(l);
            bursts += u32::from(l && !prev);
            prev = l;
        }
        let mean = f64::from(lost) / f64::from(n);
        let burst = f64::from(lost) / f64::from(bursts);
        assert!((mean - 0.05).abs() < 0.005, "{mean}");
        assert!((burst - 3.0).abs() < 0.2, "{burst}");
    }
}
