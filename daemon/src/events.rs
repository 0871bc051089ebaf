//! Events on their way to local API subscribers: each is framed once, on the thread that
//! produced it (network or pose forwarding), and shared by every subscriber's queue.

use covis_contract::api::{Event, EventKind};
use covis_contract::frame;

/// An event, framed once for every subscriber.
#[derive(Debug)]
pub struct ApiEvent {
    /// What it is about (subscription filter).
    pub kind: EventKind,
    /// The encoded frame.
    pub frame: Vec<u8>,
}

impl ApiEvent {
    /// Frames `event` with `payload` for subscribers of `kind`.
    pub fn new(kind: EventKind, event: &Event, payload: &[u8]) -> ApiEvent {
        ApiEvent {
            kind,
            frame: frame::encode(event, payload),
        }
    }
}
