//! The sans-IO endpoint: one robot's side of the protocol.
//!
//! The driver (daemon, simulator, test) owns the socket and the clock and calls:
//!
//! - [`Endpoint::publish`] when the camera pipeline has a new embedding;
//! - [`Endpoint::handle_datagram`] for every datagram received;
//! - [`Endpoint::poll_transmit`] after any of the calls here, repeatedly until it returns
//!   `None`, sending each datagram it writes;
//! - [`Endpoint::handle_timeout`] once [`Endpoint::poll_timeout`]'s deadline has passed;
//! - [`Endpoint::poll_event`] until `None`, to collect what happened.
//!
//! Invariants: no input makes a method panic; every datagram handed in is either accepted
//! or counted under one [`DropReason`]; memory is bounded by the configuration (peers,
//! reassembly bytes, queued events); an embedding is delivered at most once, complete and
//! verified, and never after a newer one from the same sender.

use core::fmt;
use core::time::Duration;
use std::collections::VecDeque;

use crate::airtime::Phy;
use crate::auth::{Auth, KeyId, Sealer};
use crate::fragment::{layout, Outgoing};
use crate::message::{self, Dtype, Embedding, MAX_MESSAGE_LEN};
use crate::peer::{EpochStatus, Finished, Lookup, Peer, PeerTable};
use crate::reassembly::{Insert, MessageKey, Reassembler, ReassemblyLimits};
use crate::scheduler::{self, Scheduler, SchedulerKind, SchedulerStatus, Setup, TdmaConfig};
use crate::stats::{adjust, bump, EndpointStats};
use crate::time::duration_micros;
use crate::wire::{Header, Kind, ScheduleBlock, CRC_LEN, HEADER_LEN, MAX_TOTAL_FRAGMENTS, TAG_LEN};
use crate::EmbeddingShape;
use crate::{DropReason, Instant};

mod parity;
mod rotation;
pub use parity::{BadParity, ParitySetting, DEFAULT_MAX_ADAPTIVE_PARITY, MAX_PARITY};
pub use rotation::KeyChange;

/// The largest UDP payload over IPv4 (65 535 less the IPv4 and UDP headers): the bound on
/// `max_datagram_payload`. One 802.11 frame carries less:
/// [`crate::airtime::MAX_MSDU_UDP_PAYLOAD`].
pub const MAX_IPV4_UDP_PAYLOAD: usize = 65_507;

/// The smallest `max_datagram_payload` the daemon and the tools accept: the largest
/// embedding must fit the 192 fragments a message may have (`docs/deployment.md`).
pub const MIN_DATAGRAM_PAYLOAD: usize = 1024;

/// A robot's node id, unique within its team.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct NodeId(pub u32);

impl fmt::Display for NodeId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.0)
    }
}

/// Who this endpoint is.
#[derive(Clone, Debug)]
pub struct Identity {
    /// The node id, unique within the team.
    pub node_id: NodeId,
    /// The boot epoch: fresh randomness from the operating system at every start (never a
    /// constant, never derived from the node id), so that datagram nonces never repeat
    /// across restarts.
    pub boot_epoch: u64,
    /// How datagrams are protected.
    pub auth: Auth,
}

/// Configuration of an endpoint. `Default` gives values that need no tuning.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct EndpointConfig {
    /// The largest UDP payload of a datagram, sent or accepted (default 1400, so a
    /// datagram never needs IP fragmentation on a 1500-byte MTU). Every node of a team
    /// should use the same value: larger datagrams are dropped as oversized.
    pub max_datagram_payload: usize,
    /// Parity fragments per embedding message (m); any k of the k + m fragments recover it
    /// (default 1: with 2 % loss plus bursts it lifts complete embeddings from 88 % to 98 %
    /// and cuts the p99 age by a fifth, for one more datagram per message; see
    /// docs/benchmarks.md). With [`EndpointConfig::adaptive_parity`], the most a message
    /// carries.
    pub parity_fragments: u8,
    /// Choose the parity count per message from the reception reports peers send about
    /// this node, between 0 and [`EndpointConfig::parity_fragments`] (default false: always
    /// `parity_fragments`). Only `tdma` has reception reports; the other schedulers send
    /// `parity_fragments` either way. The rule is in docs/scheduling.md, "Adaptive parity".
    pub adaptive_parity: bool,
    /// Limits on incomplete messages.
    pub reassembly: ReassemblyLimits,
    /// A peer not heard from for this long is reported lost (TDMA: at least four cycles,
    /// so that a long cycle loses no live peer).
    pub peer_timeout: Duration,
    /// Most peers remembered.
    pub max_peers: usize,
    /// Most events queued for the caller; past it the oldest are discarded and counted.
    pub max_events: usize,
    /// The camera rate in hertz: the embedding rate each robot wants (default
    /// [`DEFAULT_CAMERA_RATE_HZ`]). The one owner of that rate: every scheduler and the
    /// simulator's cameras read it here.
    pub camera_rate_hz: u32,
    /// The transmit scheduler (default `tdma`).
    pub scheduler: SchedulerKind,
    /// The PHY the team broadcasts with (default 5 GHz OFDM at 6 Mbit/s); schedulers size
    /// slots and estimate load from it.
    pub phy: Phy,
    /// The TDMA scheduler's settings.
    pub tdma: TdmaConfig,
    /// The message length TDMA slots are sized for (default [`NOMINAL_MESSAGE_LEN`], a
    /// 128 x 24 f16 CoViS-Net embedding). Longer messages are still sent, overrunning.
    pub slot_message_len: usize,
    /// The oldest capture time, behind network time, an embedding may have (default 1 s):
    /// older ones are not delivered (`capture_too_old`) nor published. Also how old a
    /// network-time stamp proving a new boot epoch may be.
    pub max_embedding_age: Duration,
    /// How far ahead of network time a capture time may be (default 1 s): further ones are
    /// not delivered (`capture_in_future`) nor published.
    pub max_capture_lead: Duration,
}

