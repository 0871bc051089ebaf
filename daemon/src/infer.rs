//! The inference hookup: own and received embeddings go to one `covis-inference` worker
//! (latest wins, never blocking the network thread); its pose estimates and failures go to
//! subscribers as `pose` and `inference_failure` events.

use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

use covis_contract::api::{self, EventKind, InferenceStatus, PoseEvent};
use covis_inference::{
    Embedding as InfEmbedding, EmbeddingShape, ModelOptions, Placement, Worker, WorkerConfig,
    WorkerEvent,
};
use covis_protocol::Embedding;
use tokio::sync::broadcast;
use tracing::warn;

use crate::config::InferenceOptions;
use crate::events::ApiEvent;
use crate::sys;
use crate::team_model::{PeerVerdict, TeamModel};

/// A running worker and the daemon's own counters around it.
pub struct Inference {
    worker: Worker,
    shape: EmbeddingShape,
    /// Embeddings not handed over (u8 dtype, wrong shape, non-finite values).
    unusable: AtomicU64,
    /// Set once the worker thread is found stopped.
    dead: AtomicBool,
    /// One model per team: peers of another model are never paired.
    team: Mutex<TeamModel>,
    /// Network time minus the monotonic clock, us (kept by the network thread): ages poses.
    network_offset_us: Arc<AtomicI64>,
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
        config.options = ModelOptions {
            runtime: options.runtime.clone(),
            intra_threads: options.threads,
            spinning: false,
            provider: options.provider(),
        };
        config.clock = Some(Arc::new(sys::monotonic_us));
        let (worker, receiver) = Worker::spawn(config).map_err(|e| crate::install::explain(&e))?;
        let network_offset_us = Arc::new(AtomicI64::new(0));
        let offset = Arc::clone(&network_offset_us);
        std::thread::Builder::new()
            .name("covisd-poses".into())
            .spawn(move || {
                for event in receiver {
                    if events.receiver_count() == 0 {
                        continue;
                    }
                    let event = match event {
                        WorkerEvent::Pose(p) => api::Event::Pose(PoseEvent {
                            peer: p.peer,
                            position: p.position,
                            position_var: p.position_var,
                            rotation: p.rotation,
                            rotation_var: p.rotation_var,
                            own_capture_time_us: p.own_capture_time,
                            peer_capture_time_us: p.peer_capture_time,
                            computed_at_us: p.computed_at,
                            own_capture_age_us: (p.computed_at as i64)
                                .saturating_add(offset.load(Ordering::Relaxed))
                                .saturating_sub(p.own_capture_time as i64)
                                .max(0) as u64,
                        }),
                        WorkerEvent::Failure(f) => {
                            api::Event::InferenceFailure(api::InferenceFailure {
                                peers: f.peers,
                                own_capture_time_us: f.own_capture_time,
                                error: f.error.to_string(),
                            })
                        }
                        WorkerEvent::Bev(_) => continue,
                    };
                    let _ = events.send(Arc::new(ApiEvent::new(EventKind::Pose, &event, &[])));
                }
            })
            .map_err(|e| format!("cannot start the pose forwarding thread: {e}"))?;
        Ok(Arc::new(Inference {
            worker,
            shape,
            unusable: AtomicU64::new(0),
            dead: AtomicBool::new(false),
            team: Mutex::new(TeamModel::default()),
            network_offset_us,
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

    fn team(&self) -> MutexGuard<'_, TeamModel> {
        self.team.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Hands over this robot's own embedding (capture time in network time); first forgets
    /// the peers of another model than its.
    pub fn submit_own(&self, e: &Embedding) {
        let forget = self.team().own(e.model_id());
        for peer in forget {
            self.worker.remove_peer(u64::from(peer));
        }
        if let Some(x) = self.convert(e) {
            self.check(self.worker.submit_own(x, e.capture_time_us()));
        }
    }

    /// Hands over a peer's embedding unless it is of another model (rejections by a full
    /// peer table are counted by the worker).
    pub fn submit_peer(&self, peer: u32, e: &Embedding) {
        let verdict = self.team().peer(peer, e.model_id());
        if let PeerVerdict::Refuse { forget } = verdict {
            if forget {
                self.worker.remove_peer(u64::from(peer));
            }
            return;
        }
        if let Some(x) = self.convert(e) {
            self.check(
                self.worker
                    .submit_peer(u64::from(peer), x, e.capture_time_us()),
            );
        }
    }

    /// Forgets a lost peer.
    pub fn remove_peer(&self, peer: u32) {
        self.team().remove(peer);
        self.worker.remove_peer(u64::from(peer));
    }

    /// The network thread's current network time and monotonic clock reading (us).
    pub fn set_network_time(&self, network_us: u64, monotonic_us: u64) {
        let offset = (network_us as i64).saturating_sub(monotonic_us as i64);
        self.network_offset_us.store(offset, Ordering::Relaxed);
    }

    /// Where the pose model runs.
    pub fn placement(&self) -> &Placement {
        self.worker.placement()
    }

    /// Whether the worker thread is still running.
    pub fn healthy(&self) -> bool {
        !self.dead.load(Ordering::SeqCst)
    }

    /// The worker's counters for status.
    pub fn status(&self) -> InferenceStatus {
        let s = self.worker.stats();
        let team = self.team();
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
            model_id: team.own_model().map(|m| m.as_str().to_owned()),
            other_model_embeddings: team.other_model_embeddings(),
            model_mismatch: team.mismatches(),
        }
    }
}
