//! `covis-swarm`: the whole system on one machine. It starts `covis-air` and one `covisd`
//! per robot on localhost (generated swarm key and configs in a temporary folder), simulates
//! the robots' kinematics, feeds each daemon a 15 Hz stream of oracle-encoded embeddings
//! through its local API, and drives the followers with an uncertainty-aware PD controller
//! that sees only the pose estimates its own daemon reports; with `--bev`, obstacles
//! ([`world`]) and the oracle BEV pair, each robot's BEV grids scored ([`bev`]). See
//! `docs/swarm.md`.
//!
//! Dependencies point one way: this crate drives `covisd` and `covis-air` as processes and
//! talks to them only through `covis-contract` (the local API, the hub's envelope, the key
//! file, the daemon's clock); it uses sim-net and inference for shared definitions (the
//! bound B(N), the oracle's encoding). The hostile injector ([`inject`]) alone also uses
//! the protocol's wire codec, to forge datagrams.

pub mod bev;
pub mod bev_plot;
mod body;
pub mod camera;
mod capture;
pub mod children;
pub mod controller;
mod counters;
pub mod daemon_config;
mod estimates;
#[cfg(test)]
mod fixtures;
pub mod inject;
pub mod insider;
pub mod kinematics;
mod launch;
pub mod link;
pub mod options;
pub mod plot;
pub mod remote;
pub mod report;
mod robot;
pub mod run;
pub mod signal;
pub mod stats;
mod table;
pub mod world;
