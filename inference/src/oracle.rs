//! The oracle pose model's encoding (kept in sync with `tools/make_test_models.py`).
//!
//! For the swarm emulation, an embedding can carry its robot's true planar pose, and the
//! generated `oracle_f16.onnx` / `oracle_f32.onnx` compute the exact relative pose from two
//! such embeddings and emit it as f_pose's 17 raw outputs, so the native decoding runs for real.
//!
//! Encoding: the pose (x, z, heading) in the world frame (Y up, camera along -Z, heading =
//! rotation about +Y in radians, wrapped to `[-pi, pi]`) sits in row 0, features 0..9, each
//! value as the sum of three f16 terms (hi + mid + lo, each the f16 rounding of what the
//! previous terms left), in the order x_hi x_mid x_lo z_hi z_mid z_lo h_hi h_mid h_lo. Each term
//! is exactly an f16, so the encoding survives the f16 wire format; the sum reconstructs the
//! value to better than 1e-7 m (or rad) for |x|, |z| up to 60 km. Every other value is zero.
//!
//! Uncertainty (what the oracle outputs, see [`relative_pose`]): with d = |p_ij| in metres,
//! sigma_pos = 0.05 + 0.02 d, sigma_rot = 0.01 + 0.002 d, and both variances multiplied by
//! 1 + 99 (1 - overlap), overlap = clip((cos(heading_j - heading_i) + 0.5) / 1.5, 0, 1): 1 for
//! parallel views, 0 once the two 120-degree fields of view share no direction.
//!
//! The oracle BEV pair (`bev_oracle.onnx`, `bevdec_oracle.onnx`) reads rows 1.. of an
//! embedding as what the robot's camera sees ([`encode_view`]: points in its own frame) and
//! paints them into the receiving robot's frame through the relative pose in the raw outputs;
//! [`view_feature`] and [`view_logits`] compute the same natively (docs/models.md).

use std::f64::consts::PI;

use half::f16;

use crate::contract::{BEV_CELLS, BEV_FEATURES};
use crate::decode::{canonical_sign, RelativePose, RAW_LEN};
use crate::embedding::{Embedding, EmbeddingShape};
use crate::error::{Error, Result};

/// Features of row 0 that carry the pose.
pub const POSE_FEATURES: usize = 9;

/// Largest |x| or |z| the encoding takes, metres (f16's range is 65504).
pub const MAX_COORDINATE: f64 = 60_000.0;

/// Horizontal field of view of one camera, degrees, that the overlap term models.
pub const FIELD_OF_VIEW_DEG: f64 = 120.0;

/// A planar pose in the world frame: position (x, 0, z) metres, rotation `heading` radians
/// about +Y (body to world).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanarPose {
    /// World x, metres.
    pub x: f64,
    /// World z, metres.
    pub z: f64,
    /// Rotation about +Y, radians; 0 looks along world -Z.
    pub heading: f64,
}

impl PlanarPose {
    /// A pose at (x, 0, z) with the given heading.
    pub const fn new(x: f64, z: f64, heading: f64) -> PlanarPose {
        PlanarPose { x, z, heading }
    }
}

fn wrap_angle(a: f64) -> f64 {
    let w = (a + PI).rem_euclid(2.0 * PI) - PI;
    if w == -PI {
        PI
    } else {
        w
    }
}

fn split_f16(value: f64) -> [f32; 3] {
    let mut rest = value;
    [0; 3].map(|_| {
        let term = f16::from_f64(rest);
        rest -= term.to_f64();
        term.to_f32()
    })
}

/// Puts `pose` into an otherwise zero embedding of `shape` (which needs F >= 9).
pub fn encode_pose(pose: PlanarPose, shape: EmbeddingShape) -> Result<Embedding> {
    if shape.rows < 1 || shape.features < POSE_FEATURES {
        return Err(Error::Input(format!(
            "the oracle encoding needs at least 1 row of {POSE_FEATURES} features, shape is {shape}"
        )));
    }
    for (name, v) in [("x", pose.x), ("z", pose.z)] {
        if !v.is_finite() || v.abs() > MAX_COORDINATE {
            return Err(Error::Input(format!(
                "oracle pose {name} = {v} is outside +-{MAX_COORDINATE} m"
            )));
        }
    }
    if !pose.heading.is_finite() {
        return Err(Error::Input(format!("oracle heading is {}", pose.heading)));
    }
    let mut values = vec![0.0; shape.len()];
    for (k, v) in [pose.x, pose.z, wrap_angle(pose.heading)]
        .into_iter()
        .enumerate()
    {
        values[3 * k..3 * k + 3].copy_from_slice(&split_f16(v));
    }
    Embedding::from_values(shape, values)
}

