//! The oracle pose model end to end: encoded true poses in, exact relative poses out, through
//! ONNX Runtime and the native decoder; and the frame convention, proven by composition.

mod common;

use std::f64::consts::PI;

use common::Rng;
use covis_inference::decode::quaternion_angle;
use covis_inference::oracle::{self, PlanarPose};
use covis_inference::{
    decode, Dtype, Embedding, EmbeddingShape, Model, ModelKind, ModelOptions, RelativePose,
};

const SHAPE: EmbeddingShape = EmbeddingShape::DEPLOYED;

fn run_oracle(model: &str, pairs: &[(PlanarPose, PlanarPose)]) -> Vec<RelativePose> {
    let mut m = Model::load(
        ModelKind::Pose,
        &common::model(model),
        SHAPE,
        &ModelOptions::default(),
    )
    .expect("oracle model loads");
    let embs: Vec<(Embedding, Embedding)> = pairs
        .iter()
        .map(|(a, b)| {
            (
                oracle::encode_pose(*a, SHAPE).unwrap(),
                oracle::encode_pose(*b, SHAPE).unwrap(),
            )
        })
        .collect();
    let refs: Vec<(&Embedding, &Embedding)> = embs.iter().map(|(a, b)| (a, b)).collect();
    m.pose(&refs)
        .expect("oracle runs")
        .iter()
        .map(|raw| decode(raw).expect("decodes"))
        .collect()
}

fn random_pose(rng: &mut Rng) -> PlanarPose {
    PlanarPose {
        x: rng.uniform(-50.0, 50.0),
        z: rng.uniform(-50.0, 50.0),
        heading: rng.uniform(-PI, PI),
    }
}

/// Pairs whose views overlap: heading difference below 100 degrees.
fn overlapping_pairs(seed: u64, n: usize) -> Vec<(PlanarPose, PlanarPose)> {
    let mut rng = Rng::new(seed);
    (0..n)
        .map(|_| {
            let own = random_pose(&mut rng);
            let mut peer = random_pose(&mut rng);
            peer.heading = own.heading + rng.uniform(-100f64.to_radians(), 100f64.to_radians());
            (own, peer)
        })
        .collect()
}

fn heading_of(q: [f32; 4]) -> f64 {
    // A rotation about +Y by a: q = (0, sin(a/2), 0, cos(a/2)).
    2.0 * f64::from(q[1]).atan2(f64::from(q[3]))
}

fn position_error(a: [f32; 3], b: [f32; 3]) -> f64 {
    a.iter()
        .zip(&b)
        .map(|(x, y)| (f64::from(*x) - f64::from(*y)).powi(2))
        .sum::<f64>()
        .sqrt()
}

#[test]
fn oracle_is_exact_for_overlapping_views_f16_and_f32() {
    let pairs = overlapping_pairs(1, 200);
    for model in ["oracle_f16.onnx", "oracle_f32.onnx"] {
        let (mut worst_pos, mut worst_rot) = (0.0f64, 0.0f64);
        for ((own, peer), got) in pairs.iter().zip(run_oracle(model, &pairs)) {
            let want = oracle::relative_pose(*own, *peer);
            worst_pos = worst_pos.max(position_error(got.position, want.position));
            worst_rot = worst_rot.max(quaternion_angle(
                got.rotation.map(f64::from),
                want.rotation.map(f64::from),
            ));
            for k in 0..3 {
                let rel = (got.position_var[k] / want.position_var[k] - 1.0).abs();
                assert!(
                    rel < 1e-3,
                    "{model}: pos_var {} vs {}",
                    got.position_var[k],
                    want.position_var[k]
                );
            }
            assert!(
                (got.rotation_var / want.rotation_var - 1.0).abs() < 1e-3,
                "{model}: rot_var"
            );
        }
        eprintln!(
            "{model}: worst position error {worst_pos:.2e} m, worst rotation error {:.2e} deg",
            worst_rot.to_degrees()
        );
        assert!(worst_pos < 1e-3, "{model}: position error {worst_pos} m");
        assert!(
            worst_rot.to_degrees() < 0.01,
            "{model}: rotation error {} deg",
            worst_rot.to_degrees()
        );
    }
}