/// The camera rate a robot runs at unless configured otherwise, in hertz.
pub const DEFAULT_CAMERA_RATE_HZ: u32 = 15;

/// Length of the message of the deployed 128 x 24 f16 embedding with an 11-byte model id.
pub const NOMINAL_MESSAGE_LEN: usize = nominal_message_len(Dtype::F16);

/// Length of the message of the deployed 128 x 24 embedding in `dtype` with an 11-byte model
/// id (u8: with its 24 scale and offset pairs): what [`EndpointConfig::slot_message_len`]
/// should be for a team that sends in `dtype`.
pub const fn nominal_message_len(dtype: Dtype) -> usize {
    let quantization = match dtype {
        Dtype::U8 => 8 * EmbeddingShape::DEPLOYED.features,
        _ => 0,
    };
    crate::message::MESSAGE_FIXED_LEN + 11 + EmbeddingShape::DEPLOYED.byte_len(dtype) + quantization
}

impl Default for EndpointConfig {
    fn default() -> Self {
        EndpointConfig {
            max_datagram_payload: 1400,
            parity_fragments: 1,
            adaptive_parity: false,
            reassembly: ReassemblyLimits::default(),
            peer_timeout: Duration::from_secs(1),
            max_peers: 256,
            max_events: 1024,
            camera_rate_hz: DEFAULT_CAMERA_RATE_HZ,
            scheduler: SchedulerKind::default(),
            phy: Phy::default(),
            tdma: TdmaConfig::default(),
            slot_message_len: NOMINAL_MESSAGE_LEN,
            max_embedding_age: Duration::from_secs(1),
            max_capture_lead: Duration::from_secs(1),
        }
    }
}

/// Why a configuration was refused.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ConfigError {
    /// The camera rate (Hz) is outside 1..=1000.
    CameraRate(u32),
    /// `max_datagram_payload` exceeds [`MAX_IPV4_UDP_PAYLOAD`].
    PayloadAboveUdp(usize),
    /// `max_datagram_payload` with this many parity fragments cannot carry the largest
    /// valid embedding in [`MAX_TOTAL_FRAGMENTS`] fragments.
    PayloadTooSmall {
        /// The configured largest datagram payload.
        max_datagram_payload: usize,
        /// The configured parity fragments.
        parity_fragments: u8,
    },
    /// `max_peers`, `max_events` or a reassembly count is zero.
    ZeroLimit,
    /// The reassembly byte limit cannot hold the largest valid embedding message.
    ReassemblyTooSmall {
        /// The configured limit.
        max_bytes: usize,
        /// The largest valid message with its parity, as cut.
        needed: usize,
    },
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ConfigError::CameraRate(hz) => write!(f, "camera rate {hz} Hz is outside 1..=1000"),
            ConfigError::PayloadAboveUdp(payload) => write!(
                f,
                "max_datagram_payload {payload} exceeds the largest UDP payload {MAX_IPV4_UDP_PAYLOAD}"
            ),
            ConfigError::PayloadTooSmall {
                max_datagram_payload,
                parity_fragments,
            } => write!(
                f,
                "max_datagram_payload {max_datagram_payload} with {parity_fragments} parity \
                 fragments cannot carry the largest embedding (S=256, F=96, f32) in \
                 {MAX_TOTAL_FRAGMENTS} fragments; raise it"
            ),
            ConfigError::ZeroLimit => {
                f.write_str("max_peers, max_events and the reassembly counts must be at least 1")
            }
            ConfigError::ReassemblyTooSmall { max_bytes, needed } => write!(
                f,
                "reassembly max_bytes {max_bytes} cannot hold the largest valid embedding \
                 message ({needed} bytes with parity)"
            ),
        }
    }
}

impl std::error::Error for ConfigError {}

