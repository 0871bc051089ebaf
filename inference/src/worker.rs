//! The inference worker: its own threads, latest-wins inputs, one batch per own embedding.
//!
//! The caller submits its robot's own embeddings and the latest embedding of each peer; both
//! calls only swap a slot under a short lock and never wait for a model run. For each own
//! embedding the pose thread runs f_pose on (own, peer) for every fresh peer, in batches,
//! decodes the outputs and sends [`WorkerEvent`]s down a bounded channel. With BEV models, it
//! then hands the own embedding and its decoded pairs to the BEV thread through a second
//! latest-wins slot, so a slow BEV never delays the next own embedding's poses: a BEV job
//! not yet taken when the next one comes is replaced. Anything superseded before it was used,
//! rejected, skipped as stale or not delivered is counted in [`WorkerStats`].

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::mpsc::{self, Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Instant;

use crate::contract::ModelKind;
use crate::decode::{decode, RAW_LEN};
use crate::embedding::{Embedding, EmbeddingShape};
use crate::error::{Error, Result};
use crate::model::{Model, ModelOptions};
use crate::provider::Placement;

/// A peer, as the caller numbers it (this crate gives the number no meaning).
pub type PeerId = u64;

/// The time source for [`PoseEstimate::computed_at`]: microseconds on the caller's clock,
/// the clock its capture times are on.
pub type Clock = Arc<dyn Fn() -> u64 + Send + Sync>;

/// The optional BEV models.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BevModels {
    /// Per-neighbour `bev` model (x_i, x_j, raw -> `[B, 384]`).
    pub bev: PathBuf,
    /// `bevdec` model (`[B, 384]` -> `[B, 1, 60, 60]`).
    pub bevdec: PathBuf,
    /// A peer whose embedding was captured more than this many microseconds before the own
    /// embedding is left out of the grid (and counted); at most
    /// [`WorkerConfig::max_peer_age_us`] acts, as an older peer has no pose.
    pub max_peer_age_us: u64,
}

impl BevModels {
    /// The two models, peers up to 1 s old.
    pub fn new(bev: impl Into<PathBuf>, bevdec: impl Into<PathBuf>) -> BevModels {
        BevModels {
            bev: bev.into(),
            bevdec: bevdec.into(),
            max_peer_age_us: 1_000_000,
        }
    }
}

/// How the worker is set up.
#[derive(Clone)]
pub struct WorkerConfig {
    /// The f_pose model.
    pub pose: PathBuf,
    /// With these, each own embedding also yields a [`BevGrid`].
    pub bev: Option<BevModels>,
    /// Shape of every embedding.
    pub shape: EmbeddingShape,
    /// Runtime library, intra-op threads, spinning.
    pub options: ModelOptions,
    /// Most pairs in one f_pose run; more fresh peers take several runs.
    pub max_batch: usize,
    /// Most peers held at once; embeddings of further peers are rejected and counted.
    pub max_peers: usize,
    /// A peer embedding captured more than this many microseconds before the own embedding
    /// is stale: skipped and counted.
    pub max_peer_age_us: u64,
    /// Capacity of the event channel; events that find it full are dropped and counted.
    pub event_capacity: usize,
    /// Source of `computed_at`; `None`: microseconds since the worker started.
    pub clock: Option<Clock>,
}

impl WorkerConfig {
    /// Defaults around a pose model: deployed shape 128x24, batches of up to 16 pairs, 64
    /// peers, peers stale after 1 s, 256 queued events, ONNX Runtime's default threads.
    pub fn new(pose: impl Into<PathBuf>) -> WorkerConfig {
        WorkerConfig {
            pose: pose.into(),
            bev: None,
            shape: EmbeddingShape::DEPLOYED,
            options: ModelOptions::default(),
            max_batch: 16,
            max_peers: 64,
            max_peer_age_us: 1_000_000,
            event_capacity: 256,
            clock: None,
        }
    }
}

