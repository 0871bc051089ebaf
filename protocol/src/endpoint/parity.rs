//! How a parity count is configured: fixed, or adaptive up to a maximum.

use core::fmt;
use core::str::FromStr;

use super::EndpointConfig;

/// The most parity fragments a configuration may ask for per message.
pub const MAX_PARITY: u8 = 8;

/// The default bound on the adaptive parity count ([`EndpointConfig::adaptive_parity`]): two
/// parity datagrams keep 2 % i.i.d. loss plus bursts below 1 % of messages lost.
pub const DEFAULT_MAX_ADAPTIVE_PARITY: u8 = 2;

/// A parity setting as written in configuration files and on command lines: a fixed count
/// `0..=8`, or `adaptive`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ParitySetting {
    /// This many parity fragments per message.
    Fixed(u8),
    /// Chosen per message from the reception reports (docs/scheduling.md, "Adaptive parity").
    Adaptive,
}

impl ParitySetting {
    /// `config` with this setting, adaptive parity bounded by `max`.
    pub fn apply(self, config: &mut EndpointConfig, max: u8) {
        (config.parity_fragments, config.adaptive_parity) = match self {
            ParitySetting::Fixed(m) => (m, false),
            ParitySetting::Adaptive => (max, true),
        };
    }
}

impl fmt::Display for ParitySetting {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ParitySetting::Fixed(m) => write!(f, "{m}"),
            ParitySetting::Adaptive => f.write_str("adaptive"),
        }
    }
}

/// A parity setting that is neither a count `0..=8` nor `adaptive`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BadParity(pub String);

impl fmt::Display for BadParity {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "parity {:?}: expected a count 0..={MAX_PARITY} or \"adaptive\"",
            self.0
        )
    }
}

impl std::error::Error for BadParity {}

impl FromStr for ParitySetting {
    type Err = BadParity;
    fn from_str(s: &str) -> Result<Self, BadParity> {
        if s == "adaptive" {
            return Ok(ParitySetting::Adaptive);
        }
        s.parse::<u8>()
            .ok()
            .filter(|&m| m <= MAX_PARITY && !s.starts_with('+'))
            .map(ParitySetting::Fixed)
            .ok_or_else(|| BadParity(s.to_owned()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parity_settings_parse_and_print_back() {
        for s in ["0", "1", "8", "adaptive"] {
            let p: ParitySetting = s.parse().unwrap();
            assert_eq!(p.to_string(), s);
        }
        for s in ["9", "-1", "+1", "", "Adaptive", "1.5"] {
            let e = s.parse::<ParitySetting>().unwrap_err();
            assert_eq!(
                e.to_string(),
                format!("parity {s:?}: expected a count 0..=8 or \"adaptive\"")
            );
        }
        let mut c = EndpointConfig::default();
        ParitySetting::Adaptive.apply(&mut c, 3);
        assert_eq!((c.parity_fragments, c.adaptive_parity), (3, true));
        ParitySetting::Fixed(0).apply(&mut c, 3);
        assert_eq!((c.parity_fragments, c.adaptive_parity), (0, false));
    }
}