/// Why [`Endpoint::publish`] refused an embedding.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum PublishError {
    /// An f16 or f32 tensor value is NaN or infinite.
    NonFiniteTensor {
        /// The index of the first such element.
        element: usize,
    },
    /// The capture time is older than `max_embedding_age` by this endpoint's network time:
    /// every receiver would drop it.
    CaptureTooOld {
        /// The capture time given, microseconds of network time.
        capture_time_us: u64,
        /// This endpoint's network time when it was published.
        network_time_us: u64,
        /// [`EndpointConfig::max_embedding_age`].
        max_age: Duration,
    },
    /// The capture time is further ahead than `max_capture_lead` of this endpoint's network
    /// time (an absurd time such as `2^64 - 1`): every receiver would drop it.
    CaptureInFuture {
        /// The capture time given, microseconds of network time.
        capture_time_us: u64,
        /// This endpoint's network time when it was published.
        network_time_us: u64,
        /// [`EndpointConfig::max_capture_lead`].
        max_lead: Duration,
    },
}

impl fmt::Display for PublishError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PublishError::NonFiniteTensor { element } => write!(
                f,
                "tensor element {element} is NaN or infinite: only finite values can be published"
            ),
            PublishError::CaptureTooOld {
                capture_time_us,
                network_time_us,
                max_age,
            } => write!(
                f,
                "capture_time_us {capture_time_us} is more than {} ms older than network time \
                 {network_time_us}",
                max_age.as_millis()
            ),
            PublishError::CaptureInFuture {
                capture_time_us,
                network_time_us,
                max_lead,
            } => write!(
                f,
                "capture_time_us {capture_time_us} is more than {} ms ahead of network time \
                 {network_time_us}",
                max_lead.as_millis()
            ),
        }
    }
}

impl std::error::Error for PublishError {}

/// Where a capture time lies against network time `network_us`, by `config`'s bounds.
fn capture_check(
    config: &EndpointConfig,
    capture_us: u64,
    network_us: u64,
) -> Result<(), DropReason> {
    if capture_us < network_us.saturating_sub(duration_micros(config.max_embedding_age)) {
        Err(DropReason::CaptureTooOld)
    } else if capture_us > network_us.saturating_add(duration_micros(config.max_capture_lead)) {
        Err(DropReason::CaptureInFuture)
    } else {
        Ok(())
    }
}

impl EndpointConfig {
    /// Shard bytes each datagram has room for, given the trailer and schedule budget.
    fn room(&self, trailer_len: usize, schedule_budget: usize) -> usize {
        self.max_datagram_payload
            .saturating_sub(HEADER_LEN + trailer_len + schedule_budget)
    }

    /// Datagram lengths of a message of `message_len` bytes when the first datagram carries
    /// a schedule block of `budget` bytes: its data datagrams in send order, and the length
    /// of each parity datagram.
    fn datagram_lens(
        &self,
        message_len: usize,
        trailer_len: usize,
        budget: usize,
    ) -> (Vec<usize>, usize) {
        let room = self.room(trailer_len, budget);
        let Some((k, shard_len)) = layout(message_len, room, self.parity_fragments) else {
            return (Vec::new(), 0);
        };
        let data = (0..k)
            .map(|i| HEADER_LEN + shard_len + trailer_len + if i == 0 { budget } else { 0 })
            .collect();
        (data, HEADER_LEN + shard_len + trailer_len)
    }

    /// Checks that the largest valid embedding can be sent and the limits are usable.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.camera_rate_hz == 0 || self.camera_rate_hz > 1000 {
            return Err(ConfigError::CameraRate(self.camera_rate_hz));
        }
        if self.max_datagram_payload > MAX_IPV4_UDP_PAYLOAD {
            return Err(ConfigError::PayloadAboveUdp(self.max_datagram_payload));
        }
        let budget = scheduler::schedule_budget(self.scheduler);
        // The largest valid message, as cut in either auth mode (their trailers differ).
        let mut largest = 0;
        for trailer_len in [TAG_LEN, CRC_LEN] {
            let room = self.room(trailer_len, budget);
            let Some((k, shard_len)) = layout(MAX_MESSAGE_LEN, room, self.parity_fragments) else {
                return Err(ConfigError::PayloadTooSmall {
                    max_datagram_payload: self.max_datagram_payload,
                    parity_fragments: self.parity_fragments,
                });
            };
            largest = largest.max(usize::from(k + self.parity_fragments) * shard_len);
        }
        let r = &self.reassembly;
        if self.max_peers == 0
            || self.max_events == 0
            || r.max_partials == 0
            || r.max_partials_per_peer == 0
        {
            return Err(ConfigError::ZeroLimit);
        }
        if r.max_bytes < largest {
            return Err(ConfigError::ReassemblyTooSmall {
                max_bytes: r.max_bytes,
                needed: largest,
            });
        }
        Ok(())
    }
}

/// A complete, verified embedding from a peer.
#[derive(Clone, Debug, PartialEq)]
pub struct ReceivedEmbedding {
    /// The sender.
    pub peer: NodeId,
    /// The sender's message sequence number (within its boot epoch).
    pub sequence: u32,
    /// When its last needed fragment arrived, on this endpoint's clock.
    pub received_at: Instant,
    /// The embedding; its capture time is in the sender's network time.
    pub embedding: Embedding,
}

