//! Validation of the medium against the reference figures, with synthetic traffic (no
//! endpoints): airtime, the single-sender ceiling, saturated collision probability and
//! periodic 15 Hz multi-datagram traffic. `covis-sim validate` prints [`checks`]; the test
//! suite runs the same experiments, shorter, with margins.
//!
//! Invariant: every figure is measured by running the [`Medium`]; only the references are
//! constants (listed with their sources in `docs/simulator.md`, "Validation").

use covis_protocol::Instant;

use crate::host::HostConfig;
use crate::medium::{Medium, MediumConfig, StationId};
use crate::phy::{AccessCategory, Band, ChannelAccess, Phy, Rate};
use crate::rng::{splitmix64, Rng};
use crate::Position;

/// UDP payload of one of the five datagrams of a 6 KiB embedding: 6144 / 5 bytes of fp16
/// plus about 24 bytes of covis header, giving the reference's 8.9 ms of airtime at 6 Mbit/s.
pub const EMBEDDING_DATAGRAM_PAYLOAD: usize = 1253;

/// Datagrams per embedding in the periodic reference experiment.
pub const DATAGRAMS_PER_EMBEDDING: usize = 5;

/// Collision probability for saturated broadcast under standard (freeze-until-DIFS) DCF
/// semantics, N = 2, 5, 10, 20: the independent Monte Carlo row of the reference.
pub const SATURATED_REFERENCE: [(usize, f64); 4] =
    [(2, 0.114), (5, 0.389), (10, 0.659), (20, 0.871)];

/// Frame delivery of periodic 15 Hz, five-datagram traffic under plain CSMA (reference Monte
/// Carlo, 6 Mbit/s, one collision domain, random phases).
pub const PERIODIC_REFERENCE: [(usize, f64); 5] =
    [(4, 0.965), (6, 0.929), (8, 0.794), (10, 0.493), (15, 0.194)];

/// Complete embeddings per (embedding, receiver) in the same reference experiment ("about").
pub const COMPLETE_REFERENCE: [(usize, f64); 4] = [(4, 0.75), (6, 0.53), (8, 0.32), (10, 0.035)];

/// The standard's channel access parameters at 5 GHz OFDM (aSlotTime 9 us, SIFS 16 us,
/// aCWmin 15, aCWmax 1023): legacy DCF and the default EDCA parameter set of a QoS station
/// outside an infrastructure BSS (IEEE 802.11-2020, `dot11EDCATable` defaults), as
/// (access, AIFS us, CWmin, CWmax).
pub const ACCESS_REFERENCE: [(ChannelAccess, u64, u32, u32); 5] = [
    (ChannelAccess::Dcf, 34, 15, 1023),
    (ChannelAccess::Edca(AccessCategory::Voice), 34, 3, 7),
    (ChannelAccess::Edca(AccessCategory::Video), 34, 7, 15),
    (
        ChannelAccess::Edca(AccessCategory::BestEffort),
        43,
        15,
        1023,
    ),
    (
        ChannelAccess::Edca(AccessCategory::Background),
        79,
        15,
        1023,
    ),
];

/// Saturated broadcast collision probability with a fixed window CW (no retries, so it never
/// grows): each station sends in a slot with probability tau = 2 / (CW + 2) and a frame
/// collides when any of the other n - 1 sends in its slot, 1 - (1 - tau)^(n - 1) (Bianchi's
/// model with one backoff stage).
pub fn fixed_window_collision_probability(cw_min: u32, n: usize) -> f64 {
    let tau = 2.0 / (f64::from(cw_min) + 2.0);
    1.0 - (1.0 - tau).powi(n.saturating_sub(1) as i32)
}

/// How a check's figure is judged against its reference.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Tolerance {
    /// Must equal the reference.
    Exact,
    /// Within this fraction of the reference (0.02 = +-2 %).
    Relative(f64),
    /// Within this absolute distance of the reference.
    Absolute(f64),
    /// At least the reference.
    AtLeast,
    /// The mean of a random figure: at least the reference, or within the half-width of its
    /// 95 % confidence interval (this value) below it.
    AtLeastWithin95(f64),
    /// Reported for comparison only; never fails.
    Info,
}

/// One validation check: what the model measured and what it is held against.
#[derive(Clone, Debug, PartialEq)]
pub struct Check {
    /// What is checked.
    pub name: String,
    /// The model's figure.
    pub model: f64,
    /// The reference figure.
    pub reference: f64,
    /// How close it must be.
    pub tolerance: Tolerance,
}