impl std::fmt::Debug for WorkerConfig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WorkerConfig")
            .field("pose", &self.pose)
            .field("bev", &self.bev)
            .field("shape", &self.shape)
            .field("options", &self.options)
            .field("max_batch", &self.max_batch)
            .field("max_peers", &self.max_peers)
            .field("max_peer_age_us", &self.max_peer_age_us)
            .field("event_capacity", &self.event_capacity)
            .field("clock", &self.clock.as_ref().map(|_| "custom"))
            .finish()
    }
}

/// The relative pose of one peer, from one (own, peer) pair of embeddings.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseEstimate {
    /// The peer.
    pub peer: PeerId,
    /// p_ij, metres, in the own robot's frame.
    pub position: [f32; 3],
    /// Variance of each position component, m^2.
    pub position_var: [f32; 3],
    /// R_ij as a unit quaternion, XYZW, canonical sign.
    pub rotation: [f32; 4],
    /// Variance of the chordal-squared quaternion distance.
    pub rotation_var: f32,
    /// Capture time of the own embedding (caller's clock, microseconds).
    pub own_capture_time: u64,
    /// Capture time of the peer's embedding (caller's clock, microseconds).
    pub peer_capture_time: u64,
    /// When the estimate was computed ([`WorkerConfig::clock`]).
    pub computed_at: u64,
}

/// A peer whose `bev` term went into a [`BevGrid`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BevPeer {
    /// The peer.
    pub peer: PeerId,
    /// Capture time of its embedding (caller's clock, microseconds).
    pub capture_time: u64,
}

/// A bird's-eye-view occupancy grid around the own robot.
#[derive(Debug, Clone, PartialEq)]
pub struct BevGrid {
    /// Capture time of the own embedding.
    pub own_capture_time: u64,
    /// The peers whose `bev` terms were summed with the self-loop term, by id.
    pub peers: Vec<BevPeer>,
    /// 60 x 60 logits, row-major, 0.1 m cells, row 0 forward.
    pub logits: Vec<f32>,
    /// When it was computed.
    pub computed_at: u64,
}

/// A model run (or the decoding of one pair) that failed; the worker carries on.
#[derive(Debug, Clone, PartialEq)]
pub struct RunFailure {
    /// Capture time of the own embedding.
    pub own_capture_time: u64,
    /// The peers the failed work was for.
    pub peers: Vec<PeerId>,
    /// What went wrong.
    pub error: Error,
}

/// What the worker sends.
#[derive(Debug, Clone, PartialEq)]
pub enum WorkerEvent {
    /// A decoded pose.
    Pose(PoseEstimate),
    /// A BEV grid (only with [`WorkerConfig::bev`]).
    Bev(BevGrid),
    /// A failure, reported and counted.
    Failure(RunFailure),
}

/// Counters since the worker started.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct WorkerStats {
    /// Own embeddings accepted by [`Worker::submit_own`].
    pub own_submitted: u64,
    /// Own embeddings replaced by a newer one before the worker took them.
    pub own_superseded: u64,
    /// Own embeddings the worker has taken up (one batch of pairs each).
    pub jobs: u64,
    /// Peer embeddings accepted by [`Worker::submit_peer`].
    pub peer_submitted: u64,
    /// Peer embeddings replaced by a newer one before any run used them.
    pub peer_superseded: u64,
    /// Peer embeddings rejected because the peer table was full.
    pub peer_rejected: u64,
    /// (own, peer) pairs skipped because the peer's embedding was stale.
    pub pairs_stale: u64,
    /// f_pose runs that succeeded.
    pub runs: u64,
    /// Pose estimates produced.
    pub poses: u64,
    /// Model runs (pose, bev or bevdec) that failed.
    pub failed_runs: u64,
    /// Pairs whose raw outputs could not be decoded.
    pub failed_decodes: u64,
    /// Own embeddings handed to the BEV thread (one grid each, unless superseded).
    pub bev_submitted: u64,
    /// BEV jobs replaced by a newer one before the BEV thread took them.
    pub bev_superseded: u64,
    /// Peers left out of a grid because their embedding was older than
    /// [`BevModels::max_peer_age_us`].
    pub bev_peers_stale: u64,
    /// BEV grids produced.
    pub bev_grids: u64,
    /// Events dropped because the channel was full or closed.
    pub events_dropped: u64,
}

