//! The inference hookup: own and received embeddings go to one `covis-inference` worker
//! (latest wins, never blocking the network thread); its pose estimates, failures and BEV
//! grids go to subscribers as `pose`, `inference_failure` and `bev` events.

use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

use covis_contract::api::{
    self, BevContributor, BevEvent, Dtype, EventKind, InferenceStatus, PoseEvent,
};
use covis_inference::contract::{BEV_CELLS, BEV_CELL_M};
use covis_inference::{
    BevGrid, BevModels, Embedding as InfEmbedding, EmbeddingShape, ModelOptions, Placement, Worker,
    WorkerConfig, WorkerEvent, WorkerStats,
};
use covis_protocol::{Embedding, ModelId, Quantization};
use tokio::sync::broadcast;
use tracing::warn;

use crate::config::InferenceOptions;
use crate::events::ApiEvent;
use crate::sys;
use crate::team_model::{PeerVerdict, TeamModel};

/// An own embedding converted for the worker, waiting for the endpoint to take it.
pub struct OwnFrame {
    embedding: Option<InfEmbedding>,
    capture_time_us: u64,
    model_id: ModelId,
}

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
        config.bev = options.bev_models().map(|(bev, bevdec)| BevModels {
            bev: bev.to_path_buf(),
            bevdec: bevdec.to_path_buf(),
            max_peer_age_us: options.bev_max_peer_age_ms.saturating_mul(1000),
        });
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
                    let network_offset_us = offset.load(Ordering::Relaxed);
                    let (kind, event, payload) = match event {
                        WorkerEvent::Bev(grid) => {
                            let (event, payload) = bev_event(grid, network_offset_us);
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
                                own_capture_age_us: own_capture_age_us(
                                    p.computed_at,
                                    network_offset_us,
                                    p.own_capture_time,
                                ),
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
        match to_inference(e, shape) {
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

    /// This robot's own embedding as the worker takes it (an unusable one is counted and
    /// is not handed over); hand it over with [`Inference::submit_own`] once published.
    pub fn own_frame(&self, e: &Embedding) -> OwnFrame {
        OwnFrame {
            embedding: self.convert(e),
            capture_time_us: e.capture_time_us(),
            model_id: e.model_id(),
        }
    }

    /// Hands over this robot's own embedding (capture time in network time); first forgets
    /// the peers of another model than its.
    pub fn submit_own(&self, frame: OwnFrame) {
        let forget = self.team().own(frame.model_id);
        for peer in forget {
            self.worker.remove_peer(u64::from(peer));
        }
        if let Some(x) = frame.embedding {
            self.check(self.worker.submit_own(x, frame.capture_time_us));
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
        let team = self.team();
        InferenceStatus {
            healthy: self.healthy(),
            unusable_embeddings: self.unusable.load(Ordering::Relaxed),
            model_id: team.own_model().map(|m| m.as_str().to_owned()),
            other_model_embeddings: team.other_model_embeddings(),
            model_mismatch: team.mismatches(),
            ..worker_counters(&self.worker.stats())
        }
    }
}

/// The worker's counters as the status carries them (the contract cannot name the worker's
/// type: clients do not link ONNX Runtime); a test checks that every one of them arrives.
fn worker_counters(s: &WorkerStats) -> InferenceStatus {
    InferenceStatus {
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
        ..InferenceStatus::default()
    }
}

/// Network time at `computed_at` (monotonic, us) minus `own_capture_time` (network time), with
/// network time minus the monotonic clock at `network_offset_us`: how old the own capture was
/// when a pose or grid was computed (0 if network time has since jumped back past it).
fn own_capture_age_us(computed_at: u64, network_offset_us: i64, own_capture_time: u64) -> u64 {
    (computed_at as i64)
        .saturating_add(network_offset_us)
        .saturating_sub(own_capture_time as i64)
        .max(0) as u64
}

/// A grid as a `bev` event and its payload (`docs/local-api.md`, "The `bev` event").
fn bev_event(grid: BevGrid, network_offset_us: i64) -> (api::Event, Vec<u8>) {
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
        own_capture_age_us: own_capture_age_us(grid.computed_at, network_offset_us, own),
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

/// `e` in the element type `wire` (`[protocol] wire_dtype`): decoded, then encoded again
/// (f16 rounds to nearest; u8 is quantised per feature, `covis_inference::embedding`).
pub(crate) fn recode(e: &Embedding, wire: Dtype) -> Result<Embedding, String> {
    let shape = EmbeddingShape {
        rows: usize::from(e.rows()),
        features: usize::from(e.features()),
    };
    let values = to_inference(e, shape).map_err(|x| x.to_string())?;
    let (quantization, tensor) = match wire {
        Dtype::U8 => {
            let (bytes, q) = values.to_u8();
            let q = q
                .into_iter()
                .map(|[scale, offset]| Quantization { scale, offset });
            (q.collect(), bytes)
        }
        other => (
            Vec::new(),
            values.to_le_bytes(other).map_err(|x| x.to_string())?,
        ),
    };
    Embedding::new(
        e.stream(),
        e.capture_time_us(),
        e.model_id(),
        wire,
        e.rows(),
        e.features(),
        quantization,
        tensor,
    )
    .map_err(|x| x.to_string())
}

/// The embedding's values for a model: f16 and f32 as they are, u8 dequantised with the
/// `[scale, offset]` pairs it carries.
pub(crate) fn to_inference(
    e: &Embedding,
    shape: EmbeddingShape,
) -> covis_inference::Result<InfEmbedding> {
    match e.dtype() {
        Dtype::U8 => {
            let q: Vec<[f32; 2]> = e
                .quantization()
                .iter()
                .map(|q| [q.scale, q.offset])
                .collect();
            InfEmbedding::from_u8(shape, e.tensor(), &q)
        }
        dtype => InfEmbedding::from_le_bytes(shape, dtype, e.tensor()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_worker_counter_reaches_the_status() {
        let names = serde_json::to_value(WorkerStats::default()).unwrap();
        let names: Vec<String> = names.as_object().unwrap().keys().cloned().collect();
        let distinct: serde_json::Map<String, serde_json::Value> = names
            .iter()
            .enumerate()
            .map(|(i, name)| (name.clone(), (i as u64 + 1).into()))
            .collect();
        let stats: WorkerStats = serde_json::from_value(distinct.clone().into()).unwrap();
        let status = serde_json::to_value(worker_counters(&stats)).unwrap();
        for (name, value) in &distinct {
            assert_eq!(&status[name], value, "{name}");
        }
    }
}
