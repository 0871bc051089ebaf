//! 802.11 PHY timing and frame error rates: what one frame costs on the air and how likely it
//! is to be decoded.
//!
//! Airtime is the standard TXTIME formula (exact integer microseconds); the timing constants are
//! those of `shared/reference/radio-numbers.md`. The SNR-to-PER curve is a documented
//! approximation (see [`Phy::per`]), anchored at the standard's receiver sensitivity figures.
//! Invariant: every function here is total (no panics, no NaN for finite inputs).

use core::fmt;

/// MAC-layer bytes added to a UDP payload over IPv4: MAC header 24, LLC/SNAP 8, IPv4 20,
/// UDP 8, FCS 4.
pub const UDP_OVERHEAD_BYTES: usize = 64;

/// Receiver noise floor in a 20 MHz channel: thermal noise -101 dBm plus a 7 dB noise figure.
pub const NOISE_FLOOR_DBM: f64 = -94.0;

/// PSDU length the standard's sensitivity figures (10 % PER) are specified for.
const PER_REFERENCE_BYTES: f64 = 1000.0;

/// Slope of the PER waterfall, per dB (odds of success grow by e^1.5 per dB): 10 % PER at the
/// threshold, 90 % three dB below, 0.12 % three dB above.
const PER_SLOPE_PER_DB: f64 = 1.5;

/// The frequency band, which sets SIFS, the signal extension and thus DIFS and EIFS.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Band {
    /// 5 GHz 802.11a timing (the default).
    Ghz5,
    /// 2.4 GHz ERP-OFDM (802.11g, short slot): SIFS 10 us, 6 us signal extension per frame.
    Ghz2_4,
}

/// A PHY rate. Group-addressed frames go at one fixed rate (the multicast rate).
///
/// Only the modelled rates can be built ([`Rate::from_mbps`], [`Rate::OFDM6`], ...).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rate(RateKind);

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum RateKind {
    /// Index into [`OFDM_RATES`].
    Ofdm(usize),
    Dsss1,
}

/// OFDM rates with their data bits per symbol and SNR (dB) for 10 % PER over 1000 bytes.
/// The SNR is the standard's minimum sensitivity (-82 .. -65 dBm) minus [`NOISE_FLOOR_DBM`].
const OFDM_RATES: [(u8, u32, f64); 8] = [
    (6, 24, 12.0),
    (9, 36, 13.0),
    (12, 48, 15.0),
    (18, 72, 17.0),
    (24, 96, 20.0),
    (36, 144, 24.0),
    (48, 192, 28.0),
    (54, 216, 29.0),
];

/// SNR (dB) for 10 % PER at DSSS 1 Mbit/s: typical datasheet sensitivity (-90 dBm) over the
/// noise floor. An assumption: the standard only specifies the 11 Mbit/s figure.
const DSSS1_SNR10_DB: f64 = 4.0;

impl Rate {
    /// OFDM 6 Mbit/s, the lowest basic rate at 5 GHz (the default multicast rate).
    pub const OFDM6: Rate = Rate(RateKind::Ofdm(0));
    /// OFDM 24 Mbit/s.
    pub const OFDM24: Rate = Rate(RateKind::Ofdm(4));
    /// 802.11b DSSS 1 Mbit/s with the long preamble (2.4 GHz only).
    pub const DSSS1: Rate = Rate(RateKind::Dsss1);

    /// The rate for `mbps` Mbit/s, if it is one of the modelled rates (1 means DSSS).
    pub fn from_mbps(mbps: u32) -> Option<Rate> {
        if mbps == 1 {
            return Some(Rate::DSSS1);
        }
        OFDM_RATES
            .iter()
            .position(|r| u32::from(r.0) == mbps)
            .map(|i| Rate(RateKind::Ofdm(i)))
    }

    /// True for the OFDM rates.
    pub fn is_ofdm(self) -> bool {
        matches!(self.0, RateKind::Ofdm(_))
    }

    /// The nominal rate in Mbit/s.
    pub fn mbps(self) -> u32 {
        self.ofdm_row().map_or(1, |r| u32::from(r.0))
    }

    fn ofdm_row(self) -> Option<&'static (u8, u32, f64)> {
        match self.0 {
            RateKind::Ofdm(i) => OFDM_RATES.get(i),
            RateKind::Dsss1 => None,
        }
    }
}

impl fmt::Display for Rate {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.is_ofdm() {
            write!(f, "OFDM {} Mbit/s", self.mbps())
        } else {
            f.write_str("DSSS 1 Mbit/s")
        }
    }
}

/// The PHY every node uses: band and the (multicast) rate.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Phy {
    /// Band (ignored for DSSS, which is 2.4 GHz only).
    pub band: Band,
    /// The rate group-addressed frames are sent at.
    pub rate: Rate,
}

impl Default for Phy {
    fn default() -> Self {
        Phy {
            band: Band::Ghz5,
            rate: Rate::OFDM6,
        }
    }
}

impl Phy {
    /// Slot time in microseconds: 9 for OFDM, 20 for DSSS.
    pub fn slot_us(&self) -> u64 {
        if self.rate.is_ofdm() {
            9
        } else {
            20
        }
    }

