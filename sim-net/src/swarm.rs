//! The virtual-time driver: N `covis-protocol` endpoints over the [`Medium`], discrete-event,
//! and the metrics defined in `docs/simulator.md`, section "Metrics".
//!
//! Each node has its own drifting clock ([`crate::host::NodeClock`]); its endpoint only ever
//! sees that clock. Its camera publishes a fresh embedding at the endpoint's `camera_rate_hz` on that clock, from
//! a random phase. Datagrams the endpoint writes go to the node's station (through the host
//! jitter); every frame the medium delivers is handed to the receiver's endpoint stamped with
//! the receiver's clock at the frame's last bit.
//!
//! # Invariants
//! - Deterministic: one seed fixes the medium, the clocks, the phases, the keys and every
//!   endpoint's seed; the loop visits simultaneous events in a fixed order (medium, then
//!   endpoint timeouts, then cameras, each by node index). Same config and seed, same
//!   [`Report`], byte for byte.
//! - An endpoint is never called with a time earlier than one it has already seen, and never
//!   woken before its own deadline on its own clock.
//! - Metrics count only what happens in `[warmup, warmup + duration)` of true time, except
//!   convergence, which is measured from the cold start.

use std::collections::VecDeque;

use covis_protocol::{
    Auth, ConfigError, DropReason, Dtype, Embedding, EmbeddingError, Endpoint, EndpointConfig,
    Event, Identity, Instant, ModelId, NodeId, PublishError, Quantization, SchedulerKind, SwarmKey,
};

use crate::background::{Background, BackgroundReport, BackgroundSpec};
use crate::channel::{Position, Propagation};
use crate::host::NodeClock;
use crate::medium::{Medium, MediumConfig, MediumStats, StationId};
use crate::mobility::{Area, Mobility, Motion, MOBILITY_STEP_US};
use crate::played::{play_oracle, PlayedOracle};
use crate::rng::{splitmix64, Rng};
use crate::spatial::{LinkModel, Spatial};

/// Where the nodes stand.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Layout {
    /// One collision domain: every link at the same power (the medium's default propagation).
    Clique,
    /// On a line, `spacing` metres apart, with log-distance path loss (hidden terminals once
    /// the line is longer than carrier-sense range, about 51 m).
    Line {
        /// Metres between neighbours.
        spacing: f64,
    },
    /// On a square grid, `spacing` metres apart, with log-distance path loss.
    Grid {
        /// Metres between neighbours.
        spacing: f64,
    },
    /// Uniformly at random in a `side` x `side` metre square (drawn from the run's seed),
    /// with log-distance path loss.
    Random {
        /// Side of the square, metres.
        side: f64,
    },
    /// `groups` groups whose centres are `gap` metres apart on a line; node i is in group
    /// i mod `groups`, and each group is a square grid [`CLUSTER_SPACING_M`] apart centred on
    /// its centre. Log-distance path loss.
    Clusters {
        /// Number of groups (at least 1).
        groups: usize,
        /// Metres between neighbouring groups' centres.
        gap: f64,
    },
}

/// Metres between neighbours inside one group of [`Layout::Clusters`].
pub const CLUSTER_SPACING_M: f64 = 5.0;

/// What `--layout` accepts, for error messages.
const LAYOUT_SYNTAX: &str = "clique, line:M, grid:M, random:SIDE or clusters:K:GAP (metres)";

impl Layout {
    /// Parses `clique`, `line:SPACING`, `grid:SPACING`, `random:SIDE` or `clusters:K:GAP`;
    /// the error is one line naming what was wrong and what is accepted.
    pub fn parse(s: &str) -> Result<Layout, String> {
        let metres = |v: &str| {
            v.parse::<f64>()
                .ok()
                .filter(|x| x.is_finite() && *x > 0.0)
                .ok_or_else(|| format!("layout `{s}`: `{v}` is not a positive number of metres"))
        };
        match s.split_once(':') {
            None if s == "clique" => Ok(Layout::Clique),
            Some(("line", v)) => metres(v).map(|spacing| Layout::Line { spacing }),
            Some(("grid", v)) => metres(v).map(|spacing| Layout::Grid { spacing }),
            Some(("random", v)) => metres(v).map(|side| Layout::Random { side }),
            Some(("clusters", v)) => {
                let (k, gap) = v
                    .split_once(':')
                    .ok_or_else(|| format!("layout `{s}`: want clusters:K:GAP"))?;
                let groups =
                    k.parse::<usize>().ok().filter(|&k| k >= 1).ok_or_else(|| {
                        format!("layout `{s}`: `{k}` is not a number of groups >= 1")
                    })?;
                metres(gap).map(|gap| Layout::Clusters { groups, gap })
            }
            _ => Err(format!("layout `{s}`: want {LAYOUT_SYNTAX}")),
        }
    }

    /// Where each of `n` nodes starts; `seed` is the run's (only `random` draws from it).
    pub fn positions(&self, n: usize, seed: u64) -> Vec<Position> {
        let square = |i: usize, m: usize, spacing: f64| {
            let side = (m as f64).sqrt().ceil().max(1.0) as usize;
            Position::new((i % side) as f64 * spacing, (i / side) as f64 * spacing)
        };
        match *self {
            Layout::Clique => vec![Position::default(); n],
            Layout::Line { spacing } => (0..n)
                .map(|i| Position::new(i as f64 * spacing, 0.0))
                .collect(),
            Layout::Grid { spacing } => (0..n).map(|i| square(i, n, spacing)).collect(),
            Layout::Random { side } => {
                let mut rng = Rng::new(splitmix64(seed ^ 0x1A_7007));
                (0..n)
                    .map(|_| Position::new(rng.f64() * side, rng.f64() * side))
                    .collect()
            }
            Layout::Clusters { groups, gap } => (0..n)
                .map(|i| {
                    let (g, k) = (i % groups, i / groups);
                    let members = n / groups + usize::from(g < n % groups);
                    let side = (members as f64).sqrt().ceil().max(1.0) - 1.0;
                    let half = side * CLUSTER_SPACING_M / 2.0;
                    let p = square(k, members, CLUSTER_SPACING_M);
                    Position::new(g as f64 * gap + p.x - half, p.y - half)
                })
                .collect(),
        }
    }

    /// The area mobility keeps nodes in: the `random` square, otherwise the bounding box of
    /// the starting positions.
    pub fn area(&self, start: &[Position]) -> Area {
        match *self {
            Layout::Random { side } => Area {
                min: Position::new(0.0, 0.0),
                max: Position::new(side, side),
            },
            _ => Area::bounding(start),
        }
    }
}

impl std::fmt::Display for Layout {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Layout::Clique => f.write_str("clique"),
            Layout::Line { spacing } => write!(f, "line:{spacing}"),
            Layout::Grid { spacing } => write!(f, "grid:{spacing}"),
            Layout::Random { side } => write!(f, "random:{side}"),
            Layout::Clusters { groups, gap } => write!(f, "clusters:{groups}:{gap}"),
        }
    }
}

/// When one node is part of the swarm (true time, seconds from the start).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Presence {
    /// The node's daemon starts (a cold start) at this time.
    pub join_s: f64,
    /// The node's daemon stops at this time, if ever; frames already queued still go out.
    pub leave_s: Option<f64>,
}

/// One simulated swarm run.
#[derive(Clone, Debug)]
pub struct SwarmConfig {
    /// Number of robots.
    pub nodes: usize,
    /// The medium (PHY rate, queues, loss, host jitter and drift).
    pub medium: MediumConfig,
    /// Every node's endpoint configuration (scheduler included).
    pub endpoint: EndpointConfig,
    /// Where the nodes stand; anything but [`Layout::Clique`] uses log-distance propagation.
    pub layout: Layout,
    /// Seconds of true time before measuring.
    pub warmup_s: f64,
    /// Seconds of true time measured.
    pub duration_s: f64,
    /// The seed.
    pub seed: u64,
    /// When each node is present, by node index; nodes without an entry are present for the
    /// whole run. A pair's age of information is measured only while both are present.
    pub presence: Vec<Presence>,
    /// The element type of the 128 x 24 embeddings the cameras publish (default f16).
    pub dtype: Dtype,
    /// How the nodes move (positions are updated every [`MOBILITY_STEP_US`]).
    pub mobility: Mobility,
    /// Background traffic from stations that are not robots (none by default).
    pub background: Option<BackgroundSpec>,
    /// Also play the oracle's schedule through the medium ([`crate::played`]; standing
    /// layouts only, off by default: it costs about another run).
    pub play_oracle: bool,
}