impl Check {
    /// Whether the model's figure is within tolerance.
    pub fn passed(&self) -> bool {
        let (m, r) = (self.model, self.reference);
        match self.tolerance {
            Tolerance::Exact => m == r,
            Tolerance::Relative(f) => (m - r).abs() <= f * r.abs(),
            Tolerance::Absolute(a) => (m - r).abs() <= a,
            Tolerance::AtLeast => m >= r,
            Tolerance::AtLeastWithin95(ci) => m + ci >= r,
            Tolerance::Info => true,
        }
    }

    /// The tolerance in words, e.g. `+-2 %`.
    pub fn tolerance_text(&self) -> String {
        match self.tolerance {
            Tolerance::Exact => "exact".into(),
            Tolerance::Relative(f) => format!("+-{} %", f * 100.0),
            Tolerance::Absolute(a) => format!("+-{a}"),
            Tolerance::AtLeast => ">= ref".into(),
            Tolerance::AtLeastWithin95(ci) => format!(">= ref (95 % CI +-{ci:.3})"),
            Tolerance::Info => "info".into(),
        }
    }
}

/// Result of a saturated run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Saturated {
    /// Fraction of transmitted frames that collided.
    pub collision_probability: f64,
    /// Frames put on the air per second, all stations together.
    pub frames_per_s: f64,
}

/// `n` stations whose queues never run empty, sending `payload`-byte datagrams for
/// `duration_s` seconds of simulated time (`config` with its queue sized to never fill and no
/// host jitter).
pub fn saturated(
    config: MediumConfig,
    n: usize,
    payload: usize,
    duration_s: f64,
    seed: u64,
) -> Saturated {
    let phy = config.phy;
    let end = (duration_s * 1e6) as u64;
    // No station can send more often than once per DIFS + airtime.
    let most = (end / (phy.difs_us() + phy.udp_airtime_us(payload))) as usize + 2;
    let config = MediumConfig {
        queue_capacity: most,
        host: HostConfig::ideal(),
        ..config
    };
    let mut medium = Medium::new(config, seed);
    let frame = vec![0u8; payload];
    for i in 0..n {
        let id = medium.add_station(Position::new(i as f64, 0.0));
        for _ in 0..most {
            medium.submit(Instant::ZERO, id, &frame);
        }
    }
    medium.advance(Instant::from_micros(end));
    while medium.poll_delivery().is_some() {}
    let s = medium.stats();
    Saturated {
        collision_probability: s.collided as f64 / (s.transmissions.max(1)) as f64,
        frames_per_s: s.transmissions as f64 / duration_s,
    }
}

/// Result of a periodic-traffic run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Periodic {
    /// Frames received per frame offered and receiver, over the measured window.
    pub frame_delivery: f64,
    /// Embeddings offered in the window whose every datagram reached a receiver (by the end),
    /// per embedding and receiver.
    pub complete_embeddings: f64,
    /// Datagrams dropped at full queues, all stations together.
    pub queue_drops: u64,
}

