//! The covis protocol (in progress).