    /// SIFS in microseconds: 16 at 5 GHz, 10 at 2.4 GHz and for DSSS.
    pub fn sifs_us(&self) -> u64 {
        if self.rate.is_ofdm() && self.band == Band::Ghz5 {
            16
        } else {
            10
        }
    }

    /// DIFS = SIFS + 2 slots: 34 us (5 GHz), 28 us (2.4 GHz OFDM), 50 us (DSSS).
    pub fn difs_us(&self) -> u64 {
        self.sifs_us() + 2 * self.slot_us()
    }

    /// EIFS = SIFS + DIFS + the airtime of an ACK (14 bytes) at the lowest basic rate:
    /// 94 us (5 GHz), 88 us (2.4 GHz OFDM), 364 us (DSSS).
    pub fn eifs_us(&self) -> u64 {
        let lowest = if self.rate.is_ofdm() {
            Rate::OFDM6
        } else {
            Rate::DSSS1
        };
        let ack = Phy {
            band: self.band,
            rate: lowest,
        }
        .txtime_us(14);
        self.sifs_us() + self.difs_us() + ack
    }

    /// CWmin: 15 for OFDM, 31 for DSSS. Broadcast has no retries, so CW never grows.
    pub fn cw_min(&self) -> u32 {
        if self.rate.is_ofdm() {
            15
        } else {
            31
        }
    }

    /// TXTIME of a MAC frame of `mac_bytes` bytes (header and FCS included), in microseconds.
    ///
    /// OFDM: 20 + 4 * ceil((16 + 6 + 8 L) / N_DBPS), plus a 6 us signal extension at 2.4 GHz
    /// (ns-3 `ofdm-phy.cc`, wmediumd `pkt_duration()`). DSSS long preamble: 192 + 8 L.
    pub fn txtime_us(&self, mac_bytes: usize) -> u64 {
        let bits = 8 * mac_bytes as u64;
        match self.rate.ofdm_row() {
            None => 192 + bits,
            Some(&(_, n_dbps, _)) => {
                let symbols = (22 + bits).div_ceil(u64::from(n_dbps));
                let ext = if self.band == Band::Ghz2_4 { 6 } else { 0 };
                20 + 4 * symbols + ext
            }
        }
    }

    /// Airtime of one UDP datagram with `udp_payload` bytes (see [`UDP_OVERHEAD_BYTES`]).
    pub fn udp_airtime_us(&self, udp_payload: usize) -> u64 {
        self.txtime_us(udp_payload + UDP_OVERHEAD_BYTES)
    }

    /// Mean channel access overhead before a frame: DIFS plus the mean backoff CWmin/2 slots.
    pub fn mean_access_us(&self) -> f64 {
        self.difs_us() as f64 + f64::from(self.cw_min()) / 2.0 * self.slot_us() as f64
    }

    /// SNR in dB at which a 1000-byte frame at this rate has 10 % PER.
    pub fn snr10_db(&self) -> f64 {
        self.rate.ofdm_row().map_or(DSSS1_SNR10_DB, |r| r.2)
    }

    /// Probability that a frame of `mac_bytes` bytes received at `sinr_db` is lost.
    ///
    /// PER over 1000 bytes is a logistic waterfall in dB: 1 / (1 + 9 e^(1.5 (SINR - SNR10))),
    /// which is 10 % at the rate's SNR10. Longer or shorter frames scale as independent
    /// 1000-byte blocks: PER(L) = 1 - (1 - PER1000)^(L / 1000).
    pub fn per(&self, sinr_db: f64, mac_bytes: usize) -> f64 {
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

    fn phy(band: Band, rate: Rate) -> Phy {
        Phy { band, rate }
    }

    #[test]
    fn txtime_matches_reference_table() {
        let p6 = Phy::default();
        let p24 = phy(Band::Ghz5, Rate::OFDM24);
        let b1 = phy(Band::Ghz2_4, Rate::DSSS1);
        assert_eq!(p6.udp_airtime_us(1400), 1976);
        assert_eq!(p24.udp_airtime_us(1400), 512);
        assert_eq!(p6.udp_airtime_us(544), 836);
        assert_eq!(p24.udp_airtime_us(544), 224);
        assert_eq!(b1.udp_airtime_us(1400), 11904);
        assert_eq!(phy(Band::Ghz2_4, Rate::OFDM6).udp_airtime_us(1400), 1982);
    }

    #[test]
    fn interframe_spaces() {
        let p = Phy::default();
        assert_eq!(
            (p.slot_us(), p.sifs_us(), p.difs_us(), p.eifs_us()),
            (9, 16, 34, 94)
        );
        let g = phy(Band::Ghz2_4, Rate::from_mbps(54).unwrap());
        assert_eq!((g.difs_us(), g.eifs_us()), (28, 88));
        let b = phy(Band::Ghz2_4, Rate::DSSS1);
        assert_eq!((b.difs_us(), b.eifs_us(), b.cw_min()), (50, 364, 31));
        assert_eq!(p.mean_access_us(), 101.5);
    }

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
