//! 802.11 timing: what one frame costs on the air (TXTIME, interframe spaces, backoff).
//!
//! The protocol needs this to size TDMA slots and to estimate channel load; the simulator
//! uses the same functions for its medium. Airtime is the standard TXTIME formula in exact
//! integer microseconds; the constants are IEEE 802.11-2020's (tabled in `docs/simulator.md`, "Airtime").
//! Invariant: every function here is total (no panics for any input).

use core::fmt;

/// MAC-layer bytes added to a UDP payload over IPv4: MAC header 24, LLC/SNAP 8, IPv4 20,
/// UDP 8, FCS 4.
pub const UDP_OVERHEAD_BYTES: usize = 64;

/// What IPv4 (20) and UDP (8) add to a UDP payload: an interface's MTU must hold the payload
/// plus this.
pub const IPV4_UDP_HEADER_BYTES: usize = 20 + 8;

/// Largest UDP payload one 802.11 frame carries: the 2304-byte MSDU limit less LLC/SNAP 8,
/// IPv4 20 and UDP 8. The simulated medium and the `covis-air` hub refuse larger ones.
/// (Not [`crate::endpoint::MAX_IPV4_UDP_PAYLOAD`], the largest any UDP datagram can carry.)
pub const MAX_MSDU_UDP_PAYLOAD: usize = 2304 - 8 - IPV4_UDP_HEADER_BYTES;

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
/// Only the standard rates can be built ([`Rate::from_mbps`], [`Rate::OFDM6`], ...).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rate(RateKind);

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum RateKind {
    /// Index into [`OFDM_RATES`].
    Ofdm(usize),
    Dsss1,
}

/// OFDM rates (Mbit/s) with their data bits per symbol (N_DBPS).
const OFDM_RATES: [(u8, u32); 8] = [
    (6, 24),
    (9, 36),
    (12, 48),
    (18, 72),
    (24, 96),
    (36, 144),
    (48, 192),
    (54, 216),
];

impl Rate {
    /// OFDM 6 Mbit/s, the lowest basic rate at 5 GHz (the default multicast rate).
    pub const OFDM6: Rate = Rate(RateKind::Ofdm(0));
    /// OFDM 24 Mbit/s.
    pub const OFDM24: Rate = Rate(RateKind::Ofdm(4));
    /// 802.11b DSSS 1 Mbit/s with the long preamble (2.4 GHz only).
    pub const DSSS1: Rate = Rate(RateKind::Dsss1);

    /// The rate for `mbps` Mbit/s, if it is a standard rate (1 means DSSS).
    pub fn from_mbps(mbps: u32) -> Option<Rate> {
        if mbps == 1 {
            return Some(Rate::DSSS1);
        }
        OFDM_RATES
            .iter()
            .position(|r| u32::from(r.0) == mbps)
            .map(|i| Rate(RateKind::Ofdm(i)))
    }

    /// Whether this is an OFDM rate (802.11a/g) rather than DSSS.
    pub fn is_ofdm(self) -> bool {
        matches!(self.0, RateKind::Ofdm(_))
    }

    /// The rate in Mbit/s.
    pub fn mbps(self) -> u32 {
        match self.0 {
            RateKind::Ofdm(i) => u32::from(OFDM_RATES[i].0),
            RateKind::Dsss1 => 1,
        }
    }

    /// Index of an OFDM rate among the eight standard ones (6 Mbit/s is 0), if OFDM.
    pub fn ofdm_index(self) -> Option<usize> {
        match self.0 {
            RateKind::Ofdm(i) => Some(i),
            RateKind::Dsss1 => None,
        }
    }

    fn n_dbps(self) -> Option<u32> {
        self.ofdm_index().map(|i| OFDM_RATES[i].1)
    }
}

/// Why text is not a [`Rate`]: it names no modelled rate. Its message lists the ones that
/// are, so every `--rate-mbps` option and the daemon's `protocol.phy_rate_mbps` say the same.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RateError(String);

/// The modelled rates, as [`RateError`] lists them.
pub const RATES_TEXT: &str =
    "1 (802.11b DSSS, 2.4 GHz only) and 6, 9, 12, 18, 24, 36, 48, 54 (802.11a/g OFDM)";

