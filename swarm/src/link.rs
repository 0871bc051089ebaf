//! One robot's connections to its own daemon's local API (`docs/local-api.md`): a request
//! connection (publishing its camera's embeddings, status) and a subscription read by a
//! thread (pose estimates, peer events and the once-a-second status), nothing else: the
//! controller sees only what any local client of covisd would.
//!
//! Invariants: the reader thread never blocks the caller; it ends when the daemon closes the
//! connection (the daemon stopped or was killed), which [`Link::closed`] then reports. A
//! request that fails (a timeout included) drops the request connection, and the next
//! request opens a new one, so a late reply is never taken for the answer to another.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use covisd::cli::Client;
use serde_json::{json, Map, Value};

/// The model id the swarm's embeddings carry (the oracle's).
pub const MODEL_ID: &str = "covis-oracle";

/// A pose event: the pose of `peer` in this robot's frame.
#[derive(Clone, Debug, PartialEq)]
pub struct PoseEvent {
    /// The peer's node id.
    pub peer: u32,
    /// Position `[x, y, z]`, metres.
    pub position: [f64; 3],
    /// Position variance, m^2.
    pub position_var: [f64; 3],
    /// Rotation quaternion XYZW (R_ij).
    pub rotation: [f64; 4],
    /// Network time of this robot's own embedding used, microseconds.
    pub own_capture_us: u64,
    /// Network time of the peer's embedding used, microseconds.
    pub peer_capture_us: u64,
    /// When the swarm read the event, microseconds on CLOCK_MONOTONIC.
    pub received_us: u64,
}

impl PoseEvent {
    fn parse(h: &Map<String, Value>, received_us: u64) -> Option<PoseEvent> {
        fn floats<const N: usize>(v: Option<&Value>) -> Option<[f64; N]> {
            let a = v?.as_array()?;
            let mut out = [0.0; N];
            if a.len() != N {
                return None;
            }
            for (o, x) in out.iter_mut().zip(a) {
                *o = x.as_f64()?;
            }
            Some(out)
        }
        Some(PoseEvent {
            peer: u32::try_from(h.get("peer")?.as_u64()?).ok()?,
            position: floats(h.get("position"))?,
            position_var: floats(h.get("position_var"))?,
            rotation: floats(h.get("rotation"))?,
            own_capture_us: h.get("own_capture_time_us")?.as_u64()?,
            peer_capture_us: h.get("peer_capture_time_us")?.as_u64()?,
            received_us,
        })
    }

    /// The relative heading R_ij encodes (rotation about +Y), radians.
    pub fn relative_heading(&self) -> f64 {
        let [x, y, z, w] = self.rotation;
        // Yaw of a general quaternion about +Y.
        (2.0 * (w * y + x * z)).atan2(1.0 - 2.0 * (x * x + y * y))
    }
}

/// What the reader thread collected since the last drain.
#[derive(Debug, Default)]
struct Inbox {
    poses: Vec<PoseEvent>,
    status: Option<(u64, Map<String, Value>)>,
    lagged: u64,
    bad_events: u64,
    /// Every peer a `peer_joined` or `peer_restarted` event named.
    peers_seen: BTreeSet<u32>,
    closed: bool,
}

/// A robot's link to its daemon.
pub struct Link {
    socket: PathBuf,
    requests: Option<Client>,
    inbox: Arc<Mutex<Inbox>>,
}

impl Link {
    /// Connects both connections to the daemon's socket and subscribes to pose and stats
    /// events.
    pub fn connect(socket: &Path) -> Result<Link, String> {
        let requests = Client::connect(socket)?;
        let mut events = Client::connect(socket)?;
        events.request(
            &json!({"op": "subscribe", "events": ["pose", "stats"]}),
            &[],
        )?;
        let inbox = Arc::new(Mutex::new(Inbox::default()));
        let shared = Arc::clone(&inbox);
        // Detached: it ends when the daemon closes the connection.
        std::thread::Builder::new()
            .name("covis-swarm-link".into())
            .spawn(move || read_events(events, &shared))
            .map_err(|e| e.to_string())?;
        Ok(Link {
            socket: socket.to_path_buf(),
            requests: Some(requests),
            inbox,
        })
    }