#[test]
fn frame_convention_peer_in_own_frame() {
    // Hand cases: heading 0 looks along world -Z; heading +90 degrees (about +Y) along -X.
    let origin = PlanarPose::new(0.0, 0.0, 0.0);
    let ahead = PlanarPose::new(0.0, -5.0, 0.0);
    let turned = PlanarPose::new(0.0, 0.0, PI / 2.0);
    let ahead_of_turned = PlanarPose::new(-5.0, 0.0, PI / 2.0);
    let got = run_oracle(
        "oracle_f32.onnx",
        &[(origin, ahead), (turned, ahead_of_turned), (origin, turned)],
    );
    assert!(
        position_error(got[0].position, [0.0, 0.0, -5.0]) < 1e-5,
        "{:?}",
        got[0]
    );
    assert!(
        position_error(got[1].position, [0.0, 0.0, -5.0]) < 1e-5,
        "{:?}",
        got[1]
    );
    assert!(
        (heading_of(got[2].rotation) - PI / 2.0).abs() < 1e-6,
        "R_ij of a +90 degree peer: {:?}",
        got[2]
    );

    // Composition: p_j = p_i + R_i p_ij and heading_j = heading_i + angle(R_ij) for any pair.
    let pairs = overlapping_pairs(2, 100);
    for ((own, peer), rel) in pairs.iter().zip(run_oracle("oracle_f16.onnx", &pairs)) {
        let (s, c) = own.heading.sin_cos();
        let (px, pz) = (f64::from(rel.position[0]), f64::from(rel.position[2]));
        let (x, z) = (own.x + c * px + s * pz, own.z - s * px + c * pz);
        assert!(
            (x - peer.x).hypot(z - peer.z) < 1e-3,
            "composed ({x}, {z}) vs {peer:?}"
        );
        let dh = heading_of(rel.rotation) - (peer.heading - own.heading);
        assert!(
            dh.sin().abs() < 1e-6 && dh.cos() > 0.0,
            "heading off by {dh}"
        );
    }
}

#[test]
fn uncertainty_grows_with_distance_and_without_overlap() {
    let own = PlanarPose::new(1.0, 2.0, 0.3);
    let at = |d: f64, dh: f64| PlanarPose::new(own.x + d, own.z, own.heading + dh);
    let got = run_oracle(
        "oracle_f32.onnx",
        &[
            (own, at(2.0, 0.0)),
            (own, at(20.0, 0.0)),
            (own, at(2.0, PI)),
        ],
    );
    assert!(got[1].position_var[0] > 5.0 * got[0].position_var[0]);
    assert!(got[1].rotation_var > 2.0 * got[0].rotation_var);
    let ratio = got[2].position_var[0] / got[0].position_var[0];
    assert!(
        (ratio - 100.0).abs() < 0.1,
        "opposite views: variance ratio {ratio}"
    );
    assert!((oracle::view_overlap(own, at(2.0, 120f64.to_radians()))).abs() < 1e-12);
    assert!((oracle::view_overlap(own, at(2.0, 0.0)) - 1.0).abs() < 1e-12);
}

#[test]
fn encoding_survives_the_f16_wire_format() {
    let mut rng = Rng::new(3);
    for _ in 0..1000 {
        let pose = PlanarPose {
            x: rng.uniform(-60_000.0, 60_000.0),
            z: rng.uniform(-100.0, 100.0),
            heading: rng.uniform(-PI, PI),
        };
        let emb = oracle::encode_pose(pose, SHAPE).unwrap();
        let wire = emb.to_le_bytes(Dtype::F16).unwrap();
        assert_eq!(wire.len(), 6144);
        let back =
            oracle::decode_pose(&Embedding::from_le_bytes(SHAPE, Dtype::F16, &wire).unwrap())
                .unwrap();
        assert!(
            (back.x - pose.x).abs() < 1e-6 && (back.z - pose.z).abs() < 1e-7,
            "{pose:?} -> {back:?}"
        );
        assert!(
            (back.heading - pose.heading).abs() < 1e-7,
            "{pose:?} -> {back:?}"
        );
    }
}

#[test]
fn encoding_rejects_what_it_cannot_carry() {
    let ok = PlanarPose::new(0.0, 0.0, 0.0);
    assert!(oracle::encode_pose(
        ok,
        EmbeddingShape {
            rows: 1,
            features: 8
        }
    )
    .is_err());
    assert!(oracle::encode_pose(PlanarPose { x: 70_000.0, ..ok }, SHAPE).is_err());
    assert!(oracle::encode_pose(PlanarPose { z: f64::NAN, ..ok }, SHAPE).is_err());
    assert!(oracle::encode_pose(
        PlanarPose {
            heading: f64::INFINITY,
            ..ok
        },
        SHAPE
    )
    .is_err());
    // Headings are wrapped, not rejected.
    let wrapped = oracle::decode_pose(
        &oracle::encode_pose(PlanarPose { heading: 7.0, ..ok }, SHAPE).unwrap(),
    )
    .unwrap();
    assert!((wrapped.heading - (7.0 - 2.0 * PI)).abs() < 1e-7);
}

/// Upstream's training labels for msg(a = sink, b = source), straight from train/train.py:
/// pos = R_b^-1 (p_b - p_a), rot = R_b R_a^-1.
fn upstream_label(a: PlanarPose, b: PlanarPose) -> ([f64; 3], f64) {
    let (s, c) = b.heading.sin_cos();
    let (dx, dz) = (b.x - a.x, b.z - a.z);
    (
        [c * dx - s * dz, 0.0, s * dx + c * dz],
        b.heading - a.heading,
    )
}

