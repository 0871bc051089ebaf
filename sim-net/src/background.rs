//! Background traffic: stations on the medium that are not covis robots (ROS 2's DDS, say),
//! offering Poisson arrivals of fixed-size frames on their own access category, and what
//! they measure (`covis-sim sweep --background`; `docs/simulator.md`, "Background traffic").
//!
//! # Model
//! - `load` is the offered load as a fraction of channel airtime at the run's PHY rate: the
//!   frames' TXTIME alone, without AIFS or backoff, so that load 1 is a channel that carries
//!   nothing else. The mean total arrival rate is `load / TXTIME(size)`; arrivals are one
//!   Poisson process over all background stations, each arrival at a station drawn uniformly
//!   (so each station is a Poisson process of `1 / stations` of the rate).
//! - The stations contend with `access` ([`Medium::set_access`]); the covis stations keep the
//!   medium's. Each stands where covis node `(2 k + 1) n / (2 stations)` starts (so spread
//!   over the team; in the clique layout every position is the same collision domain).
//! - A frame's first 16 bytes are its sequence number and the true time it was offered
//!   (little-endian u64s); the rest is zeros. Frames from and to background stations are
//!   never handed to an endpoint (DDS uses other UDP ports than covis).
//!
//! # Invariants
//! - Deterministic: one generator seeded from the run's seed, apart from the medium's and the
//!   endpoints' (so the covis side of a run draws the same numbers with or without it).
//! - Load 0 adds no station at all: [`Background::new`] returns `None`, and the run is the
//!   run without a background, byte for byte.

use std::fmt::{self, Write as _};
use std::str::FromStr;

use covis_protocol::airtime::MAX_MSDU_UDP_PAYLOAD;
use covis_protocol::Instant;
use serde::Serialize;

use crate::medium::{Delivery, Medium, StationId};
use crate::phy::{AccessCategory, ChannelAccess};
use crate::rng::{splitmix64, Rng};
use crate::swarm::Report;

/// Bytes of a frame's sequence number and offer time.
const STAMP_BYTES: usize = 16;
/// Most background stations one spec may ask for.
const MAX_STATIONS: usize = 64;

/// What `--background` asks for: `LOAD`, or `load:LOAD[,stations:S][,ac:AC][,size:BYTES]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BackgroundSpec {
    /// Offered load, all stations together, as a fraction of airtime at the PHY rate (0..=1).
    pub load: f64,
    /// Background stations (1..=64, default 1).
    pub stations: usize,
    /// Their channel access (default `be`: what DDS gets with no DSCP set).
    pub access: ChannelAccess,
    /// UDP payload of every frame, bytes (16..=2268, default 1000).
    pub size: usize,
}

impl Default for BackgroundSpec {
    fn default() -> Self {
        BackgroundSpec {
            load: 0.0,
            stations: 1,
            access: ChannelAccess::Edca(AccessCategory::BestEffort),
            size: 1000,
        }
    }
}

impl FromStr for BackgroundSpec {
    type Err = String;

    fn from_str(text: &str) -> Result<BackgroundSpec, String> {
        let mut spec = BackgroundSpec::default();
        let text = text.trim();
        if !text.contains(':') {
            spec.load = parse_load(text)?;
            return Ok(spec);
        }
        let mut seen: Vec<&str> = Vec::new();
        for part in text.split(',') {
            let (key, value) = part
                .split_once(':')
                .map(|(k, v)| (k.trim(), v.trim()))
                .ok_or_else(|| format!("`{part}`: want KEY:VALUE (load, stations, ac, size)"))?;
            if seen.contains(&key) {
                return Err(format!("`{key}` given twice"));
            }
            seen.push(key);
            match key {
                "load" => spec.load = parse_load(value)?,
                "stations" => spec.stations = parse_in("stations", value, 1, MAX_STATIONS)?,
                "size" => spec.size = parse_in("size", value, STAMP_BYTES, MAX_MSDU_UDP_PAYLOAD)?,
                "ac" => {
                    spec.access = ChannelAccess::from_name(value)
                        .ok_or_else(|| format!("ac `{value}`: want dcf, vo, vi, be or bk"))?;
                }
                _ => {
                    return Err(format!(
                        "unknown key `{key}`: want load, stations, ac or size"
                    ))
                }
            }
        }
        if !seen.contains(&"load") {
            return Err("no load: want load:L, a fraction of airtime 0 to 1".into());
        }
        Ok(spec)
    }
}

