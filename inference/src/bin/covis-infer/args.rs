//! covis-infer's command line (clap) and its error type.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};
use covis_inference::{
    Dtype, EmbeddingShape, ExecutionProvider, ModelKind, ModelOptions, ProviderOptions,
};

/// Check a model's contract, run f_pose on two embedding files, benchmark.
#[derive(Debug, Parser)]
#[command(name = "covis-infer", version, arg_required_else_help = true)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// covis-infer's subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Check a model's inputs and outputs against the contract; say where it runs
    Check(Check),
    /// Run f_pose on two embedding files (wire layout) and decode the pose
    Pose(Pose),
    /// Time f_pose by batch and dtype against the machine's attainable MatMul rate
    Bench(Bench),
    /// BEV aggregation time per own frame by peer count; pose delay with BEV off and on
    BevBench(BevBench),
    /// Pose error of u8 embeddings (wire_dtype = "u8") against the recorded ones
    QuantisationError(crate::quant::QuantisationError),
    /// `completions SHELL` and `man`.
    #[command(flatten)]
    Meta(covis_cli::Meta),
}

/// The runtime and execution provider every subcommand takes.
#[derive(Debug, Args)]
pub struct Common {
    /// libonnxruntime.so [default: $ORT_DYLIB_PATH, else the project cache]
    #[arg(long, value_name = "LIB")]
    pub runtime: Option<PathBuf>,
    /// Intra-op threads (0: ONNX Runtime's choice)
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub threads: usize,
    /// Execution provider: cpu, cuda or tensorrt
    #[arg(long, value_name = "NAME", default_value = "cpu", value_parser = parse_provider)]
    pub provider: ExecutionProvider,
    /// The provider's device
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub device: u32,
    /// Let TensorRT build fp16 engines
    #[arg(long)]
    pub fp16: bool,
    /// Where TensorRT keeps its engines
    #[arg(long, value_name = "DIR")]
    pub engine_cache: Option<PathBuf>,
    /// Run on the CPU, saying why, when the provider cannot
    #[arg(long)]
    pub fallback_cpu: bool,
}

impl Common {
    /// The model options, idle intra-op threads spinning if `spinning`.
    pub fn options(&self, spinning: bool) -> ModelOptions {
        ModelOptions {
            runtime: self.runtime.clone(),
            intra_threads: self.threads,
            spinning,
            provider: ProviderOptions {
                provider: self.provider,
                device_id: self.device,
                fp16: self.fp16,
                engine_cache: self.engine_cache.clone(),
                fallback_to_cpu: self.fallback_cpu,
            },
        }
    }
}

/// An embedding's shape.
#[derive(Debug, Args)]
pub struct Shape {
    /// Rows (tokens) of an embedding
    #[arg(long, value_name = "S", default_value_t = EmbeddingShape::DEPLOYED.rows)]
    pub rows: usize,
    /// Features per row
    #[arg(long, value_name = "F", default_value_t = EmbeddingShape::DEPLOYED.features)]
    pub features: usize,
}

impl Shape {
    /// As the library's type.
    pub fn shape(&self) -> EmbeddingShape {
        EmbeddingShape {
            rows: self.rows,
            features: self.features,
        }
    }
}

/// `covis-infer check`.
#[derive(Debug, Args)]
pub struct Check {
    /// The model's kind [default: whichever fits]
    #[arg(long, value_name = "KIND", value_parser = parse_kind)]
    pub kind: Option<ModelKind>,
    /// The shape of the embeddings.
    #[command(flatten)]
    pub shape: Shape,
    /// The runtime.
    #[command(flatten)]
    pub common: Common,
    /// The ONNX model
    pub model: PathBuf,
}

/// `covis-infer pose`.
#[derive(Debug, Args)]
pub struct Pose {
    /// The pose model
    #[arg(long, value_name = "M")]
    pub model: PathBuf,
    /// The embeddings' element type: f16 or f32
    #[arg(long, value_name = "DTYPE", default_value = "f16")]
    pub dtype: Dtype,
    /// Print one JSON object
    #[arg(long)]
    pub json: bool,
    /// The shape of the embeddings.
    #[command(flatten)]
    pub shape: Shape,
    /// The runtime.
    #[command(flatten)]
    pub common: Common,
    /// This robot's embedding file
    #[arg(value_name = "SELF.bin")]
    pub own: PathBuf,
    /// The peer's embedding file
    #[arg(value_name = "PEER.bin")]
    pub peer: PathBuf,
}

