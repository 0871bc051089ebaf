//! `covis-swarm`: the whole system on one machine. It starts `covis-air` and one `covisd`
//! per robot on localhost (generated swarm key and configs in a temporary folder), simulates
//! the robots' kinematics, feeds each daemon a 15 Hz stream of oracle-encoded embeddings
//! through its local API, and drives the followers with an uncertainty-aware PD controller
//! that sees only the pose estimates its own daemon reports. See `docs/swarm.md`.
//!
//! Dependencies point one way: this crate drives `covisd` and `covis-air` as processes and
//! uses the protocol, sim-net and inference crates only for shared definitions (the bound
//! B(N), the hub's envelope, the oracle's encoding).

pub mod camera;
pub mod children;
pub mod controller;
pub mod inject;
pub mod kinematics;
pub mod link;
pub mod options;
pub mod plot;
pub mod report;
pub mod run;
pub mod signal;
pub mod stats;
