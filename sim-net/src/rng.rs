//! The seeded generator every simulated figure depends on: `covis_protocol::rng`, shared with
//! the schedulers so that one stream definition serves both.

pub use covis_protocol::rng::{splitmix64, Rng};
