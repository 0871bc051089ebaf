//! The native decoder against numpy's eigh (fixture from tools/make_decode_fixture.py).

use covis_inference::decode::{
    canonical_sign, decode, quaternion_angle, smallest_eigenvector, symmetric_from_lower,
};

const FIXTURE: &str = include_str!("data/decode_fixture.txt");

struct Case {
    kind: String,
    raw: Vec<f32>,
    pos_var: [f64; 3],
    rotation: [f64; 4],
    rot_var: f64,
}

fn cases() -> Vec<Case> {
    FIXTURE
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|line| {
            let (left, right) = line.split_once('|').expect("fixture line without |");
            let mut left = left.split_whitespace();
            let kind = left.next().expect("kind").to_owned();
            let raw: Vec<f32> = left
                .map(|h| f32::from_bits(u32::from_str_radix(h, 16).expect("hex")))
                .collect();
            let r: Vec<f64> = right
                .split_whitespace()
                .map(|v| v.parse().expect("float"))
                .collect();
            assert_eq!(
                (raw.len(), r.len()),
                (17, 8),
                "malformed fixture line: {line}"
            );
            Case {
                kind,
                raw,
                pos_var: [r[0], r[1], r[2]],
                rotation: [r[3], r[4], r[5], r[6]],
                rot_var: r[7],
            }
        })
        .collect()
}

#[test]
fn decoding_matches_numpy_eigh() {
    let cases = cases();
    assert!(
        cases.len() >= 1000,
        "fixture has only {} cases",
        cases.len()
    );
    assert!(cases.iter().filter(|c| c.kind == "neardegen").count() >= 100);
    let mut worst = (0.0f64, String::new());
    for (n, case) in cases.iter().enumerate() {
        let pose = decode(&case.raw).unwrap_or_else(|e| panic!("case {n}: {e}"));
        assert_eq!(pose.position, [case.raw[0], case.raw[1], case.raw[2]]);
        let rel = |a: f64, b: f64| ((a - b) / b).abs();
        for k in 0..3 {
            assert!(
                rel(f64::from(pose.position_var[k]), case.pos_var[k]) < 1e-6,
                "case {n} pos_var"
            );
        }
        assert!(
            rel(f64::from(pose.rotation_var), case.rot_var) < 1e-6,
            "case {n} rot_var"
        );
        let q = pose.rotation.map(f64::from);
        let norm = q.iter().map(|c| c * c).sum::<f64>().sqrt();
        assert!((norm - 1.0).abs() < 1e-6, "case {n}: |q| = {norm}");
        let angle = quaternion_angle(q, case.rotation);
        if angle > worst.0 {
            worst = (angle, format!("case {n} ({})", case.kind));
        }
        assert!(
            q[3] >= 0.0 || q[3].abs() < 1e-6,
            "case {n}: w = {} not canonical",
            q[3]
        );
    }
    eprintln!(
        "{} cases; worst angle error {:.3e} rad at {}",
        cases.len(),
        worst.0,
        worst.1
    );
    assert!(
        worst.0 <= 1e-4,
        "worst angle error {} rad at {}",
        worst.0,
        worst.1
    );
}

#[test]
fn eigenvector_of_i_minus_qqt_is_q() {
    let q = [0.1f64, -0.7, 0.3, 0.64];
    let n = q.iter().map(|c| c * c).sum::<f64>().sqrt();
    let q = q.map(|c| c / n);
    let mut lower = [0.0; 10];
    let mut k = 0;
    for col in 0..4 {
        for row in col..4 {
            lower[k] = f64::from(u8::from(row == col)) - q[row] * q[col];
            k += 1;
        }
    }
    let a = symmetric_from_lower(&lower);
    assert_eq!(a[3][1], a[1][3]);
    assert_eq!(a[1][0], lower[1]);
    assert_eq!(a[3][3], lower[9]);
    let v = smallest_eigenvector(&a);
    assert!(quaternion_angle(v, q) < 1e-12);
    assert!(v[3] > 0.0, "canonical sign: w = {}", v[3]);
}

#[test]
fn canonical_sign_rules() {
    assert_eq!(
        canonical_sign([0.5, 0.5, 0.5, -0.5]),
        [-0.5, -0.5, -0.5, 0.5]
    );
    assert_eq!(canonical_sign([-1.0, 0.0, 0.0, 0.0]), [1.0, 0.0, 0.0, 0.0]);
    assert_eq!(canonical_sign([0.0, -0.6, 0.8, 0.0]), [0.0, 0.6, -0.8, 0.0]);
}

#[test]
fn bad_raw_is_an_error_not_a_panic() {
    assert!(decode(&[0.0; 16]).is_err());
    let mut raw = [0.0f32; 17];
    raw[9] = f32::NAN;
    let err = decode(&raw).unwrap_err().to_string();
    assert!(err.contains("raw[9]"), "{err}");
    raw[9] = f32::INFINITY;
    assert!(decode(&raw).is_err());
    // An all-zero matrix is degenerate but finite: some unit quaternion, no panic.
    let pose = decode(&[0.0; 17]).expect("zeros decode");
    let n: f32 = pose.rotation.iter().map(|c| c * c).sum();
    assert!((n - 1.0).abs() < 1e-6);
}
