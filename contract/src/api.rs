//! The local API's messages (`docs/local-api.md`) as serde types. Their JSON is the wire
//! form: a field added or renamed here is a change to the API.
//!
//! A request header names its `op`; a reply is `{"reply": op, "ok": true, ...}` with the
//! op's fields ([`Reply`]), or `{"reply": op, "ok": false, "error": text}`
//! ([`ErrorReply`]). Events carry `event` ([`Event`]). Fields that may be `null` are
//! `Option`s; a request field given as `null` counts as absent.

use std::fmt;

use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};

pub use covis_protocol::{
    DropCounts, Dtype, EndpointStats, SchedulerKind, SchedulerState, SchedulerStatus,
};

/// What an event is about, for subscription filters.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EventKind {
    /// A peer's embedding.
    Embedding,
    /// Peers joined, restarted, lost.
    Peer,
    /// Pose estimates and inference failures.
    Pose,
    /// Bird's-eye-view grids.
    Bev,
    /// Once a second: the status.
    Stats,
}

impl EventKind {
    /// Every kind: what a subscription without `events` gets.
    pub const ALL: [EventKind; 5] = [
        EventKind::Embedding,
        EventKind::Peer,
        EventKind::Pose,
        EventKind::Bev,
        EventKind::Stats,
    ];

    /// Parses a subscription name (the plural is accepted too).
    pub fn parse(name: &str) -> Option<EventKind> {
        Some(match name {
            "embedding" | "embeddings" => EventKind::Embedding,
            "peer" | "peers" => EventKind::Peer,
            "pose" | "poses" => EventKind::Pose,
            "bev" => EventKind::Bev,
            "stats" => EventKind::Stats,
            _ => return None,
        })
    }

    /// The subscription name.
    pub fn as_str(self) -> &'static str {
        match self {
            EventKind::Embedding => "embedding",
            EventKind::Peer => "peer",
            EventKind::Pose => "pose",
            EventKind::Bev => "bev",
            EventKind::Stats => "stats",
        }
    }
}

/// A request, as a client sends it (`op` and its fields).
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(tag = "op", rename_all = "lowercase")]
pub enum Request {
    /// The status object.
    Status,
    /// The peer table.
    Peers,
    /// Publish an embedding (the tensor is the payload).
    Publish(Publish),
    /// Receive events.
    Subscribe(Subscribe),
    /// The swarm keys' state: ids, phase, which live peers seal with which.
    Keys,
    /// Seal with the next key from now on (`docs/security.md`, "Key rotation").
    #[serde(rename = "key_promote")]
    KeyPromote,
    /// Retire the current key: the next one becomes current.
    #[serde(rename = "key_retire")]
    KeyRetire(KeyRetire),
}

/// The fields of a `key_retire` request.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct KeyRetire {
    /// Retire even while live peers still seal with the current key (locking them out);
    /// absent: false.
    #[serde(default)]
    pub force: bool,
}

/// The swarm keys' state: the `keys`, `key_promote` and `key_retire` replies' fields, and
/// `status`'s `keys`. Keys are named by their ids, never shown.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct KeyStatus {
    /// The current key's id, 8 hexadecimal digits.
    pub current: String,
    /// The next key's id, if one is set.
    pub next: Option<String>,
    /// The id of the key datagrams are sealed with.
    pub sending: String,
    /// `single`, `receiving_next` (next accepted, current sends) or `sending_next`
    /// (promoted: next sends, current still accepted).
    pub phase: String,
    /// Live peers whose latest datagram was sealed with the current key.
    pub peers_on_current: Vec<u32>,
    /// Live peers whose latest datagram was sealed with the next key.
    pub peers_on_next: Vec<u32>,
}

/// The fields of a `publish` request.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Publish {
    /// Stream id; absent: 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stream: Option<u16>,
    /// Capture time in network time; absent: now.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub capture_time_us: Option<u64>,
    /// Model id (1-32 printable ASCII).
    pub model_id: String,
    /// Element type.
    pub dtype: Dtype,
    /// The tensor's rows (S).
    pub rows: u16,
    /// The tensor's features (F).
    pub features: u16,
    /// Per-feature `[scale, offset]`, u8 only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub quantization: Option<Vec<[f32; 2]>>,
}

/// The fields of a `subscribe` request.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Subscribe {
    /// Event kinds by name ([`EventKind::parse`]); absent: all.
    #[serde(default)]
    pub events: Option<Vec<String>>,
}

/// Why a request header is not a valid request. Its text is the error reply's.
#[derive(Debug)]
pub enum RequestError {
    /// No `op`.
    NoOp,
    /// An `op` that is not one of the seven.
    UnknownOp(String),
    /// A `subscribe` naming an unknown event kind.
    UnknownEventKind(String),
    /// The op's fields do not decode.
    Fields(serde_json::Error),
}