fn parse_load(text: &str) -> Result<f64, String> {
    text.parse::<f64>()
        .ok()
        .filter(|l| (0.0..=1.0).contains(l))
        .ok_or_else(|| format!("load `{text}`: want a fraction of airtime, 0 to 1"))
}

fn parse_in(key: &str, text: &str, lo: usize, hi: usize) -> Result<usize, String> {
    text.parse::<usize>()
        .ok()
        .filter(|v| (lo..=hi).contains(v))
        .ok_or_else(|| format!("{key} `{text}`: want a whole number, {lo} to {hi}"))
}

impl fmt::Display for BackgroundSpec {
    /// The canonical form, every key given: `load:0.2,stations:1,ac:be,size:1000`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "load:{},stations:{},ac:{},size:{}",
            self.load,
            self.stations,
            self.access.as_str(),
            self.size
        )
    }
}

/// What the background measured in a run's window (JSON fields `background` and `bg_*`;
/// `docs/simulator.md`, "Background traffic"). Without a background (or at load 0): no spec,
/// zeros, and no delays.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct BackgroundReport {
    /// The spec in canonical form.
    #[serde(rename = "background")]
    pub spec: Option<String>,
    /// Frames offered per second.
    #[serde(rename = "bg_offered_per_s")]
    pub offered_per_s: f64,
    /// Offered frames' airtime (TXTIME) per second of the window.
    #[serde(rename = "bg_offered_airtime")]
    pub offered_airtime: f64,
    /// Frames received intact by at least one station, per second.
    #[serde(rename = "bg_delivered_per_s")]
    pub delivered_per_s: f64,
    /// Delivered frames' airtime per second of the window.
    #[serde(rename = "bg_delivered_airtime")]
    pub delivered_airtime: f64,
    /// Mean access delay of the delivered frames (offered to the start of the frame), ms.
    #[serde(rename = "bg_delay_mean_ms")]
    pub delay_mean_ms: Option<f64>,
    /// 99th percentile of the same, ms.
    #[serde(rename = "bg_delay_p99_ms")]
    pub delay_p99_ms: Option<f64>,
    /// Frames dropped at the background stations' full queues, per second.
    #[serde(rename = "bg_queue_drops_per_s")]
    pub queue_drops_per_s: f64,
    /// Background frames that collided at one or more receivers, per second.
    #[serde(rename = "bg_collisions_per_s")]
    pub collisions_per_s: f64,
}

/// The background stations of one run, their arrivals and what they measured.
#[derive(Debug)]
pub struct Background {
    spec: BackgroundSpec,
    /// Station ids `first .. first + stations`.
    first: u32,
    rng: Rng,
    /// Next arrival, true time in microseconds (exact, and rounded up).
    next_exact: f64,
    next_us: u64,
    mean_gap_us: f64,
    airtime_us: u64,
    seq: u64,
    buf: Vec<u8>,
    /// Measuring runs over `[window.0, window.1)`.
    window: (u64, u64),
    /// Per station: one past the newest sequence number delivered (to count each frame once).
    delivered_upto: Vec<u64>,
    offered: u64,
    delays_us: Vec<u64>,
    /// Queue drops and collisions of the background stations when measuring started.
    at_warm: (u64, u64),
}

