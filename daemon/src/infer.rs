//! The inference hookup: own and received embeddings go to one `covis-inference` worker
//! (latest wins, never blocking the network thread); its pose estimates, failures and BEV
//! grids go to subscribers as `pose`, `inference_failure` and `bev` events.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;

use covis_contract::api::{
    self, BevContributor, BevEvent, Dtype, EventKind, InferenceStatus, PoseEvent,
};
use covis_inference::contract::{BEV_CELLS, BEV_CELL_M};
use covis_inference::{
    BevGrid, BevModels, Embedding as InfEmbedding, EmbeddingShape, ModelOptions, Worker,
    WorkerConfig, WorkerEvent,
};
use covis_protocol::Embedding;
use tokio::sync::broadcast;
use tracing::warn;

use crate::config::InferenceOptions;
use crate::events::ApiEvent;
use crate::sys;

/// An own embedding converted for the worker, waiting for the endpoint to take it.
pub struct OwnFrame {
    embedding: InfEmbedding,
    capture_time_us: u64,
}

/// A running worker and the daemon's own counters around it.
pub struct Inference {
    worker: Worker,
    shape: EmbeddingShape,
    /// Embeddings not handed over (u8 dtype, wrong shape, non-finite values).
    unusable: AtomicU64,
    /// Set once the worker thread is found stopped.
    dead: AtomicBool,
}

impl Inference {
    /// Loads the models (errors name the model file) and starts the worker and the thread
    /// that forwards its events to `events`.
    pub fn start(
        options: &InferenceOptions,
        events: broadcast::Sender<Arc<ApiEvent>>,
    ) -> Result<Arc<Inference>, String> {
        let shape = EmbeddingShape {
            rows: options.rows,
            features: options.features,
        };
        let mut config = WorkerConfig::new(&options.pose_model);
        config.shape = shape;
        config.max_batch = options.max_batch;
        config.max_peer_age_us = options.max_peer_age_ms.saturating_mul(1000);
        config.bev = options.bev_models().map(|(bev, bevdec)| BevModels {
            bev: bev.to_path_buf(),
            bevdec: bevdec.to_path_buf(),
            max_peer_age_us: options.bev_max_peer_age_ms.saturating_mul(1000),
        });
        config.options = ModelOptions {
            runtime: options.runtime.clone(),
            intra_threads: options.threads,
            spinning: false,
        };
        config.clock = Some(Arc::new(sys::monotonic_us));
        let (worker, receiver) = Worker::spawn(config).map_err(|e| e.to_string())?;
        std::thread::Builder::new()
            .name("covisd-poses".into())
            .spawn(move || {
                for event in receiver {
                    if events.receiver_count() == 0 {
                        continue;
                    }
                    let (kind, event, payload) = match event {
                        WorkerEvent::Bev(grid) => {
                            let (event, payload) = bev_event(grid);
                            (EventKind::Bev, event, payload)
                        }
                        WorkerEvent::Pose(p) => (
                            EventKind::Pose,
                            api::Event::Pose(PoseEvent {
                                peer: p.peer,
                                position: p.position,
                                position_var: p.position_var,
                                rotation: p.rotation,
                                rotation_var: p.rotation_var,
                                own_capture_time_us: p.own_capture_time,
                                peer_capture_time_us: p.peer_capture_time,
                                computed_at_us: p.computed_at,
                            }),
                            Vec::new(),
                        ),
                        WorkerEvent::Failure(f) => (
                            EventKind::Pose,
                            api::Event::InferenceFailure(api::InferenceFailure {
                                peers: f.peers,
                                own_capture_time_us: f.own_capture_time,
                                error: f.error.to_string(),
                            }),
                            Vec::new(),
                        ),
                    };
                    let _ = events.send(Arc::new(ApiEvent::new(kind, &event, &payload)));
                }
            })
            .map_err(|e| format!("cannot start the pose forwarding thread: {e}"))?;
        Ok(Arc::new(Inference {
            worker,
            shape,
            unusable: AtomicU64::new(0),
            dead: AtomicBool::new(false),
        }))
    }