/// Reads the pose back from an embedding made by [`encode_pose`].
pub fn decode_pose(embedding: &Embedding) -> Result<PlanarPose> {
    if embedding.shape().features < POSE_FEATURES {
        return Err(Error::Input(format!(
            "embedding of shape {} has no oracle pose",
            embedding.shape()
        )));
    }
    let v = embedding.values();
    let sum = |k: usize| {
        v[3 * k..3 * k + 3]
            .iter()
            .map(|t| f64::from(*t))
            .sum::<f64>()
    };
    Ok(PlanarPose {
        x: sum(0),
        z: sum(1),
        heading: sum(2),
    })
}

/// How much the two fields of view overlap: 1 for parallel views, falling linearly in
/// cos(heading difference) to 0 at a difference of 120 degrees and beyond.
pub fn view_overlap(own: PlanarPose, peer: PlanarPose) -> f64 {
    let c = (peer.heading - own.heading).cos();
    let c_fov = FIELD_OF_VIEW_DEG.to_radians().cos();
    ((c - c_fov) / (1.0 - c_fov)).clamp(0.0, 1.0)
}

/// The relative pose the oracle model outputs for (own, peer), computed in f64: the peer in
/// the own robot's frame, p_ij = R_i^-1 (p_j - p_i), R_ij = R_i^-1 R_j, with the documented
/// uncertainty.
pub fn relative_pose(own: PlanarPose, peer: PlanarPose) -> RelativePose {
    let (s, c) = own.heading.sin_cos();
    let (dx, dz) = (peer.x - own.x, peer.z - own.z);
    // R_y(h) = [[c, 0, s], [0, 1, 0], [-s, 0, c]]; its inverse is its transpose.
    let (px, pz) = (c * dx - s * dz, s * dx + c * dz);
    let half = 0.5 * (peer.heading - own.heading);
    let q = canonical_sign([0.0, half.sin(), 0.0, half.cos()]);
    let d = px.hypot(pz);
    let growth = 1.0 + 99.0 * (1.0 - view_overlap(own, peer));
    let pos_var = (0.05 + 0.02 * d).powi(2) * growth;
    let rot_var = (0.01 + 0.002 * d).powi(2) * growth;
    RelativePose {
        position: [px as f32, 0.0, pz as f32],
        position_var: [pos_var as f32; 3],
        rotation: q.map(|v| v as f32),
        rotation_var: rot_var as f32,
    }
}

/// Where an unused view point sits (outside every grid).
pub const VIEW_UNUSED: f32 = 1000.0;

/// Coarse cells per side of the oracle BEV feature.
pub const VIEW_COARSE_CELLS: usize = 20;

/// Side of one coarse cell, metres (`VIEW_COARSE_CELLS` of them span the 6 m grid).
pub const VIEW_COARSE_CELL_M: f32 = 0.3;

/// Coarse cells left out at each corner, per side (2 x 2 at each corner: 384 features).
const VIEW_CORNER: usize = 2;

/// How many view points an embedding of `shape` carries: F / 2 in each row but row 0.
pub fn view_capacity(shape: EmbeddingShape) -> usize {
    shape.rows.saturating_sub(1) * (shape.features / 2)
}