impl Background {
    /// Adds `spec`'s stations to `medium` (which holds the `team` covis stations first) and
    /// draws the first arrival; `None` at load 0. Measures over `window` (true time, us).
    pub fn new(
        spec: &BackgroundSpec,
        medium: &mut Medium,
        team: usize,
        seed: u64,
        window: (u64, u64),
    ) -> Option<Background> {
        if spec.load <= 0.0 {
            return None;
        }
        let first = medium.station_count() as u32;
        for k in 0..spec.stations {
            let beside = (2 * k + 1) * team / (2 * spec.stations);
            let position = medium
                .position(StationId(beside as u32))
                .unwrap_or_default();
            let id = medium.add_station(position);
            medium.set_access(id, spec.access);
        }
        let airtime_us = medium.config().phy.udp_airtime_us(spec.size);
        let mut bg = Background {
            spec: *spec,
            first,
            rng: Rng::new(splitmix64(seed ^ 0xB6_0D05)),
            next_exact: 0.0,
            next_us: 0,
            mean_gap_us: airtime_us as f64 / spec.load,
            airtime_us,
            seq: 0,
            buf: vec![0; spec.size],
            window,
            delivered_upto: vec![0; spec.stations],
            offered: 0,
            delays_us: Vec::new(),
            at_warm: (0, 0),
        };
        bg.draw_next();
        Some(bg)
    }

    fn draw_next(&mut self) {
        self.next_exact += self.rng.exponential(self.mean_gap_us);
        self.next_us = self.next_exact.ceil() as u64;
    }

    /// When the next frame arrives (true time, us).
    pub fn next_at(&self) -> u64 {
        self.next_us
    }

    /// Hands every frame that has arrived by `t` to its station's network stack.
    pub fn offer(&mut self, t: u64, medium: &mut Medium) {
        while self.next_us <= t {
            let at = self.next_us;
            let k = self.rng.below_u64(self.spec.stations as u64) as u32;
            self.buf[..8].copy_from_slice(&self.seq.to_le_bytes());
            self.buf[8..STAMP_BYTES].copy_from_slice(&at.to_le_bytes());
            self.seq += 1;
            medium.submit(
                Instant::from_micros(at),
                StationId(self.first + k),
                &self.buf,
            );
            if (self.window.0..self.window.1).contains(&at) {
                self.offered += 1;
            }
            self.draw_next();
        }
    }

    fn is_background(&self, station: StationId) -> bool {
        station.0 >= self.first
    }

    /// Takes a delivery from or to a background station (true) and accounts it; false for
    /// one between covis stations, which is the caller's.
    pub fn observe(&mut self, d: &Delivery) -> bool {
        if !self.is_background(d.from) {
            return self.is_background(d.to);
        }
        let k = (d.from.0 - self.first) as usize;
        let word = |r: std::ops::Range<usize>| {
            d.payload
                .get(r)
                .and_then(|b| b.try_into().ok())
                .map_or(0, u64::from_le_bytes)
        };
        let (seq, offered_at) = (word(0..8), word(8..STAMP_BYTES));
        let at = d.at.as_micros();
        if seq < self.delivered_upto[k] || !(self.window.0..self.window.1).contains(&at) {
            return true;
        }
        self.delivered_upto[k] = seq + 1;
        let start = at - self.airtime_us;
        self.delays_us.push(start.saturating_sub(offered_at));
        true
    }

    /// Queue drops and collisions of the background stations so far.
    fn counters(&self, medium: &Medium) -> (u64, u64) {
        (0..self.spec.stations as u32)
            .filter_map(|k| medium.station_stats(StationId(self.first + k)))
            .fold((0, 0), |(q, c), s| (q + s.queue_drops, c + s.collided))
    }

    /// Background frames that collided so far (to tell the covis stations' collisions apart).
    pub fn collided(&self, medium: &Medium) -> u64 {
        self.counters(medium).1
    }

    /// Measuring starts now: keeps the counters to subtract.
    pub fn mark_warm(&mut self, medium: &Medium) {
        self.at_warm = self.counters(medium);
    }