impl fmt::Display for RateError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let what = match self.0.as_str() {
            // 802.11b's other rates (DSSS 2, CCK 5.5 and 11) are real but not modelled.
            "2" | "5.5" | "11" => format!("802.11b's {} Mbit/s is not modelled", self.0),
            other => format!("{other} Mbit/s is not an 802.11a/b/g rate"),
        };
        write!(f, "{what}; the modelled rates are {RATES_TEXT}")
    }
}

impl std::error::Error for RateError {}

impl core::str::FromStr for Rate {
    type Err = RateError;

    /// A rate in Mbit/s as written on a command line (`6`, `54`, `1`).
    fn from_str(text: &str) -> Result<Rate, RateError> {
        let text = text.trim();
        text.parse()
            .ok()
            .and_then(Rate::from_mbps)
            .ok_or_else(|| RateError(text.to_owned()))
    }
}

impl Rate {
    /// [`Rate::from_mbps`], or the error that lists the modelled rates.
    pub fn from_mbps_checked(mbps: u32) -> Result<Rate, RateError> {
        Rate::from_mbps(mbps).ok_or_else(|| RateError(mbps.to_string()))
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

/// An 802.11e (EDCA) access category: which of a QoS station's four transmit queues a frame
/// waits in, each with its own AIFSN and contention window.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AccessCategory {
    /// AC_BK.
    Background,
    /// AC_BE.
    BestEffort,
    /// AC_VI.
    Video,
    /// AC_VO.
    Voice,
}

/// How a station contends for the channel: legacy DCF (DIFS, CWmin = aCWmin) or one EDCA
/// access category with the standard's default parameters for a QoS station outside an
/// infrastructure BSS (IEEE 802.11-2020, the `dot11EDCATable` defaults; tabled in
/// `docs/simulator.md`, "Channel access").
///
/// The default is [`ChannelAccess::Dcf`]: a Linux mac80211 radio in an IBSS sends covis's
/// group-addressed frames as non-QoS data on its best-effort queue, with the legacy
/// parameters IBSS installs on every queue, whatever `SO_PRIORITY` or TOS the socket sets
/// (`docs/simulator.md`, "Which access category the daemon's frames get").
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ChannelAccess {
    /// Legacy DCF: AIFSN 2 (AIFS = DIFS), CWmin = aCWmin, CWmax = aCWmax.
    #[default]
    Dcf,
    /// EDCA with the category's default parameters.
    Edca(AccessCategory),
}

impl ChannelAccess {
    /// Every option, in the order `covis-sim validate` shows them.
    pub const ALL: [ChannelAccess; 5] = [
        ChannelAccess::Dcf,
        ChannelAccess::Edca(AccessCategory::Voice),
        ChannelAccess::Edca(AccessCategory::Video),
        ChannelAccess::Edca(AccessCategory::BestEffort),
        ChannelAccess::Edca(AccessCategory::Background),
    ];

    /// The name on command lines and in reports: `dcf`, `vo`, `vi`, `be` or `bk`.
    pub fn as_str(self) -> &'static str {
        match self {
            ChannelAccess::Dcf => "dcf",
            ChannelAccess::Edca(AccessCategory::Voice) => "vo",
            ChannelAccess::Edca(AccessCategory::Video) => "vi",
            ChannelAccess::Edca(AccessCategory::BestEffort) => "be",
            ChannelAccess::Edca(AccessCategory::Background) => "bk",
        }
    }

    /// The option named `name` ([`ChannelAccess::as_str`]).
    pub fn from_name(name: &str) -> Option<ChannelAccess> {
        ChannelAccess::ALL.into_iter().find(|a| a.as_str() == name)
    }

    /// AIFSN: slots after SIFS before the backoff counts (DCF's DIFS is AIFSN 2).
    pub fn aifsn(self) -> u32 {
        match self {
            ChannelAccess::Dcf
            | ChannelAccess::Edca(AccessCategory::Voice | AccessCategory::Video) => 2,
            ChannelAccess::Edca(AccessCategory::BestEffort) => 3,
            ChannelAccess::Edca(AccessCategory::Background) => 7,
        }
    }

