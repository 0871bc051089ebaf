//! `covis-infer bench`: f_pose latency and throughput against the machine's attainable rate.
//!
//! For each input dtype and batch size: warm-up runs, then `--runs` timed runs of the
//! upstream-architecture pose model (input conversion included); the median run time gives
//! ms per pair and pairs per second. FLOPs per pair come from the graph (stamped into the model
//! by `tools/onnx_flops.py`); the fastest run is shown beside the median, as a sign of how
//! much other load on the machine disturbed the figures. The attainable rate is a large MatMul
//! (`matmul_peak.onnx`) through ONNX Runtime with the same threads, measured before and after
//! the sweep; the higher of the two is used, so the efficiency is not flattered by a slow
//! moment.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use covis_inference::model::open_session;
use covis_inference::runtime::models_dir;
use covis_inference::{Dtype, Embedding, EmbeddingShape, Model, ModelKind, ModelOptions};
use ort::value::Tensor;
use serde::Serialize;

use crate::args::{Bench, Error};

/// Metadata key holding the graph's MatMul FLOPs per batch item.
pub const FLOPS_KEY: &str = "covis.matmul_flops_per_item";

const WARMUP_RUNS: usize = 2;

fn flops_of(path: &Path, value: Option<String>) -> Result<f64, Error> {
    let v = value.ok_or_else(|| {
        format!(
            "`{}` has no `{FLOPS_KEY}` metadata; stamp it with `python3 tools/onnx_flops.py --stamp {}`",
            path.display(),
            path.display()
        )
    })?;
    v.parse::<f64>()
        .map_err(|_| Error::from(format!("`{}`: bad {FLOPS_KEY} `{v}`", path.display())))
}

/// One `--json` line: a (batch, dtype) row, fields in this order.
#[derive(Serialize)]
struct BenchJson<'a> {
    batch: usize,
    dtype: &'a str,
    ms_per_pair: f64,
    best_ms_per_pair: f64,
    pairs_per_s: f64,
    gflop_per_pair: f64,
    achieved_gflop_s: f64,
    attainable_gflop_s: f64,
    efficiency: f64,
    ms_per_run: f64,
    runs: usize,
    threads: &'a str,
    spinning: &'a str,
}

/// Median and fastest of some run times.
pub struct Timing {
    /// The median run.
    pub median: Duration,
    /// The fastest run.
    pub best: Duration,
}

/// Times `runs` calls of `f` after the warm-up.
pub fn time_runs(runs: usize, mut f: impl FnMut() -> Result<(), Error>) -> Result<Timing, Error> {
    for _ in 0..WARMUP_RUNS {
        f()?;
    }
    let mut times = Vec::with_capacity(runs);
    for _ in 0..runs {
        let start = Instant::now();
        f()?;
        times.push(start.elapsed());
    }
    times.sort();
    Ok(Timing {
        median: times[times.len() / 2],
        best: times[0],
    })
}

/// GFLOP/s of the large MatMul, median of `runs`.
fn attainable(path: &Path, options: &ModelOptions, runs: usize) -> Result<f64, Error> {
    let (mut session, _) = open_session(path, options)?;
    let flops = flops_of(
        path,
        session.metadata().ok().and_then(|m| m.custom(FLOPS_KEY)),
    )?;
    let n = match session
        .inputs()
        .first()
        .and_then(|i| i.dtype().tensor_shape())
        .map(|s| s.to_vec())
    {
        Some(dims) if dims.len() == 2 && dims[0] > 0 => dims[0] as usize,
        _ => return Err(format!("`{}` is not an NxN MatMul model", path.display()).into()),
    };
    let a: Vec<f32> = (0..n * n)
        .map(|i| ((i * 7919) % 1000) as f32 / 1000.0 - 0.5)
        .collect();
    let t = time_runs(runs, || {
        let input = Tensor::from_array(([n, n], a.clone())).map_err(|e| e.to_string())?;
        session
            .run(ort::inputs![input])
            .map_err(|e| e.to_string())?;
        Ok(())
    })?;
    Ok(flops / t.median.as_secs_f64() / 1e9)
}

/// `count` deterministic embeddings of `shape` (values f16-exact, in [-1, 1)).
pub fn embeddings(shape: EmbeddingShape, count: usize, seed: u64) -> Result<Vec<Embedding>, Error> {
    let mut state = seed;
    let mut next = move || {
        // xorshift64*: deterministic inputs; values in [-1, 1), exactly representable in f16.
        state ^= state >> 12;
        state ^= state << 25;
        state ^= state >> 27;
        let u = (state.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 40) as f32 / (1u64 << 24) as f32;
        half::f16::from_f32(2.0 * u - 1.0).to_f32()
    };
    (0..count)
        .map(|_| {
            Embedding::from_values(shape, (0..shape.len()).map(|_| next()).collect())
                .map_err(Error::from)
        })
        .collect()
}