impl SwarmConfig {
    /// `nodes` robots with default medium and endpoint, 15 Hz, 2 s warm-up, 60 s measured.
    pub fn new(nodes: usize, seed: u64) -> SwarmConfig {
        SwarmConfig {
            nodes,
            medium: MediumConfig::default(),
            endpoint: EndpointConfig::default(),
            layout: Layout::Clique,
            warmup_s: 2.0,
            duration_s: 60.0,
            seed,
            presence: Vec::new(),
            dtype: Dtype::F16,
            mobility: Mobility::Static,
            background: None,
            play_oracle: false,
        }
    }
}

/// What a run measured (the fields of `covis-sim sweep`'s JSON).
#[derive(Clone, Debug, PartialEq)]
pub struct Report {
    /// Scheduler name.
    pub scheduler: String,
    /// Robots.
    pub n: usize,
    /// Seed.
    pub seed: u64,
    /// PHY rate, Mbit/s.
    pub phy_rate_mbps: u32,
    /// Datagrams per embedding as the endpoint cuts it.
    pub datagrams_per_embedding: usize,
    /// T_emb: airtime of one embedding's datagrams with AIFS and mean backoff each, seconds.
    pub t_emb_s: f64,
    /// C = 1 / T_emb, embeddings per second.
    pub capacity_per_s: f64,
    /// B(N) = min(camera rate x N, C).
    pub bound_per_s: f64,
    /// G: complete embeddings received per second, summed over ordered pairs, / (N - 1).
    pub goodput_per_s: f64,
    /// E = G / B(N).
    pub efficiency: f64,
    /// The channel access the frames were sent with (`dcf`, `vo`, `vi`, `be`, `bk`).
    pub access: String,
    /// Frames weaker than this at a receiver added no interference there, dBm (minus
    /// infinity, `null` in JSON: every frame interfered; `covis-sim sweep --interference`).
    pub interference_floor_dbm: f64,
    /// The element type of the embeddings sent.
    pub dtype: Dtype,
    /// C_phys: embeddings per second the channel carries, data datagrams only.
    pub capacity_phys_per_s: f64,
    /// B_phys(N) = min(camera rate x N, C_phys).
    pub bound_phys_per_s: f64,
    /// E_phys = G / B_phys(N).
    pub efficiency_phys: f64,
    /// Mean age of information over pairs and time, ms.
    pub aoi_mean_ms: f64,
    /// 99th percentile of the age of information over pairs and time, ms.
    pub aoi_p99_ms: f64,
    /// Round-robin reference mean age for the achieved per-node rate r = G / N:
    /// T_emb + 1 / (2 camera rate) + 1 / (2 r), ms.
    pub aoi_reference_ms: f64,
    /// Jain's index over per-sender delivery rates.
    pub jain: f64,
    /// Frames that collided, per second.
    pub collisions_per_s: f64,
    /// Datagrams dropped at full transmit queues, per second (all nodes).
    pub queue_drops_per_s: f64,
    /// Seconds from the cold start after which no frame collided and every sender present at
    /// the end sent at a steady interval (within 10 % of its median over the last quarter of
    /// the run, averaged over 20 sends); None if that did not hold over the last quarter.
    pub convergence_s: Option<f64>,
    /// Complete embeddings received over embeddings sent times receivers, after the
    /// warm-up: what fraction of what went on the air arrived whole.
    pub complete_ratio: f64,
    /// For nodes that start after the others: the longest time from a node's start to its
    /// first message sent (it listens, then picks a slot); `None` without late joiners.
    pub join_scheduled_s: Option<f64>,
    /// With a node leaving early: seconds from its leave until the others' schedule last
    /// changed (its slot reclaimed); `None` without leavers.
    pub leave_reclaimed_s: Option<f64>,
    /// Datagram drops at the endpoints, by reason (only reasons that occurred).
    pub drops: Vec<(DropReason, u64)>,
    /// Frames put on the air, per second.
    pub transmissions_per_s: f64,
    /// The layout, as `--layout` spells it.
    pub layout: String,
    /// The mobility, as `--mobility` spells it.
    pub mobility: String,
    /// Slots per cycle of the oracle's distance-2 colouring (mean over the window).
    pub oracle_slots: f64,
    /// Embeddings per second the oracle delivers to in-range receivers, summed over ordered
    /// in-range pairs (analytic; mean over the window).
    pub oracle_goodput_per_s: f64,
    /// Complete embeddings per second the scheme delivered to receivers in range of the
    /// sender at the time, summed over ordered pairs.
    pub local_goodput_per_s: f64,
    /// `local_goodput_per_s / oracle_goodput_per_s` (NaN when the oracle delivers nothing).
    pub local_efficiency: f64,
    /// The oracle's mean age of information over in-range pairs, ms (analytic).
    pub oracle_aoi_mean_ms: f64,
    /// The scheme's mean age of information over in-range pairs (while in range), ms.
    pub local_aoi_mean_ms: f64,
    /// What the oracle's schedule delivered played through the medium (with
    /// [`SwarmConfig::play_oracle`] on a standing layout; None otherwise).
    pub oracle_played: Option<PlayedOracle>,
    /// Unordered pairs of present nodes within two hops holding the same slot at the end.
    pub two_hop_slot_conflicts: u64,
    /// Per node: its frames that collided at one or more receivers, per second.
    pub node_collisions_per_s: Vec<f64>,
    /// Merges of two or more components (mobility only; 0 without).
    pub merges: u64,
    /// The longest time from a merge to its end: the merged component's slot holders on
    /// one time, and no two-hop conflict among its nodes, s (None without a merge that
    /// ended so).
    pub merge_to_no_conflict_s: Option<f64>,
    /// The longest time from a merge until the merged component's slot holders shared
    /// one network time (within [`ONE_TIME_US`](crate::spatial::ONE_TIME_US)), s (None
    /// without a merge that did).
    pub merge_to_one_time_s: Option<f64>,
    /// Merges not over at the end (their component on two times, or in conflict).
    pub merges_unresolved: u64,
    /// Parity fragments of each node's latest message at the end, mean over the nodes
    /// (the configured count unless the parity is adaptive).
    pub parity_mean: f64,
    /// The most parity fragments any node's latest message carried at the end.
    pub parity_max: u8,
    /// Wall-clock seconds the run took.
    pub wall_s: f64,
    /// What the background traffic measured (all zeros without one).
    pub background: BackgroundReport,
}

/// Why a run could not start.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum SwarmError {
    /// Fewer than 2 nodes (the number given).
    TooFewNodes(usize),
    /// The camera rate or the measured duration is not positive, or the warm-up is negative.
    BadTiming,
    /// The endpoint refused the configuration.
    Endpoint(ConfigError),
    /// The simulated embedding could not be built.
    Embedding(EmbeddingError),
    /// The endpoint sent nothing for a published embedding (so there is no bound).
    NothingSent,
    /// The endpoint refused a simulated embedding.
    Publish(PublishError),
    /// Mobility asked for with the clique layout, where positions do not matter.
    MobilityInClique,
}

impl std::fmt::Display for SwarmError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SwarmError::TooFewNodes(n) => write!(f, "a swarm needs at least 2 nodes, not {n}"),
            SwarmError::BadTiming => f.write_str("camera rate and duration must be positive"),
            SwarmError::Endpoint(e) => write!(f, "endpoint configuration: {e}"),
            SwarmError::Embedding(e) => write!(f, "simulated embedding: {e}"),
            SwarmError::Publish(e) => write!(f, "simulated embedding refused: {e}"),
            SwarmError::NothingSent => {
                f.write_str("the endpoint sent nothing for a published embedding")
            }
            SwarmError::MobilityInClique => f.write_str(
                "mobility needs a layout with positions (line, grid, random or clusters), not clique",
            ),
        }
    }
}