/// `covis-infer bench`.
#[derive(Debug, Args)]
pub struct Bench {
    /// The f32 pose model [default: the cache's pose_upstream_f32.onnx]
    #[arg(long, value_name = "M")]
    pub model_f32: Option<PathBuf>,
    /// The f16 pose model [default: the cache's pose_upstream_f16.onnx]
    #[arg(long, value_name = "M")]
    pub model_f16: Option<PathBuf>,
    /// The MatMul model that measures the attainable rate [default: the cache's matmul_peak.onnx]
    #[arg(long, value_name = "M")]
    pub peak: Option<PathBuf>,
    /// Batch sizes, comma-separated positive integers
    #[arg(long, value_name = "LIST", value_delimiter = ',', default_values_t = [1, 4, 8], value_parser = parse_positive)]
    pub batches: Vec<usize>,
    /// Timed runs per figure (the median is reported)
    #[arg(long, value_name = "N", default_value_t = 10, value_parser = parse_positive)]
    pub runs: usize,
    /// Idle intra-op threads spin (lower latency on an otherwise idle machine)
    #[arg(long)]
    pub spin: bool,
    /// One JSON object a line
    #[arg(long)]
    pub json: bool,
    /// The runtime.
    #[command(flatten)]
    pub common: Common,
}

/// `covis-infer bev-bench`.
#[derive(Debug, Args)]
pub struct BevBench {
    /// The BEV model [default: the cache's bev_upstream.onnx]
    #[arg(long, value_name = "M")]
    pub bev: Option<PathBuf>,
    /// The BEV decoder [default: the cache's bevdec_tiny.onnx]
    #[arg(long, value_name = "M")]
    pub bevdec: Option<PathBuf>,
    /// The pose model [default: the cache's oracle_f16.onnx]
    #[arg(long, value_name = "M")]
    pub pose: Option<PathBuf>,
    /// Peer counts, comma-separated positive integers
    #[arg(long, value_name = "LIST", value_delimiter = ',', default_values_t = [1, 2, 4, 8, 12, 16], value_parser = parse_positive)]
    pub peers: Vec<usize>,
    /// Largest batch of one run
    #[arg(long, value_name = "N", default_value_t = 16)]
    pub max_batch: usize,
    /// Timed runs per figure
    #[arg(long, value_name = "N", default_value_t = 10)]
    pub runs: usize,
    /// Peers of the pose-delay part
    #[arg(long, value_name = "N", default_value_t = 16)]
    pub delay_peers: usize,
    /// Camera rate of the pose-delay part, Hz
    #[arg(long, value_name = "HZ", default_value_t = 15.0, value_parser = covis_cli::hertz)]
    pub camera_hz: f64,
    /// Length of the pose-delay part, seconds
    #[arg(long, value_name = "S", default_value_t = 10.0, value_parser = covis_cli::seconds)]
    pub seconds: f64,
    /// One JSON object a line
    #[arg(long)]
    pub json: bool,
    /// The runtime.
    #[command(flatten)]
    pub common: Common,
}

fn parse_provider(text: &str) -> Result<ExecutionProvider, String> {
    ExecutionProvider::parse(text).ok_or_else(|| "expected cpu, cuda or tensorrt".into())
}

/// Every model kind, in the order `check` tries them.
pub const KINDS: [ModelKind; 4] = [
    ModelKind::Pose,
    ModelKind::Bev,
    ModelKind::BevDec,
    ModelKind::Enc,
];

fn parse_kind(text: &str) -> Result<ModelKind, String> {
    KINDS
        .into_iter()
        .find(|kind| kind.name() == text)
        .ok_or_else(|| "expected pose, bev, bevdec or enc".into())
}

fn parse_positive(text: &str) -> Result<usize, String> {
    text.trim()
        .parse()
        .ok()
        .filter(|&n| n > 0)
        .ok_or_else(|| "expected a positive integer".into())
}

/// A command's failure: [`covis_cli::Error`], with the conversions this program needs.
#[derive(Debug)]
pub struct Error(pub covis_cli::Error);

impl Error {
    /// A usage error (exit status 2).
    pub fn usage(message: &str) -> Error {
        Error(covis_cli::Error::Usage(message.into()))
    }
}

impl From<String> for Error {
    fn from(message: String) -> Error {
        Error(covis_cli::Error::Failed(message))
    }
}

impl From<covis_cli::Error> for Error {
    fn from(e: covis_cli::Error) -> Error {
        Error(e)
    }
}

impl From<serde_json::Error> for Error {
    fn from(e: serde_json::Error) -> Error {
        Error::from(format!("cannot write JSON: {e}"))
    }
}

impl From<covis_inference::Error> for Error {
    fn from(e: covis_inference::Error) -> Error {
        Error::from(e.to_string())
    }
}