/// Something the caller should know about, from [`Endpoint::poll_event`].
#[derive(Clone, Debug, PartialEq)]
pub enum Event {
    /// A sender was heard for the first time, or again after being lost.
    PeerJoined {
        /// The peer.
        peer: NodeId,
    },
    /// A known peer was heard with a new boot epoch: it restarted.
    PeerRestarted {
        /// The peer.
        peer: NodeId,
    },
    /// A peer has not been heard for the peer timeout.
    PeerLost {
        /// The peer.
        peer: NodeId,
    },
    /// A peer's embedding arrived complete.
    EmbeddingReceived(ReceivedEmbedding),
}

/// What an endpoint knows of one peer, from [`Endpoint::peers`].
#[derive(Clone, Debug, PartialEq)]
pub struct PeerInfo {
    /// The peer's node id.
    pub node_id: NodeId,
    /// Its current boot epoch.
    pub boot_epoch: u64,
    /// When it was last heard, on this endpoint's clock.
    pub last_heard: Instant,
    /// Whether it is currently reported lost.
    pub lost: bool,
    /// Datagrams accepted from it (this epoch and earlier).
    pub datagrams_accepted: u64,
    /// Embeddings delivered from it.
    pub embeddings_received: u64,
    /// Counters its loss rate is taken over: its last up to [`crate::REPLAY_WINDOW`]
    /// datagram counters up to the highest accepted, none before the first accepted in its
    /// current epoch (`docs/protocol.md`, "Link quality").
    pub loss_window: u64,
    /// Of the [`PeerInfo::loss_window`] counters, those never accepted.
    pub loss_missed: u64,
    /// Counters below its highest accepted never accepted, over every epoch.
    pub datagrams_missed: u64,
    /// Its embeddings delivered per second, in the second before the current
    /// [`crate::link::RATE_INTERVAL`].
    pub receive_rate_hz: f64,
    /// The schedule block of its latest datagram that carried one.
    pub schedule: Option<ScheduleBlock>,
    /// The key its latest accepted datagram was sealed with (`None` when insecure).
    pub key: Option<KeyId>,
}

impl PeerInfo {
    /// The fraction of its loss window never accepted (0 for an empty window).
    pub fn loss_rate(&self) -> f64 {
        crate::link::loss_rate(self.loss_missed, self.loss_window)
    }
}

/// One robot's protocol state. See the module documentation for the calling discipline.
pub struct Endpoint {
    config: EndpointConfig,
    node_id: NodeId,
    boot_epoch: u64,
    sealer: Sealer,
    scheduler: Box<dyn Scheduler>,
    room: usize,
    next_counter: u64,
    next_sequence: u32,
    pending: Option<Embedding>,
    outgoing: Outgoing,
    peers: PeerTable,
    reassembler: Reassembler,
    events: VecDeque<Event>,
    stats: EndpointStats,
    scratch: Vec<u8>,
    schedule_in: ScheduleBlock,
    schedule_out: ScheduleBlock,
    /// Parity fragments of the latest message loaded (before the first: the configured
    /// count).
    parity: u8,
    /// Whether the scheduler keeps a team network time and stamps it (a schedule block in
    /// first fragments and beacons): only then are epochs proved by stamps and capture
    /// times checked on receipt (`naive` and `limeric` run on each node's own clock).
    synced_clock: bool,
}

impl Endpoint {
    /// Creates an endpoint. `seed` feeds the scheduler's random choices (use fresh
    /// randomness in production and a fixed value in tests); `now` is the current time.
    pub fn new(
        config: EndpointConfig,
        identity: Identity,
        seed: u64,
        now: Instant,
    ) -> Result<Endpoint, ConfigError> {
        config.validate()?;
        let sealer = Sealer::new(&identity.auth);
        let budget = scheduler::schedule_budget(config.scheduler);
        let (data_datagrams, parity_datagram) =
            config.datagram_lens(config.slot_message_len, sealer.trailer_len(), budget);
        let setup = Setup {
            node_id: identity.node_id,
            phy: config.phy,
            camera_rate_hz: config.camera_rate_hz,
            tdma: config.tdma.clone(),
            data_datagrams,
            parity_datagram,
            beacon_datagram: HEADER_LEN + budget + sealer.trailer_len(),
            max_parity: config.parity_fragments,
            adaptive_parity: config.adaptive_parity,
            seed,
            now,
        };
        let scheduler = scheduler::build(config.scheduler, setup);
        let room = config.room(sealer.trailer_len(), budget);
        Ok(Endpoint {
            node_id: identity.node_id,
            boot_epoch: identity.boot_epoch,
            sealer,
            scheduler,
            room,
            next_counter: 0,
            next_sequence: 0,
            pending: None,
            outgoing: Outgoing::default(),
            peers: PeerTable::new(config.max_peers, now),
            synced_clock: budget > 0,
            reassembler: Reassembler::new(config.reassembly.clone()),
            events: VecDeque::with_capacity(config.max_events.min(1024)),
            stats: EndpointStats::default(),
            scratch: vec![0; config.max_datagram_payload],
            schedule_in: ScheduleBlock::default(),
            schedule_out: ScheduleBlock::default(),
            parity: config.parity_fragments,
            config,
        })
    }

