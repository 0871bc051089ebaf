//! `covis-infer` as a user runs it: check, pose (text and JSON), bench (JSON fields).

mod common;

use std::process::{Command, Output};

use covis_inference::oracle::{self, PlanarPose};
use covis_inference::{Dtype, EmbeddingShape};

fn covis_infer(args: &[&str]) -> Output {
    common::runtime();
    Command::new(env!("CARGO_BIN_EXE_covis-infer"))
        .args(args)
        .output()
        .expect("covis-infer runs")
}

fn stdout_of(args: &[&str]) -> String {
    let out = covis_infer(args);
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(
        out.status.success(),
        "covis-infer {args:?} failed: {stderr}"
    );
    stdout.into_owned()
}

fn path(name: &str) -> String {
    common::model(name).to_string_lossy().into_owned()
}

#[test]
fn check_prints_the_contract_it_found() {
    let out = stdout_of(&["check", &path("pose_upstream_f16.onnx")]);
    assert!(
        out.contains(
            "pose model: `x_i` f16 [?, 128, 24], `x_j` f16 [?, 128, 24] -> `raw` f32 [?, 17]"
        ),
        "{out}"
    );
    assert!(out.contains("matmul FLOPs per item"), "{out}");
    let out = stdout_of(&["check", &path("bevdec_tiny.onnx")]);
    assert!(
        out.contains("bevdec model: `bev` f32 [?, 384] -> `logits` f32 [?, 1, 60, 60]"),
        "{out}"
    );
    let bad = covis_infer(&[
        "check",
        "--kind",
        "pose",
        &path("contract/wrong_dtype.onnx"),
    ]);
    assert_eq!(bad.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("found `x_i` f64 [?, 128, 24]"));
    assert_eq!(
        covis_infer(&["check"]).status.code(),
        Some(2),
        "usage error"
    );
}

#[test]
fn pose_reads_wire_files_and_decodes() {
    let dir = std::env::temp_dir().join(format!("covis-infer-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let own = PlanarPose::new(1.0, 2.0, 0.0);
    let peer = PlanarPose::new(1.0, -1.0, 0.25);
    let write = |name: &str, p: PlanarPose| {
        let file = dir.join(name);
        let bytes = oracle::encode_pose(p, EmbeddingShape::DEPLOYED)
            .unwrap()
            .to_le_bytes(Dtype::F16)
            .unwrap();
        std::fs::write(&file, bytes).unwrap();
        file.to_string_lossy().into_owned()
    };
    let (a, b) = (write("self.bin", own), write("peer.bin", peer));
    let text = stdout_of(&["pose", "--model", &path("oracle_f16.onnx"), &a, &b]);
    assert!(
        text.contains("position (m):        0.000000 0.000000 -3.000000"),
        "{text}"
    );
    let json = stdout_of(&[
        "pose",
        "--model",
        &path("oracle_f16.onnx"),
        "--json",
        &a,
        &b,
    ]);
    assert!(
        json.starts_with("{\"raw\":[") && json.contains("\"rotation_xyzw\":[0.0,0.12467"),
        "{json}"
    );
    let short = covis_infer(&[
        "pose",
        "--model",
        &path("oracle_f16.onnx"),
        "--dtype",
        "f32",
        &a,
        &b,
    ]);
    assert!(String::from_utf8_lossy(&short.stderr).contains("is 12288 bytes, got 6144"));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bench_json_has_the_promised_fields() {
    let out = stdout_of(&[
        "bench",
        "--json",
        "--runs",
        "1",
        "--batches",
        "1,2",
        "--threads",
        "1",
        "--spin",
        "--model-f32",
        &path("pose_tiny.onnx"),
        "--model-f16",
        &path("pose_tiny_f16.onnx"),
    ]);
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(lines.len(), 4, "{out}");
    for key in [
        "batch",
        "dtype",
        "ms_per_pair",
        "pairs_per_s",
        "gflop_per_pair",
        "attainable_gflop_s",
        "efficiency",
    ] {
        assert!(
            lines.iter().all(|l| l.contains(&format!("\"{key}\":"))),
            "{key} missing: {out}"
        );
    }
    assert!(
        lines[3].starts_with("{\"batch\":2,\"dtype\":\"f16\""),
        "{out}"
    );
    assert!(
        lines
            .iter()
            .all(|l| l.contains("\"threads\":\"1\",\"spinning\":\"on\"")),
        "{out}"
    );
}