impl fmt::Display for RequestError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RequestError::NoOp => f.write_str("request without `op`"),
            RequestError::UnknownOp(op) => write!(
                f,
                "unknown op {op:?}; expected status, peers, publish, subscribe, keys, \
                 key_promote, key_retire"
            ),
            RequestError::UnknownEventKind(n) => write!(
                f,
                "unknown event kind {n:?}; expected embedding, peer, pose, bev, stats"
            ),
            RequestError::Fields(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for RequestError {}

/// Removes `null` fields: a field given as `null` counts as absent.
fn without_nulls(header: &Map<String, Value>) -> Value {
    Value::Object(
        header
            .iter()
            .filter(|(_, v)| !v.is_null())
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect(),
    )
}

impl Request {
    /// The request's op name, for its reply (`error` when there is none).
    pub fn op_name(header: &Map<String, Value>) -> &str {
        match header.get("op").and_then(Value::as_str) {
            Some(op) if !op.is_empty() => op,
            _ => "error",
        }
    }

    /// Decodes a request header (a server's view).
    pub fn decode(header: &Map<String, Value>) -> Result<Request, RequestError> {
        let fields = || without_nulls(header);
        match header.get("op").and_then(Value::as_str).unwrap_or_default() {
            "status" => Ok(Request::Status),
            "peers" => Ok(Request::Peers),
            "publish" => Publish::deserialize(&fields())
                .map(Request::Publish)
                .map_err(RequestError::Fields),
            "subscribe" => {
                let s = Subscribe::deserialize(&fields()).map_err(RequestError::Fields)?;
                if let Some(bad) = s
                    .events
                    .iter()
                    .flatten()
                    .find(|n| EventKind::parse(n).is_none())
                {
                    return Err(RequestError::UnknownEventKind(bad.clone()));
                }
                Ok(Request::Subscribe(s))
            }
            "keys" => Ok(Request::Keys),
            "key_promote" => Ok(Request::KeyPromote),
            "key_retire" => KeyRetire::deserialize(&fields())
                .map(Request::KeyRetire)
                .map_err(RequestError::Fields),
            "" => Err(RequestError::NoOp),
            other => Err(RequestError::UnknownOp(other.to_owned())),
        }
    }
}

impl Subscribe {
    /// The names subscribed to, as the reply echoes them (all kinds when none are given).
    pub fn names(&self) -> Vec<String> {
        match &self.events {
            Some(names) => names.clone(),
            None => EventKind::ALL.map(|k| k.as_str().to_owned()).to_vec(),
        }
    }

    /// The kinds subscribed to (names [`Request::decode`] has checked).
    pub fn kinds(&self) -> Vec<EventKind> {
        self.names()
            .iter()
            .filter_map(|n| EventKind::parse(n))
            .collect()
    }
}

/// A successful reply: `reply` names the op, `ok` is true, then the op's fields.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Reply<T> {
    /// The op replied to.
    pub reply: String,
    /// Always true.
    pub ok: bool,
    /// The op's fields.
    #[serde(flatten)]
    pub body: T,
}

impl<T> Reply<T> {
    /// A successful reply to `op`.
    pub fn new(op: &str, body: T) -> Reply<T> {
        Reply {
            reply: op.to_owned(),
            ok: true,
            body,
        }
    }
}

/// A failed reply.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ErrorReply {
    /// The op replied to (`error` for a frame that is not a request, `hello` for a
    /// connection refused).
    pub reply: String,
    /// Always false.
    pub ok: bool,
    /// Why.
    pub error: String,
}

impl ErrorReply {
    /// A failed reply to `op`.
    pub fn new(op: &str, error: impl fmt::Display) -> ErrorReply {
        ErrorReply {
            reply: op.to_owned(),
            ok: false,
            error: error.to_string(),
        }
    }
}

/// The fields of the `peers` reply.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PeerList {
    /// Every known peer.
    pub peers: Vec<Peer>,
}

/// The fields of the `publish` reply.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Published {
    /// The capture time used (network time).
    pub capture_time_us: u64,
}

/// The fields of the `subscribe` reply.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Subscribed {
    /// The names subscribed to.
    pub events: Vec<String>,
}

