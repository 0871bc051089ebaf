//! `covis-infer bev-bench`: what the BEV costs per own frame, and whether it delays poses.
//!
//! 1. Aggregation: for each peer count, the median time of one grid
//!    ([`aggregate_bev`]: the self term and one `bev` term per peer, in batches of
//!    `--max-batch`, summed, then `bevdec`), the work the worker's BEV thread does per own
//!    embedding. Default models: `bev_upstream.onnx` (upstream's sizes) and
//!    `bevdec_tiny.onnx` (a 384 -> 3600 Linear: upstream's decoder is not known here).
//! 2. Pose delay: a [`Worker`] with `--pose` and `--delay-peers` peers, fed one own embedding
//!    per camera period (`--camera-hz`) for `--seconds`, first without BEV, then with it. The
//!    delay of a frame is the time from its `submit_own` to the arrival of its last pose
//!    event; with BEV on, also how long after that last pose its grid arrived (or that it was
//!    superseded). BEV runs on its own thread, so what it can add to a pose's delay is CPU
//!    contention only; this measures how much.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::mpsc::Receiver;
use std::time::{Duration, Instant};

use covis_inference::runtime::models_dir;
use covis_inference::{
    aggregate_bev, BevModels, Embedding, EmbeddingShape, Model, ModelKind, ModelOptions, Worker,
    WorkerConfig, WorkerEvent, RAW_LEN,
};
use serde::Serialize;

use crate::args::{BevBench, Error};
use crate::bench::{embeddings, time_runs};

/// One `--json` line of the aggregation sweep.
#[derive(Serialize)]
struct AggregationJson {
    peers: usize,
    ms_per_frame: f64,
    best_ms_per_frame: f64,
    runs: usize,
}

/// One `--json` line of the pose-delay measurement.
#[derive(Serialize)]
struct DelayJson<'a> {
    bev: &'a str,
    peers: usize,
    frames: usize,
    pose_delay_p50_ms: f64,
    pose_delay_p99_ms: f64,
    pose_delay_max_ms: f64,
    grids: usize,
    grid_after_pose_p50_ms: Option<f64>,
    grid_after_pose_max_ms: Option<f64>,
}

/// The q-quantile of sorted `v`, milliseconds.
fn quantile_ms(v: &[Duration], q: f64) -> f64 {
    let i = ((v.len().saturating_sub(1)) as f64 * q).round() as usize;
    v.get(i).map_or(f64::NAN, |d| d.as_secs_f64() * 1e3)
}

pub fn run(a: &BevBench) -> Result<(), Error> {
    let dir = models_dir();
    let path =
        |given: &Option<PathBuf>, default: &str| given.clone().unwrap_or_else(|| dir.join(default));
    let seconds = Duration::try_from_secs_f64(a.seconds).map_err(|_| {
        Error(covis_cli::Error::Usage(format!(
            "--seconds {}: want seconds, 0 or more",
            a.seconds
        )))
    })?;
    let bench = Bench {
        bev: path(&a.bev, "bev_upstream.onnx"),
        bevdec: path(&a.bevdec, "bevdec_tiny.onnx"),
        pose: path(&a.pose, "oracle_f16.onnx"),
        options: a.common.options(false),
        max_batch: a.max_batch,
        json: a.json,
    };
    bench.aggregation(a.runs, &a.peers)?;
    bench.pose_delays(a.delay_peers, a.camera_hz, seconds)
}

/// What both parts use.
struct Bench {
    bev: PathBuf,
    bevdec: PathBuf,
    pose: PathBuf,
    options: ModelOptions,
    max_batch: usize,
    json: bool,
}

impl Bench {
    /// Part 1: the median time of one grid for each peer count.
    fn aggregation(&self, runs: usize, peer_counts: &[usize]) -> Result<(), Error> {
        let shape = EmbeddingShape::DEPLOYED;
        let mut bev = Model::load(ModelKind::Bev, &self.bev, shape, &self.options)?;
        let mut bevdec = Model::load(ModelKind::BevDec, &self.bevdec, shape, &self.options)?;
        let inputs = embeddings(
            shape,
            1 + peer_counts.iter().max().copied().unwrap_or(0),
            17,
        )?;
        let raw = [0.25f32; RAW_LEN];
        if !self.json {
            covis_cli::line(format_args!(
                "aggregation: {} + {}, batches of {}, threads {}",
                self.bev.display(),
                self.bevdec.display(),
                self.max_batch,
                self.options.intra_threads
            ))?;
            covis_cli::line(format_args!(
                "| peers | ms / own frame | best ms | ms per term |"
            ))?;
            covis_cli::line(format_args!("|---|---|---|---|"))?;
        }
        for &n in peer_counts {
            let peers: Vec<(&Embedding, &[f32; RAW_LEN])> =
                inputs[1..=n].iter().map(|e| (e, &raw)).collect();
            let t = time_runs(runs, || {
                aggregate_bev(&mut bev, &mut bevdec, &inputs[0], &peers, self.max_batch)?;
                Ok(())
            })?;
            let (median, best) = (t.median.as_secs_f64() * 1e3, t.best.as_secs_f64() * 1e3);
            if self.json {
                let line = AggregationJson {
                    peers: n,
                    ms_per_frame: median,
                    best_ms_per_frame: best,
                    runs,
                };
                covis_cli::line(format_args!("{}", serde_json::to_string(&line)?))?;
            } else {
                covis_cli::line(format_args!(
                    "| {n} | {median:.2} | {best:.2} | {:.2} |",
                    median / (n + 1) as f64
                ))?;
            }
        }
        Ok(())
    }