    /// This endpoint's node id.
    pub fn node_id(&self) -> NodeId {
        self.node_id
    }

    /// This endpoint's boot epoch.
    pub fn boot_epoch(&self) -> u64 {
        self.boot_epoch
    }

    /// True when running without authentication or encryption ([`Auth::Insecure`]).
    /// Drivers must say so loudly wherever they report status.
    pub fn is_insecure(&self) -> bool {
        !self.sealer.seals()
    }

    /// The configuration in force.
    pub fn config(&self) -> &EndpointConfig {
        &self.config
    }

    /// The network time at local time `now`, in microseconds: the team's shared clock
    /// (the local clock for the naive scheduler). Capture times are given in it.
    pub fn network_time(&self, now: Instant) -> u64 {
        self.scheduler.network_time(now)
    }

    /// The scheduler's state: slot, cycle, rate, network offset, conflicts, parity.
    pub fn scheduler_status(&self, now: Instant) -> SchedulerStatus {
        SchedulerStatus {
            parity: self.parity,
            ..self.scheduler.status(now)
        }
    }

    /// Counters.
    pub fn stats(&self) -> &EndpointStats {
        &self.stats
    }

    /// Bytes of shard storage held by incomplete messages (at most
    /// `config.reassembly.max_bytes`).
    pub fn reassembly_bytes(&self) -> usize {
        self.reassembler.bytes_held()
    }

    /// Bytes held by incomplete messages and the spare buffers kept for reuse together (at
    /// most twice `config.reassembly.max_bytes`).
    pub fn reassembly_reserved_bytes(&self) -> usize {
        self.reassembler.bytes_reserved()
    }

    /// Incomplete messages held.
    pub fn reassembly_partials(&self) -> usize {
        self.reassembler.partial_count()
    }

    /// Events waiting for [`Endpoint::poll_event`].
    pub fn queued_events(&self) -> usize {
        self.events.len()
    }

    /// Peers remembered, live or lost (at most `config.max_peers`).
    pub fn peer_count(&self) -> usize {
        self.peers.len()
    }

    /// Every peer remembered, in node id order, its receive rate as at `now`.
    pub fn peers(&self, now: Instant) -> Vec<PeerInfo> {
        self.peers
            .iter()
            .map(|(node_id, p)| {
                let (loss_window, loss_missed) = p.window.loss();
                PeerInfo {
                    node_id,
                    boot_epoch: p.boot_epoch,
                    last_heard: p.last_heard,
                    lost: p.lost,
                    datagrams_accepted: p.datagrams_accepted,
                    embeddings_received: p.embeddings_received,
                    loss_window,
                    loss_missed,
                    datagrams_missed: p.datagrams_missed(),
                    receive_rate_hz: p.delivery_rate.per_second(now),
                    schedule: p.schedule.clone(),
                    key: p.key,
                }
            })
            .collect()
    }

    /// Hands in a new embedding to broadcast. Only the latest is kept: an earlier one not
    /// yet completely sent is abandoned and counted as superseded, since a stale
    /// embedding is worth less than a fresh one. Call [`Endpoint::poll_transmit`] next.
    ///
    /// Refuses (and keeps nothing of) an embedding with a non-finite f16 or f32 value, or
    /// whose capture time lies outside `max_embedding_age` behind to `max_capture_lead`
    /// ahead of [`Endpoint::network_time`]: receivers would drop it.
    #[must_use = "a refused embedding is not sent"]
    pub fn publish(&mut self, now: Instant, embedding: Embedding) -> Result<(), PublishError> {
        if let Some(element) = embedding.first_non_finite() {
            return Err(PublishError::NonFiniteTensor { element });
        }
        let network_time_us = self.network_time(now);
        let capture_time_us = embedding.capture_time_us();
        match capture_check(&self.config, capture_time_us, network_time_us) {
            Err(DropReason::CaptureTooOld) => {
                return Err(PublishError::CaptureTooOld {
                    capture_time_us,
                    network_time_us,
                    max_age: self.config.max_embedding_age,
                })
            }
            Err(_) => {
                return Err(PublishError::CaptureInFuture {
                    capture_time_us,
                    network_time_us,
                    max_lead: self.config.max_capture_lead,
                })
            }
            Ok(()) => {}
        }
        if self.pending.is_some() || self.outgoing.in_progress() {
            bump(&mut self.stats.embeddings_superseded);
            self.outgoing.abandon();
        }
        self.pending = Some(embedding);
        self.scheduler.on_publish(now);
        Ok(())
    }