/// The status object (`status` reply fields; the `stats` event's body).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Status {
    /// This node's id.
    pub node_id: u32,
    /// This run's boot epoch, 16 hexadecimal digits.
    pub boot_epoch: String,
    /// No swarm key: traffic is neither authenticated nor encrypted.
    pub insecure: bool,
    /// Warnings to show (insecure mode, refused socket options, stalls, send failures).
    pub warnings: Vec<String>,
    /// Seconds since the network thread started.
    pub uptime_s: f64,
    /// `broadcast`, `multicast` or `air`.
    pub transport: String,
    /// The interface, if any.
    pub interface: Option<String>,
    /// The interface's address, broadcast address and up/down, or "no IPv4 address".
    pub interface_state: String,
    /// The socket's local address.
    pub local_addr: String,
    /// Where datagrams go.
    pub destination: String,
    /// The team's network time now, microseconds.
    pub network_time_us: u64,
    /// The scheduler.
    pub scheduler: SchedulerStatus,
    /// Peers not lost.
    pub peers_live: u64,
    /// Peers in the table.
    pub peers_known: u64,
    /// Embeddings sent in the last second.
    pub send_rate_hz: f64,
    /// Embeddings received in the last second.
    pub receive_rate_hz: f64,
    /// The live peers' loss windows pooled: their missed counters over their counters
    /// together, 0..=1 (`docs/protocol.md`, "Link quality").
    #[serde(default)]
    pub loss_rate: f64,
    /// The endpoint's counters.
    pub stats: EndpointCounters,
    /// Socket errors.
    pub transport_errors: TransportErrors,
    /// `publish` requests refused.
    pub publish_refused: u64,
    /// The transmit path's timing.
    pub slot_timing: SlotTiming,
    /// The receive path's reads.
    #[serde(default)]
    pub receive_path: ReceivePath,
    /// The inference worker's counters; `None` without models.
    pub inference: Option<InferenceStatus>,
    /// The swarm keys by id and the rotation's phase; `None` when insecure.
    #[serde(default)]
    pub keys: Option<KeyStatus>,
    /// The local API's counters (in the `status` reply; absent in the `stats` event).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub api: Option<ApiStatus>,
}

/// The endpoint's counters in [`Status`] (`docs/protocol.md` defines them): the endpoint's
/// own [`EndpointStats`] (`drops` as a map of the non-zero reasons by name), plus two sums.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct EndpointCounters {
    /// The endpoint's counters, each under its own name.
    #[serde(flatten)]
    pub endpoint: EndpointStats,
    /// Drops as `auth_failed` (also in `drops`).
    pub auth_failed: u64,
    /// Every drop.
    pub drops_total: u64,
}

impl From<&EndpointStats> for EndpointCounters {
    fn from(stats: &EndpointStats) -> EndpointCounters {
        EndpointCounters {
            endpoint: stats.clone(),
            auth_failed: stats.drops.get(covis_protocol::DropReason::AuthFailed),
            drops_total: stats.drops.total(),
        }
    }
}

/// Socket errors in [`Status`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct TransportErrors {
    /// Failed sends.
    pub send: u64,
    /// Failed receives.
    pub recv: u64,
    /// Air envelopes received that are not a DELIVER.
    pub bad_envelopes: u64,
}

/// The receive path's reads in [`Status`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ReceivePath {
    /// How long the socket is left unpolled after a read (`timing.receive_coalesce_us`).
    pub coalesce_us: u64,
    /// Socket reads (`recvmmsg` calls) that returned datagrams.
    pub reads: u64,
    /// Datagrams those reads returned.
    pub datagrams: u64,
    /// Datagrams without a believable kernel reception time, stamped with the read time
    /// instead (0 on a kernel that stamps and a wall clock that is not stepped).
    pub read_time_stamped: u64,
    /// Datagrams the kernel dropped before the daemon could read them, nearly always for a
    /// full receive buffer (`socket.recv_buffer`), as of the latest datagram read
    /// (`SO_RXQ_OVFL`; never decreasing, across the kernel counter's 32-bit wrap).
    #[serde(default)]
    pub buffer_overflows: u64,
}

/// The transmit path's timing in [`Status`], microseconds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SlotTiming {
    /// The spin margin before each deadline.
    pub spin_us: u64,
    /// Slot start errors recorded.
    pub samples: u64,
    /// Median slot start error.
    pub p50_us: u64,
    /// 99th percentile slot start error.
    pub p99_us: u64,
    /// Largest slot start error.
    pub max_us: u64,
    /// Median duration of a send call.
    pub send_call_p50_us: u64,
    /// 99th percentile duration of a send call.
    pub send_call_p99_us: u64,
}

/// The inference worker's counters in [`Status`] (`docs/models.md` defines them).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[allow(missing_docs)] // The worker's counters of the same names.
pub struct InferenceStatus {
    /// Whether the worker thread runs.
    pub healthy: bool,
    /// Embeddings not handed over (u8 dtype, wrong shape, non-finite values).
    pub unusable_embeddings: u64,
    pub own_submitted: u64,
    pub own_superseded: u64,
    pub jobs: u64,
    pub peer_submitted: u64,
    pub peer_superseded: u64,
    pub peer_rejected: u64,
    pub pairs_stale: u64,
    pub runs: u64,
    pub poses: u64,
    pub failed_runs: u64,
    pub failed_decodes: u64,
    pub events_dropped: u64,
    /// BEV counters: absent (0) from a daemon without BEV events.
    #[serde(default)]
    pub bev_submitted: u64,
    #[serde(default)]
    pub bev_superseded: u64,
    #[serde(default)]
    pub bev_peers_stale: u64,
    #[serde(default)]
    pub bev_grids: u64,
    /// The model id of this robot's own embeddings (`None` before its first).
    #[serde(default)]
    pub model_id: Option<String>,
    /// Peer embeddings of another model than [`InferenceStatus::model_id`]: never paired.
    #[serde(default)]
    pub other_model_embeddings: u64,
    /// The peers whose latest embedding is of another model, by node id.
    #[serde(default)]
    pub model_mismatch: Vec<ModelMismatch>,
}