/// `n` nodes each sending an embedding of [`DATAGRAMS_PER_EMBEDDING`] datagrams at `hz` on its
/// own drifting clock with a random phase; host jitter and drift from `config.host`. Frames
/// are counted over `[warmup_s, duration_s)`.
pub fn periodic(
    config: MediumConfig,
    n: usize,
    hz: f64,
    duration_s: f64,
    warmup_s: f64,
    seed: u64,
) -> Periodic {
    let mut medium = Medium::new(config, seed);
    let mut rng = Rng::new(splitmix64(seed ^ 0x5EED));
    let period = 1e6 / hz;
    let (warm, end) = ((warmup_s * 1e6) as u64, (duration_s * 1e6) as u64);
    struct Source {
        id: StationId,
        clock: crate::host::NodeClock,
        first_local: f64,
        k: u64,
        next: u64,
    }
    let mut sources: Vec<Source> = (0..n)
        .map(|i| {
            let id = medium.add_station(Position::new(i as f64, 0.0));
            let clock = config.host.draw_clock(&mut rng);
            let first_local = clock.local(Instant::ZERO).as_micros() as f64 + rng.f64() * period;
            let next = clock
                .to_true(Instant::from_micros(first_local as u64))
                .as_micros();
            Source {
                id,
                clock,
                first_local,
                k: 0,
                next,
            }
        })
        .collect();
    // Per (sender, message): when it was offered; per (receiver, sender, message): datagrams in.
    let msgs = (duration_s * hz) as usize + 2;
    let mut offered_at: Vec<Vec<u64>> = vec![Vec::with_capacity(msgs); n];
    let mut got = vec![0u8; n * n * msgs];
    let (mut frames_offered, mut frames_delivered) = (0u64, 0u64);
    let mut payload = vec![0u8; EMBEDDING_DATAGRAM_PAYLOAD];
    loop {
        let t_src = sources.iter().map(|s| s.next).min().unwrap_or(u64::MAX);
        let t_med = medium.poll_timeout().map_or(u64::MAX, Instant::as_micros);
        let t = t_src.min(t_med);
        if t >= end {
            break;
        }
        medium.advance(Instant::from_micros(t));
        while let Some(d) = medium.poll_delivery() {
            let from = d.from.0 as usize;
            let msg = u32::from_le_bytes([d.payload[0], d.payload[1], d.payload[2], d.payload[3]])
                as usize;
            if d.at.as_micros() >= warm {
                frames_delivered += 1;
            }
            if let Some(c) = got.get_mut((d.to.0 as usize * n + from) * msgs + msg) {
                *c += 1;
            }
        }
        for (i, s) in sources.iter_mut().enumerate() {
            if s.next != t {
                continue;
            }
            let msg = offered_at[i].len();
            offered_at[i].push(t);
            payload[..4].copy_from_slice(&(msg as u32).to_le_bytes());
            for _ in 0..DATAGRAMS_PER_EMBEDDING {
                medium.submit(Instant::from_micros(t), s.id, &payload);
            }
            if t >= warm {
                frames_offered += DATAGRAMS_PER_EMBEDDING as u64;
            }
            s.k += 1;
            let local = s.first_local + s.k as f64 * period;
            s.next = s
                .clock
                .to_true(Instant::from_micros(local as u64))
                .as_micros();
        }
    }
    let (emb_offered, emb_complete) = embeddings_tally(&offered_at, &got, msgs, warm);
    let receivers = (n.max(2) - 1) as f64;
    Periodic {
        frame_delivery: frames_delivered as f64 / (frames_offered as f64 * receivers).max(1.0),
        complete_embeddings: emb_complete as f64 / (emb_offered as f64).max(1.0),
        queue_drops: (0..n)
            .filter_map(|i| medium.station_stats(StationId(i as u32)))
            .map(|s| s.queue_drops)
            .sum(),
    }
}

/// Embeddings offered after the warm-up `warm` (us) to each other node, and those of them
/// complete there: `offered_at[sender][message]` is when it was offered,
/// `got[(receiver * n + sender) * msgs + message]` the datagrams that arrived of it.
fn embeddings_tally(offered_at: &[Vec<u64>], got: &[u8], msgs: usize, warm: u64) -> (u64, u64) {
    let n = offered_at.len();
    let (mut offered, mut complete) = (0u64, 0u64);
    for (from, times) in offered_at.iter().enumerate() {
        for (msg, _) in times.iter().enumerate().filter(|(_, &at)| at >= warm) {
            for to in (0..n).filter(|&to| to != from) {
                offered += 1;
                complete += u64::from(
                    usize::from(got[(to * n + from) * msgs + msg]) == DATAGRAMS_PER_EMBEDDING,
                );
            }
        }
    }
    (offered, complete)
}

/// Mean of [`periodic`] over `runs` seeds (`seed`, `seed + 1`, ...): each seed draws new
/// phases and clocks, which is what decides a single run (phases drift only 40 ppm apart).
/// Returns the mean and the half-width of its 95 % confidence interval, frame delivery and
/// complete embeddings.
pub fn periodic_mean(
    config: MediumConfig,
    n: usize,
    runs: u64,
    duration_s: f64,
    seed: u64,
) -> ([f64; 2], [f64; 2]) {
    let results: Vec<Periodic> = (0..runs)
        .map(|k| periodic(config, n, 15.0, duration_s + 1.0, 1.0, seed.wrapping_add(k)))
        .collect();
    let stat = |f: &dyn Fn(&Periodic) -> f64| {
        let k = results.len().max(1) as f64;
        let mean = results.iter().map(f).sum::<f64>() / k;
        let var = results.iter().map(|r| (f(r) - mean).powi(2)).sum::<f64>() / (k - 1.0).max(1.0);
        [mean, 1.96 * (var / k).sqrt()]
    };
    (
        stat(&|r| r.frame_delivery),
        stat(&|r| r.complete_embeddings),
    )
}