    /// Part 2: pose delays without BEV, then with it.
    fn pose_delays(&self, peers: usize, camera_hz: f64, duration: Duration) -> Result<(), Error> {
        if !self.json {
            covis_cli::line("")?;
            covis_cli::line(format_args!(
                "pose delay: {} with {peers} peers, {camera_hz} Hz for {} s",
                self.pose.display(),
                duration.as_secs_f64()
            ))?;
            covis_cli::line(format_args!("| BEV | frames | pose delay p50 ms | p99 ms | max ms | grids | grid after last pose p50 ms | max ms |"))?;
            covis_cli::line(format_args!("|---|---|---|---|---|---|---|---|"))?;
        }
        for with_bev in [false, true] {
            let mut config = WorkerConfig::new(&self.pose);
            config.options = self.options.clone();
            config.max_batch = self.max_batch;
            config.bev = with_bev.then(|| BevModels::new(&self.bev, &self.bevdec));
            let d = delays(config, peers, camera_hz, duration)?;
            let grids = (!d.grid_after_pose.is_empty()).then_some(&d.grid_after_pose);
            let line = DelayJson {
                bev: if with_bev { "on" } else { "off" },
                peers,
                frames: d.pose.len(),
                pose_delay_p50_ms: quantile_ms(&d.pose, 0.5),
                pose_delay_p99_ms: quantile_ms(&d.pose, 0.99),
                pose_delay_max_ms: quantile_ms(&d.pose, 1.0),
                grids: d.grid_after_pose.len(),
                grid_after_pose_p50_ms: grids.map(|g| quantile_ms(g, 0.5)),
                grid_after_pose_max_ms: grids.map(|g| quantile_ms(g, 1.0)),
            };
            if self.json {
                covis_cli::line(format_args!("{}", serde_json::to_string(&line)?))?;
            } else {
                let opt = |v: Option<f64>| v.map_or("-".to_owned(), |v| format!("{v:.2}"));
                covis_cli::line(format_args!(
                    "| {} | {} | {:.2} | {:.2} | {:.2} | {} | {} | {} |",
                    line.bev,
                    line.frames,
                    line.pose_delay_p50_ms,
                    line.pose_delay_p99_ms,
                    line.pose_delay_max_ms,
                    line.grids,
                    opt(line.grid_after_pose_p50_ms),
                    opt(line.grid_after_pose_max_ms)
                ))?;
            }
        }
        Ok(())
    }
}

/// Sorted delays of one measurement.
struct Delays {
    /// Per own frame whose poses all came: submit to its last pose.
    pose: Vec<Duration>,
    /// Per grid: its frame's last pose to the grid.
    grid_after_pose: Vec<Duration>,
}

/// Feeds a worker one own embedding per camera period and `peers` peers, and times the events.
fn delays(
    config: WorkerConfig,
    peers: usize,
    camera_hz: f64,
    duration: Duration,
) -> Result<Delays, Error> {
    let inputs = embeddings(config.shape, peers + 1, 29)?;
    let (worker, events) = Worker::spawn(config)?;
    let start = Instant::now();
    let collector = std::thread::spawn(move || collect(&events, peers));
    let period = Duration::from_secs_f64(1.0 / camera_hz);
    let mut submitted = HashMap::new();
    let mut frame = 0u64;
    while start.elapsed() < duration {
        let due = start + period.mul_f64(frame as f64);
        std::thread::sleep(due.saturating_duration_since(Instant::now()));
        let capture = u64::try_from(due.duration_since(start).as_micros()).unwrap_or(u64::MAX);
        for (id, e) in inputs[1..].iter().enumerate() {
            worker.submit_peer(id as u64, e.clone(), capture)?;
        }
        worker.submit_own(inputs[0].clone(), capture)?;
        submitted.insert(capture, Instant::now());
        frame += 1;
    }
    // Let the last frames finish, then stop the worker (which closes the channel).
    std::thread::sleep(Duration::from_secs(2));
    drop(worker);
    let (last_pose, grids) = collector
        .join()
        .map_err(|_| "the event collector panicked".to_owned())?;
    let mut pose: Vec<Duration> = last_pose
        .iter()
        .filter_map(|(capture, at)| Some(at.saturating_duration_since(*submitted.get(capture)?)))
        .collect();
    let mut grid_after_pose: Vec<Duration> = grids
        .iter()
        .filter_map(|(capture, at)| Some(at.saturating_duration_since(*last_pose.get(capture)?)))
        .collect();
    pose.sort();
    grid_after_pose.sort();
    Ok(Delays {
        pose,
        grid_after_pose,
    })
}

/// Per own capture time: when its `peers`-th pose arrived, and when its grid arrived.
type Arrivals = (HashMap<u64, Instant>, HashMap<u64, Instant>);

fn collect(events: &Receiver<WorkerEvent>, peers: usize) -> Arrivals {
    let mut counts: HashMap<u64, usize> = HashMap::new();
    let (mut last_pose, mut grids) = (HashMap::new(), HashMap::new());
    for event in events {
        let now = Instant::now();
        match event {
            WorkerEvent::Pose(p) => {
                let n = counts.entry(p.own_capture_time).or_default();
                *n += 1;
                if *n == peers {
                    last_pose.insert(p.own_capture_time, now);
                }
            }
            WorkerEvent::Bev(g) => {
                grids.insert(g.own_capture_time, now);
            }
            WorkerEvent::Failure(_) => {}
        }
    }
    (last_pose, grids)
}