/// A peer running another model than this robot (one model per team, `docs/models.md`).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ModelMismatch {
    /// Its node id.
    pub peer: u32,
    /// The model id of its latest embedding.
    pub model_id: String,
}

/// The local API's counters in [`Status`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ApiStatus {
    /// Clients connected.
    pub clients: u64,
    /// Events subscribers lost by reading too slowly.
    pub events_lost: u64,
    /// Clients disconnected for reading nothing for 5 s.
    pub slow_disconnected: u64,
    /// Connections refused (too many clients, and every one subscribed).
    pub refused: u64,
    /// Idle connections closed to admit a new one (the limit was reached).
    #[serde(default)]
    pub evicted: u64,
    /// Connections closed for completing no request within 10 s of connecting.
    #[serde(default)]
    pub idle_timeouts: u64,
    /// Connections closed because a request frame was not complete 5 s after its first byte.
    #[serde(default)]
    pub request_timeouts: u64,
    /// Connections closed for a frame over the limits or whose header is not a JSON object.
    #[serde(default)]
    pub bad_frames: u64,
    /// Bytes of request frames held now, all clients together (at most 8 MiB).
    #[serde(default)]
    pub request_bytes: u64,
    /// Request frames that waited because all clients together held 8 MiB.
    #[serde(default)]
    pub request_budget_waits: u64,
}

/// One peer in the `peers` reply.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Peer {
    /// Its node id.
    pub node_id: u32,
    /// Its boot epoch, 16 hexadecimal digits.
    pub boot_epoch: String,
    /// Lost: silent for longer than the peer timeout.
    pub lost: bool,
    /// Milliseconds since its latest accepted datagram.
    pub last_heard_ms: f64,
    /// Its datagrams accepted.
    pub datagrams_accepted: u64,
    /// Its embeddings delivered.
    pub embeddings_received: u64,
    /// Of its last `loss_window` datagram counters, the fraction never accepted, 0..=1
    /// (`docs/protocol.md`, "Link quality").
    #[serde(default)]
    pub loss_rate: f64,
    /// Datagram counters `loss_rate` is taken over: its last up to 256 up to the highest
    /// accepted, none before the first accepted in its current epoch.
    #[serde(default)]
    pub loss_window: u64,
    /// Its datagram counters below the highest accepted never accepted, every epoch.
    #[serde(default)]
    pub datagrams_missed: u64,
    /// Its embeddings delivered per second, in the second before the current 100 ms.
    #[serde(default)]
    pub receive_rate_hz: f64,
    /// From its latest schedule block: its slot (`None`: none, or no block).
    pub slot: Option<u16>,
    /// From its latest schedule block: slots per cycle.
    pub cycle_slots: Option<u16>,
    /// From its latest schedule block: its rate, hertz.
    pub rate_hz: Option<f64>,
    /// The id of the key its latest accepted datagram was sealed with (`None` insecure).
    #[serde(default)]
    pub key_id: Option<String>,
}

/// An event frame's header.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum Event {
    /// A peer's embedding (the tensor is the payload).
    Embedding(EmbeddingEvent),
    /// A new peer.
    PeerJoined {
        /// Its node id.
        peer: u32,
    },
    /// A peer with a new boot epoch.
    PeerRestarted {
        /// Its node id.
        peer: u32,
    },
    /// A peer silent past the timeout.
    PeerLost {
        /// Its node id.
        peer: u32,
    },
    /// A pose estimate.
    Pose(PoseEvent),
    /// An inference run that failed.
    InferenceFailure(InferenceFailure),
    /// A bird's-eye-view grid (the logits are the payload).
    Bev(BevEvent),
    /// Once a second: the status.
    Stats(Box<Status>),
    /// This client lost events by reading too slowly.
    Lagged {
        /// Events lost since its previous event.
        lost: u64,
    },
}

impl Event {
    /// The subscription kind the event belongs to (`None`: `lagged`, sent to everyone).
    pub fn kind(&self) -> Option<EventKind> {
        Some(match self {
            Event::Embedding(_) => EventKind::Embedding,
            Event::PeerJoined { .. } | Event::PeerRestarted { .. } | Event::PeerLost { .. } => {
                EventKind::Peer
            }
            Event::Pose(_) | Event::InferenceFailure(_) => EventKind::Pose,
            Event::Bev(_) => EventKind::Bev,
            Event::Stats(_) => EventKind::Stats,
            Event::Lagged { .. } => return None,
        })
    }
}

