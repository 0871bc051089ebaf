//! The covis protocol as a pure state machine.
//!
//! Every robot broadcasts its latest image embedding (for CoViS-Net, 128 x 24 f16) to its
//! team. This crate is everything between the embedding and the UDP payloads: the wire
//! codec ([`wire`], [`message`]), fragmentation with Reed-Solomon parity ([`fragment`]),
//! sealing with the swarm key ([`auth`]), replay protection and the peer table,
//! reassembly, and the sans-IO [`Endpoint`] that ties them together behind a small
//! scheduler interface.
//!
//! The crate never reads a clock, spawns a thread or touches a socket: time is passed in
//! as an [`Instant`], datagrams are passed in and pulled out as bytes. The byte-exact
//! format is in `docs/protocol.md`.

pub mod airtime;
pub mod auth;
pub mod endpoint;
pub mod fragment;
pub mod link;
pub mod message;
mod peer;
mod reassembly;
pub mod rng;
pub mod scheduler;
pub mod stats;
pub mod time;
pub mod wire;

pub use auth::{Auth, KeyError, KeyFileError, KeyId, KeyPhase, KeyState, SwarmKey};
pub use covis_tensor::EmbeddingShape;
pub use endpoint::{
    nominal_message_len, BadParity, ConfigError, Endpoint, EndpointConfig, Event, Identity,
    KeyChange, NodeId, ParitySetting, PeerInfo, PublishError, ReceivedEmbedding,
    DEFAULT_CAMERA_RATE_HZ, DEFAULT_MAX_ADAPTIVE_PARITY, MAX_IPV4_UDP_PAYLOAD, MAX_PARITY,
    MIN_DATAGRAM_PAYLOAD, NOMINAL_MESSAGE_LEN,
};
pub use message::{Dtype, Embedding, EmbeddingError, ModelId, Quantization};
pub use peer::{
    ADMISSIONS_PER_SECOND, COUNTER_JUMP_BASE, MAX_DATAGRAM_RATE_HZ, REMEMBERED_UNDELIVERED,
    REPLAY_WINDOW, RETIRED_EPOCHS,
};
pub use reassembly::ReassemblyLimits;
pub use scheduler::{SchedulerKind, SchedulerState, SchedulerStatus, TdmaConfig, UnknownScheduler};
pub use stats::{DropCounts, DropReason, EndpointStats, MicrosHistogram};
pub use time::Instant;