    fn convert(&self, e: &Embedding) -> Option<InfEmbedding> {
        let shape = EmbeddingShape {
            rows: usize::from(e.rows()),
            features: usize::from(e.features()),
        };
        if shape != self.shape {
            self.unusable.fetch_add(1, Ordering::Relaxed);
            return None;
        }
        // A u8 tensor is refused here too (its quantization is not applied): unusable.
        match InfEmbedding::from_le_bytes(shape, e.dtype(), e.tensor()) {
            Ok(x) => Some(x),
            Err(_) => {
                self.unusable.fetch_add(1, Ordering::Relaxed);
                None
            }
        }
    }

    fn check(&self, result: covis_inference::Result<()>) {
        if let Err(covis_inference::Error::Run(reason)) = result {
            if !self.dead.swap(true, Ordering::SeqCst) {
                warn!("inference worker: {reason}");
            }
        }
    }

    /// This robot's own embedding as the worker takes it (an unusable one is counted and
    /// comes back as `None`); hand it over with [`Inference::submit_own`] once published.
    pub fn own_frame(&self, e: &Embedding) -> Option<OwnFrame> {
        self.convert(e).map(|embedding| OwnFrame {
            embedding,
            capture_time_us: e.capture_time_us(),
        })
    }

    /// Hands over this robot's own embedding (capture time in network time).
    pub fn submit_own(&self, frame: Option<OwnFrame>) {
        if let Some(f) = frame {
            self.check(self.worker.submit_own(f.embedding, f.capture_time_us));
        }
    }

    /// Hands over a peer's embedding (rejections by a full peer table are counted by the
    /// worker).
    pub fn submit_peer(&self, peer: u32, e: &Embedding) {
        if let Some(x) = self.convert(e) {
            self.check(
                self.worker
                    .submit_peer(u64::from(peer), x, e.capture_time_us()),
            );
        }
    }

    /// Forgets a lost peer.
    pub fn remove_peer(&self, peer: u32) {
        self.worker.remove_peer(u64::from(peer));
    }

    /// Whether the worker thread is still running.
    pub fn healthy(&self) -> bool {
        !self.dead.load(Ordering::SeqCst)
    }

    /// The worker's counters for status.
    pub fn status(&self) -> InferenceStatus {
        let s = self.worker.stats();
        InferenceStatus {
            healthy: self.healthy(),
            unusable_embeddings: self.unusable.load(Ordering::Relaxed),
            own_submitted: s.own_submitted,
            own_superseded: s.own_superseded,
            jobs: s.jobs,
            peer_submitted: s.peer_submitted,
            peer_superseded: s.peer_superseded,
            peer_rejected: s.peer_rejected,
            pairs_stale: s.pairs_stale,
            runs: s.runs,
            poses: s.poses,
            failed_runs: s.failed_runs,
            failed_decodes: s.failed_decodes,
            events_dropped: s.events_dropped,
            bev_submitted: s.bev_submitted,
            bev_superseded: s.bev_superseded,
            bev_peers_stale: s.bev_peers_stale,
            bev_grids: s.bev_grids,
        }
    }
}

/// A grid as a `bev` event and its payload (`docs/local-api.md`, "The `bev` event").
fn bev_event(grid: BevGrid) -> (api::Event, Vec<u8>) {
    let cells = u16::try_from(BEV_CELLS).expect("60 cells");
    let half = BEV_CELLS as f32 * BEV_CELL_M / 2.0;
    let own = grid.own_capture_time;
    let peers = grid
        .peers
        .iter()
        .map(|p| BevContributor {
            peer: p.peer,
            capture_time_us: p.capture_time,
            age_us: signed_difference(own, p.capture_time),
        })
        .collect();
    let event = api::Event::Bev(BevEvent {
        own_capture_time_us: own,
        computed_at_us: grid.computed_at,
        frame: BevEvent::FRAME.to_owned(),
        rows: cells,
        columns: cells,
        cell_m: BEV_CELL_M,
        origin_m: [-half, -half],
        dtype: Dtype::F32,
        peers,
    });
    let payload = grid.logits.iter().flat_map(|v| v.to_le_bytes()).collect();
    (event, payload)
}

/// a - b, saturated to i64.
fn signed_difference(a: u64, b: u64) -> i64 {
    let d = i128::from(a) - i128::from(b);
    i64::try_from(d).unwrap_or(if d > 0 { i64::MAX } else { i64::MIN })
}
