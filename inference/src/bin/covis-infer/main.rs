//! `covis-infer`: check a model's contract, run f_pose on two embedding files, benchmark.
//!
//! ```text
//! covis-infer check [--kind pose|bev|bevdec|enc] [--rows S] [--features F] MODEL
//! covis-infer pose --model M [--dtype f16|f32] [--rows S] [--features F] [--json] SELF.bin PEER.bin
//! covis-infer bench [--model-f32 M] [--model-f16 M] [--peak M] [--batches 1,4,8] [--runs N] [--spin] [--json]
//! covis-infer bev-bench [--bev M] [--bevdec M] [--pose M] [--peers 1,2,4,8,12,16] [--max-batch N] [--runs N]
//!     [--delay-peers N] [--camera-hz HZ] [--seconds S] [--json]
//! ```
//! Every subcommand takes `--runtime LIB` (default: `ORT_DYLIB_PATH`, else the project cache),
//! `--threads N` (intra-op threads; 0 = ONNX Runtime's choice) and the execution provider:
//! `--provider cpu|cuda|tensorrt`, `--device N`, `--fp16` and `--engine-cache DIR` (TensorRT),
//! `--fallback-cpu` (run on the CPU, saying why, when the provider cannot).

mod args;
mod bench;
mod bev_bench;

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use covis_inference::{
    decode, Dtype, Embedding, EmbeddingShape, ExecutionProvider, Model, ModelKind, ModelOptions,
    ProviderOptions,
};

use args::Args;
use serde::Serialize;

const USAGE: &str = "usage:
  covis-infer check [--kind pose|bev|bevdec|enc] [--rows S] [--features F] MODEL
  covis-infer pose --model M [--dtype f16|f32] [--rows S] [--features F] [--json] SELF.bin PEER.bin
  covis-infer bench [--model-f32 M] [--model-f16 M] [--peak M] [--batches 1,4,8] [--runs N] [--spin] [--json]
    (--spin: idle intra-op threads spin; lower latency on an otherwise idle machine)
  covis-infer bev-bench [--bev M] [--bevdec M] [--pose M] [--peers 1,2,4,8,12,16] [--max-batch N] [--runs N]
      [--delay-peers N] [--camera-hz HZ] [--seconds S] [--json]
    (BEV aggregation time per own frame by peer count; pose delay with BEV off and on)
common options: --runtime LIB (libonnxruntime.so), --threads N (intra-op threads, 0 = default),
  --provider cpu|cuda|tensorrt, --device N, --fp16, --engine-cache DIR (tensorrt), --fallback-cpu";

fn main() -> ExitCode {
    let mut argv = std::env::args().skip(1);
    let command = argv.next().unwrap_or_default();
    let result = match command.as_str() {
        "check" => Args::parse(argv, &["kind", "rows", "features"], &[]).and_then(|a| check(&a)),
        "pose" => Args::parse(argv, &["model", "dtype", "rows", "features"], &["json"])
            .and_then(|a| pose(&a)),
        "bench" => Args::parse(
            argv,
            &["model-f32", "model-f16", "peak", "batches", "runs"],
            &["json", "spin"],
        )
        .and_then(|a| bench::run(&a)),
        "bev-bench" => Args::parse(
            argv,
            &[
                "bev",
                "bevdec",
                "pose",
                "peers",
                "max-batch",
                "runs",
                "delay-peers",
                "camera-hz",
                "seconds",
            ],
            &["json"],
        )
        .and_then(|a| bev_bench::run(&a)),
        "-h" | "--help" | "help" => {
            println!("{USAGE}");
            return ExitCode::SUCCESS;
        }
        other => Err(args::usage(format!("unknown command `{other}`"))),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("covis-infer: {}", e.message);
            if e.usage {
                eprintln!("{USAGE}");
            }
            ExitCode::from(if e.usage { 2 } else { 1 })
        }
    }
}

