//! The oracle's schedule played through the medium (`docs/simulator.md`, "The oracle,
//! played"): what the best schedule a scheduler with full knowledge could choose delivers
//! once the radio's own effects count, which the analytic oracle leaves out.
//!
//! The analytic oracle ([`crate::oracle::oracle`]) assumes that no receiver ever hears two
//! senders at once and that every datagram is lost only to noise. Here the same colouring
//! runs on a medium of its own, built like the run's (same positions, propagation,
//! receiver, loss and channel access; no background stations, every node present
//! throughout): every node hands its embedding's datagrams (the run's sizes) to its station
//! at the start of its colour's slot, once a cycle, with perfect clocks and no host jitter,
//! and the medium decides what arrives: interference from nodes too far to decode, carrier
//! sense and backoff that stretch a slot into the next, half duplex, random loss. A slot is
//! the minimal one, T_emb, unless the camera rate caps the cycle: then the K slots share
//! the camera period evenly. The schedule is the oracle's exactly: no guard, no schedule
//! block, no time sync; so the played figures bound what a distributed scheduler's slots
//! could reach on that medium from above only as far as the oracle's own choices (the
//! colouring, slots of mean length) are good ones.
//!
//! # Invariants
//! - Deterministic: one seed, one result.
//! - Counted like the scheme's `local_goodput_per_s`: a complete embedding (at least
//!   `needed` of its datagrams) at a receiver in range of its sender, completed inside the
//!   window; each (sender, receiver, cycle) counts once.
//! - Standing layouts only: the topology and the colouring are those of the positions given.

use covis_protocol::Instant;

use crate::channel::Position;
use crate::host::HostConfig;
use crate::medium::{Medium, MediumConfig, StationId};
use crate::oracle::Topology;
use crate::spatial::LinkModel;

/// Bytes at the start of every played datagram: its cycle (u64, little-endian). The
/// sender is the delivering station.
const TAG_LEN: usize = 8;

/// What the oracle's schedule delivered through the medium over the window.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlayedOracle {
    /// Complete embeddings per second at in-range receivers, summed over ordered pairs.
    pub goodput_per_s: f64,
    /// Mean age of information over ordered in-range pairs and the window, ms: from the
    /// slot's start plus the mean wait from a capture to it (half a camera period), as the
    /// analytic oracle counts it.
    pub aoi_mean_ms: f64,
    /// Frames that collided at one or more receivers, per second of the window.
    pub collisions_per_s: f64,
    /// Ordered in-range pairs that got no complete embedding in the window (each ages
    /// from the run's start, so the mean age grows with the run's length).
    pub pairs_without_embedding: usize,
}

/// Per ordered pair: the cycle whose datagrams are being counted, how many arrived, the
/// slot start of the newest complete embedding, whether one completed in the window, and
/// the age integral so far.
#[derive(Clone, Copy, Default)]
struct PairState {
    cycle: Option<u64>,
    arrived: usize,
    held_slot_us: Option<u64>,
    completed_in_window: bool,
    accounted_us: u64,
    age_us_s: f64,
}

impl PairState {
    /// Adds the age ramp from the last accounted time to `t` (within `window`), holding the
    /// newest complete embedding's slot start. Before the first, the pair's age counts from
    /// the run's start.
    fn account(&mut self, t: u64, window: (u64, u64)) {
        let (from, to) = (self.accounted_us.max(window.0), t.min(window.1));
        if to > from {
            let held = self.held_slot_us.unwrap_or(0) as f64;
            let mean_age = (from as f64 + to as f64) / 2.0 - held;
            self.age_us_s += mean_age * (to - from) as f64 / 1e6;
        }
        self.accounted_us = self.accounted_us.max(t);
    }
}