impl std::error::Error for SwarmError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            SwarmError::Endpoint(e) => Some(e),
            SwarmError::Embedding(e) => Some(e),
            _ => None,
        }
    }
}

/// Capture times kept per node to map received ones back to true time: about a minute of
/// frames, far more than any delivery takes.
const CAPTURES_KEPT: usize = 1024;
/// Bins of the age histogram, ms.
const AGE_BIN_MS: f64 = 0.25;
/// Ages above this many bins share the last one.
const AGE_BINS: usize = 400_000;

fn embedding(capture_local_us: u64, dtype: Dtype) -> Result<Embedding, SwarmError> {
    let model = ModelId::new("sim").map_err(SwarmError::Embedding)?;
    // CoViS-Net's 128 x 24 in `dtype` (u8 with its 24 [scale, offset] pairs); the content
    // does not matter to the network.
    let quantization = match dtype {
        Dtype::U8 => vec![
            Quantization {
                scale: 1.0,
                offset: 0.0
            };
            24
        ],
        _ => Vec::new(),
    };
    let tensor = vec![0x3c; 128 * 24 * dtype.size()];
    Embedding::new(
        0,
        capture_local_us,
        model,
        dtype,
        128,
        24,
        quantization,
        tensor,
    )
    .map_err(SwarmError::Embedding)
}

/// The UDP payload sizes of one 128 x 24 embedding in `dtype` as `config` cuts it.
pub fn datagram_sizes(config: &EndpointConfig, dtype: Dtype) -> Result<Vec<usize>, SwarmError> {
    let identity = Identity {
        node_id: NodeId(1),
        boot_epoch: 1,
        auth: Auth::SwarmKey(SwarmKey::from_bytes([7; 32])),
    };
    // The bound is the same for every scheduler: the datagrams of one embedding as the
    // naive scheduler sends them at once (a scheduled one would wait for its slot).
    let naive = EndpointConfig {
        scheduler: SchedulerKind::Naive,
        ..config.clone()
    };
    let mut ep = Endpoint::new(naive, identity, 1, Instant::ZERO).map_err(SwarmError::Endpoint)?;
    ep.publish(Instant::ZERO, embedding(0, dtype)?)
        .map_err(SwarmError::Publish)?;
    let mut buf = vec![0u8; config.max_datagram_payload];
    let sizes: Vec<usize> =
        std::iter::from_fn(|| ep.poll_transmit(Instant::ZERO, &mut buf)).collect();
    if sizes.is_empty() {
        return Err(SwarmError::NothingSent);
    }
    Ok(sizes)
}

/// The bounds on goodput that efficiency is measured against (`docs/simulator.md`,
/// "Metrics"):
/// - the schemes' bound: T_emb is the airtime of one embedding's datagrams as the endpoint
///   cuts them (parity included), each with AIFS and the mean backoff; C = 1 / T_emb;
///   B(N) = min(camera rate x N, C);
/// - the physical bound: the same sum over the datagrams of the embedding cut without parity
///   and without a schedule block, T_phys; C_phys = 1 / T_phys; B_phys(N) =
///   min(camera rate x N, C_phys). No scheme can deliver more over this channel access.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DeliveryBound {
    /// Datagrams per embedding.
    pub datagrams: usize,
    /// T_emb, microseconds.
    pub t_emb_us: f64,
    /// C, embeddings per second.
    pub capacity: f64,
    /// B(N), embeddings per second.
    pub bound: f64,
    /// Data datagrams per embedding (no parity, no schedule block).
    pub datagrams_phys: usize,
    /// T_phys, microseconds.
    pub t_phys_us: f64,
    /// C_phys, embeddings per second.
    pub capacity_phys: f64,
    /// B_phys(N), embeddings per second.
    pub bound_phys: f64,
}

impl DeliveryBound {
    /// The bounds for `nodes` endpoints configured as `config` (its PHY and channel access are
    /// the channel's, its camera rate the cameras') sending 128 x 24 embeddings in `dtype`.
    pub fn new(
        config: &EndpointConfig,
        nodes: usize,
        dtype: Dtype,
    ) -> Result<DeliveryBound, SwarmError> {
        let camera_hz = f64::from(config.camera_rate_hz);
        let offered = camera_hz * nodes as f64;
        let phy = config.phy;
        let t_us = |sizes: &[usize]| -> f64 {
            sizes
                .iter()
                .map(|&s| phy.udp_airtime_us(s) as f64 + phy.mean_access_us())
                .sum()
        };
        let sizes = datagram_sizes(config, dtype)?;
        // datagram_sizes cuts as the naive scheduler does: no schedule block.
        let data_sizes = datagram_sizes(
            &EndpointConfig {
                parity_fragments: 0,
                ..config.clone()
            },
            dtype,
        )?;
        let (t_emb_us, t_phys_us) = (t_us(&sizes), t_us(&data_sizes));
        let (capacity, capacity_phys) = (1e6 / t_emb_us, 1e6 / t_phys_us);
        Ok(DeliveryBound {
            datagrams: sizes.len(),
            t_emb_us,
            capacity,
            bound: offered.min(capacity),
            datagrams_phys: data_sizes.len(),
            t_phys_us,
            capacity_phys,
            bound_phys: offered.min(capacity_phys),
        })
    }
}

/// Per ordered pair (sender i, receiver j): the age-of-information sawtooth.
#[derive(Clone, Copy)]
struct Pair {
    /// True capture time of the newest embedding of i that j holds (0 before any).
    held_capture: u64,
    /// Up to when the age has been accounted.
    accounted: u64,
}

impl Pair {
    /// Adds the age ramp from the last accounted time up to `upto`, clipped to `span`.
    /// The ramp also goes into `in_range`'s mean when the pair is in range.
    fn account(
        &mut self,
        upto: u64,
        span: (u64, u64),
        ages: &mut AgeHistogram,
        in_range: Option<&mut RampMean>,
    ) {
        let from = self.accounted.max(span.0).max(self.held_capture);
        let to = upto.min(span.1);
        if to > from {
            let (a0, a1) = (from - self.held_capture, to - self.held_capture);
            ages.add_ramp(a0, a1);
            if let Some(mean) = in_range {
                mean.add_ramp(a0, a1);
            }
        }
        self.accounted = self.accounted.max(upto);
    }
}

/// The exact time-weighted mean of age ramps.
#[derive(Clone, Copy, Default)]
struct RampMean {
    weighted_sum: f64,
    total: f64,
}

impl RampMean {
    /// The age grew linearly from `a0` to `a1` microseconds over as long a time; returns the
    /// ramp in ms.
    fn add_ramp(&mut self, a0: u64, a1: u64) -> (f64, f64) {
        let (lo, hi) = (a0 as f64 / 1000.0, a1 as f64 / 1000.0);
        if a1 > a0 {
            self.total += hi - lo;
            self.weighted_sum += (hi - lo) * (lo + hi) / 2.0;
        }
        (lo, hi)
    }

    fn mean(&self) -> f64 {
        if self.total > 0.0 {
            self.weighted_sum / self.total
        } else {
            0.0
        }
    }
}

/// Time-weighted histogram of age, in [`AGE_BIN_MS`] bins. A ramp adds its partial end bins
/// directly and its full bins as one range in a difference array, so each ramp costs O(1).
struct AgeHistogram {
    partial: Vec<f64>,
    /// Full-bin coverage: bin i gets AGE_BIN_MS times the prefix sum up to i.
    full_diff: Vec<i64>,
    mean: RampMean,
}

impl AgeHistogram {
    fn new() -> AgeHistogram {
        AgeHistogram {
            partial: vec![0.0; AGE_BINS + 1],
            full_diff: vec![0; AGE_BINS + 2],
            mean: RampMean::default(),
        }
    }

    /// The age grew linearly from `a0` to `a1` microseconds over as long a time.
    fn add_ramp(&mut self, a0: u64, a1: u64) {
        if a1 <= a0 {
            return;
        }
        let (lo, hi) = self.mean.add_ramp(a0, a1);
        let bin = |ms: f64| ((ms / AGE_BIN_MS) as usize).min(AGE_BINS);
        let (b0, b1) = (bin(lo), bin(hi));
        if b0 == b1 || b0 == AGE_BINS {
            self.partial[b0] += hi - lo;
            return;
        }
        self.partial[b0] += (b0 + 1) as f64 * AGE_BIN_MS - lo;
        let tail_start = b1 as f64 * AGE_BIN_MS;
        self.partial[b1] += hi - tail_start;
        if b1 > b0 + 1 {
            self.full_diff[b0 + 1] += 1;
            self.full_diff[b1] -= 1;
        }
    }