    /// Background frames that collided in the window so far.
    pub fn collided_in_window(&self, medium: &Medium) -> u64 {
        self.collided(medium) - self.at_warm.1
    }

    /// What the window measured.
    pub fn report(&self, medium: &Medium) -> BackgroundReport {
        let secs = (self.window.1 - self.window.0) as f64 / 1e6;
        let (queue_drops, collided) = self.counters(medium);
        let airtime = |frames: f64| frames * self.airtime_us as f64 / 1e6 / secs;
        let delivered = self.delays_us.len() as f64;
        let mut sorted = self.delays_us.clone();
        sorted.sort_unstable();
        let p99 = sorted.len().checked_sub(1).map(|last| {
            sorted[(sorted.len() * 99)
                .div_ceil(100)
                .saturating_sub(1)
                .min(last)]
        });
        BackgroundReport {
            spec: Some(self.spec.to_string()),
            offered_per_s: self.offered as f64 / secs,
            offered_airtime: airtime(self.offered as f64),
            delivered_per_s: delivered / secs,
            delivered_airtime: airtime(delivered),
            delay_mean_ms: (!sorted.is_empty())
                .then(|| sorted.iter().sum::<u64>() as f64 / delivered / 1e3),
            delay_p99_ms: p99.map(|d| d as f64 / 1e3),
            queue_drops_per_s: (queue_drops - self.at_warm.0) as f64 / secs,
            collisions_per_s: (collided - self.at_warm.1) as f64 / secs,
        }
    }
}