/// Plays the oracle's colouring of the topology at `positions` through a medium built from
/// `medium` (host jitter and drift off) for `window.1` microseconds and measures it over
/// `window`. `sizes` are the UDP payloads of one embedding (one shorter than the 8-byte
/// tag each datagram starts with is played 8 bytes long).
pub fn play_oracle(
    medium: MediumConfig,
    positions: &[Position],
    model: &LinkModel,
    sizes: &[usize],
    window: (u64, u64),
    seed: u64,
) -> PlayedOracle {
    let mut play = Play::new(medium, positions, model, window, seed);
    let n = play.colours.len();
    // Senders in order of their slot, so that submissions come in time order.
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by_key(|&i| play.colours[i]);
    let mut buf = vec![0u8; sizes.iter().copied().max().unwrap_or(0).max(TAG_LEN)];
    for cycle in 0.. {
        if play.slot_start(cycle, 0) >= window.1 {
            break;
        }
        for &i in &order {
            let start = play.slot_start(cycle, play.colours[i]);
            if start >= window.1 {
                break;
            }
            play.advance(start);
            for &size in sizes {
                let datagram = &mut buf[..size.max(TAG_LEN)];
                datagram[..TAG_LEN].copy_from_slice(&cycle.to_le_bytes());
                play.medium
                    .submit(Instant::from_micros(start), StationId(i as u32), datagram);
            }
        }
    }
    play.advance(window.1);
    play.figures()
}

/// One played run in progress.
struct Play {
    medium: Medium,
    topology: Topology,
    colours: Vec<u16>,
    /// Slot (T_emb, or the camera period / K where the camera caps the cycle) and cycle,
    /// microseconds.
    slot_us: f64,
    cycle_us: f64,
    needed: usize,
    camera_hz: f64,
    window: (u64, u64),
    /// Per ordered pair (sender i, receiver j at i * n + j).
    pairs: Vec<PairState>,
    collided_at_warm: Option<u64>,
    completed: u64,
}

impl Play {
    fn new(
        medium: MediumConfig,
        positions: &[Position],
        model: &LinkModel,
        window: (u64, u64),
        seed: u64,
    ) -> Play {
        let mut medium = Medium::new(
            MediumConfig {
                host: HostConfig::ideal(),
                ..medium
            },
            seed,
        );
        for &p in positions {
            medium.add_station(p);
        }
        let topology = model.topology(&medium);
        let colours = topology.distance2_colouring();
        let slots = colours
            .iter()
            .map(|&c| f64::from(c) + 1.0)
            .fold(0.0, f64::max);
        // The oracle's cycle; where the camera caps it, its slots spread over the camera
        // period rather than crowd its start (a frame's backoff, longer than the mean half
        // the time, would run into the next slot for nothing).
        let cycle_us = (slots * model.t_emb_s * 1e6).max(1e6 / model.camera_hz);
        let n = colours.len();
        Play {
            medium,
            topology,
            colours,
            slot_us: if slots > 0.0 { cycle_us / slots } else { 0.0 },
            cycle_us,
            needed: model.needed,
            camera_hz: model.camera_hz,
            window,
            pairs: vec![PairState::default(); n * n],
            collided_at_warm: None,
            completed: 0,
        }
    }

    /// When the slot of `colour` in `cycle` starts, microseconds.
    fn slot_start(&self, cycle: u64, colour: u16) -> u64 {
        (cycle as f64 * self.cycle_us + f64::from(colour) * self.slot_us) as u64
    }

    /// Runs the medium up to `t` and counts what it delivered.
    fn advance(&mut self, t: u64) {
        if self.collided_at_warm.is_none() && t >= self.window.0 {
            self.medium.advance(Instant::from_micros(self.window.0));
            self.drain();
            self.collided_at_warm = Some(self.medium.stats().collided);
        }
        self.medium.advance(Instant::from_micros(t));
        self.drain();
    }

    /// Counts the deliveries waiting: an embedding completes at a receiver in range when
    /// its `needed`-th datagram arrives.
    fn drain(&mut self) {
        let n = self.colours.len();
        while let Some(d) = self.medium.poll_delivery() {
            let (i, j) = (d.from.0 as usize, d.to.0 as usize);
            // Every played datagram is at least TAG_LEN long (play_oracle).
            let tag = d.payload.get(..TAG_LEN).and_then(|b| b.try_into().ok());
            let cycle = u64::from_le_bytes(tag.unwrap_or_default());
            if !self.topology.linked(i, j) {
                continue;
            }
            let slot = self.slot_start(cycle, self.colours[i]);
            let pair = &mut self.pairs[i * n + j];
            if pair.cycle != Some(cycle) {
                (pair.cycle, pair.arrived) = (Some(cycle), 0);
            }
            pair.arrived += 1;
            if pair.arrived != self.needed {
                continue;
            }
            let at = d.at.as_micros();
            pair.account(at, self.window);
            pair.held_slot_us = Some(slot);
            let in_window = at >= self.window.0 && at < self.window.1;
            pair.completed_in_window |= in_window;
            self.completed += u64::from(in_window);
        }
    }

