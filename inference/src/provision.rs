//! Where the project's provisioning (`tools/setup-inference.sh`) puts ONNX Runtime and the
//! test models, and the command that does it. Paths only: nothing here loads anything
//! ([`crate::runtime`] does), so that [`crate::error`] can name the command without
//! depending on the loader.

use std::path::{Path, PathBuf};

/// The ONNX Runtime version this crate is built for (ort 2.0.0-rc.15, feature `api-31`).
pub const ORT_VERSION: &str = "1.31.1";

/// The command that provisions ONNX Runtime and the test models.
pub const PROVISION_COMMAND: &str = "bash tools/setup-inference.sh";

/// The project's cache folder: `$COVIS_CACHE`, else `<workspace>/.cache` (what
/// `tools/setup-inference.sh` fills).
pub fn cache_dir() -> PathBuf {
    match std::env::var_os("COVIS_CACHE") {
        Some(dir) if !dir.is_empty() => PathBuf::from(dir),
        _ => {
            let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
            manifest.parent().unwrap_or(manifest).join(".cache")
        }
    }
}

/// Where `tools/setup-inference.sh` writes the generated test models.
pub fn models_dir() -> PathBuf {
    cache_dir().join("models")
}

/// The library loaded when none is configured: `$ORT_DYLIB_PATH` if set, else
/// `<cache>/onnxruntime/<ORT_VERSION>/libonnxruntime.so`.
pub fn default_dylib_path() -> PathBuf {
    match std::env::var_os("ORT_DYLIB_PATH") {
        Some(path) if !path.is_empty() => PathBuf::from(path),
        _ => cache_dir()
            .join("onnxruntime")
            .join(ORT_VERSION)
            .join("libonnxruntime.so"),
    }
}
