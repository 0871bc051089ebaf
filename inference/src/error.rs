//! The crate's error type.

use std::fmt;
use std::path::PathBuf;

use crate::provider::ExecutionProvider;
use crate::provision::{ORT_VERSION, PROVISION_COMMAND};

/// Everything that can go wrong in this crate. Every variant's message says what was expected
/// and what was found, or which file and which command are involved.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum Error {
    /// The ONNX Runtime shared library could not be loaded from `path`.
    RuntimeLoad {
        /// The library path that was tried.
        path: PathBuf,
        /// Why loading failed.
        reason: String,
    },
    /// ONNX Runtime is already loaded in this process from another file; a process can hold
    /// only one.
    RuntimeMismatch {
        /// The library already loaded.
        loaded: PathBuf,
        /// The library now asked for.
        requested: PathBuf,
    },
    /// A model could not be read or prepared by ONNX Runtime.
    ModelLoad {
        /// The model file.
        model: PathBuf,
        /// ONNX Runtime's reason.
        reason: String,
    },
    /// The execution provider asked for cannot run the model (`provider` module docs).
    Provider {
        /// The provider asked for.
        provider: ExecutionProvider,
        /// Its device.
        device_id: u32,
        /// Why: not in this ONNX Runtime build, failed to register, or no such device.
        reason: String,
    },
    /// A model's inputs or outputs do not match the contract of its kind (docs/models.md).
    Contract {
        /// The model file.
        model: PathBuf,
        /// What was expected and what was found.
        problem: String,
    },
    /// A model run failed.
    Run(String),
    /// Input data (an embedding, an image, a batch) does not fit.
    Input(String),
    /// Raw model outputs could not be decoded (wrong length, not finite).
    Decode(String),
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::RuntimeLoad { path, reason } => write!(
                f,
                "cannot load ONNX Runtime from `{}`: {reason}; provision it with `{PROVISION_COMMAND}` \
                 (or point ORT_DYLIB_PATH at a libonnxruntime.so of version {ORT_VERSION})",
                path.display(),
            ),
            Error::RuntimeMismatch { loaded, requested } => write!(
                f,
                "ONNX Runtime is already loaded from `{}`; cannot also load `{}` in the same process",
                loaded.display(),
                requested.display()
            ),
            Error::ModelLoad { model, reason } => {
                write!(f, "cannot load model `{}`: {reason}", model.display())
            }
            Error::Provider {
                provider,
                device_id,
                reason,
            } => write!(
                f,
                "execution provider {provider} (device {device_id}) is not usable: {reason}"
            ),
            Error::Contract { model, problem } => {
                write!(f, "model `{}` breaks its contract: {problem}", model.display())
            }
            Error::Run(reason) => write!(f, "model run failed: {reason}"),
            Error::Input(reason) => write!(f, "bad input: {reason}"),
            Error::Decode(reason) => write!(f, "cannot decode raw output: {reason}"),
        }
    }
}

impl std::error::Error for Error {}

/// Shorthand for results of this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;