    fn figures(&mut self) -> PlayedOracle {
        let n = self.colours.len();
        let window = self.window;
        let secs = (window.1 - window.0) as f64 / 1e6;
        let (mut age_us_s, mut pairs, mut without) = (0.0, 0usize, 0usize);
        for (k, pair) in self.pairs.iter_mut().enumerate() {
            if k / n != k % n && self.topology.linked(k / n, k % n) {
                pair.account(window.1, window);
                age_us_s += pair.age_us_s;
                pairs += 1;
                without += usize::from(!pair.completed_in_window);
            }
        }
        let collided = self.medium.stats().collided - self.collided_at_warm.unwrap_or(0);
        PlayedOracle {
            goodput_per_s: self.completed as f64 / secs,
            aoi_mean_ms: if pairs > 0 {
                age_us_s / (pairs as f64 * secs) / 1e3 + 500.0 / self.camera_hz
            } else {
                0.0
            },
            collisions_per_s: collided as f64 / secs,
            pairs_without_embedding: without,
        }
    }
}

#[cfg(test)]
mod tests {
    use covis_protocol::{Dtype, EndpointConfig};

    use super::*;
    use crate::channel::{LossConfig, Propagation};
    use crate::medium::Receiver;
    use crate::spatial::Spatial;
    use crate::swarm::{datagram_sizes, DeliveryBound};

    /// The analytic oracle's goodput and age over `window`, beside what was played.
    fn analytic_and_played(
        medium: MediumConfig,
        positions: &[Position],
        window: (u64, u64),
    ) -> (f64, f64, PlayedOracle) {
        let config = EndpointConfig {
            phy: medium.phy,
            ..EndpointConfig::default()
        };
        let sizes = datagram_sizes(&config, Dtype::F16).unwrap_or_else(|e| panic!("{e}"));
        let bound = DeliveryBound::new(&config, positions.len(), Dtype::F16)
            .unwrap_or_else(|e| panic!("{e}"));
        let model = LinkModel::new(&config, &sizes, bound.t_emb_us / 1e6);
        let mut stations = Medium::new(medium, 1);
        for &p in positions {
            stations.add_station(p);
        }
        let mut spatial = Spatial::new(model.clone(), &stations, window);
        spatial.oracle_span(&stations, 0, window.1);
        let played = play_oracle(medium, positions, &model, &sizes, window, 1);
        (
            spatial.oracle_goodput_per_s(),
            spatial.oracle_aoi_mean_ms(),
            played,
        )
    }

    /// 1 s of warm-up, 3 s measured.
    const WINDOW: (u64, u64) = (1_000_000, 4_000_000);

    /// Robots `spacing` metres apart on a line, with log-distance propagation without
    /// shadowing (so that which frames interfere follows from the distances alone).
    fn line(n: u32, spacing: f64) -> (MediumConfig, Vec<Position>) {
        let medium = MediumConfig {
            propagation: Propagation::LogDistance {
                tx_dbm: 16.0,
                pl_1m_db: 46.7,
                exponent: 3.0,
                shadowing_sigma_db: 0.0,
            },
            ..MediumConfig::default()
        };
        let positions = (0..n)
            .map(|i| Position::new(spacing * f64::from(i), 0.0))
            .collect();
        (medium, positions)
    }