/// The fields of an `embedding` event.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EmbeddingEvent {
    /// The sender's node id.
    pub peer: u32,
    /// The sender's message sequence number.
    pub sequence: u32,
    /// Stream id.
    pub stream: u16,
    /// Capture time, the sender's network time.
    pub capture_time_us: u64,
    /// Network time now minus the capture time.
    pub age_us: u64,
    /// Model id.
    pub model_id: String,
    /// Element type.
    pub dtype: Dtype,
    /// Rows (S).
    pub rows: u16,
    /// Features (F).
    pub features: u16,
    /// Per-feature `[scale, offset]` (u8 only; else empty).
    pub quantization: Vec<[f32; 2]>,
}

/// The fields of a `pose` event: peer j's pose in this robot's frame (`docs/models.md`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseEvent {
    /// The peer's node id.
    pub peer: u64,
    /// Position `[x, y, z]`, metres.
    pub position: [f32; 3],
    /// Position variance, m^2.
    pub position_var: [f32; 3],
    /// Rotation quaternion XYZW (R_ij).
    pub rotation: [f32; 4],
    /// Rotation variance.
    pub rotation_var: f32,
    /// This robot's embedding's capture time (network time).
    pub own_capture_time_us: u64,
    /// The peer's embedding's capture time (network time).
    pub peer_capture_time_us: u64,
    /// When it was computed, on the daemon's monotonic clock ([`crate::clock`]).
    pub computed_at_us: u64,
    /// Network time at `computed_at_us` minus `own_capture_time_us`: the own capture on the
    /// monotonic clock is `computed_at_us - own_capture_age_us`, whatever network time does
    /// later (absent from an older daemon: 0).
    #[serde(default)]
    pub own_capture_age_us: u64,
}

/// The fields of a `bev` event: an occupancy grid around this robot, in its frame
/// (`docs/local-api.md`, "The bev event"). The payload is `rows * columns` logits, f32
/// little-endian, row-major: row r, column c covers x in `origin_m[0] + [c, c + 1) cell_m`
/// and z in `origin_m[1] + [r, r + 1) cell_m`, so row 0 is the forward edge (-z) and
/// column 0 the left edge (-x). A logit above 0: more likely occupied than free.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BevEvent {
    /// This robot's embedding's capture time (network time).
    pub own_capture_time_us: u64,
    /// When it was computed, on the daemon's monotonic clock ([`crate::clock`]).
    pub computed_at_us: u64,
    /// Network time at `computed_at_us` minus `own_capture_time_us`, as in [`PoseEvent`]: the
    /// own capture on the monotonic clock is `computed_at_us - own_capture_age_us`.
    #[serde(default)]
    pub own_capture_age_us: u64,
    /// The frame: always [`BevEvent::FRAME`], this robot's (`docs/models.md`).
    pub frame: String,
    /// Rows of the grid (along z).
    pub rows: u16,
    /// Columns of the grid (along x).
    pub columns: u16,
    /// Side of a cell, metres.
    pub cell_m: f32,
    /// (x, z) of the outer corner of cell (0, 0), metres.
    pub origin_m: [f32; 2],
    /// Element type of the payload: always f32.
    pub dtype: Dtype,
    /// The peers whose terms were summed with this robot's own, by id.
    pub peers: Vec<BevContributor>,
}

impl BevEvent {
    /// The frame every grid is in: this robot's (x right, y up, z backward).
    pub const FRAME: &'static str = "robot";

    /// The logits of `payload`, if it has `rows * columns` f32 values.
    pub fn logits(&self, payload: &[u8]) -> Option<Vec<f32>> {
        let cells = usize::from(self.rows) * usize::from(self.columns);
        (self.dtype == Dtype::F32 && payload.len() == cells * 4).then(|| {
            payload
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect()
        })
    }

    /// The (x, z) centre of cell (row, column), metres in this robot's frame.
    pub fn cell_centre(&self, row: usize, column: usize) -> [f32; 2] {
        let at = |i: usize, origin: f32| origin + (i as f32 + 0.5) * self.cell_m;
        [at(column, self.origin_m[0]), at(row, self.origin_m[1])]
    }
}

/// A peer whose embedding went into a `bev` grid.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct BevContributor {
    /// Its node id.
    pub peer: u64,
    /// Its embedding's capture time (network time).
    pub capture_time_us: u64,
    /// The own capture time minus the peer's, microseconds (negative: captured after).
    pub age_us: i64,
}