/// The background's figures, one row per run that had one (valid Markdown), for the sweep to
/// print under its table; empty when no run had a background.
pub fn table(reports: &[Report]) -> String {
    let rows: Vec<&Report> = reports
        .iter()
        .filter(|r| r.background.spec.is_some())
        .collect();
    if rows.is_empty() {
        return String::new();
    }
    let mut out = String::from(
        "| scheduler | N | seed | background | offered/s | offered airtime | delivered/s | delivered airtime | delay mean ms | delay p99 ms | qdrop/s | coll/s |\n\
         |---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    let ms = |d: Option<f64>| d.map_or("-".into(), |d| format!("{d:.2}"));
    for r in rows {
        let b = &r.background;
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {:.1} | {:.3} | {:.1} | {:.3} | {} | {} | {:.1} | {:.1} |",
            r.scheduler,
            r.n,
            r.seed,
            b.spec.as_deref().unwrap_or("-"),
            b.offered_per_s,
            b.offered_airtime,
            b.delivered_per_s,
            b.delivered_airtime,
            ms(b.delay_mean_ms),
            ms(b.delay_p99_ms),
            b.queue_drops_per_s,
            b.collisions_per_s,
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::channel::Position;
    use crate::medium::MediumConfig;
    use crate::phy::Phy;

    fn spec(text: &str) -> Result<BackgroundSpec, String> {
        text.parse()
    }

    #[test]
    fn specs_parse_and_print_in_canonical_form() {
        let short = spec("0.2").unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(
            short,
            BackgroundSpec {
                load: 0.2,
                ..BackgroundSpec::default()
            }
        );
        assert_eq!(short.to_string(), "load:0.2,stations:1,ac:be,size:1000");
        let full = spec("size:200, ac:vo,stations:3,load:0.05").unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(
            (full.load, full.stations, full.access.as_str(), full.size),
            (0.05, 3, "vo", 200)
        );
        assert_eq!(spec(&full.to_string()), Ok(full));
        assert_eq!(spec("load:0").map(|s| s.load), Ok(0.0));
    }

    #[test]
    fn bad_specs_say_what_is_wanted_in_one_line() {
        for (text, want) in [
            ("", "load ``: want a fraction of airtime, 0 to 1"),
            ("1.5", "load `1.5`: want a fraction of airtime, 0 to 1"),
            ("load:-0.1", "load `-0.1`: want a fraction of airtime"),
            ("load:NaN", "load `NaN`: want a fraction"),
            ("stations:2", "no load: want load:L"),
            (
                "load:0.1,stations:0",
                "stations `0`: want a whole number, 1 to 64",
            ),
            (
                "load:0.1,stations:65",
                "stations `65`: want a whole number, 1 to 64",
            ),
            (
                "load:0.1,size:15",
                "size `15`: want a whole number, 16 to 2268",
            ),
            (
                "load:0.1,size:2269",
                "size `2269`: want a whole number, 16 to 2268",
            ),
            (
                "load:0.1,ac:ac_vo",
                "ac `ac_vo`: want dcf, vo, vi, be or bk",
            ),
            (
                "load:0.1,rate:6",
                "unknown key `rate`: want load, stations, ac or size",
            ),
            ("load:0.1,load:0.2", "`load` given twice"),
            ("0.1,stations:2", "`0.1`: want KEY:VALUE"),
        ] {
            let e = spec(text).expect_err(text);
            assert!(e.starts_with(want) && !e.contains('\n'), "{text}: {e}");
        }
    }

    /// Runs `spec` alone on a medium with two silent stations for `secs`, as the swarm
    /// driver does, and returns its report.
    fn alone(spec: &BackgroundSpec, secs: u64, seed: u64) -> BackgroundReport {
        let mut m = Medium::new(MediumConfig::default(), seed);
        for _ in 0..2 {
            m.add_station(Position::default());
        }
        let end = secs * 1_000_000;
        let mut bg =
            Background::new(spec, &mut m, 2, seed, (0, end)).unwrap_or_else(|| panic!("load"));
        bg.mark_warm(&m);
        loop {
            let t = m.poll_timeout().map_or(u64::MAX, Instant::as_micros);
            let t = t.min(bg.next_at());
            if t >= end {
                break;
            }
            m.advance(Instant::from_micros(t));
            while let Some(d) = m.poll_delivery() {
                assert!(bg.observe(&d), "every frame here is the background's");
            }
            bg.offer(t, &mut m);
        }
        bg.report(&m)
    }

    #[test]
    fn the_offered_load_is_the_specs() {
        for (text, seed) in [("0.2", 1), ("load:0.4,stations:3,size:300,ac:bk", 2)] {
            let s = spec(text).unwrap_or_else(|e| panic!("{e}"));
            let r = alone(&s, 100, seed);
            let frames = s.load / (Phy::default().udp_airtime_us(s.size) as f64 / 1e6);
            assert!(
                (r.offered_airtime - s.load).abs() < 0.03 * s.load
                    && (r.offered_per_s - frames).abs() < 0.03 * frames,
                "{text}: {r:?}"
            );
            // Nothing else on the air: what does not collide (one station never collides
            // with itself) arrives, after little more than the host's jitter and its access.
            let lost = r.collisions_per_s;
            assert!(
                r.delivered_per_s + lost > 0.97 * r.offered_per_s,
                "{text}: {r:?}"
            );
            assert_eq!(lost == 0.0, s.stations == 1, "{text}: {r:?}");
            assert_eq!(r.queue_drops_per_s, 0.0);
            assert!(r.delay_mean_ms.is_some_and(|d| d > 0.1 && d < 5.0), "{r:?}");
            assert!(r.delay_p99_ms >= r.delay_mean_ms);
            assert_eq!(r.spec.as_deref(), Some(s.to_string().as_str()));
        }
        let one = spec("0.2").unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(alone(&one, 100, 1), alone(&one, 100, 1));
        assert_ne!(alone(&one, 100, 1), alone(&one, 100, 3));
    }

    #[test]
    fn load_zero_adds_no_station() {
        let mut m = Medium::new(MediumConfig::default(), 1);
        m.add_station(Position::default());
        let zero = BackgroundSpec::default();
        assert!(Background::new(&zero, &mut m, 1, 1, (0, 1)).is_none());
        assert_eq!(m.station_count(), 1);
        assert_eq!(table(&[]), "");
    }
}
