//! `covisd`, the covis daemon on each robot: a thin driver around one `covis-protocol`
//! endpoint (sockets, precise transmit timing), the local API on a Unix socket, the
//! `covis-inference` worker, configuration and systemd integration.
//!
//! The binary's entry point is in `main.rs`; this library holds its parts so that the
//! benchmarks and tests can use them. What the daemon exchanges with other processes (the
//! local API's messages and client, the covis-air envelope, the key file) is defined in
//! `covis-contract`.

pub mod api;
pub mod args;
pub mod cli;
pub mod config;
pub mod doctor;
pub mod events;
pub mod infer;
pub mod install;
pub mod keys;
pub mod logging;
pub mod net;
pub mod notify;
pub mod run;
pub mod sys;
pub mod team_model;
pub mod transport;
