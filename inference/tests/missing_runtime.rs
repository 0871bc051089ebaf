//! A missing or wrong ONNX Runtime library is an error that names the path tried and the
//! provisioning command. Its own test binary: a process loads ONNX Runtime at most once.

use std::path::Path;

use covis_inference::{EmbeddingShape, Error, Model, ModelKind, ModelOptions, Runtime};

#[test]
fn missing_or_wrong_library_is_a_clear_error() {
    let missing = Path::new("/nonexistent/covis/libonnxruntime.so");
    let err = Runtime::get(Some(missing))
        .err()
        .expect("a missing library must not load");
    assert!(matches!(err, Error::RuntimeLoad { .. }), "{err:?}");
    let text = err.to_string();
    assert!(
        text.contains("/nonexistent/covis/libonnxruntime.so"),
        "{text}"
    );
    assert!(text.contains("bash tools/setup-inference.sh"), "{text}");
    assert!(text.contains("ORT_DYLIB_PATH"), "{text}");

    // A file that exists but is no shared library: dlopen's reason, same path and command.
    let not_a_library = Path::new(env!("CARGO_MANIFEST_DIR")).join("Cargo.toml");
    let text = Runtime::get(Some(&not_a_library))
        .err()
        .expect("not a library")
        .to_string();
    assert!(text.contains(&*not_a_library.to_string_lossy()), "{text}");
    assert!(text.contains("bash tools/setup-inference.sh"), "{text}");

    // Loading a model through a bad runtime path fails the same way, before touching the model.
    let options = ModelOptions {
        runtime: Some(missing.to_path_buf()),
        ..ModelOptions::default()
    };
    let err = Model::load(
        ModelKind::Pose,
        Path::new("unused.onnx"),
        EmbeddingShape::DEPLOYED,
        &options,
    )
    .expect_err("no runtime, no model");
    assert!(matches!(err, Error::RuntimeLoad { .. }), "{err:?}");
}

#[test]
fn a_relative_library_path_is_named_absolute() {
    let err = Runtime::get(Some(Path::new("no/such/libonnxruntime.so")))
        .err()
        .expect("missing library")
        .to_string();
    let cwd = std::env::current_dir().unwrap();
    let want = cwd.join("no/such/libonnxruntime.so");
    assert!(err.contains(&*want.to_string_lossy()), "{err}");
}
