//! The simulated 802.11 broadcast medium for covis, and its drivers.
//!
//! - [`medium`]: the pure medium model (queues, DCF, airtime, carrier sense, collisions and
//!   capture, loss), driven by time passed in.
//! - [`phy`], [`channel`], [`host`]: airtime and PER, received power and random loss, host
//!   jitter and clock drift.
//! - [`validate`]: the validation checks (`covis-sim validate`) with synthetic traffic.
//! - [`mobility`]: node movement (random waypoint, two halves crossing); [`oracle`]: the
//!   link graph, the distance-2 colouring and the oracle's figures; [`spatial`]: what the
//!   swarm driver tracks of them during a run; [`played`]: the oracle's schedule played
//!   through a medium of its own (`covis-sim sweep --play-oracle`).
//! - [`swarm`]: the virtual-time driver: N `covis-protocol` endpoints over the medium, and the
//!   metrics defined in `docs/simulator.md` ("Metrics"); [`sweep`] renders runs as a table,
//!   JSON and SVG (`covis-sim sweep`).
//! - [`background`]: background stations (other traffic on the radio, such as ROS 2's DDS)
//!   for `covis-sim sweep --background`.
//! - [`air`]: the `covis-air` real-time hub: its pure state and its loop (the envelope is
//!   `covis_contract::air`'s).
//! - [`cli`]: the medium options (clap arguments) of `covis-sim sweep`, `covis-air` and `covis-swarm`.
//!
//! The model and every constant are documented in `docs/simulator.md`. Nothing here reads a
//! clock except [`air::serve`], the real-time driver, and [`swarm::run`], which times itself
//! for the speed-up it reports (the wall clock never enters the simulation).

pub mod air;
pub mod background;
pub mod channel;
pub mod cli;
pub mod host;
pub mod medium;
pub mod mobility;
pub mod oracle;
pub mod phy;
pub mod played;
pub mod rng;
pub mod spatial;
pub mod swarm;
pub mod sweep;
pub mod validate;

pub use channel::{LossConfig, Position, Propagation};
pub use host::{HostConfig, NodeClock};
pub use medium::{Delivery, Medium, MediumConfig, StationId};
pub use phy::{Band, Phy, Rate};
