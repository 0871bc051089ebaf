//! One robot's connections to its own daemon's local API (`docs/local-api.md`): a request
//! connection (publishing its camera's embeddings, status) and a subscription read by a
//! thread (pose estimates, BEV grids, peer events and the once-a-second status), nothing else: the
//! controller sees only what any local client of covisd would.
//!
//! Invariants: the reader thread never blocks the caller; it ends when the daemon closes the
//! connection (the daemon stopped or was killed), which [`Link::closed`] then reports. A
//! request that fails (a timeout included) drops the request connection, and the next
//! request opens a new one, so a late reply is never taken for the answer to another.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use covis_contract::api::{self, Dtype, Event, EventKind, Publish, Status};
use covis_contract::clock::monotonic_us;
use covis_contract::{Client, ClientError};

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
    fn new(p: &api::PoseEvent, received_us: u64) -> Option<PoseEvent> {
        Some(PoseEvent {
            peer: u32::try_from(p.peer).ok()?,
            position: p.position.map(f64::from),
            position_var: p.position_var.map(f64::from),
            rotation: p.rotation.map(f64::from),
            own_capture_us: p.own_capture_time_us,
            peer_capture_us: p.peer_capture_time_us,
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

/// A `bev` event: the grid around this robot.
#[derive(Clone, Debug, PartialEq)]
pub struct BevFrame {
    /// Network time of this robot's own embedding, microseconds.
    pub own_capture_us: u64,
    /// The contributing peers.
    pub peers: Vec<u32>,
    /// The logits, row-major (60 x 60 from a conforming daemon; checked by the scorer).
    pub logits: Vec<f32>,
    /// When the swarm read the event, microseconds on CLOCK_MONOTONIC.
    pub received_us: u64,
}

/// What the reader thread collected since the last drain.
#[derive(Debug, Default)]
struct Inbox {
    poses: Vec<PoseEvent>,
    bevs: Vec<BevFrame>,
    status: Option<(u64, Status)>,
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
    /// Connects both connections to the daemon's socket and subscribes to pose, BEV and
    /// stats events (a daemon without BEV models sends no BEV events).
    pub fn connect(socket: &Path) -> Result<Link, ClientError> {
        let requests = Client::connect(socket)?;
        let mut events = Client::connect(socket)?;
        events.subscribe(Some(
            [EventKind::Pose, EventKind::Bev, EventKind::Stats]
                .map(|k| k.as_str().to_owned())
                .to_vec(),
        ))?;
        let inbox = Arc::new(Mutex::new(Inbox::default()));
        let shared = Arc::clone(&inbox);
        // Detached: it ends when the daemon closes the connection.
        std::thread::Builder::new()
            .name("covis-swarm-link".into())
            .spawn(move || read_events(events, &shared))
            .map_err(ClientError::Send)?;
        Ok(Link {
            socket: socket.to_path_buf(),
            requests: Some(requests),
            inbox,
        })
    }

    /// Runs `call` on the request connection (reopened if an earlier one failed).
    fn request<T>(
        &mut self,
        call: impl FnOnce(&mut Client) -> Result<T, ClientError>,
    ) -> Result<T, ClientError> {
        let client = match self.requests.as_mut() {
            Some(c) => c,
            None => self.requests.insert(Client::connect(&self.socket)?),
        };
        let reply = call(client);
        if reply.is_err() {
            self.requests = None;
        }
        reply
    }

    /// Publishes a 128 x 24 f16 embedding; returns the capture time the daemon gave it.
    pub fn publish(&mut self, tensor: &[u8]) -> Result<u64, ClientError> {
        let fields = Publish {
            stream: None,
            capture_time_us: None,
            model_id: MODEL_ID.to_owned(),
            dtype: Dtype::F16,
            rows: 128,
            features: 24,
            quantization: None,
        };
        self.request(|c| c.publish(fields, tensor))
    }

    /// Asks for the status object now.
    pub fn status(&mut self) -> Result<Status, ClientError> {
        self.request(Client::status)
    }

    /// Asks for the peer list now.
    pub fn peers(&mut self) -> Result<Vec<api::Peer>, ClientError> {
        self.request(Client::peers)
    }

    /// The pose events that arrived since the last call.
    pub fn drain_poses(&mut self) -> Vec<PoseEvent> {
        std::mem::take(&mut self.lock().poses)
    }

    /// The BEV grids that arrived since the last call.
    pub fn drain_bevs(&mut self) -> Vec<BevFrame> {
        std::mem::take(&mut self.lock().bevs)
    }

    /// The latest once-a-second status event and when it arrived (CLOCK_MONOTONIC µs).
    pub fn latest_status(&self) -> Option<(u64, Status)> {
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
    loop {
        let next = events.next_event();
        let now = monotonic_us();
        let mut inbox = inbox.lock().unwrap_or_else(|e| e.into_inner());
        match next {
            Ok(None) | Err(ClientError::Frame(_)) => break,
            Err(_) => inbox.bad_events += 1,
            Ok(Some((event, payload))) => match event {
                Event::Pose(p) => match PoseEvent::new(&p, now) {
                    Some(p) => inbox.poses.push(p),
                    None => inbox.bad_events += 1,
                },
                Event::Bev(b) => match b.logits(&payload) {
                    Some(logits) => inbox.bevs.push(BevFrame {
                        own_capture_us: b.own_capture_time_us,
                        peers: b
                            .peers
                            .iter()
                            .filter_map(|p| u32::try_from(p.peer).ok())
                            .collect(),
                        logits,
                        received_us: now,
                    }),
                    None => inbox.bad_events += 1,
                },
                Event::Stats(s) => inbox.status = Some((now, *s)),
                Event::PeerJoined { peer } | Event::PeerRestarted { peer } => {
                    inbox.peers_seen.insert(peer);
                }
                Event::Lagged { lost } => inbox.lagged += lost,
                _ => {}
            },
        }
    }
    inbox.lock().unwrap_or_else(|e| e.into_inner()).closed = true;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_events_convert_and_yaw_is_read_from_the_quaternion() {
        let h = 0.6f32;
        let event = api::PoseEvent {
            peer: 2,
            position: [1.0, 0.0, -2.0],
            position_var: [0.01; 3],
            rotation: [0.0, (h / 2.0).sin(), 0.0, (h / 2.0).cos()],
            rotation_var: 0.001,
            own_capture_time_us: 10,
            peer_capture_time_us: 20,
            computed_at_us: 0,
            own_capture_age_us: 0,
        };
        let p = PoseEvent::new(&event, 5).unwrap();
        assert_eq!((p.peer, p.own_capture_us, p.peer_capture_us), (2, 10, 20));
        assert_eq!(p.position, [1.0, 0.0, -2.0]);
        assert!((p.relative_heading() - f64::from(h)).abs() < 1e-6);
        let foreign = api::PoseEvent {
            peer: u64::from(u32::MAX) + 1,
            ..event
        };
        assert!(PoseEvent::new(&foreign, 5).is_none());
    }
}