/// How long the validation experiments run: `covis-sim validate` uses [`Scale::full`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Scale {
    /// Simulated seconds per saturated run.
    pub saturated_s: f64,
    /// Simulated seconds per periodic run (after a 1 s warm-up).
    pub periodic_s: f64,
    /// Seeds per periodic configuration.
    pub periodic_runs: u64,
}

impl Scale {
    /// The figures reported by `covis-sim validate` and in `docs/simulator.md`.
    pub fn full() -> Scale {
        Scale {
            saturated_s: 60.0,
            periodic_s: 20.0,
            periodic_runs: 100,
        }
    }
}

/// Every validation check, run at `scale` with `seed`.
pub fn checks(scale: Scale, seed: u64) -> Vec<Check> {
    let ofdm6 = Phy::default();
    let ofdm24 = Phy::new(Band::Ghz5, Rate::OFDM24);
    let dsss = Phy::new(Band::Ghz2_4, Rate::DSSS1);
    let mut out = Vec::new();
    for (phy, reference) in [(ofdm6, 1976.0), (ofdm24, 512.0), (dsss, 11904.0)] {
        out.push(Check {
            name: format!("airtime, 1400 B UDP payload, {} (us)", phy.rate),
            model: phy.udp_airtime_us(1400) as f64,
            reference,
            tolerance: Tolerance::Exact,
        });
    }
    for (phy, reference) in [(ofdm6, 481.0), (ofdm24, 1630.0)] {
        out.push(Check {
            name: format!("single-sender ceiling, 1400 B, {} (frames/s)", phy.rate),
            model: saturated(
                MediumConfig {
                    phy,
                    ..MediumConfig::default()
                },
                1,
                1400,
                scale.saturated_s,
                seed,
            )
            .frames_per_s,
            reference,
            tolerance: Tolerance::Relative(0.02),
        });
    }
    access_checks(&mut out, scale, seed);
    // The reference Monte Carlo figures were computed without EIFS: compare like with like,
    // and report the default model (with EIFS) alongside.
    let reference_semantics = MediumConfig {
        eifs: false,
        ..MediumConfig::default()
    };
    for (n, reference) in SATURATED_REFERENCE {
        out.push(Check {
            name: format!("saturated collision probability, N = {n}, no EIFS"),
            model: saturated(reference_semantics, n, 1400, scale.saturated_s, seed)
                .collision_probability,
            reference,
            tolerance: Tolerance::Absolute(0.02),
        });
        out.push(Check {
            name: format!("saturated collision probability, N = {n}, with EIFS (default)"),
            model: saturated(MediumConfig::default(), n, 1400, scale.saturated_s, seed)
                .collision_probability,
            reference,
            tolerance: Tolerance::Info,
        });
    }
    let mean = |config, n| periodic_mean(config, n, scale.periodic_runs, scale.periodic_s, seed);
    for n in [2, 4, 6] {
        let ([delivery, ci], _) = mean(MediumConfig::default(), n);
        out.push(Check {
            name: format!("periodic 15 Hz x 5, frame delivery, N = {n} (default model)"),
            model: delivery,
            reference: 0.9,
            tolerance: Tolerance::AtLeastWithin95(ci),
        });
    }
    for (n, reference) in PERIODIC_REFERENCE {
        let ([delivery, _], [complete, _]) = mean(reference_semantics, n);
        out.push(Check {
            name: format!("periodic 15 Hz x 5, frame delivery, N = {n}, no EIFS"),
            model: delivery,
            reference,
            tolerance: Tolerance::Absolute(0.05),
        });
        if let Some(&(_, reference)) = COMPLETE_REFERENCE.iter().find(|r| r.0 == n) {
            out.push(Check {
                name: format!("periodic 15 Hz x 5, complete embeddings, N = {n}, no EIFS"),
                model: complete,
                reference,
                tolerance: Tolerance::Info,
            });
        }
    }
    out
}

