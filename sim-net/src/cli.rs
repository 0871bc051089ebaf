//! The medium options on the command lines of `covis-sim sweep`, `covis-air` and (its loss
//! options, passed on to covis-air) `covis-swarm`, as clap arguments to flatten into each:
//! one definition, one parser, one set of messages.
//!
//! Invariant: every malformed value is a clap usage error naming the option, never a panic.

use std::fmt;
use std::str::FromStr;

use clap::{Args, ValueEnum};

use crate::channel::{GilbertElliott, LossConfig, Propagation};
use crate::medium::MediumConfig;
use crate::phy::{Band, ChannelAccess, Phy, Rate};

/// The medium options: `--rate-mbps`, `--band`, `--access`, `--propagation`, `--queue`,
/// `--interference`, and the loss options ([`LossArgs`]). An option left out keeps the base
/// configuration's value, except the band (5 GHz unless given; 2.4 GHz for DSSS) and the
/// loss (none unless given).
#[derive(Clone, Debug, Default, PartialEq, Args)]
pub struct MediumArgs {
    /// 802.11 multicast rate, Mbit/s: 1 (802.11b DSSS, at 2.4 GHz) or 6, 9, 12, 18, 24, 36,
    /// 48, 54 (OFDM) [default: 6]
    #[arg(long, value_name = "MBPS")]
    pub rate_mbps: Option<Rate>,
    /// Band, GHz: 5 or 2.4 (1 Mbit/s DSSS always runs at 2.4) [default: 5]
    #[arg(long, value_name = "GHZ", value_parser = parse_band)]
    pub band: Option<Band>,
    /// Channel access: legacy DCF, or an EDCA access category (vo, vi, be, bk) [default: dcf]
    #[arg(long, value_name = "ACCESS", value_parser = parse_access)]
    pub access: Option<ChannelAccess>,
    /// Propagation: one collision domain, or log-distance indoor [default: uniform]
    #[arg(long, value_enum, value_name = "MODEL")]
    pub propagation: Option<PropagationArg>,
    /// Transmit queue per node, datagrams
    #[arg(long, value_name = "N")]
    pub queue: Option<usize>,
    /// Which frames interfere at a receiver: all (the model), or only those it could detect
    /// (a diagnostic: what frames too weak to detect cost) [default: all]
    #[arg(long, value_enum, value_name = "FRAMES")]
    pub interference: Option<InterferenceArg>,
    /// Random loss.
    #[command(flatten)]
    pub loss: LossArgs,
}

/// `--interference`'s values.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum InterferenceArg {
    /// Every frame on the air adds its power at every receiver.
    All,
    /// Only frames at or above the receiver's preamble-detection power add theirs.
    Detected,
}

/// `--propagation`'s values.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum PropagationArg {
    /// One collision domain: everyone hears everyone.
    Uniform,
    /// Log-distance path loss indoors at 5 GHz.
    Indoor,
}

impl MediumArgs {
    /// `base` with the options given.
    pub fn config(&self, mut base: MediumConfig) -> MediumConfig {
        let rate = self.rate_mbps.unwrap_or(base.phy.rate);
        let band = if rate.is_ofdm() {
            self.band.unwrap_or(Band::Ghz5)
        } else {
            Band::Ghz2_4
        };
        base.phy = Phy {
            band,
            rate,
            access: self.access.unwrap_or(base.phy.access),
        };
        base.propagation = match self.propagation {
            None => base.propagation,
            Some(PropagationArg::Uniform) => Propagation::default(),
            Some(PropagationArg::Indoor) => Propagation::indoor_5ghz(),
        };
        base.queue_capacity = self.queue.unwrap_or(base.queue_capacity);
        base.receiver.interference_floor_dbm = match self.interference {
            None => base.receiver.interference_floor_dbm,
            Some(InterferenceArg::All) => f64::NEG_INFINITY,
            Some(InterferenceArg::Detected) => base.receiver.detect_dbm,
        };
        base.loss = self.loss.config();
        base
    }
}

/// The random loss options: `--loss P` (independent per frame and receiver) and
/// `--burst-loss P:BURST` (Gilbert-Elliott: mean loss P, mean burst BURST frames).
#[derive(Clone, Debug, Default, PartialEq, Args)]
pub struct LossArgs {
    /// Independent frame loss probability, per frame and receiver (0..=1) [default: 0]
    #[arg(long, value_name = "P", value_parser = parse_probability)]
    pub loss: Option<f64>,
    /// Bursty loss (Gilbert-Elliott): mean loss probability P and mean burst length, frames
    #[arg(long, value_name = "P:BURST")]
    pub burst_loss: Option<BurstLoss>,
}

impl LossArgs {
    /// The loss model these options describe.
    pub fn config(&self) -> LossConfig {
        LossConfig {
            iid: self.loss.unwrap_or(0.0),
            bursts: self
                .burst_loss
                .map(|b| GilbertElliott::from_mean(b.mean, b.burst)),
        }
    }