    /// CWmin given the PHY's aCWmin: VO (aCWmin + 1) / 4 - 1, VI (aCWmin + 1) / 2 - 1,
    /// otherwise aCWmin. (Every aCWmin is 2^k - 1, for which (aCWmin + 1) / 2^j - 1 is
    /// aCWmin >> j: computed so, it cannot overflow.)
    pub fn cw_min(self, a_cw_min: u32) -> u32 {
        match self {
            ChannelAccess::Edca(AccessCategory::Voice) => a_cw_min >> 2,
            ChannelAccess::Edca(AccessCategory::Video) => a_cw_min >> 1,
            _ => a_cw_min,
        }
    }

    /// CWmax given the PHY's aCWmin: VO (aCWmin + 1) / 2 - 1, VI aCWmin, otherwise aCWmax
    /// (1023). Broadcast frames are never retried, so the window never grows towards it.
    pub fn cw_max(self, a_cw_min: u32) -> u32 {
        match self {
            ChannelAccess::Edca(AccessCategory::Voice) => a_cw_min >> 1,
            ChannelAccess::Edca(AccessCategory::Video) => a_cw_min,
            _ => A_CW_MAX,
        }
    }
}

impl fmt::Display for ChannelAccess {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ChannelAccess::Dcf => f.write_str("DCF"),
            ChannelAccess::Edca(_) => write!(f, "EDCA AC_{}", self.as_str().to_uppercase()),
        }
    }
}

/// aCWmax of every 802.11a/b/g PHY.
const A_CW_MAX: u32 = 1023;

/// A band, a rate and the channel access: everything that sets what a frame costs on the air.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Phy {
    /// The band.
    pub band: Band,
    /// The (multicast) rate.
    pub rate: Rate,
    /// How the frames contend for the channel (default legacy DCF).
    pub access: ChannelAccess,
}

impl Default for Phy {
    fn default() -> Self {
        Phy::new(Band::Ghz5, Rate::OFDM6)
    }
}

impl Phy {
    /// `rate` in `band` with the default channel access (legacy DCF).
    pub const fn new(band: Band, rate: Rate) -> Phy {
        Phy {
            band,
            rate,
            access: ChannelAccess::Dcf,
        }
    }

    /// The backoff slot time: 9 us for OFDM (short slot), 20 us for DSSS.
    pub fn slot_us(&self) -> u64 {
        if self.rate.is_ofdm() {
            9
        } else {
            20
        }
    }

    /// SIFS: 16 us for 5 GHz OFDM, 10 us otherwise.
    pub fn sifs_us(&self) -> u64 {
        if self.rate.is_ofdm() && self.band == Band::Ghz5 {
            16
        } else {
            10
        }
    }

    /// DIFS = SIFS + 2 slots (the legacy IFS, whatever the channel access).
    pub fn difs_us(&self) -> u64 {
        self.sifs_us() + 2 * self.slot_us()
    }

    /// AIFS = SIFS + AIFSN slots of the channel access (DIFS under DCF).
    pub fn aifs_us(&self) -> u64 {
        self.sifs_us() + u64::from(self.access.aifsn()) * self.slot_us()
    }

    /// EIFS = SIFS + AIFS + the airtime of an ACK (14 bytes) at the lowest rate of the
    /// modulation family (under DCF, SIFS + DIFS + ACK).
    pub fn eifs_us(&self) -> u64 {
        let lowest = if self.rate.is_ofdm() {
            Rate::OFDM6
        } else {
            Rate::DSSS1
        };
        let ack = Phy::new(self.band, lowest).txtime_us(14);
        self.sifs_us() + self.aifs_us() + ack
    }

    /// The PHY's aCWmin: 15 for OFDM, 31 for DSSS.
    fn a_cw_min(&self) -> u32 {
        if self.rate.is_ofdm() {
            15
        } else {
            31
        }
    }

    /// CWmin of the channel access (DCF: 15 for OFDM, 31 for DSSS). Broadcast frames are
    /// never retried, so the contention window stays at CWmin.
    pub fn cw_min(&self) -> u32 {
        self.access.cw_min(self.a_cw_min())
    }