    #[test]
    fn in_one_collision_domain_the_played_oracle_is_the_analytic_one() {
        // Six robots in one room: a round robin of six slots, nothing in the way.
        let positions = vec![Position::default(); 6];
        let medium = MediumConfig::default();
        let (goodput, age, played) = analytic_and_played(medium, &positions, WINDOW);
        let close = (played.goodput_per_s / goodput - 1.0).abs() < 0.01;
        assert!(close, "{goodput} {played:?}");
        assert!((played.aoi_mean_ms - age).abs() < 3.0, "{age} {played:?}");
        assert_eq!(
            (played.collisions_per_s, played.pairs_without_embedding),
            (0.0, 0)
        );
        let (_, _, again) = analytic_and_played(medium, &positions, WINDOW);
        assert_eq!(again, played);
        // The hosts are ideal whatever the run's: no jitter moves a slot.
        let jittery = MediumConfig {
            host: crate::host::HostConfig {
                jitter_mean_us: 2000.0,
                jitter_max_us: 10_000,
                drift_ppm_max: 100.0,
            },
            ..medium
        };
        assert_eq!(analytic_and_played(jittery, &positions, WINDOW).2, played);
    }

    #[test]
    fn on_a_line_frames_nobody_decodes_take_what_the_analytic_oracle_counts() {
        // Sixteen robots 15 m apart: a slot number recurs every eight robots, and its next
        // holder is close enough to a receiver three robots away to corrupt what it hears.
        let (_, positions) = line(16, 15.0);
        let every_frame = MediumConfig {
            propagation: Propagation::indoor_5ghz(),
            ..MediumConfig::default()
        };
        let (goodput, _, played) = analytic_and_played(every_frame, &positions, WINDOW);
        assert!(
            played.goodput_per_s < 0.85 * goodput,
            "{goodput} {played:?}"
        );
        assert!(played.collisions_per_s > 0.0);
        // Leave out the frames too weak to detect, and the schedule delivers about what it
        // counts, and never more: only receivers in range count.
        let detected = MediumConfig {
            receiver: Receiver {
                interference_floor_dbm: Receiver::default().detect_dbm,
                ..Receiver::default()
            },
            ..every_frame
        };
        let (goodput, _, played) = analytic_and_played(detected, &positions, WINDOW);
        let share = played.goodput_per_s / goodput;
        assert!(share > 0.95 && share < 1.02, "{goodput} {played:?}");
        // Collisions are a rate over the window: the same with no warm-up and with one
        // three times as long (the schedule repeats).
        let (_, _, early) = analytic_and_played(detected, &positions, (0, 3_000_000));
        let (_, _, late) = analytic_and_played(detected, &positions, (3_000_000, 6_000_000));
        let ratio = late.collisions_per_s / early.collisions_per_s;
        assert!((ratio - 1.0).abs() < 0.15, "{early:?} {late:?}");
    }

    #[test]
    fn a_camera_capped_cycle_spreads_its_slots_over_the_period() {
        // Three robots 40 m apart: all within two hops, three colours, 29 ms of slots in a
        // 67 ms camera period. The two ends cannot hear each other; packed at T_emb steps,
        // one's backoff would run into the other's slot half the time and collide at the
        // middle. Spread over the period, nothing collides and everything arrives.
        let (medium, positions) = line(3, 40.0);
        let (goodput, age, played) = analytic_and_played(medium, &positions, WINDOW);
        assert_eq!(played.collisions_per_s, 0.0, "{played:?}");
        assert!(
            (played.goodput_per_s / goodput - 1.0).abs() < 0.02,
            "{goodput} {played:?}"
        );
        assert!((played.aoi_mean_ms - age).abs() < 15.0, "{age} {played:?}");
    }

    #[test]
    fn a_pair_that_never_gets_an_embedding_ages_from_the_start() {
        // Two robots in range with every frame lost: the pair's age grows from 0 s, so its
        // mean over 1-4 s is 2.5 s (plus the mean wait from a capture to a slot).
        let (mut medium, positions) = line(2, 10.0);
        medium.loss = LossConfig {
            iid: 1.0,
            ..LossConfig::default()
        };
        let (_, _, played) = analytic_and_played(medium, &positions, WINDOW);
        assert_eq!(
            (played.goodput_per_s, played.pairs_without_embedding),
            (0.0, 2)
        );
        let expected = 2500.0 + 500.0 / 15.0;
        assert!((played.aoi_mean_ms - expected).abs() < 1e-6, "{played:?}");
    }
}
