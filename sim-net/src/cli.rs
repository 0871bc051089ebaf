//! The little command-line parsing the `covis-sim` and `covis-air` binaries share: `--flag
//! value` pairs, and the medium options both accept.
//!
//! Invariant: every malformed argument is an `Err` with a message, never a panic.

use crate::channel::{LossConfig, Propagation};
use crate::medium::MediumConfig;
use crate::phy::{Band, ChannelAccess, Phy, Rate};

/// The value stored for a given `--switch`.
const SWITCH_ON: &str = "on";

/// `--flag value` pairs, consumed by the getters; [`Args::finish`] refuses leftovers.
#[derive(Debug)]
pub struct Args {
    pairs: Vec<(String, String)>,
}

impl Args {
    /// Parses `--flag value` pairs.
    pub fn parse(args: &[String]) -> Result<Args, String> {
        Args::parse_with_switches(args, &[])
    }

    /// Parses `--flag value` pairs and the value-less `--switch`es named in `switches`
    /// (read back with [`Args::switch`]).
    pub fn parse_with_switches(args: &[String], switches: &[&str]) -> Result<Args, String> {
        let mut pairs = Vec::new();
        let mut it = args.iter();
        while let Some(flag) = it.next() {
            let Some(name) = flag.strip_prefix("--") else {
                return Err(format!("unexpected argument `{flag}`"));
            };
            let value = if switches.contains(&name) {
                SWITCH_ON.to_string()
            } else {
                it.next()
                    .ok_or_else(|| format!("--{name} needs a value"))?
                    .clone()
            };
            pairs.push((name.to_string(), value));
        }
        Ok(Args { pairs })
    }

    /// Whether the value-less `--name` was given.
    pub fn switch(&mut self, name: &str) -> bool {
        self.take(name).is_some()
    }

    /// The value of `--name`, if given (the last one wins).
    pub fn take(&mut self, name: &str) -> Option<String> {
        let mut found = None;
        self.pairs.retain(|(n, v)| {
            if n == name {
                found = Some(v.clone());
                false
            } else {
                true
            }
        });
        found
    }

    /// The value of `--name` parsed, or `default`.
    pub fn get<T>(&mut self, name: &str, default: T) -> Result<T, String>
    where
        T: std::str::FromStr,
        T::Err: std::fmt::Display,
    {
        match self.take(name) {
            None => Ok(default),
            Some(v) => v
                .parse()
                .map_err(|e| format!("--{name}: cannot parse `{v}`: {e}")),
        }
    }

    /// A comma-separated list for `--name`, or `default`.
    pub fn list<T>(&mut self, name: &str, default: Vec<T>) -> Result<Vec<T>, String>
    where
        T: std::str::FromStr,
        T::Err: std::fmt::Display,
    {
        match self.take(name) {
            None => Ok(default),
            Some(v) => v
                .split(',')
                .map(|x| {
                    x.trim()
                        .parse()
                        .map_err(|e| format!("--{name}: cannot parse `{x}`: {e}"))
                })
                .collect(),
        }
    }

    /// Err if any flag was not consumed.
    pub fn finish(self) -> Result<(), String> {
        match self.pairs.first() {
            None => Ok(()),
            Some((n, _)) => Err(format!("unknown flag --{n}")),
        }
    }

    /// The medium options: `--rate-mbps` (1, 6, 9, ... 54; default 6), `--band` (5 or 2.4;
    /// default 5), `--access` (`dcf`, the default, or an EDCA category `vo`, `vi`, `be`,
    /// `bk`), `--propagation` (`uniform`, one collision domain, or `indoor`,
    /// log-distance), `--queue` (datagrams), `--loss` (i.i.d. probability) and
    /// `--burst-loss P:BURST` (Gilbert-Elliott mean loss and mean burst in frames).
    pub fn medium(&mut self, mut config: MediumConfig) -> Result<MediumConfig, String> {
        let mbps: u32 = self.get("rate-mbps", config.phy.rate.mbps())?;
        let rate = Rate::from_mbps(mbps)
            .ok_or_else(|| format!("--rate-mbps {mbps}: not an 802.11a/b/g rate"))?;
        let band = match self.take("band").as_deref() {
            None | Some("5") => Band::Ghz5,
            Some("2.4") => Band::Ghz2_4,
            Some(b) => return Err(format!("--band {b}: want 5 or 2.4")),
        };
        let band = if rate.is_ofdm() { band } else { Band::Ghz2_4 };
        let access = match self.take("access") {
            None => config.phy.access,
            Some(a) => ChannelAccess::from_name(&a)
                .ok_or_else(|| format!("--access {a}: want dcf, vo, vi, be or bk"))?,
        };
        config.phy = Phy { band, rate, access };
        config.propagation = match self.take("propagation").as_deref() {
            None => config.propagation,
            Some("uniform") => Propagation::default(),
            Some("indoor") => Propagation::indoor_5ghz(),
            Some(p) => return Err(format!("--propagation {p}: want uniform or indoor")),
        };
        config.queue_capacity = self.get("queue", config.queue_capacity)?;
        let iid: f64 = self.get("loss", 0.0)?;
        let bursts = match self.take("burst-loss") {
            None => None,
            Some(v) => {
                let (p, b) = v.split_once(':').ok_or("--burst-loss wants MEAN:BURST")?;
                let p: f64 = p.parse().map_err(|_| "--burst-loss: bad mean")?;
                let b: f64 = b.parse().map_err(|_| "--burst-loss: bad burst")?;
                Some(crate::channel::GilbertElliott::from_mean(p, b))
            }
        };
        if !(0.0..=1.0).contains(&iid) {
            return Err("--loss wants a probability".into());
        }
        config.loss = LossConfig { iid, bursts };
        Ok(config)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(s: &str) -> Vec<String> {
        s.split_whitespace().map(String::from).collect()
    }

    #[test]
    fn flags_and_medium_options() {
        let mut a = Args::parse(&args(
            "--rate-mbps 24 --nodes 2,4,8 --band 2.4 --loss 0.02 --burst-loss 0.02:3",
        ))
        .unwrap_or_else(|e| panic!("{e}"));
        let m = a
            .medium(MediumConfig::default())
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!((m.phy.rate.mbps(), m.phy.band), (24, Band::Ghz2_4));
        assert!(m.loss.bursts.is_some() && m.loss.iid == 0.02);
        assert_eq!(m.phy.access, ChannelAccess::Dcf);
        let mut vo = Args::parse(&args("--access vo")).unwrap_or_else(|e| panic!("{e}"));
        let m = vo
            .medium(MediumConfig::default())
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(m.phy.access.as_str(), "vo");
        let mut bad = Args::parse(&args("--access ac_vo")).unwrap_or_else(|e| panic!("{e}"));
        assert!(bad.medium(MediumConfig::default()).is_err());
        assert_eq!(a.list("nodes", vec![1usize]), Ok(vec![2, 4, 8]));
        assert!(a.finish().is_ok());
        assert!(Args::parse(&args("--x")).is_err());
        assert!(Args::parse(&args("x")).is_err());
        let mut bad = Args::parse(&args("--rate-mbps 5")).unwrap_or_else(|e| panic!("{e}"));
        assert!(bad.medium(MediumConfig::default()).is_err());
        let left = Args::parse(&args("--what 1")).unwrap_or_else(|e| panic!("{e}"));
        assert!(left.finish().is_err());
    }
}