struct Timed {
    embedding: Arc<Embedding>,
    capture_time: u64,
}

struct PeerSlot {
    latest: Timed,
    used: bool,
}

#[derive(Default)]
struct State {
    own: Option<Timed>,
    peers: HashMap<PeerId, PeerSlot>,
    bev: Option<BevJob>,
    stop: bool,
    stats: WorkerStats,
}

struct Shared {
    state: Mutex<State>,
    /// An own embedding is waiting (or stop).
    wake: Condvar,
    /// A BEV job is waiting (or stop).
    bev_wake: Condvar,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, State> {
        self.state
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    fn count(&self, f: impl FnOnce(&mut WorkerStats)) {
        f(&mut self.lock().stats);
    }

    /// Waits until `take` finds work in the state (on `wake`); `None` once stopped.
    fn wait_for<T>(
        &self,
        wake: &Condvar,
        mut take: impl FnMut(&mut State) -> Option<T>,
    ) -> Option<T> {
        let mut state = self.lock();
        loop {
            if state.stop {
                return None;
            }
            if let Some(work) = take(&mut state) {
                return Some(work);
            }
            state = wake
                .wait(state)
                .unwrap_or_else(|poisoned| poisoned.into_inner());
        }
    }
}

/// The sending end of the event channel, shared by the pose and BEV threads.
#[derive(Clone)]
struct Events {
    shared: Arc<Shared>,
    sender: SyncSender<WorkerEvent>,
    clock: Clock,
}

impl Events {
    fn emit(&self, event: WorkerEvent) {
        if let Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) =
            self.sender.try_send(event)
        {
            self.shared.count(|s| s.events_dropped += 1);
        }
    }

    fn fail(&self, own_capture_time: u64, peers: Vec<PeerId>, error: Error) {
        self.emit(WorkerEvent::Failure(RunFailure {
            own_capture_time,
            peers,
            error,
        }));
    }

    fn now(&self) -> u64 {
        (self.clock)()
    }
}

/// The submitting side of a running worker. Dropping it stops the thread and waits for the
/// run in progress to finish.
pub struct Worker {
    shared: Arc<Shared>,
    shape: EmbeddingShape,
    max_peers: usize,
    thread: Option<JoinHandle<()>>,
    bev_thread: Option<JoinHandle<()>>,
    placement: Placement,
}

