//! Loading ONNX Runtime: one shared library per process, loaded with [`ort::init_from`] from a
//! path that is configured, taken from `ORT_DYLIB_PATH`, or defaults to the project's cache
//! (where [`crate::provision`] says).

use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

use ort::environment::Environment;

use crate::error::{Error, Result};
pub use crate::provision::{
    cache_dir, default_dylib_path, models_dir, ORT_VERSION, PROVISION_COMMAND,
};

/// A loaded ONNX Runtime: the library and its process-wide environment.
pub struct Runtime {
    environment: Environment,
    path: PathBuf,
}

impl Runtime {
    /// Loads ONNX Runtime from `path` (or [`default_dylib_path`] when `None`) the first time
    /// it is called in a process; later calls return the same runtime, and fail with
    /// [`Error::RuntimeMismatch`] if they name a different library.
    pub fn get(path: Option<&Path>) -> Result<&'static Runtime> {
        static RUNTIME: OnceLock<Runtime> = OnceLock::new();
        static INIT: Mutex<()> = Mutex::new(());
        let requested = path.map_or_else(default_dylib_path, Path::to_path_buf);
        // Name the library by an absolute path in every message (relative: to the current dir).
        let requested = std::path::absolute(&requested).unwrap_or(requested);
        let _guard = INIT.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        if let Some(runtime) = RUNTIME.get() {
            return if path.is_some() && requested != runtime.path {
                Err(Error::RuntimeMismatch {
                    loaded: runtime.path.clone(),
                    requested,
                })
            } else {
                Ok(runtime)
            };
        }
        let load_error = |reason: String| Error::RuntimeLoad {
            path: requested.clone(),
            reason,
        };
        if !requested.is_file() {
            return Err(load_error("no such file".to_owned()));
        }
        let environment = ort::init_from(&requested)
            .map_err(|e| load_error(e.to_string()))?
            .with_name("covis-inference")
            .with_telemetry(false)
            .build()
            .map_err(|e| load_error(e.to_string()))?;
        Ok(RUNTIME.get_or_init(|| Runtime {
            environment,
            path: requested,
        }))
    }

    /// The library this runtime was loaded from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    pub(crate) fn environment(&self) -> &Environment {
        &self.environment
    }
}