    /// Writes the next datagram to send at `now` into `buf` and returns its length, or
    /// `None` when nothing is to be sent now. `buf` must hold at least
    /// `config.max_datagram_payload` bytes; a shorter one gets `None`. Call it until it
    /// returns `None` after every other call.
    #[must_use]
    pub fn poll_transmit(&mut self, now: Instant, buf: &mut [u8]) -> Option<usize> {
        let buf = buf.get_mut(..self.config.max_datagram_payload)?;
        if !self.outgoing.in_progress() {
            if self.scheduler.beacon_due(now, self.pending.is_some()) {
                return self.write_beacon(now, buf);
            }
            self.pending.as_ref()?;
        }
        if !self.scheduler.transmit_permitted(now) {
            return None;
        }
        if !self.outgoing.in_progress() {
            let embedding = self.pending.take()?;
            // Refusing to send beats reusing a sequence number: 2^32 messages are nine
            // years at 15 Hz, and a restart starts a new boot epoch.
            let sequence = self.next_sequence;
            self.next_sequence = sequence.checked_add(1)?;
            // At most the configured count, whatever the scheduler asks: validate() proved
            // that every embedding fits with it.
            let parity = self
                .scheduler
                .message_parity(now, self.config.parity_fragments)
                .min(self.config.parity_fragments);
            if !self.outgoing.load(&embedding, sequence, self.room, parity) {
                return None; // Unreachable: validate() proved every embedding fits.
            }
            self.parity = parity;
        }
        let len = self.write_datagram(now, Kind::EmbeddingFragment, buf)?;
        self.outgoing.next += 1;
        bump(&mut self.stats.datagrams_sent);
        let end = !self.outgoing.in_progress();
        if end {
            bump(&mut self.stats.embeddings_sent);
        }
        self.scheduler.on_transmit(now, len, end);
        Some(len)
    }

    /// Writes the next datagram of `kind` into `buf`: the next fragment of the message in
    /// hand, or a beacon; the scheduler's schedule block on a first fragment or a beacon;
    /// sealed under the next counter. Returns its length.
    fn write_datagram(&mut self, now: Instant, kind: Kind, buf: &mut [u8]) -> Option<usize> {
        let o = &self.outgoing;
        let (index, data, total, sequence, shard) = match kind {
            Kind::EmbeddingFragment => (
                o.next,
                o.data_fragments,
                o.total_fragments,
                o.sequence,
                o.shard(o.next),
            ),
            Kind::Beacon => (0, 0, 0, 0, &[][..]),
        };
        let first = kind == Kind::Beacon || index == 0;
        let has_schedule = self
            .scheduler
            .fill_schedule(now, first, &mut self.schedule_out)
            || kind == Kind::Beacon;
        let header = Header {
            kind,
            sealed: self.sealer.seals(),
            has_schedule,
            fragment_index: index,
            data_fragments: data,
            total_fragments: total,
            node_id: self.node_id.0,
            boot_epoch: self.boot_epoch,
            counter: self.next_counter,
            sequence,
        };
        header.emit(buf)?;
        let mut body_len = 0;
        if has_schedule {
            body_len = self.schedule_out.emit(&mut buf[HEADER_LEN..])?;
        }
        let at = HEADER_LEN + body_len;
        buf.get_mut(at..at + shard.len())?.copy_from_slice(shard);
        let len = self.sealer.seal(buf, body_len + shard.len())?;
        // A nonce must never repeat: stop rather than wrap (2^64 datagrams never happen).
        self.next_counter = header.counter.checked_add(1)?;
        Some(len)
    }

    fn write_beacon(&mut self, now: Instant, buf: &mut [u8]) -> Option<usize> {
        let len = self.write_datagram(now, Kind::Beacon, buf)?;
        bump(&mut self.stats.datagrams_sent);
        bump(&mut self.stats.beacons_sent);
        self.scheduler.on_transmit(now, len, true);
        Some(len)
    }

    /// Processes one received datagram (its UDP payload) that arrived at `now`.
    ///
    /// Never panics. A datagram that fails any check is counted under its
    /// [`DropReason`] in [`Endpoint::stats`] and otherwise ignored.
    pub fn handle_datagram(&mut self, now: Instant, datagram: &[u8]) {
        bump(&mut self.stats.datagrams_received);
        if let Err(reason) = self.receive(now, datagram) {
            self.stats.drops.add(reason);
        }
    }

    fn receive(&mut self, now: Instant, datagram: &[u8]) -> Result<(), DropReason> {
        // The scratch buffer leaves `self` for the call (a move of the Vec, no copy), so that
        // the body opened into it may be held across `&mut self` calls.
        let mut scratch = std::mem::take(&mut self.scratch);
        let received = self.receive_into(now, datagram, &mut scratch);
        self.scratch = scratch;
        received
    }

