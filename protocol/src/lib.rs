//! The covis protocol as a pure state machine (in progress).

pub mod time;

pub use time::Instant;