impl Worker {
    /// Loads and checks the models (in the calling thread, so load errors come back here),
    /// then starts the worker thread. Returns the worker and the receiving end of its events.
    pub fn spawn(config: WorkerConfig) -> Result<(Worker, Receiver<WorkerEvent>)> {
        for (name, value) in [
            ("max_batch", config.max_batch),
            ("max_peers", config.max_peers),
            ("event_capacity", config.event_capacity),
        ] {
            if value == 0 {
                return Err(Error::Input(format!(
                    "worker config: {name} must be at least 1"
                )));
            }
        }
        let load = |kind, path: &PathBuf| Model::load(kind, path, config.shape, &config.options);
        let pose = load(ModelKind::Pose, &config.pose)?;
        let placement = pose.placement().clone();
        let bev = match &config.bev {
            Some(m) => Some((
                load(ModelKind::Bev, &m.bev)?,
                load(ModelKind::BevDec, &m.bevdec)?,
                m.max_peer_age_us,
            )),
            None => None,
        };
        let clock = config.clock.clone().unwrap_or_else(|| {
            let start = Instant::now();
            Arc::new(move || u64::try_from(start.elapsed().as_micros()).unwrap_or(u64::MAX))
        });
        let shared = Arc::new(Shared {
            state: Mutex::new(State::default()),
            wake: Condvar::new(),
            bev_wake: Condvar::new(),
        });
        let (sender, receiver) = mpsc::sync_channel(config.event_capacity);
        let events = Events {
            shared: Arc::clone(&shared),
            sender,
            clock,
        };
        let spawn = |name: &str, run: Box<dyn FnOnce() + Send>| {
            std::thread::Builder::new()
                .name(name.to_owned())
                .spawn(run)
                .map_err(|e| Error::Run(format!("cannot start the {name} thread: {e}")))
        };
        let bev_thread = match bev {
            Some((bev, bevdec, max_peer_age_us)) => {
                let mut runner = BevRunner {
                    bev,
                    bevdec,
                    max_batch: config.max_batch,
                    max_peer_age_us,
                    events: events.clone(),
                };
                Some(spawn("covis-bev", Box::new(move || runner.run()))?)
            }
            None => None,
        };
        let mut runner = Runner {
            pose,
            bev: bev_thread.is_some(),
            events,
            max_batch: config.max_batch,
            max_peer_age_us: config.max_peer_age_us,
        };
        let mut worker = Worker {
            shared,
            shape: config.shape,
            max_peers: config.max_peers,
            thread: None,
            bev_thread,
            placement,
        };
        // Should the pose thread fail to start, dropping `worker` stops the BEV thread.
        worker.thread = Some(spawn("covis-inference", Box::new(move || runner.run()))?);
        Ok((worker, receiver))
    }

    /// Where the pose model runs (the execution provider, or the CPU it fell back to).
    pub fn placement(&self) -> &Placement {
        &self.placement
    }

    fn check_input(&self, embedding: &Embedding) -> Result<()> {
        let stopped = |t: &Option<JoinHandle<()>>| t.as_ref().is_some_and(JoinHandle::is_finished);
        if self.thread.is_none() || stopped(&self.thread) || stopped(&self.bev_thread) {
            return Err(Error::Run("the worker thread has stopped".to_owned()));
        }
        if embedding.shape() == self.shape {
            Ok(())
        } else {
            Err(Error::Input(format!(
                "embedding has shape {}, the worker expects {}",
                embedding.shape(),
                self.shape
            )))
        }
    }

    /// Hands over the robot's latest own embedding. Never waits for a run; an own embedding
    /// not yet taken by the worker is replaced (and counted as superseded).
    pub fn submit_own(&self, embedding: Embedding, capture_time: u64) -> Result<()> {
        self.check_input(&embedding)?;
        let mut state = self.shared.lock();
        let previous = state.own.replace(Timed {
            embedding: Arc::new(embedding),
            capture_time,
        });
        state.stats.own_submitted += 1;
        state.stats.own_superseded += u64::from(previous.is_some());
        drop(state);
        self.shared.wake.notify_one();
        Ok(())
    }

    /// Hands over a peer's latest embedding. Never waits for a run; a previous embedding of
    /// the peer that no run used is replaced and counted. A new peer beyond
    /// [`WorkerConfig::max_peers`] is rejected with an error (and counted).
    pub fn submit_peer(&self, peer: PeerId, embedding: Embedding, capture_time: u64) -> Result<()> {
        self.check_input(&embedding)?;
        let mut state = self.shared.lock();
        if !state.peers.contains_key(&peer) && state.peers.len() >= self.max_peers {
            state.stats.peer_rejected += 1;
            return Err(Error::Input(format!(
                "peer table full ({} peers); peer {peer} rejected",
                self.max_peers
            )));
        }
        let slot = PeerSlot {
            latest: Timed {
                embedding: Arc::new(embedding),
                capture_time,
            },
            used: false,
        };
        let previous = state.peers.insert(peer, slot);
        state.stats.peer_submitted += 1;
        state.stats.peer_superseded += u64::from(previous.is_some_and(|p| !p.used));
        Ok(())
    }