    /// [`Endpoint::receive`], the datagram opened into `scratch`.
    fn receive_into(
        &mut self,
        now: Instant,
        datagram: &[u8],
        scratch: &mut [u8],
    ) -> Result<(), DropReason> {
        if datagram.len() > self.config.max_datagram_payload {
            return Err(DropReason::Oversized);
        }
        let header = Header::parse(datagram)?;
        let node = NodeId(header.node_id);
        if node == self.node_id {
            return Err(DropReason::OwnDatagram);
        }
        // Cheap checks against what we know before paying for authentication.
        let epoch_status = self.precheck(now, node, &header)?;
        let network_us = self.network_time(now);
        let hint = self.peers.get(node).and_then(|p| p.key);
        let (body, key) = self.sealer.open(&header, datagram, scratch, hint)?;
        let mut shard = body;
        let mut has_schedule = false;
        if header.has_schedule {
            let len = ScheduleBlock::parse_into(body, &mut self.schedule_in)?;
            shard = &body[len..];
            has_schedule = true;
        }
        let shard_ok = match header.kind {
            Kind::Beacon => shard.is_empty(),
            Kind::EmbeddingFragment => !shard.is_empty() && shard.len() % 2 == 0,
        };
        if !shard_ok {
            return Err(DropReason::BadFragmentFields);
        }
        let stamp = has_schedule.then_some(self.schedule_in.network_time_us);
        let current = self.peers.get(node);
        if !epoch_proven(
            &self.config,
            self.synced_clock,
            current,
            (now, network_us),
            epoch_status,
            stamp,
        ) {
            return Err(DropReason::UnprovenEpoch);
        }
        // Authentic, fresh and well-formed: the sender is alive.
        let done = self.admit(now, &header, epoch_status, stamp, key)?;
        bump(&mut self.stats.datagrams_accepted);
        self.scheduler.on_datagram(
            now,
            node,
            &header,
            datagram.len(),
            has_schedule.then_some(&self.schedule_in),
        );
        if header.kind == Kind::Beacon {
            return Ok(());
        }
        if let Some(reason) = done {
            return Err(reason);
        }
        let inserted = self
            .reassembler
            .insert(now, &header, shard, &mut self.stats);
        self.apply_given_up();
        let Insert::Complete {
            data,
            data_len,
            recovered,
        } = inserted?
        else {
            return Ok(());
        };
        let decoded = message::decode(&data[..data_len]);
        self.reassembler.recycle(data);
        let key = MessageKey {
            node,
            epoch: header.boot_epoch,
            sequence: header.sequence,
        };
        self.finish(now, key, decoded, recovered)
    }

    /// Takes in what an authentic, fresh and well-formed datagram from `header`'s node says
    /// of it: the peer table (a new peer, a restart, one back from lost), its counter window,
    /// its time stamp and key, its schedule block (in `schedule_in`). Returns why the
    /// datagram's message needs nothing more (already delivered or given up), if so.
    fn admit(
        &mut self,
        now: Instant,
        header: &Header,
        epoch_status: Option<EpochStatus>,
        stamp: Option<u64>,
        key: Option<KeyId>,
    ) -> Result<Option<DropReason>, DropReason> {
        let node = NodeId(header.node_id);
        let events = &mut self.events;
        let stats = &mut self.stats;
        let max_events = self.config.max_events;
        let mut push = |e: Event| push_event(events, max_events, stats, e);
        let peer = match epoch_status {
            None => {
                push(Event::PeerJoined { peer: node });
                self.peers.insert(node, header.boot_epoch, now)
            }
            Some(status) => {
                let peer = self.peers.get_mut(node).ok_or(DropReason::PeerTableFull)?;
                if status == EpochStatus::New {
                    peer.restart(header.boot_epoch);
                    self.reassembler.drop_other_epochs(node, header.boot_epoch);
                    push(Event::PeerRestarted { peer: node });
                }
                if peer.lost {
                    peer.lost = false;
                    push(Event::PeerJoined { peer: node });
                }
                peer
            }
        };
        let missed = peer.datagrams_missed();
        peer.window.mark(header.counter);
        adjust(
            &mut self.stats.datagrams_missed,
            missed,
            peer.datagrams_missed(),
        );
        if let Some(stamp) = stamp {
            peer.note_stamp(stamp);
        }
        peer.accepted(now, key);
        if stamp.is_some() {
            match &mut peer.schedule {
                Some(kept) => kept.copy_from(&self.schedule_in),
                none => *none = Some(self.schedule_in.clone()),
            }
        }
        Ok(PeerTable::already_done(peer, header.sequence))
    }

    /// Delivers the just completed message `key`, or records that it failed decoding.
    fn finish(
        &mut self,
        now: Instant,
        key: MessageKey,
        decoded: Result<Embedding, DropReason>,
        recovered: bool,
    ) -> Result<(), DropReason> {
        let MessageKey {
            node,
            epoch,
            sequence,
        } = key;
        let network_us = self.synced_clock.then(|| self.network_time(now));
        let checked = decoded.and_then(|embedding| {
            if !embedding.is_finite() {
                return Err(DropReason::NonFiniteTensor);
            }
            if let Some(network_us) = network_us {
                capture_check(&self.config, embedding.capture_time_us(), network_us)?;
            }
            Ok(embedding)
        });
        let embedding = match checked {
            Ok(embedding) => embedding,
            Err(reason) => {
                // Nothing was delivered, so nothing is out of order: the sender's other
                // messages go on as if this one had been lost.
                self.peers
                    .mark_done(node, epoch, sequence, Finished::FailedDecoding);
                return Err(reason);
            }
        };
        let superseded = self.reassembler.supersede(node, epoch, sequence);
        self.stats.reassembly_superseded =
            self.stats.reassembly_superseded.saturating_add(superseded);
        self.peers
            .mark_done(node, epoch, sequence, Finished::Delivered);
        if let Some(peer) = self.peers.get_mut(node) {
            bump(&mut peer.embeddings_received);
            peer.delivery_rate.record(now);
        }
        bump(&mut self.stats.embeddings_received);
        if recovered {
            bump(&mut self.stats.embeddings_recovered);
        }
        self.push(Event::EmbeddingReceived(ReceivedEmbedding {
            peer: node,
            sequence,
            received_at: now,
            embedding,
        }));
        Ok(())
    }