fn options(a: &Args) -> Result<ModelOptions, args::Error> {
    let provider = match a.opt("provider") {
        None => ExecutionProvider::Cpu,
        Some(name) => ExecutionProvider::parse(name).ok_or_else(|| {
            args::usage(format!("--provider {name}: expected cpu, cuda or tensorrt"))
        })?,
    };
    Ok(ModelOptions {
        runtime: a.opt("runtime").map(PathBuf::from),
        intra_threads: a.parse_or("threads", 0)?,
        spinning: a.switch("spin"),
        provider: ProviderOptions {
            provider,
            device_id: a.parse_or("device", 0)?,
            fp16: a.switch("fp16"),
            engine_cache: a.opt("engine-cache").map(PathBuf::from),
            fallback_to_cpu: a.switch("fallback-cpu"),
        },
    })
}

fn shape(a: &Args) -> Result<EmbeddingShape, args::Error> {
    Ok(EmbeddingShape {
        rows: a.parse_or("rows", EmbeddingShape::DEPLOYED.rows)?,
        features: a.parse_or("features", EmbeddingShape::DEPLOYED.features)?,
    })
}

fn check(a: &Args) -> Result<(), args::Error> {
    let [model] = a.positional::<1>()?;
    let kinds = match a.opt("kind") {
        None => vec![
            ModelKind::Pose,
            ModelKind::Bev,
            ModelKind::BevDec,
            ModelKind::Enc,
        ],
        Some(k) => vec![[
            ModelKind::Pose,
            ModelKind::Bev,
            ModelKind::BevDec,
            ModelKind::Enc,
        ]
        .into_iter()
        .find(|kind| kind.name() == k)
        .ok_or_else(|| args::usage(format!("unknown model kind `{k}`")))?],
    };
    let (options, shape) = (options(a)?, shape(a)?);
    let mut problems = Vec::new();
    for kind in kinds {
        match Model::load(kind, Path::new(model), shape, &options) {
            Ok(m) => {
                println!("{model}: {}", m.contract());
                println!("runs on: {}", m.placement());
                if let Some(flops) = m.metadata(bench::FLOPS_KEY) {
                    println!(
                        "matmul FLOPs per item (from the graph, {}): {flops}",
                        bench::FLOPS_KEY
                    );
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
    Err(args::Error::from(problems.join("\n")))
}

fn read_embedding(
    path: &str,
    shape: EmbeddingShape,
    dtype: Dtype,
) -> Result<Embedding, args::Error> {
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read `{path}`: {e}"))?;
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

fn pose(a: &Args) -> Result<(), args::Error> {
    let [own, peer] = a.positional::<2>()?;
    let model = a
        .opt("model")
        .ok_or_else(|| args::usage("pose needs --model".to_owned()))?;
    let dtype: Dtype = a.parse_or("dtype", Dtype::F16)?;
    let shape = shape(a)?;
    let (x_i, x_j) = (
        read_embedding(own, shape, dtype)?,
        read_embedding(peer, shape, dtype)?,
    );
    let mut m = Model::load(ModelKind::Pose, Path::new(model), shape, &options(a)?)?;
    let raw = m.pose(&[(&x_i, &x_j)])?.remove(0);
    let p = decode(&raw)?;
    if a.switch("json") {
        // As f64, so that the numbers are the f32 values exactly (not their shortest f32 text).
        let floats = |v: &[f32]| v.iter().map(|&x| f64::from(x)).collect();
        let json = PoseJson {
            raw: floats(&raw),
            position: floats(&p.position),
            position_var: floats(&p.position_var),
            rotation_xyzw: floats(&p.rotation),
            rotation_var: f64::from(p.rotation_var),
        };
        println!("{}", serde_json::to_string(&json)?);
    } else {
        let row = |v: &[f32]| {
            v.iter()
                .map(|x| format!("{x:.6}"))
                .collect::<Vec<_>>()
                .join(" ")
        };
        println!("raw:                 {}", row(&raw));
        println!("position (m):        {}", row(&p.position));
        println!("position_var (m^2):  {}", row(&p.position_var));
        println!("rotation (xyzw):     {}", row(&p.rotation));
        println!("rotation_var:        {:.6}", p.rotation_var);
    }
    Ok(())
}