    /// Forgets a peer; returns whether it was known.
    pub fn remove_peer(&self, peer: PeerId) -> bool {
        self.shared.lock().peers.remove(&peer).is_some()
    }

    /// A snapshot of the counters.
    pub fn stats(&self) -> WorkerStats {
        self.shared.lock().stats.clone()
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        self.shared.lock().stop = true;
        self.shared.wake.notify_all();
        self.shared.bev_wake.notify_all();
        for thread in [self.thread.take(), self.bev_thread.take()]
            .into_iter()
            .flatten()
        {
            // A panic in a worker thread has already been reported by the panic hook.
            let _ = thread.join();
        }
    }
}

struct Job {
    own: Timed,
    peers: Vec<(PeerId, Arc<Embedding>, u64)>,
}

/// What the BEV thread needs of one own embedding: it and its decoded pairs.
struct BevJob {
    own: Arc<Embedding>,
    own_capture_time: u64,
    pairs: Vec<BevPair>,
}

struct BevPair {
    peer: BevPeer,
    embedding: Arc<Embedding>,
    raw: [f32; RAW_LEN],
}

/// The pose thread.
struct Runner {
    pose: Model,
    /// Whether a BEV thread takes [`BevJob`]s.
    bev: bool,
    events: Events,
    max_batch: usize,
    max_peer_age_us: u64,
}

impl Runner {
    fn run(&mut self) {
        while let Some(job) = self.next_job() {
            self.process(job);
        }
    }

    /// Waits for an own embedding and takes it with the fresh peers; `None` once stopped.
    fn next_job(&self) -> Option<Job> {
        let shared = Arc::clone(&self.events.shared);
        shared.wait_for(&shared.wake, |state| {
            let own = state.own.take()?;
            let mut peers = Vec::new();
            let mut stale = 0;
            for (&id, slot) in state.peers.iter_mut() {
                if own.capture_time.saturating_sub(slot.latest.capture_time) > self.max_peer_age_us
                {
                    stale += 1;
                    continue;
                }
                slot.used = true;
                peers.push((
                    id,
                    Arc::clone(&slot.latest.embedding),
                    slot.latest.capture_time,
                ));
            }
            state.stats.pairs_stale += stale;
            state.stats.jobs += 1;
            peers.sort_by_key(|p| p.0);
            Some(Job { own, peers })
        })
    }

    fn process(&mut self, job: Job) {
        let own = &job.own;
        let events = &self.events;
        let mut pairs = Vec::new();
        for chunk in job.peers.chunks(self.max_batch) {
            let inputs: Vec<(&Embedding, &Embedding)> = chunk
                .iter()
                .map(|(_, e, _)| (&*own.embedding, &**e))
                .collect();
            let raws = match self.pose.pose(&inputs) {
                Ok(raws) => raws,
                Err(error) => {
                    events.shared.count(|s| s.failed_runs += 1);
                    events.fail(own.capture_time, chunk.iter().map(|p| p.0).collect(), error);
                    continue;
                }
            };
            let computed_at = events.now();
            events.shared.count(|s| s.runs += 1);
            for ((peer, embedding, peer_capture_time), raw) in chunk.iter().zip(raws) {
                match decode(&raw) {
                    Ok(pose) => {
                        events.shared.count(|s| s.poses += 1);
                        events.emit(WorkerEvent::Pose(PoseEstimate {
                            peer: *peer,
                            position: pose.position,
                            position_var: pose.position_var,
                            rotation: pose.rotation,
                            rotation_var: pose.rotation_var,
                            own_capture_time: own.capture_time,
                            peer_capture_time: *peer_capture_time,
                            computed_at,
                        }));
                        pairs.push(BevPair {
                            peer: BevPeer {
                                peer: *peer,
                                capture_time: *peer_capture_time,
                            },
                            embedding: Arc::clone(embedding),
                            raw,
                        });
                    }
                    Err(error) => {
                        events.shared.count(|s| s.failed_decodes += 1);
                        events.fail(own.capture_time, vec![*peer], error);
                    }
                }
            }
        }
        if self.bev {
            let mut state = events.shared.lock();
            let previous = state.bev.replace(BevJob {
                own: Arc::clone(&own.embedding),
                own_capture_time: own.capture_time,
                pairs,
            });
            state.stats.bev_submitted += 1;
            state.stats.bev_superseded += u64::from(previous.is_some());
            drop(state);
            events.shared.bev_wake.notify_one();
        }
    }
}