/// The channel access options: their parameters against the standard's table, and, measured
/// on the medium, one saturated sender's frame rate against 1 / (airtime + AIFS + mean
/// backoff) and the saturated collision probability of 2 and 5 stations against the
/// fixed-window model (without EIFS, like the other collision references).
fn access_checks(out: &mut Vec<Check>, scale: Scale, seed: u64) {
    for (access, aifs, cw_min, cw_max) in ACCESS_REFERENCE {
        let phy = Phy {
            access,
            ..Phy::default()
        };
        for (what, model, reference) in [
            ("AIFS (us)", phy.aifs_us() as f64, aifs as f64),
            ("CWmin", f64::from(phy.cw_min()), f64::from(cw_min)),
            ("CWmax", f64::from(phy.cw_max()), f64::from(cw_max)),
        ] {
            out.push(Check {
                name: format!("{access}: {what}"),
                model,
                reference,
                tolerance: Tolerance::Exact,
            });
        }
        let config = MediumConfig {
            phy,
            eifs: false,
            ..MediumConfig::default()
        };
        let mean_access = aifs as f64 + f64::from(cw_min) / 2.0 * phy.slot_us() as f64;
        out.push(Check {
            name: format!("{access}: single-sender ceiling, 1400 B, OFDM 6 (frames/s)"),
            model: saturated(config, 1, 1400, scale.saturated_s, seed).frames_per_s,
            reference: 1e6 / (phy.udp_airtime_us(1400) as f64 + mean_access),
            tolerance: Tolerance::Relative(0.02),
        });
        // The model is exact for two stations; beyond, freezing couples the stations'
        // counters and it overestimates (by 0.005 to 0.036 for DCF's reference row), most
        // for small windows: N = 5 is shown for comparison.
        for (n, tolerance) in [(2, Tolerance::Absolute(0.03)), (5, Tolerance::Info)] {
            out.push(Check {
                name: format!("{access}: saturated collision probability, N = {n}, no EIFS"),
                model: saturated(config, n, 1400, scale.saturated_s, seed).collision_probability,
                reference: fixed_window_collision_probability(cw_min, n),
                tolerance,
            });
        }
    }
}

#[cfg(test)]
mod tests {
    //! Shorter runs of the validation experiments than `covis-sim validate`, with margins.
    use super::*;

    fn no_eifs() -> MediumConfig {
        MediumConfig {
            eifs: false,
            ..MediumConfig::default()
        }
    }

    #[test]
    fn single_sender_ceiling_within_2_percent() {
        let r = saturated(MediumConfig::default(), 1, 1400, 5.0, 1);
        assert!((r.frames_per_s / 481.0 - 1.0).abs() < 0.02, "{r:?}");
        assert_eq!(r.collision_probability, 0.0);
    }

    #[test]
    fn saturated_collisions_match_the_standard_semantics_reference() {
        for (n, reference) in SATURATED_REFERENCE.into_iter().take(3) {
            let p = saturated(no_eifs(), n, 1400, 5.0, 2).collision_probability;
            assert!((p - reference).abs() < 0.03, "N = {n}: {p} vs {reference}");
        }
        // EIFS after collisions favours the colliders' fresh backoffs: fewer collisions.
        let with = saturated(MediumConfig::default(), 10, 1400, 5.0, 2).collision_probability;
        assert!(with < 0.65, "{with}");
    }

    #[test]
    fn access_categories_match_the_standard_and_the_fixed_window_model() {
        let scale = Scale {
            saturated_s: 3.0,
            periodic_s: 0.0,
            periodic_runs: 0,
        };
        let mut out = Vec::new();
        access_checks(&mut out, scale, 3);
        assert_eq!(out.len(), 5 * 6);
        for c in &out {
            assert!(c.passed(), "{c:?}");
        }
        // Voice's window of 3 collides far more often than DCF's 15, at the same N.
        let vo = out
            .iter()
            .find(|c| c.name.starts_with("EDCA AC_VO: saturated") && c.name.contains("N = 5"));
        assert!(vo.is_some_and(|c| c.model > 0.75), "{vo:?}");
    }

    #[test]
    fn periodic_traffic_delivers_below_capacity_and_collapses_above() {
        let ([low, _], [complete, _]) = periodic_mean(MediumConfig::default(), 4, 10, 4.0, 1);
        assert!(low > 0.9 && complete > 0.6, "N = 4: {low} {complete}");
        let ([high, _], _) = periodic_mean(MediumConfig::default(), 10, 2, 4.0, 1);
        assert!(high < 0.6, "N = 10: {high}");
    }
}
