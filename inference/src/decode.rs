//! Decoding f_pose's 17 raw outputs, natively (upstream's `post` module).
//!
//! `pos = raw[0:3]`, `pos_var = exp(raw[3:6])`, the rotation is the unit eigenvector of the
//! smallest eigenvalue of the symmetric 4x4 matrix filled from `raw[6:16]` (lower triangle,
//! column by column), in XYZW order with a canonical sign, and `rot_var = exp(raw[16])`.

use crate::error::{Error, Result};

/// Number of raw outputs of f_pose per pair.
pub const RAW_LEN: usize = 17;

/// A decoded relative pose: peer j in robot i's frame (docs/models.md, "Frames").
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RelativePose {
    /// p_ij in metres.
    pub position: [f32; 3],
    /// Variance of each position component, m^2.
    pub position_var: [f32; 3],
    /// Unit quaternion of R_ij, XYZW, with [`canonical_sign`] applied.
    pub rotation: [f32; 4],
    /// Variance of the chordal-squared quaternion distance (not rad^2).
    pub rotation_var: f32,
}

/// Decodes one row of raw outputs.
pub fn decode(raw: &[f32]) -> Result<RelativePose> {
    if raw.len() != RAW_LEN {
        return Err(Error::Decode(format!(
            "expected {RAW_LEN} raw values, got {}",
            raw.len()
        )));
    }
    if let Some(i) = raw.iter().position(|v| !v.is_finite()) {
        return Err(Error::Decode(format!("raw[{i}] is {}", raw[i])));
    }
    let mut lower = [0.0; 10];
    for (dst, src) in lower.iter_mut().zip(&raw[6..16]) {
        *dst = f64::from(*src);
    }
    let q = smallest_eigenvector(&symmetric_from_lower(&lower));
    let exp = |v: f32| v.exp();
    Ok(RelativePose {
        position: [raw[0], raw[1], raw[2]],
        position_var: [exp(raw[3]), exp(raw[4]), exp(raw[5])],
        rotation: q.map(|c| c as f32),
        rotation_var: exp(raw[16]),
    })
}

/// The symmetric 4x4 matrix whose lower triangle, column by column, is `x`:
/// `A[0..4,0] = x[0..4]`, `A[1..4,1] = x[4..7]`, `A[2..4,2] = x[7..9]`, `A[3,3] = x[9]`.
pub fn symmetric_from_lower(x: &[f64; 10]) -> [[f64; 4]; 4] {
    let mut a = [[0.0; 4]; 4];
    let lower = (0..4).flat_map(|col| (col..4).map(move |row| (row, col)));
    for ((row, col), value) in lower.zip(x) {
        a[row][col] = *value;
        a[col][row] = *value;
    }
    a
}

/// The unit eigenvector of the smallest eigenvalue of a symmetric 4x4 matrix, with
/// [`canonical_sign`] applied. Cyclic Jacobi rotations in f64, run until the off-diagonal
/// part is exactly zero or negligible (they converge quadratically; a handful of sweeps).
pub fn smallest_eigenvector(m: &[[f64; 4]; 4]) -> [f64; 4] {
    let mut a = *m;
    let mut v = [[0.0; 4]; 4];
    for (i, row) in v.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    let norm2: f64 = a.iter().flatten().map(|x| x * x).sum();
    for _sweep in 0..64 {
        let off: f64 = (0..4)
            .flat_map(|p| (p + 1..4).map(move |q| (p, q)))
            .map(|(p, q)| a[p][q] * a[p][q])
            .sum();
        if off <= norm2 * 1e-36 {
            break;
        }
        for p in 0..4 {
            for q in p + 1..4 {
                if a[p][q] == 0.0 {
                    continue;
                }
                let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                let t = if theta.abs() > 1e150 {
                    0.5 / theta
                } else {
                    theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt())
                };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                // A <- J^T A J with the rotation J in the (p, q) plane; columns, then rows.
                rotate_columns(&mut a, p, q, c, s);
                let (row_p, row_q) = (a[p], a[q]);
                a[p] = std::array::from_fn(|k| c * row_p[k] - s * row_q[k]);
                a[q] = std::array::from_fn(|k| s * row_p[k] + c * row_q[k]);
                rotate_columns(&mut v, p, q, c, s);
            }
        }
    }
    let min = (1..4).fold(0, |best, i| if a[i][i] < a[best][best] { i } else { best });
    let mut q = [v[0][min], v[1][min], v[2][min], v[3][min]];
    let n = q.iter().map(|c| c * c).sum::<f64>().sqrt();
    q.iter_mut().for_each(|c| *c /= n);
    canonical_sign(q)
}

fn rotate_columns(m: &mut [[f64; 4]; 4], p: usize, q: usize, c: f64, s: f64) {
    for row in m.iter_mut() {
        let (xp, xq) = (row[p], row[q]);
        row[p] = c * xp - s * xq;
        row[q] = s * xp + c * xq;
    }
}

/// q and -q are the same rotation; this picks the one whose first component that is not
/// (numerically) zero, in the order w, x, y, z, is positive. For XYZW input.
pub fn canonical_sign(q: [f64; 4]) -> [f64; 4] {
    let order = [3, 0, 1, 2];
    let lead = order
        .iter()
        .map(|&i| q[i])
        .find(|c| c.abs() > 1e-12)
        .unwrap_or(1.0);
    if lead < 0.0 {
        q.map(|c| -c)
    } else {
        q
    }
}

/// The rotation angle between two quaternions (either sign; normalised first), radians.
/// Uses 2 atan2(|a - b|, |a + b|), which stays accurate for tiny angles where acos does not.
pub fn quaternion_angle(a: [f64; 4], b: [f64; 4]) -> f64 {
    let unit = |q: [f64; 4]| {
        let n = q.iter().map(|c| c * c).sum::<f64>().sqrt();
        q.map(|c| c / n)
    };
    let (a, mut b) = (unit(a), unit(b));
    if a.iter().zip(&b).map(|(x, y)| x * y).sum::<f64>() < 0.0 {
        b = b.map(|c| -c);
    }
    let norm = |f: &dyn Fn(usize) -> f64| (0..4).map(|i| f(i) * f(i)).sum::<f64>().sqrt();
    2.0 * norm(&|i| a[i] - b[i]).atan2(norm(&|i| a[i] + b[i]))
}
