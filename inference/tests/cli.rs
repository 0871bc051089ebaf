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

/// `quantisation-error` on recorded oracle embeddings (a recording of four robots' poses in
/// one file): the oracle's pose encoding survives u8 (errors far below a millimetre and a
/// hundredth of a degree); bad inputs are one clear line.
#[test]
fn quantisation_error_on_a_recording_of_oracle_embeddings() {
    let dir = std::env::temp_dir().join(format!("covis-infer-quant-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let poses = [
        (0.0, 0.0, 0.0),
        (1.5, -2.0, 0.4),
        (-3.25, 1.0, -2.9),
        (12.0, 7.5, 1.2),
    ];
    let recording: Vec<u8> = poses
        .iter()
        .flat_map(|&(x, z, h)| {
            oracle::encode_pose(PlanarPose::new(x, z, h), EmbeddingShape::DEPLOYED)
                .unwrap()
                .to_le_bytes(Dtype::F16)
                .unwrap()
        })
        .collect();
    let file = dir.join("recording.bin");
    std::fs::write(&file, &recording).unwrap();
    let file = file.to_string_lossy().into_owned();
    let model = path("oracle_f16.onnx");
    let json = stdout_of(&["quantisation-error", "--model", &model, "--json", &file]);
    let r: serde_json::Value = serde_json::from_str(json.trim()).unwrap();
    assert_eq!(
        (r["embeddings"].as_u64(), r["pairs"].as_u64()),
        (Some(4), Some(12)),
        "{r}"
    );
    assert!(r["position_error_m"]["max"].as_f64().unwrap() < 1e-3, "{r}");
    assert!(
        r["rotation_error_deg"]["max"].as_f64().unwrap() < 1e-2,
        "{r}"
    );
    assert!(r["median_position_m"].as_f64().unwrap() > 1.0, "{r}");
    let text = stdout_of(&[
        "quantisation-error",
        "--model",
        &model,
        "--pairs",
        "3",
        &file,
    ]);
    assert!(
        text.starts_with("u8 against as recorded: 3 pairs of 4 embeddings (recorded)"),
        "{text}"
    );
    let torn = dir.join("torn.bin");
    std::fs::write(&torn, &recording[..recording.len() - 1]).unwrap();
    let out = covis_infer(&[
        "quantisation-error",
        "--model",
        &model,
        &torn.to_string_lossy(),
    ]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("24575 bytes is not a whole number of 128x24 f16 embeddings"),
        "{err}"
    );
    for args in [vec!["--synthetic", "4", &file], vec![]] {
        let mut all = vec!["quantisation-error", "--model", &model];
        all.extend(args);
        assert_eq!(covis_infer(&all).status.code(), Some(2), "{all:?}");
    }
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