/// The BEV thread: bevdec(sum over neighbours of bev(x_i, x_j, raw_ij) + bev(x_i, x_i, 0)).
struct BevRunner {
    bev: Model,
    bevdec: Model,
    max_batch: usize,
    max_peer_age_us: u64,
    events: Events,
}

impl BevRunner {
    fn run(&mut self) {
        let events = self.events.clone();
        let shared = Arc::clone(&events.shared);
        while let Some(mut job) = shared.wait_for(&shared.bev_wake, |state| state.bev.take()) {
            let before = job.pairs.len();
            let max_age = self.max_peer_age_us;
            let own_time = job.own_capture_time;
            job.pairs
                .retain(|p| own_time.saturating_sub(p.peer.capture_time) <= max_age);
            let stale = u64::try_from(before - job.pairs.len()).unwrap_or(u64::MAX);
            shared.count(|s| s.bev_peers_stale += stale);
            let peers: Vec<BevPeer> = job.pairs.iter().map(|p| p.peer).collect();
            match self.grid(&job) {
                Ok(logits) => {
                    shared.count(|s| s.bev_grids += 1);
                    events.emit(WorkerEvent::Bev(BevGrid {
                        own_capture_time: own_time,
                        peers,
                        logits,
                        computed_at: events.now(),
                    }));
                }
                Err(error) => {
                    shared.count(|s| s.failed_runs += 1);
                    events.fail(own_time, peers.iter().map(|p| p.peer).collect(), error);
                }
            }
        }
    }

    fn grid(&mut self, job: &BevJob) -> Result<Vec<f32>> {
        let peers: Vec<(&Embedding, &[f32; RAW_LEN])> =
            job.pairs.iter().map(|p| (&*p.embedding, &p.raw)).collect();
        aggregate_bev(
            &mut self.bev,
            &mut self.bevdec,
            &job.own,
            &peers,
            self.max_batch,
        )
    }
}

/// One grid: `bevdec(bev(own, own, 0) + sum over peers of bev(own, x_j, raw_ij))`, the `bev`
/// terms in runs of at most `max_batch` (at least 1). What the BEV thread computes for each own
/// embedding, public for benchmarks.
pub fn aggregate_bev(
    bev: &mut Model,
    bevdec: &mut Model,
    own: &Embedding,
    peers: &[(&Embedding, &[f32; RAW_LEN])],
    max_batch: usize,
) -> Result<Vec<f32>> {
    let zeros = [0.0; RAW_LEN];
    let mut triples: Vec<(&Embedding, &Embedding, &[f32; RAW_LEN])> = vec![(own, own, &zeros)];
    triples.extend(peers.iter().map(|(e, raw)| (own, *e, *raw)));
    let mut sum = vec![0.0f32; crate::contract::BEV_FEATURES];
    for chunk in triples.chunks(max_batch.max(1)) {
        for row in bev.bev(chunk)? {
            sum.iter_mut().zip(&row).for_each(|(s, v)| *s += v);
        }
    }
    bevdec
        .bevdec(&[&sum])?
        .pop()
        .ok_or_else(|| Error::Run("bevdec returned no grid".to_owned()))
}
