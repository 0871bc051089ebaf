//! Where a model runs: ONNX Runtime's CPU provider, CUDA, or TensorRT, through the same
//! `load-dynamic` library (a GPU build of ONNX Runtime, e.g. the `onnxruntime-gpu` wheel's
//! `libonnxruntime.so` with its `libonnxruntime_providers_*.so` beside it).
//!
//! Invariant: a session never runs on a provider other than the one asked for without saying
//! so. A GPU provider that the library was not built with, that fails to register (its
//! provider library or CUDA missing) or whose session cannot be created (no such device) is an
//! [`Error::Provider`] naming the provider, the device and the reason; with
//! [`ProviderOptions::fallback_to_cpu`] the session is created on the CPU instead and its
//! [`Placement`] carries that reason.

use std::fmt;
use std::path::PathBuf;

use ort::ep::{self, ExecutionProvider as _, ExecutionProviderDispatch};
use serde::{Deserialize, Serialize};

use crate::error::Error;

/// An ONNX Runtime execution provider (serde: its configuration name).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ExecutionProvider {
    /// The CPU provider, always there.
    #[default]
    Cpu,
    /// NVIDIA CUDA.
    Cuda,
    /// NVIDIA TensorRT (falls back to CUDA, then CPU, per node inside ONNX Runtime).
    TensorRt,
}

impl ExecutionProvider {
    /// Every provider, in the order of [`ExecutionProvider::as_str`]'s names.
    pub const ALL: [ExecutionProvider; 3] = [
        ExecutionProvider::Cpu,
        ExecutionProvider::Cuda,
        ExecutionProvider::TensorRt,
    ];

    /// The configuration name: `cpu`, `cuda`, `tensorrt`.
    pub fn as_str(self) -> &'static str {
        match self {
            ExecutionProvider::Cpu => "cpu",
            ExecutionProvider::Cuda => "cuda",
            ExecutionProvider::TensorRt => "tensorrt",
        }
    }

    /// Parses a configuration name.
    pub fn parse(name: &str) -> Option<ExecutionProvider> {
        Self::ALL.into_iter().find(|p| p.as_str() == name)
    }

    /// ONNX Runtime's name of the provider.
    pub fn ort_name(self) -> &'static str {
        match self {
            ExecutionProvider::Cpu => ep::CPU::NAME,
            ExecutionProvider::Cuda => ep::CUDA::NAME,
            ExecutionProvider::TensorRt => ep::TensorRT::NAME,
        }
    }
}

impl fmt::Display for ExecutionProvider {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Which provider a session asks for, and how.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ProviderOptions {
    /// The provider.
    pub provider: ExecutionProvider,
    /// The GPU (CUDA device ordinal); ignored on the CPU.
    pub device_id: u32,
    /// TensorRT only: build fp16 engines (weights and activations in half precision).
    pub fp16: bool,
    /// TensorRT only: where built engines are kept across restarts (building one takes
    /// minutes on a Jetson); `None`: rebuilt at every start.
    pub engine_cache: Option<PathBuf>,
    /// On any provider failure, run on the CPU (with [`Placement::fallback`] saying why)
    /// instead of failing.
    pub fallback_to_cpu: bool,
}

/// Where a session actually runs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Placement {
    /// The provider in use.
    pub provider: ExecutionProvider,
    /// Its device (0 on the CPU).
    pub device_id: u32,
    /// Why the requested provider is not in use (fallback to the CPU), if it is not.
    pub fallback: Option<String>,
}

impl fmt::Display for Placement {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match (self.provider, &self.fallback) {
            (ExecutionProvider::Cpu, None) => f.write_str("cpu"),
            (ExecutionProvider::Cpu, Some(why)) => write!(f, "cpu (fallback: {why})"),
            (p, _) => write!(f, "{p} device {}", self.device_id),
        }
    }
}

impl ProviderOptions {
    /// Where a session runs that got the requested provider.
    pub fn placement(&self) -> Placement {
        Placement {
            provider: self.provider,
            device_id: if self.provider == ExecutionProvider::Cpu {
                0
            } else {
                self.device_id
            },
            fallback: None,
        }
    }

    /// The error for a provider failure.
    pub fn error(&self, reason: String) -> Error {
        Error::Provider {
            provider: self.provider,
            device_id: self.device_id,
            reason,
        }
    }

    /// The provider to register, `None` for the CPU; an error if the loaded ONNX Runtime was
    /// built without it.
    pub(crate) fn dispatch(&self) -> Result<Option<ExecutionProviderDispatch>, String> {
        let device = i32::try_from(self.device_id).unwrap_or(i32::MAX);
        let (available, dispatch) = match self.provider {
            ExecutionProvider::Cpu => return Ok(None),
            ExecutionProvider::Cuda => (
                ep::CUDA::is_available(),
                ep::CUDA::default().with_device_id(device).build(),
            ),
            ExecutionProvider::TensorRt => {
                let mut trt = ep::TensorRT::default()
                    .with_device_id(device)
                    .with_fp16(self.fp16);
                if let Some(dir) = &self.engine_cache {
                    trt = trt
                        .with_engine_cache(true)
                        .with_engine_cache_path(dir.display())
                        .with_timing_cache(true)
                        .with_timing_cache_path(dir.display());
                }
                (ep::TensorRT::is_available(), trt.build())
            }
        };
        match available {
            Ok(true) => Ok(Some(dispatch.error_on_failure())),
            Ok(false) => Err(format!(
                "this ONNX Runtime library was built without {} (a CPU-only build); install a \
                 GPU build, e.g. the onnxruntime-gpu wheel's libonnxruntime.so with its \
                 libonnxruntime_providers_*.so beside it (docs/deployment.md, \"GPU robots\")",
                self.provider.ort_name()
            )),
            Err(e) => Err(e.to_string()),
        }
    }
}