    /// CWmax of the channel access (reported; broadcast never reaches it).
    pub fn cw_max(&self) -> u32 {
        self.access.cw_max(self.a_cw_min())
    }

    /// TXTIME of a MAC frame (MPDU) of `mac_bytes` bytes, in microseconds.
    ///
    /// OFDM: 20 + 4 * ceil((16 + 6 + 8 L) / N_DBPS), plus a 6 us signal extension at 2.4 GHz
    /// (ns-3 `ofdm-phy.cc`, wmediumd `pkt_duration()`). DSSS long preamble: 192 + 8 L.
    pub fn txtime_us(&self, mac_bytes: usize) -> u64 {
        let bits = 8 * mac_bytes as u64;
        match self.rate.n_dbps() {
            None => 192 + bits,
            Some(n_dbps) => {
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

    /// Mean backoff: CWmin / 2 slots (the counter is uniform in 0..=CWmin).
    pub fn mean_backoff_us(&self) -> f64 {
        f64::from(self.cw_min()) / 2.0 * self.slot_us() as f64
    }

    /// Mean channel access overhead before a frame: AIFS plus the mean backoff.
    pub fn mean_access_us(&self) -> f64 {
        self.aifs_us() as f64 + self.mean_backoff_us()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn phy(band: Band, rate: Rate) -> Phy {
        Phy::new(band, rate)
    }

    #[test]
    fn rates_parse_and_the_error_lists_the_modelled_ones() {
        assert_eq!("6".parse::<Rate>(), Ok(Rate::OFDM6));
        assert_eq!(" 1".parse::<Rate>(), Ok(Rate::DSSS1));
        assert_eq!("54".parse::<Rate>().map(Rate::mbps), Ok(54));
        let e = "11".parse::<Rate>().unwrap_err().to_string();
        assert!(
            e.starts_with(
                "802.11b's 11 Mbit/s is not modelled; the modelled rates are 1 (802.11b DSSS"
            ),
            "{e}"
        );
        assert!("5.5"
            .parse::<Rate>()
            .unwrap_err()
            .to_string()
            .contains("802.11b's 5.5 Mbit/s"));
        let e = "7".parse::<Rate>().unwrap_err().to_string();
        assert!(
            e.starts_with("7 Mbit/s is not an 802.11a/b/g rate; the modelled rates are"),
            "{e}"
        );
        assert_eq!(Rate::from_mbps_checked(7).unwrap_err().to_string(), e);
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
    fn access_categories_have_the_standards_defaults() {
        // (access, AIFS us, CWmin, CWmax, mean access us) at 5 GHz OFDM.
        let table = [
            ("dcf", 34, 15, 1023, 101.5),
            ("vo", 34, 3, 7, 47.5),
            ("vi", 34, 7, 15, 65.5),
            ("be", 43, 15, 1023, 110.5),
            ("bk", 79, 15, 1023, 146.5),
        ];
        for (name, aifs, cw_min, cw_max, mean) in table {
            let access = ChannelAccess::from_name(name).unwrap_or_else(|| panic!("{name}"));
            assert_eq!(access.as_str(), name);
            let p = Phy {
                access,
                ..Phy::default()
            };
            assert_eq!(
                (p.aifs_us(), p.cw_min(), p.cw_max()),
                (aifs, cw_min, cw_max)
            );
            assert_eq!(p.mean_access_us(), mean, "{name}");
            assert_eq!(p.eifs_us(), 16 + aifs + 44, "{name}");
        }
        let b = Phy {
            access: ChannelAccess::Edca(AccessCategory::Voice),
            ..phy(Band::Ghz2_4, Rate::DSSS1)
        };
        assert_eq!((b.cw_min(), b.cw_max(), b.aifs_us()), (7, 15, 50));
        assert_eq!(ChannelAccess::from_name("ac_vo"), None);
        assert_eq!(ChannelAccess::default(), ChannelAccess::Dcf);
        assert_eq!(
            ChannelAccess::Edca(AccessCategory::Voice).to_string(),
            "EDCA AC_VO"
        );
    }
}