#[test]
fn upstream_adapter_swaps_arguments_and_flips_signs() {
    let pairs = overlapping_pairs(4, 100);
    let raw_upstream = run_oracle("oracle_upstream.onnx", &pairs);
    let adapted = run_oracle("oracle_upstream_adapted.onnx", &pairs);
    let mut differs = 0;
    for (((own, peer), up), ad) in pairs.iter().zip(&raw_upstream).zip(&adapted) {
        // The upstream-convention oracle is what upstream's labels say for msg(own, peer) ...
        let (pos, angle) = upstream_label(*own, *peer);
        let up_pos = up.position.map(f64::from);
        assert!(
            (0..3).all(|k| (up_pos[k] - pos[k]).abs() < 1e-3),
            "{up:?} vs {pos:?}"
        );
        assert!((heading_of(up.rotation) - angle).sin().abs() < 1e-6);
        // ... which is not covis's convention,
        let want = oracle::relative_pose(*own, *peer);
        differs += usize::from(position_error(up.position, want.position) > 0.1);
        // and through the adapter (swap, signs of tools/covis_convention.py) it is, exactly.
        assert!(
            position_error(ad.position, want.position) < 1e-3,
            "{ad:?} vs {want:?}"
        );
        let angle = quaternion_angle(ad.rotation.map(f64::from), want.rotation.map(f64::from));
        assert!(
            angle.to_degrees() < 0.01,
            "adapted rotation off by {angle} rad"
        );
    }
    assert!(
        differs > 90,
        "the two conventions should differ for almost every pair ({differs})"
    );
}

/// A world point in a robot's frame: R^-1 (w - p), (x, z).
fn in_frame(pose: PlanarPose, w: [f64; 2]) -> [f64; 2] {
    let (s, c) = pose.heading.sin_cos();
    let (dx, dz) = (w[0] - pose.x, w[1] - pose.z);
    [c * dx - s * dz, s * dx + c * dz]
}

/// The oracle BEV pair through ONNX Runtime equals its native statement
/// (`oracle::view_feature`, `oracle::view_logits`) exactly, and a world point a peer sees
/// lands in the own robot's grid where that point is.
#[test]
fn oracle_bev_paints_peer_views_in_the_own_frame() {
    let load = |kind, name: &str| {
        Model::load(kind, &common::model(name), SHAPE, &ModelOptions::default()).expect("loads")
    };
    let (mut pose, mut bev, mut bevdec) = (
        load(ModelKind::Pose, "oracle_f16.onnx"),
        load(ModelKind::Bev, "bev_oracle.onnx"),
        load(ModelKind::BevDec, "bevdec_oracle.onnx"),
    );
    let mut rng = Rng::new(77);
    let own = PlanarPose::new(2.0, -1.0, 0.7);
    let own_e = oracle::encode_pose(own, SHAPE).unwrap();
    let mut checks = 0;
    for _ in 0..20 {
        let peer = PlanarPose::new(
            own.x + rng.uniform(-3.0, 3.0),
            own.z + rng.uniform(-3.0, 3.0),
            rng.uniform(-PI, PI),
        );
        // World points around the own robot, as the peer's camera would report them.
        let world: Vec<[f64; 2]> = (0..300)
            .map(|_| {
                [
                    own.x + rng.uniform(-3.5, 3.5),
                    own.z + rng.uniform(-3.5, 3.5),
                ]
            })
            .collect();
        let view: Vec<[f32; 2]> = world
            .iter()
            .map(|w| in_frame(peer, *w).map(|v| v as f32))
            .collect();
        let peer_e =
            oracle::encode_view(&oracle::encode_pose(peer, SHAPE).unwrap(), &view).unwrap();
        let raw = pose.pose(&[(&own_e, &peer_e)]).unwrap().remove(0);
        let zeros = [0.0f32; covis_inference::RAW_LEN];
        let got = bev
            .bev(&[(&own_e, &peer_e, &raw), (&own_e, &peer_e, &zeros)])
            .unwrap();
        assert_eq!(got[0], oracle::view_feature(&peer_e, &raw));
        assert_eq!(got[1], oracle::view_feature(&peer_e, &zeros));
        let sum: Vec<f32> = got[0].iter().zip(&got[1]).map(|(a, b)| a + b).collect();
        let logits = bevdec.bevdec(&[&sum]).unwrap().remove(0);
        assert_eq!(logits, oracle::view_logits(&sum));
        // Each world point, in the own frame, is in a painted 0.1 m cell (away from edges).
        for w in &world {
            let [x, z] = in_frame(own, *w);
            let (cx, cz) = ((x + 3.0) / 0.3, (z + 3.0) / 0.3);
            let near_edge = |v: f64| (v - v.round()).abs() < 0.02;
            if !(0.0..20.0).contains(&cx)
                || !(0.0..20.0).contains(&cz)
                || near_edge(cx)
                || near_edge(cz)
            {
                continue;
            }
            let (row, column) = (((z + 3.0) / 0.1) as usize, ((x + 3.0) / 0.1) as usize);
            let corner = |i: usize| !(6..54).contains(&i);
            let want = if corner(row) && corner(column) {
                -5.0
            } else {
                5.0
            };
            assert!(
                logits[row * 60 + column] >= want,
                "point {w:?} at ({row}, {column})"
            );
            checks += 1;
        }
    }
    assert!(checks > 3000, "{checks} points checked");
}