    /// The checks against what is known of the sender, before authentication (receive
    /// check 5): the sender's epoch status, `None` for a sender to admit.
    fn precheck(
        &mut self,
        now: Instant,
        node: NodeId,
        header: &Header,
    ) -> Result<Option<EpochStatus>, DropReason> {
        match self.peers.lookup(node, now) {
            Lookup::Known(peer) => match peer.epoch_status(header.boot_epoch) {
                EpochStatus::Retired => Err(DropReason::StaleEpoch),
                EpochStatus::Current if !peer.window.is_fresh(header.counter) => {
                    Err(DropReason::Replayed)
                }
                EpochStatus::Current
                    if !peer.window.is_plausible(
                        header.counter,
                        now.saturating_duration_since(peer.last_heard),
                    ) =>
                {
                    Err(DropReason::CounterJump)
                }
                status => Ok(Some(status)),
            },
            Lookup::Vacant => Ok(None),
            Lookup::Full => Err(DropReason::PeerTableFull),
            Lookup::Limited => Err(DropReason::AdmissionLimited),
        }
    }

    /// When [`Endpoint::handle_timeout`] should next be called, if ever.
    #[must_use]
    pub fn poll_timeout(&self) -> Option<Instant> {
        [
            self.peers.next_loss(self.peer_timeout()),
            self.reassembler.next_expiry(),
            self.scheduler.poll_timeout(),
        ]
        .into_iter()
        .flatten()
        .min()
    }

    /// The silence after which a peer is reported lost: the configured peer timeout, or the
    /// scheduler's longer allowance (four TDMA cycles), so a long cycle loses no live peer.
    fn peer_timeout(&self) -> Duration {
        self.config
            .peer_timeout
            .max(self.scheduler.max_peer_silence())
    }

    /// Runs whatever is due at `now`: reports silent peers lost, gives up stale partial
    /// messages, advances the scheduler. Calling it early is harmless.
    pub fn handle_timeout(&mut self, now: Instant) {
        let mut lost = Vec::new();
        let timeout = self.peer_timeout();
        self.peers.expire(now, timeout, |id, _| lost.push(id));
        for peer in lost {
            self.push(Event::PeerLost { peer });
        }
        let expired = self.reassembler.expire(now);
        self.stats.reassembly_expired = self.stats.reassembly_expired.saturating_add(expired);
        self.apply_given_up();
        self.scheduler.handle_timeout(now);
    }

    /// Marks messages the reassembler gave up as done, so their late fragments are stale.
    fn apply_given_up(&mut self) {
        for key in self.reassembler.take_given_up() {
            self.peers
                .mark_done(key.node, key.epoch, key.sequence, Finished::GivenUp);
        }
    }

    /// The next event, if any.
    #[must_use]
    pub fn poll_event(&mut self) -> Option<Event> {
        self.events.pop_front()
    }

    fn push(&mut self, event: Event) {
        push_event(
            &mut self.events,
            self.config.max_events,
            &mut self.stats,
            event,
        );
    }
}

/// Whether an authenticated datagram with network-time `stamp` (its schedule block's) may
/// make its boot epoch the sender's current one, given the sender's `current` record and
/// the local and network time `at` (receive check 9; the rule and its argument are in
/// `docs/protocol.md`, "Boot epochs"). A first sender is taken as it comes. With a synced
/// clock a new epoch replaces a known one only from a stamp that is recent (within
/// `max_embedding_age` of network time) and later than every stamp of the current epoch
/// (one without a stamp yet proves nothing), or once the current epoch has been silent
/// for the peer timeout. Without one (`naive`, `limeric`), only that silence lets it in.
fn epoch_proven(
    config: &EndpointConfig,
    synced_clock: bool,
    current: Option<&Peer>,
    (now, network_us): (Instant, u64),
    status: Option<EpochStatus>,
    stamp: Option<u64>,
) -> bool {
    let current = match (status, current) {
        (Some(EpochStatus::Current), _) => return true,
        (_, None) => return true,
        (_, Some(current)) => current,
    };
    let silent = current.last_heard + config.peer_timeout <= now;
    if !synced_clock {
        return silent;
    }
    let oldest = network_us.saturating_sub(duration_micros(config.max_embedding_age));
    stamp.is_some_and(|s| {
        s >= oldest && (silent || current.newest_stamp.is_some_and(|newest| s > newest))
    })
}

/// Queues an event, discarding (and counting) the oldest if the queue is full.
fn push_event(events: &mut VecDeque<Event>, max: usize, stats: &mut EndpointStats, event: Event) {
    if events.len() >= max {
        events.pop_front();
        bump(&mut stats.events_dropped);
    }
    events.push_back(event);
}