/// `embedding` (made by [`encode_pose`]) with `points`, (x, z) metres in the robot's own frame,
/// in rows 1..: point k of a row in features 2k and 2k + 1, as f16 values; the rest unused.
/// More points than [`view_capacity`], or a coordinate beyond f16's range, is an error.
pub fn encode_view(embedding: &Embedding, points: &[[f32; 2]]) -> Result<Embedding> {
    let shape = embedding.shape();
    if points.len() > view_capacity(shape) {
        return Err(Error::Input(format!(
            "{} view points do not fit in an embedding of shape {shape} ({} do)",
            points.len(),
            view_capacity(shape)
        )));
    }
    if let Some(p) = points.iter().find(|p| {
        p.iter()
            .any(|v| !v.is_finite() || f64::from(v.abs()) > MAX_COORDINATE)
    }) {
        return Err(Error::Input(format!(
            "view point {p:?} is outside +-{MAX_COORDINATE} m"
        )));
    }
    let mut values = embedding.values().to_vec();
    let per_row = shape.features / 2;
    for k in 0..view_capacity(shape) {
        let p = points.get(k).copied().unwrap_or([VIEW_UNUSED; 2]);
        let at = (1 + k / per_row) * shape.features + 2 * (k % per_row);
        values[at] = f16::from_f32(p[0]).to_f32();
        values[at + 1] = f16::from_f32(p[1]).to_f32();
    }
    Embedding::from_values(shape, values)
}

/// The view points of an embedding made by [`encode_view`], unused ones included.
fn view_points(embedding: &Embedding) -> impl Iterator<Item = [f32; 2]> + '_ {
    let shape = embedding.shape();
    let per_row = shape.features / 2;
    embedding
        .values()
        .chunks_exact(shape.features)
        .skip(1)
        .flat_map(move |row| row[..2 * per_row].chunks_exact(2).map(|p| [p[0], p[1]]))
}

/// The feature index of coarse cell (row, column), `None` for the corners left out.
fn feature_index(row: usize, column: usize) -> Option<usize> {
    let n = VIEW_COARSE_CELLS;
    let corner = |i: usize| i < VIEW_CORNER || i >= n - VIEW_CORNER;
    if corner(row) && corner(column) {
        return None;
    }
    // Cells left out before this one: whole corner rows above, and this row's left corner.
    let skipped_rows = row.min(VIEW_CORNER) + row.saturating_sub(n - VIEW_CORNER);
    let before = skipped_rows * 2 * VIEW_CORNER + if corner(row) { VIEW_CORNER } else { 0 };
    Some(row * n + column - before)
}

/// What `bev_oracle.onnx` computes for (x_i, `peer`, `raw`), in the same f32 steps: each
/// view point of `peer` moved into the own frame by the relative pose in `raw` (all zeros:
/// the identity), and 1 for each coarse cell (a [`BEV_FEATURES`] feature) a point fell in.
pub fn view_feature(peer: &Embedding, raw: &[f32; RAW_LEN]) -> Vec<f32> {
    let (mut cos, sin) = (raw[10] - raw[15], raw[12] * -2.0);
    cos += 1.0 - (cos * cos + sin * sin);
    let half = VIEW_COARSE_CELLS as f32 * VIEW_COARSE_CELL_M / 2.0;
    let cell = |v: f32| {
        let c = ((v + half) / VIEW_COARSE_CELL_M).floor();
        (c >= 0.0 && c < VIEW_COARSE_CELLS as f32).then_some(c as usize)
    };
    let mut feature = vec![0.0; BEV_FEATURES];
    for [x, z] in view_points(peer) {
        let xo = cos * x + sin * z + raw[0];
        let zo = cos * z - sin * x + raw[2];
        if let (Some(column), Some(row)) = (cell(xo), cell(zo)) {
            if let Some(k) = feature_index(row, column) {
                feature[k] = 1.0;
            }
        }
    }
    feature
}

/// What `bevdec_oracle.onnx` computes for a summed feature: each 0.1 m cell of the
/// [`BEV_CELLS`] x [`BEV_CELLS`] grid gets its coarse cell's count c as the logit 10 c - 5
/// (-5 in the corners left out).
pub fn view_logits(sum: &[f32]) -> Vec<f32> {
    let scale = BEV_CELLS / VIEW_COARSE_CELLS;
    (0..BEV_CELLS * BEV_CELLS)
        .map(|i| {
            let (row, column) = (i / BEV_CELLS / scale, i % BEV_CELLS / scale);
            let count = feature_index(row, column).map_or(0.0, |k| sum[k]);
            count * 10.0 - 5.0
        })
        .collect()
}
