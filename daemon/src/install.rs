//! What covisd says when inference cannot start on a robot: the install steps of
//! docs/deployment.md ("5. ONNX Runtime and the models", "GPU robots"), never the development
//! checkout's provisioning script, which a robot does not have.

use covis_inference::runtime::ORT_VERSION;
use covis_inference::Error;

/// The section of docs/deployment.md that installs ONNX Runtime and the models.
pub const INSTALL_SECTION: &str = "docs/deployment.md, \"5. ONNX Runtime and the models\"";

/// The section of docs/deployment.md for GPU robots.
pub const GPU_SECTION: &str = "docs/deployment.md, \"GPU robots\"";

/// One line for a failed model load, naming what to install or configure.
pub fn explain(e: &Error) -> String {
    match e {
        Error::RuntimeLoad { path, reason } => {
            let source = if std::env::var_os("ORT_DYLIB_PATH").is_some() {
                "$ORT_DYLIB_PATH"
            } else {
                "no inference.runtime is configured, so the build tree's default"
            };
            format!(
                "cannot load ONNX Runtime from `{}` ({source}): {reason}; install \
                 libonnxruntime.so of ONNX Runtime {ORT_VERSION} and name it in \
                 `inference.runtime` ({INSTALL_SECTION})",
                path.display()
            )
        }
        Error::ModelLoad { .. } | Error::Contract { .. } => {
            format!("{e} (the models: {INSTALL_SECTION})")
        }
        Error::Provider { .. } => format!(
            "{e}; install a GPU build of ONNX Runtime ({GPU_SECTION}), or set \
             `inference.execution_provider = \"cpu\"`, or `inference.provider_fallback = \
             \"cpu\"` to run on the CPU whenever the GPU is not usable"
        ),
        other => other.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use covis_inference::ExecutionProvider;
    use std::path::PathBuf;

    #[test]
    fn errors_name_the_deployment_steps_not_the_development_script() {
        let runtime = explain(&Error::RuntimeLoad {
            path: PathBuf::from("/usr/lib/libonnxruntime.so"),
            reason: "no such file".into(),
        });
        let model = explain(&Error::ModelLoad {
            model: PathBuf::from("/var/lib/covisd/models/pose.onnx"),
            reason: "no such file".into(),
        });
        let provider = explain(&Error::Provider {
            provider: ExecutionProvider::Cuda,
            device_id: 0,
            reason: "built without CUDAExecutionProvider".into(),
        });
        for text in [&runtime, &model, &provider] {
            assert!(!text.contains("setup-inference"), "{text}");
            assert!(text.contains("docs/deployment.md"), "{text}");
        }
        assert!(runtime.contains(ORT_VERSION) && runtime.contains("inference.runtime"));
        assert!(provider.contains("provider_fallback"), "{provider}");
    }
}