struct Row {
    batch: usize,
    dtype: Dtype,
    ms_per_run: f64,
    best_ms_per_run: f64,
    gflop_per_pair: f64,
}

pub fn run(a: &Bench) -> Result<(), Error> {
    let dir = models_dir();
    let path =
        |given: &Option<PathBuf>, default: &str| given.clone().unwrap_or_else(|| dir.join(default));
    let models = [
        (Dtype::F32, path(&a.model_f32, "pose_upstream_f32.onnx")),
        (Dtype::F16, path(&a.model_f16, "pose_upstream_f16.onnx")),
    ];
    let peak = path(&a.peak, "matmul_peak.onnx");
    let (batches, runs) = (&a.batches, a.runs);
    let options = a.common.options(a.spin);
    let shape = EmbeddingShape::DEPLOYED;
    let max_batch = batches.iter().copied().max().unwrap_or(1);
    let (own, peers) = (embeddings(shape, 1, 1)?, embeddings(shape, max_batch, 2)?);

    let peak_before = attainable(&peak, &options, runs)?;
    let mut rows = Vec::new();
    for (dtype, model_path) in &models {
        let mut model = Model::load(ModelKind::Pose, model_path, shape, &options)?;
        if model.contract().inputs[0].dtype != *dtype {
            return Err(format!(
                "`{}` takes {} inputs, expected {dtype}",
                model_path.display(),
                model.contract().inputs[0].dtype
            )
            .into());
        }
        let gflop_per_pair = flops_of(model_path, model.metadata(FLOPS_KEY))? / 1e9;
        for &batch in batches {
            let pairs: Vec<(&Embedding, &Embedding)> =
                peers[..batch].iter().map(|p| (&own[0], p)).collect();
            let t = time_runs(runs, || model.pose(&pairs).map(drop).map_err(Error::from))?;
            rows.push(Row {
                batch,
                dtype: *dtype,
                ms_per_run: t.median.as_secs_f64() * 1e3,
                best_ms_per_run: t.best.as_secs_f64() * 1e3,
                gflop_per_pair,
            });
        }
    }
    let peak_after = attainable(&peak, &options, runs)?;
    let attainable_gflop_s = peak_before.max(peak_after);
    let threads = if options.intra_threads == 0 {
        "default".to_owned()
    } else {
        options.intra_threads.to_string()
    };
    let spin = if options.spinning { "on" } else { "off" };

    if !a.json {
        covis_cli::line(format_args!(
            "attainable: {attainable_gflop_s:.1} GFLOP/s ({} MatMul; {peak_before:.1} before, {peak_after:.1} after the sweep); intra-op threads: {threads}, spinning {spin}; median of {runs} runs",
            peak.display()
        ))?;
        covis_cli::line(format_args!(
            "{:>5} {:>5} {:>9} {:>13} {:>9} {:>11} {:>14} {:>10}",
            "batch",
            "dtype",
            "ms/pair",
            "(best ms/pair)",
            "pairs/s",
            "GFLOP/pair",
            "achieved GF/s",
            "efficiency"
        ))?;
    }
    for r in &rows {
        let ms_per_pair = r.ms_per_run / r.batch as f64;
        let best_ms_per_pair = r.best_ms_per_run / r.batch as f64;
        let pairs_per_s = 1e3 / ms_per_pair;
        let achieved = r.gflop_per_pair * pairs_per_s;
        let efficiency = achieved / attainable_gflop_s;
        if a.json {
            let json = BenchJson {
                batch: r.batch,
                dtype: r.dtype.name(),
                ms_per_pair,
                best_ms_per_pair,
                pairs_per_s,
                gflop_per_pair: r.gflop_per_pair,
                achieved_gflop_s: achieved,
                attainable_gflop_s,
                efficiency,
                ms_per_run: r.ms_per_run,
                runs,
                threads: &threads,
                spinning: spin,
            };
            covis_cli::line(format_args!("{}", serde_json::to_string(&json)?))?;
        } else {
            covis_cli::line(format_args!(
                "{:>5} {:>5} {ms_per_pair:>9.2} {best_ms_per_pair:>13.2} {pairs_per_s:>10.1} {:>11.3} {achieved:>14.1} {efficiency:>10.2}",
                r.batch, r.dtype, r.gflop_per_pair
            ))?;
        }
    }
    Ok(())
}