    /// The same options as arguments, for passing them on to `covis-air`.
    pub fn to_args(&self) -> Vec<String> {
        let mut args = Vec::new();
        if let Some(p) = self.loss {
            args.extend(["--loss".to_owned(), p.to_string()]);
        }
        if let Some(b) = self.burst_loss {
            args.extend(["--burst-loss".to_owned(), b.to_string()]);
        }
        args
    }
}

/// `--burst-loss P:BURST`: mean loss probability and mean burst length in frames.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BurstLoss {
    /// Mean loss probability, 0..1.
    pub mean: f64,
    /// Mean burst length, frames (at least 1).
    pub burst: f64,
}

impl FromStr for BurstLoss {
    type Err = String;

    fn from_str(text: &str) -> Result<BurstLoss, String> {
        let bad =
            || "want P:BURST, a probability below 1 and a burst of 1 frame or more".to_owned();
        let (p, b) = text.split_once(':').ok_or_else(bad)?;
        let mean: f64 = p.trim().parse().map_err(|_| bad())?;
        let burst: f64 = b.trim().parse().map_err(|_| bad())?;
        if !((0.0..1.0).contains(&mean) && burst.is_finite() && burst >= 1.0) {
            return Err(bad());
        }
        Ok(BurstLoss { mean, burst })
    }
}

impl fmt::Display for BurstLoss {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}", self.mean, self.burst)
    }
}

/// A probability, 0..=1.
pub fn parse_probability(text: &str) -> Result<f64, String> {
    text.trim()
        .parse::<f64>()
        .ok()
        .filter(|p| (0.0..=1.0).contains(p))
        .ok_or_else(|| "want a probability, 0 to 1".to_owned())
}

fn parse_band(text: &str) -> Result<Band, String> {
    match text.trim() {
        "5" => Ok(Band::Ghz5),
        "2.4" => Ok(Band::Ghz2_4),
        _ => Err("want 5 or 2.4".into()),
    }
}

fn parse_access(text: &str) -> Result<ChannelAccess, String> {
    ChannelAccess::from_name(text.trim()).ok_or_else(|| "want dcf, vo, vi, be or bk".into())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Debug, Parser)]
    struct Demo {
        #[command(flatten)]
        medium: MediumArgs,
    }

    fn parse(s: &str) -> Result<MediumArgs, String> {
        Demo::try_parse_from(std::iter::once("demo").chain(s.split_whitespace()))
            .map(|d| d.medium)
            .map_err(|e| e.to_string())
    }

    #[test]
    fn medium_options() {
        let a = parse("--rate-mbps 24 --band 2.4 --loss 0.02 --burst-loss 0.02:3").unwrap();
        let m = a.config(MediumConfig::default());
        assert_eq!((m.phy.rate.mbps(), m.phy.band), (24, Band::Ghz2_4));
        assert!(m.loss.bursts.is_some() && m.loss.iid == 0.02);
        assert_eq!(m.phy.access, ChannelAccess::Dcf);
        assert_eq!(
            a.loss.to_args(),
            ["--loss", "0.02", "--burst-loss", "0.02:3"]
        );
        let m = parse("--access vo")
            .unwrap()
            .config(MediumConfig::default());
        assert_eq!(m.phy.access.as_str(), "vo");
        let m = parse("--rate-mbps 1")
            .unwrap()
            .config(MediumConfig::default());
        assert_eq!((m.phy.rate, m.phy.band), (Rate::DSSS1, Band::Ghz2_4));
        assert_eq!(
            parse("").unwrap().config(MediumConfig::default()),
            MediumConfig::default()
        );
        let m = parse("--propagation indoor --queue 3").unwrap();
        let m = m.config(MediumConfig::default());
        assert_eq!(
            (m.propagation, m.queue_capacity),
            (Propagation::indoor_5ghz(), 3)
        );
        let m = parse("--interference detected").unwrap();
        let m = m.config(MediumConfig::default());
        assert_eq!(m.receiver.interference_floor_dbm, m.receiver.detect_dbm);
    }

    #[test]
    fn bad_medium_options_name_the_option_and_what_is_wanted() {
        for (args, want) in [
            ("--access ac_vo", "'--access <ACCESS>': want dcf, vo"),
            ("--rate-mbps 5", "5 Mbit/s is not an 802.11a/b/g rate"),
            ("--rate-mbps 11", "802.11b's 11 Mbit/s is not modelled"),
            ("--band 6", "'--band <GHZ>': want 5 or 2.4"),
            ("--loss 2", "'--loss <P>': want a probability"),
            ("--burst-loss 0.1", "'--burst-loss <P:BURST>': want P:BURST"),
            ("--burst-loss 1:3", "want P:BURST"),
            ("--burst-loss 0.1:0", "want P:BURST"),
            ("--propagation far", "'--propagation <MODEL>'"),
        ] {
            let e = parse(args).unwrap_err();
            assert!(e.contains(want), "{args}: {e}");
        }
    }
}
