//! CoViS-Net inference through ONNX Runtime: model contracts, batching, native decoding of the
//! raw pose outputs, and a worker thread that never blocks its caller.
//!
//! This crate knows nothing of the network: embeddings go in ([`Embedding`]), relative poses
//! ([`PoseEstimate`]) and optionally a bird's-eye-view grid ([`BevGrid`]) come out.
//!
//! - [`runtime`]: loads `libonnxruntime.so` with `ort::init_from`; [`provision`]: where
//!   `tools/setup-inference.sh` puts it and the test models.
//! - [`contract`]: the inputs and outputs each model kind must have, checked on load.
//! - [`model`]: one loaded model; batches of pairs in, raw outputs out; [`provider`]: on the
//!   CPU, CUDA or TensorRT.
//! - [`decode`](mod@decode): the 17 raw outputs to position, variance and quaternion.
//! - [`worker`]: latest-wins inputs, one batch per own embedding, counted drops and failures.
//! - [`oracle`]: the encoding of true poses into embeddings for the oracle test model.
//!
//! Frame convention, everywhere: the pose of peer j in robot i's frame,
//! p_ij = R_i^-1 (p_j - p_i), R_ij = R_i^-1 R_j (docs/models.md).

pub mod contract;
pub mod decode;
pub mod embedding;
pub mod error;
pub mod model;
pub mod oracle;
pub mod provider;
pub mod provision;
pub mod runtime;
pub mod worker;

pub use contract::{Contract, ModelKind};
pub use decode::{decode, RelativePose, RAW_LEN};
pub use embedding::{Dtype, Embedding, EmbeddingShape};
pub use error::{Error, Result};
pub use model::{Model, ModelOptions};
pub use provider::{ExecutionProvider, Placement, ProviderOptions};
pub use runtime::Runtime;
pub use worker::{
    aggregate_bev, BevGrid, BevModels, BevPeer, PeerId, PoseEstimate, RunFailure, Worker,
    WorkerConfig, WorkerEvent, WorkerStats,
};