    fn mean(&self) -> f64 {
        self.mean.mean()
    }

    fn quantile(&self, q: f64) -> f64 {
        let target = q * self.mean.total;
        let (mut seen, mut full) = (0.0, 0i64);
        for (i, p) in self.partial.iter().enumerate() {
            full += self.full_diff[i];
            let w = p + full as f64 * AGE_BIN_MS;
            seen += w;
            if seen >= target && w > 0.0 {
                return (i + 1) as f64 * AGE_BIN_MS;
            }
        }
        0.0
    }
}

struct Node {
    endpoint: Endpoint,
    clock: NodeClock,
    station: StationId,
    /// Next camera frame, on the node's clock, and as true time.
    first_frame_local: u64,
    frames: u64,
    next_frame: u64,
    /// Next endpoint deadline as true time (u64::MAX for none).
    wake: u64,
    /// Latest local time handed to the endpoint.
    last_local: Instant,
    /// Present from `join` until `leave` (true time).
    join: u64,
    leave: u64,
    /// True times at which each of its messages finished going to the medium.
    sends: Vec<u64>,
}

impl Node {
    /// A node whose daemon runs over true time `[join, leave)`, its first frame at
    /// `first_frame_local` on its clock.
    fn new(
        endpoint: Endpoint,
        clock: NodeClock,
        station: StationId,
        first_frame_local: u64,
        (join, leave): (u64, u64),
        period_us: f64,
    ) -> Node {
        let mut node = Node {
            endpoint,
            clock,
            station,
            first_frame_local,
            frames: 0,
            next_frame: 0,
            wake: u64::MAX,
            last_local: Instant::ZERO,
            join,
            leave,
            sends: Vec::new(),
        };
        node.next_frame = node.frame_time(0, period_us);
        node.wake = node
            .endpoint
            .poll_timeout()
            .map_or(u64::MAX, |d| clock.to_true(d).as_micros().max(join));
        node
    }

    fn local(&mut self, t: u64) -> Instant {
        let l = self
            .clock
            .local(Instant::from_micros(t))
            .max(self.last_local);
        self.last_local = l;
        l
    }

    fn frame_time(&self, k: u64, period_us: f64) -> u64 {
        let local = self.first_frame_local as f64 + k as f64 * period_us;
        self.clock
            .to_true(Instant::from_micros(local as u64))
            .as_micros()
    }

    /// Sends whatever the endpoint has, then refreshes its deadline (no earlier than
    /// `earliest`, so that a deadline already past cannot stall the loop).
    fn flush(&mut self, t: u64, earliest: u64, medium: &mut Medium, buf: &mut [u8]) {
        let now = self.local(t);
        let sent = self.endpoint.stats().embeddings_sent;
        while let Some(len) = self.endpoint.poll_transmit(now, buf) {
            medium.submit(Instant::from_micros(t), self.station, &buf[..len]);
        }
        if self.endpoint.stats().embeddings_sent > sent {
            self.sends.push(t);
        }
        self.wake = self.endpoint.poll_timeout().map_or(u64::MAX, |d| {
            self.clock.to_true(d).as_micros().max(earliest)
        });
    }
}

/// Runs one swarm. Errors only for a configuration the endpoint refuses or an empty swarm.
pub fn run(config: &SwarmConfig) -> Result<Report, SwarmError> {
    let started = std::time::Instant::now();
    if config.nodes < 2 {
        return Err(SwarmError::TooFewNodes(config.nodes));
    }
    if !(config.endpoint.camera_rate_hz > 0 && config.duration_s > 0.0 && config.warmup_s >= 0.0) {
        return Err(SwarmError::BadTiming);
    }
    // The endpoints schedule for the PHY the medium runs: one rate, set in one place.
    let endpoint_config = EndpointConfig {
        phy: config.medium.phy,
        ..config.endpoint.clone()
    };
    if config.mobility != Mobility::Static && config.layout == Layout::Clique {
        return Err(SwarmError::MobilityInClique);
    }
    let bound = DeliveryBound::new(&endpoint_config, config.nodes, config.dtype)?;
    let sizes = datagram_sizes(&endpoint_config, config.dtype)?;
    let model = LinkModel::new(&endpoint_config, &sizes, bound.t_emb_us / 1e6);
    let played = (config.play_oracle && config.mobility == Mobility::Static).then(|| {
        let start = config.layout.positions(config.nodes, config.seed);
        let warm = micros(config.warmup_s);
        let window = (warm, warm + micros(config.duration_s));
        play_oracle(
            run_medium(config),
            &start,
            &model,
            &sizes,
            window,
            config.seed,
        )
    });
    let mut sim = Sim::new(config, &endpoint_config, model)?;
    sim.run()?;
    let mut report = sim.report(config, &bound);
    report.oracle_played = played;
    report.wall_s = started.elapsed().as_secs_f64();
    Ok(report)
}

/// The medium a run uses: the configured one, with log-distance propagation for any layout
/// but the clique where the configuration left it uniform.
fn run_medium(config: &SwarmConfig) -> MediumConfig {
    let mut medium = config.medium;
    if config.layout != Layout::Clique && matches!(medium.propagation, Propagation::Uniform { .. })
    {
        medium.propagation = Propagation::indoor_5ghz();
    }
    medium
}

/// Under mobility the oracle is recomputed this often, microseconds (a multiple of
/// [`MOBILITY_STEP_US`]).
const ORACLE_EPOCH_US: u64 = 1_000_000;

/// Seconds as whole microseconds (negative as 0).
fn micros(s: f64) -> u64 {
    (s.max(0.0) * 1e6) as u64
}

/// The medium's and the endpoints' counters when measuring starts (at the warm-up's end).
struct AtWarm {
    medium: MediumStats,
    queue_drops: u64,
    embeddings_sent: u64,
    /// Per station: its frames that collided so far.
    collided: Vec<u64>,
}

/// The moving part of a run: the trajectories and the next position update.
struct Moving {
    motion: Motion,
    next_step: u64,
}

/// One run in progress: the medium, the nodes and what is measured so far. Times are true
/// time, microseconds from the start.
struct Sim {
    medium: Medium,
    nodes: Vec<Node>,
    /// Per node, by index: the capture times (network time) of its latest embeddings with
    /// the true times they were taken at, newest last (to map capture times back).
    captures: Vec<VecDeque<(u64, u64)>>,
    /// Camera period, microseconds on the node's clock.
    period_us: f64,
    /// What the cameras publish in.
    dtype: Dtype,
    /// Measuring runs over `[warm, end)`.
    warm: u64,
    end: u64,
    /// Per ordered pair (i * n + j): the age sawtooth, and the span it is measured over.
    pairs: Vec<Pair>,
    spans: Vec<(u64, u64)>,
    ages: AgeHistogram,
    /// Complete embeddings received after the warm-up, by sender, summed over receivers.
    received: Vec<u64>,
    /// The medium's collision count at the last step, and when it last grew.
    last_collided: u64,
    last_collision: Option<u64>,
    at_warm: Option<AtWarm>,
    buf: Vec<u8>,
    /// The link graph, the in-range pairs, the oracle and the merges.
    spatial: Spatial,
    /// Complete embeddings received in the window from senders in range at the time.
    local_received: u64,
    /// Age over in-range pairs, while in range.
    local_ages: RampMean,
    /// Trajectories, under mobility.
    moving: Option<Moving>,
    background: Option<Background>,
}

