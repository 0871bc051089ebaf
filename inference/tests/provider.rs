//! Execution providers on a machine without a GPU and with the CPU-only ONNX Runtime that
//! `tools/setup-inference.sh` provisions: asking for CUDA or TensorRT fails with an error that
//! names the provider, the device and what to install, or, with fallback allowed, runs on the
//! CPU and says why. (On a GPU the providers have not been run by these tests.)

mod common;

use covis_inference::oracle::{self, PlanarPose};
use covis_inference::{
    decode, EmbeddingShape, Error, ExecutionProvider, Model, ModelKind, ModelOptions,
    ProviderOptions,
};

fn options(provider: ExecutionProvider, fallback_to_cpu: bool) -> ModelOptions {
    ModelOptions {
        provider: ProviderOptions {
            provider,
            device_id: 1,
            fp16: true,
            engine_cache: Some(std::env::temp_dir().join("covis-trt-cache")),
            fallback_to_cpu,
        },
        ..ModelOptions::default()
    }
}

fn load(options: &ModelOptions) -> covis_inference::Result<Model> {
    Model::load(
        ModelKind::Pose,
        &common::model("oracle_f16.onnx"),
        EmbeddingShape::DEPLOYED,
        options,
    )
}

#[test]
fn a_gpu_provider_missing_from_the_runtime_is_a_clear_error() {
    for (provider, ort_name) in [
        (ExecutionProvider::Cuda, "CUDAExecutionProvider"),
        (ExecutionProvider::TensorRt, "TensorrtExecutionProvider"),
    ] {
        let e = load(&options(provider, false)).unwrap_err();
        let Error::Provider {
            provider: p,
            device_id,
            reason,
        } = &e
        else {
            panic!("{provider}: not a provider error: {e}");
        };
        assert_eq!((*p, *device_id), (provider, 1));
        assert!(reason.contains(&format!("built without {ort_name}")), "{e}");
        let text = e.to_string();
        assert!(
            text.starts_with(&format!("execution provider {provider} (device 1)")),
            "{text}"
        );
        assert!(text.contains("onnxruntime-gpu"), "{text}");
    }
}

#[test]
fn with_fallback_the_model_runs_on_the_cpu_and_says_why() {
    let mut m = load(&options(ExecutionProvider::Cuda, true)).unwrap();
    let placement = m.placement().clone();
    assert_eq!(placement.provider, ExecutionProvider::Cpu);
    let why = placement.fallback.expect("a fallback reason");
    assert!(why.contains("execution provider cuda (device 1)"), "{why}");
    assert!(m.placement().to_string().starts_with("cpu (fallback: "));
    // And it computes: the oracle's exact pose.
    let shape = EmbeddingShape::DEPLOYED;
    let own = oracle::encode_pose(PlanarPose::new(0.0, 0.0, 0.0), shape).unwrap();
    let peer = oracle::encode_pose(PlanarPose::new(0.0, -5.0, 0.0), shape).unwrap();
    let raw = m.pose(&[(&own, &peer)]).unwrap();
    let pose = decode(&raw[0]).unwrap();
    assert!((pose.position[2] + 5.0).abs() < 1e-3, "{pose:?}");
}

#[test]
fn the_cpu_is_the_default_and_names_parse() {
    let m = load(&ModelOptions::default()).unwrap();
    assert_eq!(m.placement().provider, ExecutionProvider::Cpu);
    assert_eq!(m.placement().fallback, None);
    assert_eq!(m.placement().to_string(), "cpu");
    for p in ExecutionProvider::ALL {
        assert_eq!(ExecutionProvider::parse(p.as_str()), Some(p));
    }
    assert_eq!(ExecutionProvider::parse("gpu"), None);
}