/// The fields of an `inference_failure` event.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct InferenceFailure {
    /// The peers of the failed run.
    pub peers: Vec<u64>,
    /// This robot's embedding's capture time (network time).
    pub own_capture_time_us: u64,
    /// Why it failed.
    pub error: String,
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn header(v: Value) -> Map<String, Value> {
        match v {
            Value::Object(m) => m,
            _ => unreachable!(),
        }
    }

    #[test]
    fn requests_decode_as_documented() {
        let p = json!({"op": "publish", "model_id": "m", "dtype": "f16", "rows": 2,
                       "features": 3, "stream": null, "quantization": [[0.5, 1.0]]});
        let Request::Publish(p) = Request::decode(&header(p)).unwrap() else {
            panic!("not a publish");
        };
        assert_eq!((p.stream, p.dtype, p.rows), (None, Dtype::F16, 2));
        assert_eq!(p.quantization, Some(vec![[0.5, 1.0]]));
        let bad =
            json!({"op": "publish", "model_id": "m", "dtype": "f64", "rows": 2, "features": 3});
        assert!(Request::decode(&header(bad))
            .unwrap_err()
            .to_string()
            .contains("f64"));
        let missing = json!({"op": "publish", "dtype": "f16", "rows": 2, "features": 3});
        assert!(Request::decode(&header(missing))
            .unwrap_err()
            .to_string()
            .contains("model_id"));
        let range =
            json!({"op": "publish", "model_id": "m", "dtype": "u8", "rows": 70000, "features": 3});
        assert!(matches!(
            Request::decode(&header(range)),
            Err(RequestError::Fields(_))
        ));
        let s = json!({"op": "subscribe", "events": ["poses", "stats"]});
        let Request::Subscribe(s) = Request::decode(&header(s)).unwrap() else {
            panic!("not a subscribe");
        };
        assert_eq!(s.kinds(), vec![EventKind::Pose, EventKind::Stats]);
        assert_eq!(s.names(), vec!["poses", "stats"]);
        let all = Subscribe { events: None };
        assert_eq!(all.kinds(), EventKind::ALL.to_vec());
        let unknown = json!({"op": "subscribe", "events": ["x"]});
        assert!(matches!(
            Request::decode(&header(unknown)),
            Err(RequestError::UnknownEventKind(n)) if n == "x"
        ));
        assert!(matches!(
            Request::decode(&header(json!({}))),
            Err(RequestError::NoOp)
        ));
        assert_eq!(Request::op_name(&header(json!({}))), "error");
        let frob = header(json!({"op": "frobnicate"}));
        assert!(matches!(
            Request::decode(&frob),
            Err(RequestError::UnknownOp(_))
        ));
        assert_eq!(Request::op_name(&frob), "frobnicate");
        assert_eq!(
            serde_json::to_value(Request::Subscribe(Subscribe { events: None })).unwrap(),
            json!({"op": "subscribe", "events": null})
        );
        assert_eq!(
            serde_json::to_value(Request::Status).unwrap(),
            json!({"op": "status"})
        );
        let retire = header(json!({"op": "key_retire", "force": true}));
        assert_eq!(
            Request::decode(&retire).unwrap(),
            Request::KeyRetire(KeyRetire { force: true })
        );
        let plain = header(json!({"op": "key_retire"}));
        assert_eq!(
            Request::decode(&plain).unwrap(),
            Request::KeyRetire(KeyRetire { force: false })
        );
        let bad = header(json!({"op": "key_retire", "force": "yes"}));
        assert!(matches!(
            Request::decode(&bad),
            Err(RequestError::Fields(_))
        ));
        for (op, request) in [
            ("keys", Request::Keys),
            ("key_promote", Request::KeyPromote),
        ] {
            assert_eq!(
                Request::decode(&header(json!({"op": op}))).unwrap(),
                request
            );
            assert_eq!(serde_json::to_value(&request).unwrap(), json!({"op": op}));
        }
    }

    fn status() -> Status {
        Status {
            node_id: 7,
            boot_epoch: "00000000000000ab".into(),
            insecure: false,
            warnings: vec![],
            uptime_s: 1.5,
            transport: "air".into(),
            interface: None,
            interface_state: "no IPv4 address".into(),
            local_addr: "127.0.0.1:5000".into(),
            destination: "127.0.0.1:7000".into(),
            network_time_us: 42,
            scheduler: SchedulerStatus {
                kind: SchedulerKind::Tdma,
                state: SchedulerState::RateControlled,
                slot: None,
                cycle_slots: 16,
                slot_us: 4000,
                rate_hz: 15.0,
                network_offset_us: -3,
                conflicts: 0,
                slot_picks: 1,
                network_time_drifting: false,
                two_hop_nodes: 0,
                multi_hop: false,
                parity: 1,
                slot_parity: 1,
            },
            peers_live: 1,
            peers_known: 2,
            send_rate_hz: 15.0,
            receive_rate_hz: 14.0,
            loss_rate: 0.0625,
            stats: {
                let mut stats = EndpointStats::default();
                for _ in 0..3 {
                    stats.drops.add(covis_protocol::DropReason::OwnDatagram);
                }
                EndpointCounters::from(&stats)
            },
            transport_errors: TransportErrors::default(),
            publish_refused: 0,
            slot_timing: SlotTiming::default(),
            receive_path: ReceivePath::default(),
            inference: None,
            keys: Some(KeyStatus {
                current: "6875284c".into(),
                next: Some("0e4f1b2a".into()),
                sending: "6875284c".into(),
                phase: "receiving_next".into(),
                peers_on_current: vec![3],
                peers_on_next: vec![],
            }),
            api: Some(ApiStatus::default()),
        }
    }

    #[test]
    fn status_reply_and_stats_event_have_the_documented_fields() {
        let reply = serde_json::to_value(Reply::new("status", status())).unwrap();
        assert_eq!(reply["reply"], "status");
        assert_eq!(reply["ok"], true);
        assert_eq!(reply["scheduler"]["state"], "rate-controlled");
        assert_eq!(reply["scheduler"]["slot"], Value::Null);
        assert_eq!(reply["inference"], Value::Null);
        assert_eq!(reply["api"]["events_lost"], 0);
        assert_eq!(reply["api"]["evicted"], 0);
        // A daemon from before the API's limits sent only the first four counters.
        let old: ApiStatus = serde_json::from_value(serde_json::json!(
            {"clients": 1, "events_lost": 2, "slow_disconnected": 3, "refused": 4}
        ))
        .unwrap();
        assert_eq!((old.refused, old.bad_frames), (4, 0));
        assert_eq!(reply["stats"]["drops"]["own_datagram"], 3);
        assert_eq!(reply["stats"]["drops_total"], 3);
        assert_eq!(reply["stats"]["reassembly_superseded"], 0);
        // A drop reason this build does not know is an error, never a count lost.
        let mut unknown = reply.clone();
        unknown["stats"]["drops"]["no_such_reason"] = 1.into();
        let e = serde_json::from_value::<Reply<Status>>(unknown).unwrap_err();
        assert!(e.to_string().contains("unknown drop reason"), "{e}");
        let back: Reply<Status> = serde_json::from_value(reply).unwrap();
        assert_eq!(back.body, status());
        let event = Event::Stats(Box::new(Status {
            api: None,
            ..status()
        }));
        let v = serde_json::to_value(&event).unwrap();
        assert_eq!(v["event"], "stats");
        assert!(v.get("api").is_none());
        assert_eq!(serde_json::from_value::<Event>(v).unwrap(), event);
    }

    #[test]
    fn events_carry_their_names() {
        let cases = [
            (
                Event::PeerJoined { peer: 3 },
                json!({"event": "peer_joined", "peer": 3}),
            ),
            (
                Event::PeerLost { peer: 3 },
                json!({"event": "peer_lost", "peer": 3}),
            ),
            (
                Event::Lagged { lost: 9 },
                json!({"event": "lagged", "lost": 9}),
            ),
        ];
        for (e, want) in cases {
            assert_eq!(serde_json::to_value(&e).unwrap(), want);
            assert_eq!(serde_json::from_value::<Event>(want).unwrap(), e);
        }
        assert_eq!(Event::Lagged { lost: 1 }.kind(), None);
        assert_eq!(
            Event::PeerRestarted { peer: 1 }.kind(),
            Some(EventKind::Peer)
        );
        for s in [
            SchedulerState::Listening,
            SchedulerState::Active,
            SchedulerState::RateControlled,
            SchedulerState::Unscheduled,
        ] {
            assert_eq!(serde_json::to_value(s).unwrap(), s.as_str());
            assert_eq!(
                serde_json::from_value::<SchedulerState>(s.as_str().into()).unwrap(),
                s
            );
        }
        assert!(serde_json::from_value::<SchedulerState>("on".into()).is_err());
        for k in SchedulerKind::ALL {
            assert_eq!(serde_json::to_value(k).unwrap(), k.as_str());
        }
        for d in [Dtype::F16, Dtype::F32, Dtype::U8] {
            let name = serde_json::to_value(d).unwrap();
            assert_eq!(serde_json::from_value::<Dtype>(name).unwrap(), d);
        }
        assert!(SchedulerState::Active.is_sending(Some(2)));
        assert!(!SchedulerState::Active.is_sending(None));
        assert!(!SchedulerState::Listening.is_sending(Some(2)));
        assert!(SchedulerState::Unscheduled.is_sending(None));
    }

    /// The paragraph of `docs/local-api.md` that starts with `start`.
    fn doc_paragraph(start: &str) -> &'static str {
        let doc = include_str!("../../docs/local-api.md");
        let at = doc
            .find(start)
            .unwrap_or_else(|| panic!("{start:?} not in the doc"));
        doc[at..].split("\n\n").next().unwrap_or_default()
    }

    /// Every field name in `v`, nested objects' included (not the drop reasons' names).
    fn field_names(v: &Value, out: &mut Vec<String>) {
        if let Value::Object(m) = v {
            for (k, v) in m {
                out.push(k.clone());
                if k != "drops" {
                    field_names(v, out);
                }
            }
        }
    }

    fn bev_event() -> BevEvent {
        BevEvent {
            own_capture_time_us: 1_000,
            computed_at_us: 7,
            own_capture_age_us: 3,
            frame: BevEvent::FRAME.to_owned(),
            rows: 2,
            columns: 3,
            cell_m: 0.1,
            origin_m: [-0.15, -0.1],
            dtype: Dtype::F32,
            peers: vec![BevContributor {
                peer: 4,
                capture_time_us: 1_020,
                age_us: -20,
            }],
        }
    }

    #[test]
    fn bev_events_carry_their_grid_geometry_and_logits() {
        let e = Event::Bev(bev_event());
        let v = serde_json::to_value(&e).unwrap();
        assert_eq!(v["event"], "bev");
        assert_eq!(v["frame"], "robot");
        assert_eq!(v["dtype"], "f32");
        assert_eq!(
            v["peers"][0],
            json!({"peer": 4, "capture_time_us": 1020, "age_us": -20})
        );
        assert_eq!(serde_json::from_value::<Event>(v).unwrap(), e);
        assert_eq!(e.kind(), Some(EventKind::Bev));
        let b = bev_event();
        let payload: Vec<u8> = (0..6).flat_map(|i| (i as f32).to_le_bytes()).collect();
        assert_eq!(b.logits(&payload), Some(vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0]));
        assert_eq!(b.logits(&payload[..20]), None);
        // Row 1, column 2: x = -0.15 + 2.5 * 0.1, z = -0.1 + 1.5 * 0.1.
        let [x, z] = b.cell_centre(1, 2);
        assert!((x - 0.1).abs() < 1e-6 && (z - 0.05).abs() < 1e-6, "{x} {z}");
        let mut names = Vec::new();
        field_names(&serde_json::to_value(&b).unwrap(), &mut names);
        field_names(&serde_json::to_value(b.peers[0]).unwrap(), &mut names);
        let doc = doc_paragraph("The `bev` event's fields:");
        for n in &names {
            assert!(
                doc.contains(&format!("`{n}`")),
                "bev field {n} is not in docs/local-api.md"
            );
        }
    }

    fn peer() -> Peer {
        Peer {
            node_id: 3,
            boot_epoch: "00000000000000cd".into(),
            lost: false,
            last_heard_ms: 12.5,
            datagrams_accepted: 900,
            embeddings_received: 150,
            loss_rate: 0.125,
            loss_window: 256,
            datagrams_missed: 41,
            receive_rate_hz: 14.0,
            slot: Some(2),
            cycle_slots: Some(8),
            rate_hz: Some(15.0),
            key_id: Some("6875284c".into()),
        }
    }

    #[test]
    fn peers_carry_their_link_quality() {
        let reply = serde_json::to_value(Reply::new(
            "peers",
            PeerList {
                peers: vec![peer()],
            },
        ));
        let reply = reply.unwrap();
        assert_eq!(
            reply["peers"][0],
            json!({
                "node_id": 3, "boot_epoch": "00000000000000cd", "lost": false,
                "last_heard_ms": 12.5, "datagrams_accepted": 900, "embeddings_received": 150,
                "loss_rate": 0.125, "loss_window": 256, "datagrams_missed": 41,
                "receive_rate_hz": 14.0, "slot": 2, "cycle_slots": 8, "rate_hz": 15.0,
                "key_id": "6875284c"
            })
        );
        let back: Reply<PeerList> = serde_json::from_value(reply).unwrap();
        assert_eq!(back.body.peers, vec![peer()]);
        // docs/local-api.md shows this peer byte for byte.
        let line = serde_json::to_string(&peer()).unwrap();
        assert!(
            include_str!("../../docs/local-api.md").contains(&format!("\n{line}\n")),
            "{line}"
        );
        // A daemon from before the link figures: they read as zero.
        let mut old = serde_json::to_value(peer()).unwrap();
        for k in [
            "loss_rate",
            "loss_window",
            "datagrams_missed",
            "receive_rate_hz",
        ] {
            old.as_object_mut().unwrap().remove(k);
        }
        let old: Peer = serde_json::from_value(old).unwrap();
        assert_eq!(
            (old.loss_rate, old.loss_window, old.receive_rate_hz),
            (0.0, 0, 0.0)
        );
        assert_eq!(serde_json::to_value(status()).unwrap()["loss_rate"], 0.0625);
        let mut old = serde_json::to_value(status()).unwrap();
        old.as_object_mut().unwrap().remove("loss_rate");
        old["stats"]
            .as_object_mut()
            .unwrap()
            .remove("datagrams_missed");
        let old: Status = serde_json::from_value(old).unwrap();
        assert_eq!(
            (old.loss_rate, old.stats.endpoint.datagrams_missed),
            (0.0, 0)
        );
    }

    #[test]
    fn every_status_and_peer_field_is_documented() {
        // The worker's counters (under `inference`) are `docs/models.md`'s.
        let mut names = Vec::new();
        field_names(&serde_json::to_value(status()).unwrap(), &mut names);
        let doc = doc_paragraph("`covisd status --json` prints it.");
        for n in &names {
            assert!(
                doc.contains(&format!("`{n}`")),
                "status field {n} is not in docs/local-api.md"
            );
        }
        let mut names = Vec::new();
        field_names(&serde_json::to_value(peer()).unwrap(), &mut names);
        let doc = doc_paragraph("A peer object:");
        for n in &names {
            assert!(
                doc.contains(&format!("`{n}`")),
                "peer field {n} is not in docs/local-api.md"
            );
        }
    }
}