    /// Sends a request on the request connection (reopened if an earlier one failed).
    fn request(&mut self, header: &Value, payload: &[u8]) -> Result<Map<String, Value>, String> {
        let client = match self.requests.as_mut() {
            Some(c) => c,
            None => self.requests.insert(Client::connect(&self.socket)?),
        };
        let reply = client.request(header, payload);
        if reply.is_err() {
            self.requests = None;
        }
        reply
    }

    /// Publishes a 128 x 24 f16 embedding; returns the capture time the daemon gave it.
    pub fn publish(&mut self, tensor: &[u8]) -> Result<u64, String> {
        let reply = self.request(
            &json!({"op": "publish", "model_id": MODEL_ID, "dtype": "f16",
                    "rows": 128, "features": 24}),
            tensor,
        )?;
        reply
            .get("capture_time_us")
            .and_then(Value::as_u64)
            .ok_or_else(|| "publish reply without capture_time_us".to_string())
    }

    /// Asks for the status object now.
    pub fn status(&mut self) -> Result<Map<String, Value>, String> {
        self.request(&json!({"op": "status"}), &[])
    }

    /// Asks for the peer list now.
    pub fn peers(&mut self) -> Result<Vec<Value>, String> {
        let reply = self.request(&json!({"op": "peers"}), &[])?;
        Ok(reply
            .get("peers")
            .and_then(Value::as_array)
            .cloned()
            .unwrap_or_default())
    }

    /// The pose events that arrived since the last call.
    pub fn drain_poses(&mut self) -> Vec<PoseEvent> {
        std::mem::take(&mut self.lock().poses)
    }

    /// The latest once-a-second status event and when it arrived (CLOCK_MONOTONIC µs).
    pub fn latest_status(&self) -> Option<(u64, Map<String, Value>)> {
        self.lock().status.clone()
    }

    /// Events the daemon dropped for this slow reader, and events that did not parse.
    pub fn lost_events(&self) -> (u64, u64) {
        let inbox = self.lock();
        (inbox.lagged, inbox.bad_events)
    }

    /// Every peer its daemon reported joining or restarting.
    pub fn peers_seen(&self) -> BTreeSet<u32> {
        self.lock().peers_seen.clone()
    }

    /// True once the daemon closed the event connection.
    pub fn closed(&self) -> bool {
        self.lock().closed
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inbox> {
        self.inbox.lock().unwrap_or_else(|e| e.into_inner())
    }
}

fn read_events(mut events: Client, inbox: &Mutex<Inbox>) {
    while let Ok(Some(frame)) = events.read() {
        let now = covisd::sys::monotonic_us();
        let mut inbox = inbox.lock().unwrap_or_else(|e| e.into_inner());
        match frame.header.get("event").and_then(Value::as_str) {
            Some("pose") => match PoseEvent::parse(&frame.header, now) {
                Some(p) => inbox.poses.push(p),
                None => inbox.bad_events += 1,
            },
            Some("stats") => inbox.status = Some((now, frame.header)),
            Some("peer_joined" | "peer_restarted") => {
                match frame.header.get("peer").and_then(Value::as_u64) {
                    Some(p) => {
                        inbox
                            .peers_seen
                            .insert(u32::try_from(p).unwrap_or(u32::MAX));
                    }
                    None => inbox.bad_events += 1,
                }
            }
            Some("lagged") => {
                inbox.lagged += frame
                    .header
                    .get("lost")
                    .and_then(Value::as_u64)
                    .unwrap_or(0)
            }
            _ => {}
        }
    }
    inbox.lock().unwrap_or_else(|e| e.into_inner()).closed = true;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_events_parse_and_yaw_is_read_from_the_quaternion() {
        let h = 0.6f64;
        let header = json!({"event": "pose", "peer": 2, "position": [1.0, 0.0, -2.0],
            "position_var": [0.01, 0.01, 0.01], "rotation": [0.0, (h / 2.0).sin(), 0.0, (h / 2.0).cos()],
            "rotation_var": 0.001, "own_capture_time_us": 10, "peer_capture_time_us": 20});
        let p = PoseEvent::parse(header.as_object().unwrap(), 5).unwrap();
        assert_eq!((p.peer, p.own_capture_us, p.peer_capture_us), (2, 10, 20));
        assert!((p.relative_heading() - h).abs() < 1e-12);
        let mut bad = header.as_object().unwrap().clone();
        bad.insert("position".into(), json!([1.0, 2.0]));
        assert!(PoseEvent::parse(&bad, 5).is_none());
    }
}