impl Sim {
    /// The medium, and every node started (cold) at its join time.
    fn new(
        config: &SwarmConfig,
        endpoint_config: &EndpointConfig,
        model: LinkModel,
    ) -> Result<Sim, SwarmError> {
        let n = config.nodes;
        let medium_config = run_medium(config);
        let mut medium = Medium::new(medium_config, config.seed);
        let mut rng = Rng::new(splitmix64(config.seed ^ 0xC0_715));
        let key = SwarmKey::from_bytes(std::array::from_fn(|_| rng.next_u64() as u8));
        let start = config.layout.positions(n, config.seed);
        let area: Area = config.layout.area(&start);
        let period_us = 1e6 / f64::from(config.endpoint.camera_rate_hz);
        let mut nodes = Vec::with_capacity(n);
        for i in 0..n {
            let presence = config.presence.get(i);
            let join = presence.map_or(0, |p| micros(p.join_s));
            let leave = presence.and_then(|p| p.leave_s).map_or(u64::MAX, micros);
            let station = medium.add_station(start[i]);
            let clock = medium_config.host.draw_clock(&mut rng);
            let identity = Identity {
                node_id: NodeId(i as u32 + 1),
                boot_epoch: rng.next_u64(),
                auth: Auth::SwarmKey(key.clone()),
            };
            let start = clock.local(Instant::from_micros(join));
            let endpoint = Endpoint::new(endpoint_config.clone(), identity, rng.next_u64(), start)
                .map_err(SwarmError::Endpoint)?;
            let first_frame_local = start.as_micros() + (rng.f64() * period_us) as u64;
            nodes.push(Node::new(
                endpoint,
                clock,
                station,
                first_frame_local,
                (join, leave),
                period_us,
            ));
        }
        let warm = micros(config.warmup_s);
        let end = warm + micros(config.duration_s);
        let mut spatial = Spatial::new(model, &medium, (warm, end));
        let moving = (config.mobility != Mobility::Static).then(|| Moving {
            motion: Motion::new(config.mobility, area, start, config.seed),
            next_step: MOBILITY_STEP_US,
        });
        // Standing still, one oracle holds for the run; moving, it is recomputed each second.
        let oracle_until = if moving.is_some() {
            ORACLE_EPOCH_US
        } else {
            end
        };
        spatial.oracle_span(&medium, 0, oracle_until);
        // Each ordered pair's age is measured over [lo, hi): both present, after warm-up.
        let span = |i: usize, j: usize| {
            let lo = warm.max(nodes[i].join).max(nodes[j].join);
            (lo, end.min(nodes[i].leave).min(nodes[j].leave))
        };
        let spans = (0..n * n).map(|k| span(k / n, k % n)).collect();
        let background = config
            .background
            .and_then(|b| Background::new(&b, &mut medium, n, config.seed, (warm, end)));
        // Before a pair's first embedding, its age counts from when both nodes were present.
        let pairs = (0..n * n)
            .map(|k| Pair {
                held_capture: nodes[k / n].join.max(nodes[k % n].join),
                accounted: 0,
            })
            .collect();
        Ok(Sim {
            medium,
            captures: vec![VecDeque::with_capacity(CAPTURES_KEPT); n],
            nodes,
            period_us,
            dtype: config.dtype,
            warm,
            end,
            pairs,
            spans,
            ages: AgeHistogram::new(),
            received: vec![0; n],
            last_collided: 0,
            last_collision: None,
            at_warm: None,
            buf: vec![0u8; config.endpoint.max_datagram_payload],
            spatial,
            local_received: 0,
            local_ages: RampMean::default(),
            moving,
            background,
        })
    }

    /// The discrete-event loop up to the end, then every pair's age accounted up to it.
    /// Each step visits the medium, then endpoint timeouts, then cameras.
    fn run(&mut self) -> Result<(), SwarmError> {
        loop {
            let t_medium = self
                .medium
                .poll_timeout()
                .map_or(u64::MAX, Instant::as_micros);
            let t_nodes = self
                .nodes
                .iter()
                .map(|x| x.wake.min(x.next_frame))
                .min()
                .unwrap_or(u64::MAX);
            let t_move = self.moving.as_ref().map_or(u64::MAX, |m| m.next_step);
            let t_background = self
                .background
                .as_ref()
                .map_or(u64::MAX, Background::next_at);
            let t = t_medium.min(t_nodes).min(t_move).min(t_background);
            if self.at_warm.is_none() && t >= self.warm {
                self.medium.advance(Instant::from_micros(self.warm));
                self.at_warm = Some(self.counters());
                if let Some(b) = self.background.as_mut() {
                    b.mark_warm(&self.medium);
                }
            }
            if t >= self.end {
                break;
            }
            self.medium.advance(Instant::from_micros(t));
            let collided = self.covis_collided();
            if collided > self.last_collided {
                self.last_collision = Some(t);
            }
            self.last_collided = collided;
            if t >= t_move {
                self.step_positions(t);
            }
            self.deliver(t);
            self.serve_nodes(t)?;
            if let Some(b) = self.background.as_mut() {
                b.offer(t, &mut self.medium);
            }
        }
        let n = self.nodes.len();
        for (k, pair) in self.pairs.iter_mut().enumerate() {
            if k / n != k % n {
                let local = self.spatial.in_range(k).then_some(&mut self.local_ages);
                pair.account(self.end, self.spans[k], &mut self.ages, local);
            }
        }
        Ok(())
    }

    /// Moves every node to its position at `t`: the medium's links, the link graph (every
    /// pair whose range changed accounted up to `t` first), the oracle at each whole second,
    /// and the merges' conflicts.
    fn step_positions(&mut self, t: u64) {
        let Some(moving) = self.moving.as_mut() else {
            return;
        };
        moving.next_step = t + MOBILITY_STEP_US;
        let positions = moving.motion.positions(t);
        self.medium.set_positions(&positions);
        let flipped = self.spatial.relink(&self.medium, t);
        for k in flipped {
            // The pair's state until now is the opposite of its new one.
            let local = (!self.spatial.in_range(k)).then_some(&mut self.local_ages);
            self.pairs[k].account(t, self.spans[k], &mut self.ages, local);
        }
        if t.is_multiple_of(ORACLE_EPOCH_US) {
            self.spatial
                .oracle_span(&self.medium, t, t + ORACLE_EPOCH_US);
        }
        if self.spatial.merging() {
            let (slots, present) = self.slots(t);
            let times = self.network_times(t);
            self.spatial.check_merges(t, &slots, &times, &present);
        }
    }

    /// Every node's slot and cycle at `t` (from its scheduler's status) and whether it is
    /// present.
    fn slots(&mut self, t: u64) -> (Vec<Option<(u16, u16)>>, Vec<bool>) {
        self.nodes
            .iter_mut()
            .map(|node| {
                let local = node.local(t);
                let present = t >= node.join && t < node.leave;
                let status = node.endpoint.scheduler_status(local);
                (status.slot.map(|s| (s, status.cycle_slots)), present)
            })
            .unzip()
    }

    /// Each node's network time at `t`, us.
    fn network_times(&mut self, t: u64) -> Vec<u64> {
        self.nodes
            .iter_mut()
            .map(|node| {
                let local = node.local(t);
                node.endpoint.network_time(local)
            })
            .collect()
    }

    /// The counters [`AtWarm`] keeps, now.
    fn counters(&self) -> AtWarm {
        AtWarm {
            medium: *self.medium.stats(),
            queue_drops: self.queue_drops(),
            embeddings_sent: self.embeddings_sent(),
            collided: self.node_collided(),
        }
    }

    /// Frames of the covis stations that collided so far (the medium's, less the
    /// background's).
    fn covis_collided(&self) -> u64 {
        let background = self.background.as_ref();
        self.medium.stats().collided - background.map_or(0, |b| b.collided(&self.medium))
    }

    /// Datagrams dropped at full transmit queues so far, all stations.
    fn queue_drops(&self) -> u64 {
        (0..self.nodes.len())
            .filter_map(|i| self.medium.station_stats(StationId(i as u32)))
            .map(|s| s.queue_drops)
            .sum()
    }

    /// Per station: its frames that collided so far.
    fn node_collided(&self) -> Vec<u64> {
        (0..self.nodes.len())
            .map(|i| {
                self.medium
                    .station_stats(StationId(i as u32))
                    .map_or(0, |s| s.collided)
            })
            .collect()
    }

    /// Embeddings the endpoints have sent so far, all nodes.
    fn embeddings_sent(&self) -> u64 {
        self.nodes
            .iter()
            .map(|x| x.endpoint.stats().embeddings_sent)
            .sum()
    }

