//! Contract checks on load: names, dtypes, ranks and shapes, with precise messages.

mod common;

use covis_inference::contract::BatchAxis;
use covis_inference::{Dtype, Embedding, EmbeddingShape, Error, Model, ModelKind, ModelOptions};

fn load(kind: ModelKind, name: &str, shape: EmbeddingShape) -> Result<Model, Error> {
    Model::load(kind, &common::model(name), shape, &ModelOptions::default())
}

fn contract_error(name: &str) -> String {
    match load(
        ModelKind::Pose,
        &format!("contract/{name}.onnx"),
        EmbeddingShape::DEPLOYED,
    ) {
        Err(e @ Error::Contract { .. }) => e.to_string(),
        Err(other) => panic!("{name}: expected a contract error, got {other}"),
        Ok(m) => panic!(
            "{name}: loaded although it breaks the contract: {}",
            m.contract()
        ),
    }
}

#[test]
fn a_conforming_model_loads_and_reports_its_contract() {
    let model = load(
        ModelKind::Pose,
        "contract/ok.onnx",
        EmbeddingShape::DEPLOYED,
    )
    .expect("ok model");
    let c = model.contract();
    assert_eq!(c.batch, BatchAxis::Dynamic);
    assert_eq!(c.inputs.len(), 2);
    assert_eq!(c.inputs[0].name, "x_i");
    assert_eq!(c.inputs[1].dims, vec![None, Some(128), Some(24)]);
    assert_eq!(c.output.name, "raw");
    assert_eq!(
        c.to_string(),
        "pose model: `x_i` f32 [?, 128, 24], `x_j` f32 [?, 128, 24] -> `raw` f32 [?, 17]; batch dynamic"
    );
    let f16 = load(
        ModelKind::Pose,
        "pose_tiny_f16.onnx",
        EmbeddingShape::DEPLOYED,
    )
    .expect("f16 model");
    assert_eq!(f16.contract().inputs[0].dtype, Dtype::F16);
}

#[test]
fn wrong_shape_says_expected_and_found() {
    let e = contract_error("wrong_features");
    assert!(
        e.contains(
            "input `x_i`: expected `x_i` f32|f16 [batch, 128, 24], found `x_i` f32 [?, 128, 48]"
        ),
        "{e}"
    );
    let e = contract_error("wrong_rank");
    assert!(
        e.contains("expected `x_i` f32|f16 [batch, 128, 24], found `x_i` f32 [?, 3072]"),
        "{e}"
    );
    let e = contract_error("wrong_output_dim");
    assert!(
        e.contains("output `raw`: expected `raw` f32|f16 [batch, 17], found `raw` f32 [?, 16]"),
        "{e}"
    );
}

#[test]
fn configured_shape_is_what_is_checked() {
    // The 48-feature model is fine for a configured F of 48, and the deployed one is not.
    load(
        ModelKind::Pose,
        "contract/wrong_features.onnx",
        EmbeddingShape {
            rows: 128,
            features: 48,
        },
    )
    .expect("F = 48 matches");
    let e = load(
        ModelKind::Pose,
        "contract/ok.onnx",
        EmbeddingShape {
            rows: 64,
            features: 24,
        },
    )
    .expect_err("S = 64 does not match")
    .to_string();
    assert!(
        e.contains("expected `x_i` f32|f16 [batch, 64, 24], found `x_i` f32 [?, 128, 24]"),
        "{e}"
    );
}

#[test]
fn wrong_dtype_names_it() {
    let e = contract_error("wrong_dtype");
    assert!(
        e.contains(
            "input `x_i`: expected `x_i` f32|f16 [batch, 128, 24], found `x_i` f64 [?, 128, 24]"
        ),
        "{e}"
    );
    assert!(e.contains("contract/wrong_dtype.onnx"), "{e}");
}

