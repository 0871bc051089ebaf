//! Frame error rates: how likely a frame is to be decoded at a given SINR.
//!
//! The timing half of the PHY (TXTIME, interframe spaces, access categories, backoff) lives in
//! `covis_protocol::airtime` and is re-exported here, so the medium and the schedulers it
//! measures cost frames identically. The SNR-to-PER curve is a documented approximation
//! (see [`FrameErrors::per`]), anchored at the standard's receiver sensitivity figures.
//! Invariant: every function here is total (no panics, no NaN for finite inputs).

pub use covis_protocol::airtime::{
    AccessCategory, Band, ChannelAccess, Phy, Rate, UDP_OVERHEAD_BYTES,
};

/// Receiver noise floor in a 20 MHz channel: thermal noise -101 dBm plus a 7 dB noise figure.
pub const NOISE_FLOOR_DBM: f64 = -94.0;

/// PSDU length the standard's sensitivity figures (10 % PER) are specified for.
const PER_REFERENCE_BYTES: f64 = 1000.0;

/// Slope of the PER waterfall, per dB (odds of success grow by e^1.5 per dB): 10 % PER at the
/// threshold, 90 % three dB below, 0.12 % three dB above.
const PER_SLOPE_PER_DB: f64 = 1.5;

/// SNR (dB) for 10 % PER over 1000 bytes at the OFDM rates 6, 9, 12, 18, 24, 36, 48 and
/// 54 Mbit/s: the standard's minimum sensitivity (-82 .. -65 dBm) minus [`NOISE_FLOOR_DBM`].
const OFDM_SNR10_DB: [f64; 8] = [12.0, 13.0, 15.0, 17.0, 20.0, 24.0, 28.0, 29.0];

/// SNR (dB) for 10 % PER at DSSS 1 Mbit/s: typical datasheet sensitivity (-90 dBm) over the
/// noise floor. An assumption: the standard only specifies the 11 Mbit/s figure.
const DSSS1_SNR10_DB: f64 = 4.0;

/// The error model of a [`Phy`].
pub trait FrameErrors {
    /// SNR in dB at which a 1000-byte frame at this rate has 10 % PER.
    fn snr10_db(&self) -> f64;

    /// Probability that a frame of `mac_bytes` bytes received at `sinr_db` is lost.
    ///
    /// PER over 1000 bytes is a logistic waterfall in dB: 1 / (1 + 9 e^(1.5 (SINR - SNR10))),
    /// which is 10 % at the rate's SNR10. Longer or shorter frames scale as independent
    /// 1000-byte blocks: PER(L) = 1 - (1 - PER1000)^(L / 1000).
    fn per(&self, sinr_db: f64, mac_bytes: usize) -> f64;
}

impl FrameErrors for Phy {
    fn snr10_db(&self) -> f64 {
        self.rate
            .ofdm_index()
            .map_or(DSSS1_SNR10_DB, |i| OFDM_SNR10_DB[i])
    }

    fn per(&self, sinr_db: f64, mac_bytes: usize) -> f64 {
        if sinr_db.is_nan() {
            return 1.0;
        }
        let x = (PER_SLOPE_PER_DB * (sinr_db - self.snr10_db())).clamp(-700.0, 700.0);
        let per_ref = 1.0 / (1.0 + 9.0 * x.exp());
        let blocks = mac_bytes as f64 / PER_REFERENCE_BYTES;
        1.0 - (1.0 - per_ref).powf(blocks)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn per_curve_is_anchored_and_monotone() {
        let p = Phy::default();
        assert!((p.per(12.0, 1000) - 0.1).abs() < 1e-12);
        assert!(p.per(30.0, 1500) < 1e-9);
        assert!(p.per(0.0, 1500) > 0.999);
        assert_eq!(p.per(f64::NAN, 100), 1.0);
        let mut last = 1.0;
        for tenth in 0..400 {
            let v = p.per(f64::from(tenth) / 10.0, 1464);
            assert!(v <= last);
            last = v;
        }
        assert_eq!(Rate::from_mbps(24), Some(Rate::OFDM24));
        assert_eq!(Rate::from_mbps(1), Some(Rate::DSSS1));
        assert_eq!(Rate::from_mbps(5), None);
    }
}