    /// Hands every frame the medium delivers at `t` to its receiver, if present, and
    /// accounts the age of each complete embedding that comes out; then lets the receiver
    /// send what it has.
    fn deliver(&mut self, t: u64) {
        let n = self.nodes.len();
        while let Some(d) = self.medium.poll_delivery() {
            if self.background.as_mut().is_some_and(|b| b.observe(&d)) {
                continue;
            }
            let j = d.to.0 as usize;
            let at = d.at.as_micros();
            let node = &mut self.nodes[j];
            if at < node.join || at >= node.leave {
                continue;
            }
            let local = node.local(at);
            node.endpoint.handle_datagram(local, &d.payload);
            while let Some(ev) = node.endpoint.poll_event() {
                let Event::EmbeddingReceived(r) = ev else {
                    continue;
                };
                let Some(i) = (r.peer.0 as usize).checked_sub(1).filter(|&i| i < n) else {
                    continue;
                };
                let wanted = r.embedding.capture_time_us();
                let Some(&(_, capture)) = self.captures[i].iter().rev().find(|c| c.0 == wanted)
                else {
                    continue;
                };
                let k = i * n + j;
                let in_range = self.spatial.in_range(k);
                let pair = &mut self.pairs[k];
                let local = in_range.then_some(&mut self.local_ages);
                pair.account(at, self.spans[k], &mut self.ages, local);
                pair.held_capture = pair.held_capture.max(capture);
                if at >= self.warm {
                    self.received[i] += 1;
                    self.local_received += u64::from(in_range);
                }
            }
            self.nodes[j].flush(t, t, &mut self.medium, &mut self.buf);
        }
    }

    /// For each present node, by index: its endpoint's timeout if due, then its camera's
    /// frame if due. A node past its leave time is silenced for good.
    fn serve_nodes(&mut self, t: u64) -> Result<(), SwarmError> {
        for (node, captures) in self.nodes.iter_mut().zip(&mut self.captures) {
            if t >= node.leave {
                node.wake = u64::MAX;
                node.next_frame = u64::MAX;
                continue;
            }
            if node.wake <= t {
                let local = node.local(t);
                node.endpoint.handle_timeout(local);
                while node.endpoint.poll_event().is_some() {}
                node.flush(t, t + 1, &mut self.medium, &mut self.buf);
            }
            if node.next_frame <= t {
                let local = node.local(t);
                // Capture times are network time (`docs/protocol.md`), as the daemon stamps.
                let capture = node.endpoint.network_time(local);
                node.endpoint
                    .publish(local, embedding(capture, self.dtype)?)
                    .map_err(SwarmError::Publish)?;
                if captures.len() == CAPTURES_KEPT {
                    captures.pop_front();
                }
                captures.push_back((capture, t));
                node.frames += 1;
                node.next_frame = node.frame_time(node.frames, self.period_us).max(t + 1);
                let earliest = node.wake.min(t + 1);
                node.flush(t, earliest, &mut self.medium, &mut self.buf);
            }
        }
        Ok(())
    }

    /// The metrics of the finished run (see `docs/simulator.md`, "Metrics"); the caller adds
    /// the played oracle and the wall time.
    fn report(&mut self, config: &SwarmConfig, bound: &DeliveryBound) -> Report {
        let (slots, _) = self.slots(self.end);
        let n = self.nodes.len();
        let secs = config.duration_s;
        let total: u64 = self.received.iter().sum();
        let goodput = total as f64 / (n - 1) as f64 / secs;
        let rates: Vec<f64> = self.received.iter().map(|&x| x as f64 / secs).collect();
        let r = goodput / n as f64;
        let aoi_reference_ms = if r > 0.0 {
            (bound.t_emb_us / 1e6 + 0.5 / f64::from(config.endpoint.camera_rate_hz) + 0.5 / r) * 1e3
        } else {
            f64::INFINITY
        };
        let at_warm = self.at_warm.as_ref();
        let stats_warm = at_warm.map(|w| w.medium).unwrap_or_default();
        let stats_end = *self.medium.stats();
        let background = self.background.as_ref();
        let background_collided = background.map_or(0, |b| b.collided_in_window(&self.medium));
        let copies =
            (self.embeddings_sent() - at_warm.map_or(0, |w| w.embeddings_sent)) * (n as u64 - 1);
        let collided_warm = at_warm.map(|w| w.collided.clone()).unwrap_or_default();
        let node_collisions_per_s = self
            .node_collided()
            .iter()
            .enumerate()
            .map(|(i, c)| (c - collided_warm.get(i).copied().unwrap_or(0)) as f64 / secs)
            .collect();
        let ended = self.end;
        let nodes = &self.nodes;
        let two_hop_slot_conflicts = self.spatial.topology().two_hop_conflicts(&slots, |i| {
            nodes[i].join <= ended && nodes[i].leave >= ended
        });
        let merge = self.spatial.merges();
        let oracle_goodput_per_s = self.spatial.oracle_goodput_per_s();
        let local_goodput_per_s = self.local_received as f64 / secs;
        let parity: Vec<u8> = self
            .nodes
            .iter_mut()
            .map(|node| {
                let local = node.local(ended);
                node.endpoint.scheduler_status(local).parity
            })
            .collect();
        Report {
            scheduler: config.endpoint.scheduler.as_str().to_string(),
            n,
            seed: config.seed,
            phy_rate_mbps: config.medium.phy.rate.mbps(),
            datagrams_per_embedding: bound.datagrams,
            t_emb_s: bound.t_emb_us / 1e6,
            capacity_per_s: bound.capacity,
            bound_per_s: bound.bound,
            goodput_per_s: goodput,
            efficiency: goodput / bound.bound,
            access: config.medium.phy.access.as_str().to_string(),
            interference_floor_dbm: config.medium.receiver.interference_floor_dbm,
            dtype: config.dtype,
            capacity_phys_per_s: bound.capacity_phys,
            bound_phys_per_s: bound.bound_phys,
            efficiency_phys: goodput / bound.bound_phys,
            aoi_mean_ms: self.ages.mean(),
            aoi_p99_ms: self.ages.quantile(0.99),
            aoi_reference_ms,
            jain: jain(&rates),
            collisions_per_s: (stats_end.collided - stats_warm.collided - background_collided)
                as f64
                / secs,
            queue_drops_per_s: (self.queue_drops() - at_warm.map_or(0, |w| w.queue_drops)) as f64
                / secs,
            convergence_s: convergence(&self.nodes, self.last_collision, self.end),
            complete_ratio: if copies > 0 {
                total as f64 / copies as f64
            } else {
                0.0
            },
            join_scheduled_s: join_scheduled(&self.nodes),
            leave_reclaimed_s: leave_reclaimed(&self.nodes, self.end),
            drops: drops(&self.nodes),
            transmissions_per_s: (stats_end.transmissions - stats_warm.transmissions) as f64 / secs,
            layout: config.layout.to_string(),
            mobility: config.mobility.to_string(),
            oracle_slots: self.spatial.oracle_slots(),
            oracle_goodput_per_s,
            local_goodput_per_s,
            local_efficiency: if oracle_goodput_per_s > 0.0 {
                local_goodput_per_s / oracle_goodput_per_s
            } else {
                f64::NAN
            },
            oracle_aoi_mean_ms: self.spatial.oracle_aoi_mean_ms(),
            local_aoi_mean_ms: self.local_ages.mean(),
            oracle_played: None,
            two_hop_slot_conflicts,
            node_collisions_per_s,
            merges: merge.merges,
            merge_to_no_conflict_s: merge.to_no_conflict_s,
            merge_to_one_time_s: merge.to_one_time_s,
            merges_unresolved: merge.unresolved,
            parity_mean: parity.iter().map(|&m| f64::from(m)).sum::<f64>() / n as f64,
            parity_max: parity.iter().copied().max().unwrap_or(0),
            wall_s: 0.0,
            background: background
                .map(|b| b.report(&self.medium))
                .unwrap_or_default(),
        }
    }
}