#[test]
fn missing_or_renamed_inputs_and_outputs() {
    let e = contract_error("missing_input");
    assert!(
        e.contains("missing input `x_j` f32|f16 [batch, 128, 24] (found inputs: `x_i`)"),
        "{e}"
    );
    let e = contract_error("renamed_input");
    assert!(
        e.contains("unexpected input `x_k`; a pose model takes exactly `x_i`, `x_j`"),
        "{e}"
    );
    let e = contract_error("renamed_output");
    assert!(
        e.contains("missing output `raw` f32|f16 [batch, 17] (found outputs: `pose`)"),
        "{e}"
    );
}

#[test]
fn each_kind_checks_its_own_contract() {
    let shape = EmbeddingShape::DEPLOYED;
    load(ModelKind::Enc, "enc_tiny.onnx", shape).expect("enc");
    load(ModelKind::Bev, "bev_tiny.onnx", shape).expect("bev");
    load(ModelKind::BevDec, "bevdec_tiny.onnx", shape).expect("bevdec");
    let e = load(ModelKind::Bev, "pose_tiny.onnx", shape)
        .expect_err("pose is no bev")
        .to_string();
    assert!(e.contains("missing input `raw` f32|f16 [batch, 17]"), "{e}");
    let e = load(ModelKind::Pose, "bevdec_tiny.onnx", shape)
        .expect_err("bevdec is no pose")
        .to_string();
    assert!(e.contains("unexpected input `bev`"), "{e}");
}

#[test]
fn missing_model_file_is_an_error() {
    let path = covis_inference::runtime::models_dir().join("no_such_model.onnx");
    common::runtime();
    let e = Model::load(
        ModelKind::Pose,
        &path,
        EmbeddingShape::DEPLOYED,
        &ModelOptions::default(),
    )
    .expect_err("missing file")
    .to_string();
    assert!(
        e.contains("no_such_model.onnx") && e.contains("no such file"),
        "{e}"
    );
}

#[test]
fn enc_runs_with_the_configured_shape() {
    let mut enc = load(ModelKind::Enc, "enc_tiny.onnx", EmbeddingShape::DEPLOYED).expect("enc");
    let image = vec![0.5f32; 3 * 224 * 224];
    let out = enc.encode(&[&image, &image]).expect("encode");
    assert_eq!(out.len(), 2);
    assert_eq!(out[0].shape(), EmbeddingShape::DEPLOYED);
    let e = enc
        .encode(&[&image[..100]])
        .expect_err("short image")
        .to_string();
    assert!(e.contains("needs 150528 values per item, got 100"), "{e}");
}

#[test]
fn a_fixed_batch_axis_is_split_and_padded() {
    let shape = EmbeddingShape::DEPLOYED;
    let mut fixed =
        load(ModelKind::Pose, "pose_tiny_batch2.onnx", shape).expect("fixed-batch model");
    assert_eq!(fixed.contract().batch, BatchAxis::Fixed(2));
    let mut dynamic =
        load(ModelKind::Pose, "pose_tiny.onnx", shape).expect("same weights, dynamic batch");
    let embs: Vec<Embedding> = (0..4)
        .map(|k| {
            Embedding::from_values(
                shape,
                (0..shape.len())
                    .map(|i| ((i * (k + 3)) % 17) as f32 / 17.0)
                    .collect(),
            )
            .unwrap()
        })
        .collect();
    // 3 pairs: one full run of 2 and one padded run.
    let pairs: Vec<(&Embedding, &Embedding)> = (1..4).map(|k| (&embs[0], &embs[k])).collect();
    let (a, b) = (fixed.pose(&pairs).unwrap(), dynamic.pose(&pairs).unwrap());
    assert_eq!(a.len(), 3);
    for (x, y) in a.iter().zip(&b) {
        assert!(
            x.iter().zip(y).all(|(p, q)| (p - q).abs() < 1e-5),
            "{x:?} vs {y:?}"
        );
    }
}
