//! `covis-contract`: everything that crosses a process boundary between covis programs,
//! defined once and typed.
//!
//! - [`frame`]: the local API's framing (length-prefixed JSON header and bytes).
//! - [`api`]: the local API's requests, replies, status, peers and events as serde types;
//!   their JSON is the wire form of `docs/local-api.md`.
//! - [`client`]: a blocking local API [`Client`].
//! - [`air`]: the `covis-air` hub's UDP envelope codec (daemon, controller, hub).
//! - [`keyfile`]: writing and reading a swarm key file (its text format is
//!   `covis_protocol::SwarmKey`'s).
//! - [`clock`]: the daemon's monotonic clock, on which the API's `*_at_us` times are.
//!
//! Dependencies point one way: `covis-protocol` below, the programs (`covisd`, `covis-air`,
//! `covis-swarm`) above; nothing here opens a socket except [`Client`].

pub mod air;
pub mod api;
pub mod client;
pub mod clock;
pub mod frame;
pub mod keyfile;

pub use client::{Client, ClientError};