/// Jain's fairness index of `rates`: (sum x)^2 / (n sum x^2), 0 when all are 0.
fn jain(rates: &[f64]) -> f64 {
    let sum: f64 = rates.iter().sum();
    let sq: f64 = rates.iter().map(|r| r * r).sum();
    if sq > 0.0 {
        sum * sum / (rates.len() as f64 * sq)
    } else {
        0.0
    }
}

/// Datagram drops summed over the endpoints, by reason, only reasons that occurred.
fn drops(nodes: &[Node]) -> Vec<(DropReason, u64)> {
    let mut drops: Vec<(DropReason, u64)> =
        DropReason::ALL.iter().map(|&reason| (reason, 0)).collect();
    for node in nodes {
        for (slot, (_, count)) in drops.iter_mut().zip(node.endpoint.stats().drops.iter()) {
            slot.1 += count;
        }
    }
    drops.retain(|d| d.1 > 0);
    drops
}

/// Convergence, seconds from the start: the time after which the medium has no collision
/// and every present sender sends steadily, each interval between its consecutive messages
/// within 10 % of its median interval over the last quarter of the run. `None` when that does
/// not hold over the last quarter (it never settled). Intervals, not per-window counts, so
/// that it resolves the slow per-robot rates of a large team.
fn convergence(nodes: &[Node], last_collision: Option<u64>, end: u64) -> Option<f64> {
    let settled = last_disturbance(nodes, end, 0.1, RATE_WINDOW)?.max(last_collision.unwrap_or(0));
    (settled < end - end / 4).then(|| settled as f64 / 1e6)
}

/// Sends over which a sender's rate is averaged for convergence: enough that one camera
/// frame falling into the next slot (one doubled interval) is not a change of rate.
const RATE_WINDOW: usize = 20;

/// The last time any sender present at the end had a rate off its final one: the start of
/// the latest run of `window` consecutive send intervals whose mean is off the median
/// interval of the last quarter of the run by more than `tolerance` (or its first send).
/// `None` when a sender sent too little in the last quarter to tell.
fn last_disturbance(nodes: &[Node], end: u64, tolerance: f64, window: usize) -> Option<u64> {
    let tail = end - end / 4;
    let mut last = 0;
    for node in nodes.iter().filter(|x| x.leave >= end) {
        let intervals: Vec<u64> = node.sends.windows(2).map(|w| w[1] - w[0]).collect();
        let mut tail_intervals: Vec<u64> = node
            .sends
            .windows(2)
            .filter(|w| w[0] >= tail)
            .map(|w| w[1] - w[0])
            .collect();
        if tail_intervals.len() < 2 {
            return None;
        }
        tail_intervals.sort_unstable();
        let median = tail_intervals[tail_intervals.len() / 2] as f64;
        let window = window.min(intervals.len());
        for (k, run) in intervals.windows(window).enumerate() {
            let mean = run.iter().sum::<u64>() as f64 / window as f64;
            if (mean - median).abs() > tolerance * median {
                last = last.max(node.sends[k + 1]);
            }
        }
        last = last.max(node.sends.first().copied().unwrap_or(end));
    }
    Some(last)
}

/// For a node that leaves before the end: how long after the earliest leave the remaining
/// senders' cycle was last disturbed (within 2 %: a shrinking cycle changes every interval
/// by 1 / F), that is, when its slot was reclaimed and the cycle closed up.
fn leave_reclaimed(nodes: &[Node], end: u64) -> Option<f64> {
    let left = nodes.iter().map(|x| x.leave).filter(|&l| l < end).min()?;
    let last = last_disturbance(nodes, end, 0.02, 1)?;
    Some(last.saturating_sub(left) as f64 / 1e6)
}

