//! `covis-infer`: check a model's contract, run f_pose on two embedding files, benchmark.
//!
//! ```text
//! covis-infer check [--kind pose|bev|bevdec|enc] [--rows S] [--features F] MODEL
//! covis-infer pose --model M [--dtype f16|f32] [--rows S] [--features F] [--json] SELF.bin PEER.bin
//! covis-infer bench [--model-f32 M] [--model-f16 M] [--peak M] [--batches 1,4,8] [--runs N] [--spin] [--json]
//! covis-infer bev-bench [--bev M] [--bevdec M] [--pose M] [--peers 1,2,4,8,12,16] [--max-batch N] [--runs N]
//!     [--delay-peers N] [--camera-hz HZ] [--seconds S] [--json]
//! covis-infer quantisation-error --model M [--dtype f16|f32] [--pairs N] [--synthetic N [--seed S]]
//!     [--json] [EMBEDDINGS.bin...]
//! ```
//! Every subcommand takes `--runtime LIB` (default: `ORT_DYLIB_PATH`, else the project cache),
//! `--threads N` (intra-op threads; 0 = ONNX Runtime's choice) and the execution provider:
//! `--provider cpu|cuda|tensorrt`, `--device N`, `--fp16` and `--engine-cache DIR` (TensorRT),
//! `--fallback-cpu` (run on the CPU, saying why, when the provider cannot).

mod args;
mod bench;
mod bev_bench;
mod quant;

use std::path::Path;
use std::process::ExitCode;

use covis_inference::{decode, Dtype, Embedding, EmbeddingShape, Model, ModelKind};

use args::{Check, Cli, Command, Error, Pose, KINDS};
use serde::Serialize;

fn main() -> ExitCode {
    covis_cli::run(|cli: Cli| {
        match cli.command {
            Command::Check(a) => check(&a),
            Command::Pose(a) => pose(&a),
            Command::Bench(a) => bench::run(&a),
            Command::BevBench(a) => bev_bench::run(&a),
            Command::QuantisationError(a) => quant::run(&a),
            Command::Meta(meta) => meta.print::<Cli>().map_err(Error),
        }
        .map_err(|e| e.0)
    })
}

fn check(a: &Check) -> Result<(), Error> {
    let model = a.model.display();
    let kinds = match a.kind {
        None => KINDS.to_vec(),
        Some(k) => vec![k],
    };
    let (options, shape) = (a.common.options(false), a.shape.shape());
    let mut problems = Vec::new();
    for kind in kinds {
        match Model::load(kind, &a.model, shape, &options) {
            Ok(m) => {
                covis_cli::line(format_args!("{model}: {}", m.contract()))?;
                covis_cli::line(format_args!("runs on: {}", m.placement()))?;
                if let Some(flops) = m.metadata(bench::FLOPS_KEY) {
                    covis_cli::line(format_args!(
                        "matmul FLOPs per item (from the graph, {}): {flops}",
                        bench::FLOPS_KEY
                    ))?;
                }
                return Ok(());
            }
            Err(
                e @ (covis_inference::Error::RuntimeLoad { .. }
                | covis_inference::Error::ModelLoad { .. }
                | covis_inference::Error::Provider { .. }),
            ) => return Err(e.into()),
            Err(e) => problems.push(e.to_string()),
        }
    }
    Err(Error::from(problems.join("\n")))
}

fn read_embedding(path: &Path, shape: EmbeddingShape, dtype: Dtype) -> Result<Embedding, Error> {
    let path = path.display();
    let bytes =
        std::fs::read(path.to_string()).map_err(|e| format!("cannot read `{path}`: {e}"))?;
    Embedding::from_le_bytes(shape, dtype, &bytes).map_err(|e| format!("`{path}`: {e}").into())
}

/// `covis-infer pose --json`: one object, fields in this order (non-finite values `null`).
#[derive(Serialize)]
struct PoseJson {
    raw: Vec<f64>,
    position: Vec<f64>,
    position_var: Vec<f64>,
    rotation_xyzw: Vec<f64>,
    rotation_var: f64,
}

fn pose(a: &Pose) -> Result<(), Error> {
    let (dtype, shape) = (a.dtype, a.shape.shape());
    let (x_i, x_j) = (
        read_embedding(&a.own, shape, dtype)?,
        read_embedding(&a.peer, shape, dtype)?,
    );
    let mut m = Model::load(ModelKind::Pose, &a.model, shape, &a.common.options(false))?;
    let raw = m.pose(&[(&x_i, &x_j)])?.remove(0);
    let p = decode(&raw)?;
    if a.json {
        // As f64, so that the numbers are the f32 values exactly (not their shortest f32 text).
        let floats = |v: &[f32]| v.iter().map(|&x| f64::from(x)).collect();
        let json = PoseJson {
            raw: floats(&raw),
            position: floats(&p.position),
            position_var: floats(&p.position_var),
            rotation_xyzw: floats(&p.rotation),
            rotation_var: f64::from(p.rotation_var),
        };
        covis_cli::line(format_args!("{}", serde_json::to_string(&json)?))?;
    } else {
        let row = |v: &[f32]| {
            v.iter()
                .map(|x| format!("{x:.6}"))
                .collect::<Vec<_>>()
                .join(" ")
        };
        covis_cli::line(format_args!("raw:                 {}", row(&raw)))?;
        covis_cli::line(format_args!("position (m):        {}", row(&p.position)))?;
        covis_cli::line(format_args!(
            "position_var (m^2):  {}",
            row(&p.position_var)
        ))?;
        covis_cli::line(format_args!("rotation (xyzw):     {}", row(&p.rotation)))?;
        covis_cli::line(format_args!("rotation_var:        {:.6}", p.rotation_var))?;
    }
    Ok(())
}