/// The longest start-to-first-send time among the nodes that start late.
fn join_scheduled(nodes: &[Node]) -> Option<f64> {
    nodes
        .iter()
        .filter(|x| x.join > 0)
        .map(|x| {
            x.sends
                .first()
                .map_or(f64::INFINITY, |&s| (s - x.join) as f64 / 1e6)
        })
        .reduce(f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn short(n: usize, seed: u64) -> SwarmConfig {
        SwarmConfig {
            warmup_s: 1.0,
            duration_s: 3.0,
            endpoint: EndpointConfig {
                scheduler: SchedulerKind::Naive,
                parity_fragments: 0,
                ..EndpointConfig::default()
            },
            ..SwarmConfig::new(n, seed)
        }
    }

    #[test]
    fn below_capacity_naive_delivers_most_embeddings_fresh() {
        let r = run(&short(3, 1)).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(r.datagrams_per_embedding, 5);
        assert!((r.t_emb_s - 0.0094).abs() < 0.0005, "{}", r.t_emb_s);
        assert_eq!(r.bound_per_s, 45.0);
        // Without parity the schemes' bound is the physical one.
        assert_eq!(r.efficiency_phys, r.efficiency);
        assert_eq!((r.bound_phys_per_s, r.access.as_str()), (45.0, "dcf"));
        assert!(r.efficiency > 0.7 && r.efficiency <= 1.0, "{r:?}");
        assert!(
            r.aoi_mean_ms > 40.0 && r.aoi_mean_ms < 2.0 * r.aoi_reference_ms,
            "{r:?}"
        );
        assert!(r.aoi_p99_ms >= r.aoi_mean_ms);
        assert!(r.jain > 0.9, "{r:?}");
        assert_eq!(r.queue_drops_per_s, 0.0);
    }

    #[test]
    fn above_capacity_naive_collapses() {
        let r = run(&short(12, 2)).unwrap_or_else(|e| panic!("{e}"));
        assert!(r.efficiency < 0.5, "{r:?}");
        assert!(r.collisions_per_s > 50.0, "{r:?}");
        assert!(r.convergence_s.is_none());
    }

    #[test]
    fn a_late_joiner_and_a_leaver() {
        let mut config = short(3, 4);
        config.presence = vec![
            Presence {
                join_s: 0.0,
                leave_s: Some(2.0),
            },
            Presence {
                join_s: 2.5,
                leave_s: None,
            },
        ];
        let r = run(&config).unwrap_or_else(|e| panic!("{e}"));
        // Over the window [1 s, 4 s): 0 -> 2 for 1 s, 1 -> 2 for 1.5 s, 2 -> 0 for 1 s and
        // 2 -> 1 for 1.5 s: at most 15 x 5 = 75 embeddings, G <= 75 / 2 / 3 = 12.5.
        assert!(r.goodput_per_s > 8.0 && r.goodput_per_s <= 12.5, "{r:?}");
        assert!(r.jain < 0.95, "{r:?}");
        // Ages are measured only while both ends are present: no 3 s gaps.
        assert!(r.aoi_mean_ms < 200.0 && r.aoi_p99_ms < 1000.0, "{r:?}");
        assert!(r.convergence_s.is_none_or(|c| c >= 2.0), "{r:?}");
    }

    #[test]
    fn same_seed_same_report() {
        let strip = |mut r: Report| {
            r.wall_s = 0.0;
            r
        };
        let a = run(&short(4, 7)).map(strip);
        let b = run(&short(4, 7)).map(strip);
        assert_eq!(a, b);
        assert!(run(&short(1, 7)).is_err());
        assert_eq!(Layout::parse("line:20"), Ok(Layout::Line { spacing: 20.0 }));
        // Moving, seeded: the same report twice, another seed another.
        let moving = |seed| {
            let mut c = short(6, seed);
            c.layout = Layout::Random { side: 80.0 };
            c.mobility = Mobility::Waypoint { speed: 5.0 };
            run(&c).map(strip)
        };
        let m = moving(3);
        assert!(
            m.as_ref().is_ok_and(|r| r.mobility == "waypoint:5"),
            "{m:?}"
        );
        assert_eq!(m, moving(3));
        assert_ne!(m, moving(4));
    }

    #[test]
    fn layouts_and_mobility_parse_with_one_line_errors_and_place_nodes() {
        assert_eq!(
            Layout::parse("random:100"),
            Ok(Layout::Random { side: 100.0 })
        );
        assert_eq!(
            Layout::parse("clusters:3:60"),
            Ok(Layout::Clusters {
                groups: 3,
                gap: 60.0
            })
        );
        let layouts = [
            "grid:x",
            "ring:5",
            "random",
            "random:-1",
            "clusters:0:50",
            "clusters:2",
            "clusters:2:x",
            "line:nan",
            "",
        ]
        .map(|bad| ("layout", bad, Layout::parse(bad).err()));
        let mobilities = [
            "walk:1",
            "waypoint",
            "waypoint:0",
            "cross:-1",
            "cross:inf",
            "cross:x",
        ]
        .map(|bad| ("mobility", bad, Mobility::parse(bad).err()));
        for (what, bad, e) in layouts.into_iter().chain(mobilities) {
            let e = e.unwrap_or_default();
            assert!(
                e.starts_with(&format!("{what} `{bad}`")) && !e.contains('\n'),
                "{e}"
            );
        }
        for text in [
            "clique",
            "line:15",
            "grid:20",
            "random:100",
            "clusters:2:60",
        ] {
            let layout = Layout::parse(text).unwrap_or(Layout::Clique);
            assert_eq!(layout.to_string(), text);
        }
        let square = Layout::Random { side: 50.0 };
        let p = square.positions(100, 7);
        let area = square.area(&p);
        assert!(p.iter().all(|q| area.contains(q)));
        assert_eq!(p, square.positions(100, 7));
        assert_ne!(p, square.positions(100, 8));
        // Two groups of 4, 60 m apart: node 0, 2, 4, 6 in the first, a 2 x 2 grid 5 m apart.
        let c = Layout::Clusters {
            groups: 2,
            gap: 60.0,
        }
        .positions(8, 1);
        assert_eq!(
            (c[0], c[2]),
            (Position::new(-2.5, -2.5), Position::new(2.5, -2.5))
        );
        assert_eq!(
            (c[1], c[7]),
            (Position::new(57.5, -2.5), Position::new(62.5, 2.5))
        );
    }

    #[test]
    fn spatial_figures_in_a_clique_and_on_a_line() {
        // One collision domain: everyone in range, so the oracle is every node once per cycle
        // of N slots, and the local figures are the whole swarm's.
        let r = run(&short(4, 2)).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(r.oracle_slots, 4.0);
        assert!((r.local_goodput_per_s - 3.0 * r.goodput_per_s).abs() < 1e-9);
        assert!((r.local_efficiency - r.efficiency).abs() < 1e-9, "{r:?}");
        assert!((r.local_aoi_mean_ms - r.aoi_mean_ms).abs() < 1e-9);
        assert_eq!((r.two_hop_slot_conflicts, r.merges), (0, 0));
        let per_node: f64 = r.node_collisions_per_s.iter().sum();
        assert!((per_node - r.collisions_per_s).abs() < 1e-9 && r.node_collisions_per_s.len() == 4);
        // Five nodes 40 m apart on a line: each hears only its neighbours, so the colouring
        // needs three slots, and the oracle counts 8 ordered in-range pairs.
        let mut line = short(5, 3);
        line.layout = Layout::Line { spacing: 40.0 };
        line.medium.propagation = Propagation::LogDistance {
            tx_dbm: 16.0,
            pl_1m_db: 46.7,
            exponent: 3.0,
            shadowing_sigma_db: 0.0,
        };
        line.play_oracle = true;
        let r = run(&line).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(r.oracle_slots, 3.0);
        // Played, nodes 0 and 3 share a slot, and 3 is 80 m from 1, which hears 0 from 40 m:
        // 9 dB under it, enough to lose frames the analytic oracle counts as delivered.
        let played = r.oracle_played.map_or(0.0, |p| p.goodput_per_s);
        assert!(played > 0.0 && played < r.oracle_goodput_per_s, "{r:?}");
        assert!(r.oracle_goodput_per_s > 8.0 * 14.0 && r.oracle_goodput_per_s <= 8.0 * 15.0);
        assert!(
            r.local_goodput_per_s > 0.0 && r.local_efficiency <= 1.0,
            "{r:?}"
        );
        let mut moving = short(3, 1);
        moving.mobility = Mobility::Cross { speed: 1.0 };
        assert_eq!(run(&moving), Err(SwarmError::MobilityInClique));
    }

    /// Two groups of 3, 200 m apart, crossing at 50 m/s: apart, then one component.
    fn crossing(scheduler: SchedulerKind) -> SwarmConfig {
        let mut c = short(6, 5);
        c.endpoint.scheduler = scheduler;
        c.layout = Layout::Clusters {
            groups: 2,
            gap: 200.0,
        };
        c.mobility = Mobility::Cross { speed: 50.0 };
        c
    }

    #[test]
    fn crossing_groups_merge() {
        let mut c = crossing(SchedulerKind::Naive);
        c.play_oracle = true;
        let r = run(&c).unwrap_or_else(|e| panic!("{e}"));
        assert!(r.merges >= 1, "{r:?}");
        // The oracle is played on standing layouts only.
        assert_eq!(r.oracle_played, None);
        // Naive holds no slot, so no merge ever has a conflict, or two times among holders.
        assert_eq!(
            (
                r.merge_to_no_conflict_s,
                r.merge_to_one_time_s,
                r.merges_unresolved
            ),
            (Some(0.0), Some(0.0), 0)
        );
        assert_eq!(r.two_hop_slot_conflicts, 0);
    }

    #[test]
    fn a_merge_of_two_tdma_teams_ends_only_on_one_time() {
        // With tdma each group keeps its own time (random origins, up to 1000 s apart)
        // until time sync merges them; a merge is not over before that.
        let mut c = crossing(SchedulerKind::Tdma);
        c.duration_s = 6.0;
        let r = run(&c).unwrap_or_else(|e| panic!("{e}"));
        assert!(r.merges >= 1, "{r:?}");
        let one_time = r.merge_to_one_time_s.expect("the teams reach one time");
        let ended = r.merge_to_no_conflict_s.expect("the merge ends");
        assert!(one_time > 0.0 && ended >= one_time, "{one_time} {ended}");
        assert_eq!(r.merges_unresolved, 0, "{r:?}");
    }

    #[test]
    fn a_background_at_load_zero_changes_nothing() {
        let strip = |mut r: Report| {
            r.wall_s = 0.0;
            r
        };
        let plain = run(&short(3, 5)).map(strip);
        let zero = SwarmConfig {
            background: "load:0,stations:4,ac:vo".parse().ok(),
            ..short(3, 5)
        };
        let zero = run(&zero).map(strip);
        assert_eq!(zero, plain);
        let json = |r: &Result<Report, SwarmError>| {
            crate::sweep::json(std::slice::from_ref(
                r.as_ref().unwrap_or_else(|e| panic!("{e}")),
            ))
            .unwrap_or_default()
        };
        assert_eq!(json(&zero), json(&plain));
    }

    #[test]
    fn a_background_takes_airtime_and_never_reaches_the_endpoints() {
        let config = SwarmConfig {
            background: "load:0.3,stations:2".parse().ok(),
            ..short(3, 5)
        };
        let r = run(&config).unwrap_or_else(|e| panic!("{e}"));
        let b = &r.background;
        assert_eq!(
            b.spec.as_deref(),
            Some("load:0.3,stations:2,ac:be,size:1000")
        );
        assert!(b.offered_airtime > 0.2 && b.offered_airtime < 0.4, "{b:?}");
        assert!(b.delivered_per_s > 0.5 * b.offered_per_s, "{b:?}");
        assert!(b.delay_mean_ms.is_some() && b.delay_p99_ms >= b.delay_mean_ms);
        // Zero-filled frames would be dropped as BadMagic if an endpoint saw them.
        assert!(r.drops.iter().all(|d| d.0 != DropReason::BadMagic), "{r:?}");
        let plain = run(&short(3, 5)).unwrap_or_else(|e| panic!("{e}"));
        assert_ne!(r.aoi_mean_ms, plain.aoi_mean_ms);
    }

    #[test]
    fn age_histogram_of_a_ramp() {
        let mut h = AgeHistogram::new();
        h.add_ramp(0, 100_000);
        assert!((h.mean() - 50.0).abs() < 1e-9);
        assert!((h.quantile(0.99) - 99.0).abs() <= AGE_BIN_MS);
        h.add_ramp(5, 5);
        let mut far = AgeHistogram::new();
        far.add_ramp(200_000_000, 200_001_000);
        assert!(far.quantile(0.5) > 0.0);
    }
}
