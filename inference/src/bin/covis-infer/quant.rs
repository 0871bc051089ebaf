//! `covis-infer quantisation-error`: what sending embeddings as u8 (`[protocol] wire_dtype =
//! "u8"`) costs in pose error against sending them as recorded, on the user's own model.
//!
//! For every ordered pair of the embeddings (up to `--pairs`), f_pose runs twice: on the pair
//! as recorded (the reference) and on the pair quantised to u8 and back exactly as the daemon
//! does it (`Embedding::to_u8`, `Embedding::from_u8`). Printed: percentiles of the position
//! error |p_u8 - p_ref| in metres and of the rotation error (the angle of R_ref^T R_u8) in
//! degrees, beside the reference positions' median length and the u8 step sizes, so the
//! figures read against the model's own scale.
//!
//! Embeddings come from files in the wire layout, each holding one or more embeddings back to
//! back (a recording), or, for a model without recordings, from `--synthetic N`: N seeded
//! N(0, 1) embeddings. Synthetic inputs measure how this network carries quantisation noise
//! from such inputs, not the error on real camera embeddings, whose per-feature ranges differ.

use std::path::PathBuf;

use clap::Args;
use covis_inference::decode::quaternion_angle;
use covis_inference::{decode, Dtype, Embedding, EmbeddingShape, Model, ModelKind};
use serde::Serialize;

use crate::args::{Common, Error, Shape};

/// `covis-infer quantisation-error`.
#[derive(Debug, Args)]
pub struct QuantisationError {
    /// The pose model
    #[arg(long, value_name = "M")]
    pub model: PathBuf,
    /// The recordings' element type: f16 or f32
    #[arg(long, value_name = "DTYPE", default_value = "f16")]
    pub dtype: Dtype,
    /// Most ordered pairs measured
    #[arg(long, value_name = "N", default_value_t = 1000, value_parser = clap::value_parser!(u32).range(1..))]
    pub pairs: u32,
    /// N seeded N(0, 1) embeddings instead of recordings
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(2..=100_000))]
    pub synthetic: Option<u32>,
    /// The seed of --synthetic
    #[arg(long, value_name = "S", default_value_t = 1)]
    pub seed: u64,
    /// Print one JSON object
    #[arg(long)]
    pub json: bool,
    /// The shape of the embeddings.
    #[command(flatten)]
    pub shape: Shape,
    /// The runtime.
    #[command(flatten)]
    pub common: Common,
    /// Recorded embeddings (wire layout, one or more per file)
    #[arg(value_name = "EMBEDDINGS.bin")]
    pub files: Vec<PathBuf>,
}

/// Percentiles of one error.
#[derive(Debug, Serialize)]
struct Percentiles {
    p50: f64,
    p90: f64,
    p99: f64,
    max: f64,
}

impl Percentiles {
    fn of(mut v: Vec<f64>) -> Percentiles {
        v.sort_by(f64::total_cmp);
        let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
        Percentiles {
            p50: at(0.5),
            p90: at(0.9),
            p99: at(0.99),
            max: at(1.0),
        }
    }
}

/// The report (`--json`: this object).
#[derive(Debug, Serialize)]
struct Report {
    embeddings: usize,
    pairs: usize,
    source: &'static str,
    position_error_m: Percentiles,
    rotation_error_deg: Percentiles,
    median_position_m: f64,
    median_u8_step: f64,
}

/// Runs the measurement `a` describes.
pub fn run(a: &QuantisationError) -> Result<(), Error> {
    let shape = a.shape.shape();
    let embeddings = match (a.synthetic, a.files.is_empty()) {
        (Some(n), true) => synthetic(shape, n as usize, a.seed)?,
        (None, false) => read_all(a, shape)?,
        (Some(_), false) => {
            return Err(Error::usage(
                "give embedding files or --synthetic N, not both",
            ))
        }
        (None, true) => {
            return Err(Error::usage(
                "give two or more embeddings: files, or --synthetic N",
            ))
        }
    };
    if embeddings.len() < 2 {
        return Err(Error::usage(
            "a pair needs two embeddings: the files hold one",
        ));
    }
    let quantised: Vec<Embedding> = embeddings
        .iter()
        .map(|e| {
            let (bytes, q) = e.to_u8();
            Embedding::from_u8(shape, &bytes, &q)
        })
        .collect::<Result<_, _>>()?;
    let n = embeddings.len();
    let pairs: Vec<(usize, usize)> = (0..n)
        .flat_map(|i| (0..n).filter(move |&j| j != i).map(move |j| (i, j)))
        .take(a.pairs as usize)
        .collect();
    let mut model = Model::load(ModelKind::Pose, &a.model, shape, &a.common.options(false))?;
    let (mut position_err, mut rotation_err, mut lengths) = (Vec::new(), Vec::new(), Vec::new());
    for chunk in pairs.chunks(16) {
        let reference = model.pose(&pairs_of(&embeddings, chunk))?;
        let with_u8 = model.pose(&pairs_of(&quantised, chunk))?;
        for (r, q) in reference.iter().zip(&with_u8) {
            let (r, q) = (decode(r)?, decode(q)?);
            position_err.push(distance(&r.position, &q.position));
            let quaternion = |q: [f32; 4]| q.map(f64::from);
            let angle = quaternion_angle(quaternion(r.rotation), quaternion(q.rotation));
            rotation_err.push(angle.to_degrees());
            lengths.push(distance(&r.position, &[0.0; 3]));
        }
    }
    let steps: Vec<f64> = embeddings
        .iter()
        .flat_map(|e| e.to_u8().1.into_iter().map(|[scale, _]| f64::from(scale)))
        .collect();
    let report = Report {
        embeddings: n,
        pairs: pairs.len(),
        source: if a.synthetic.is_some() {
            "synthetic N(0, 1)"
        } else {
            "recorded"
        },
        position_error_m: Percentiles::of(position_err),
        rotation_error_deg: Percentiles::of(rotation_err),
        median_position_m: Percentiles::of(lengths).p50,
        median_u8_step: Percentiles::of(steps).p50,
    };
    print(&report, a.json)
}

fn pairs_of<'e>(
    set: &'e [Embedding],
    pairs: &[(usize, usize)],
) -> Vec<(&'e Embedding, &'e Embedding)> {
    pairs.iter().map(|&(i, j)| (&set[i], &set[j])).collect()
}

fn print(r: &Report, json: bool) -> Result<(), Error> {
    if json {
        return covis_cli::line(format_args!("{}", serde_json::to_string(r)?)).map_err(Into::into);
    }
    covis_cli::line(format_args!(
        "u8 against as recorded: {} pairs of {} embeddings ({}); median |p| {:.4} m, median u8 step {:.4}",
        r.pairs, r.embeddings, r.source, r.median_position_m, r.median_u8_step
    ))?;
    for (name, p) in [
        ("position error (m)", &r.position_error_m),
        ("rotation error (deg)", &r.rotation_error_deg),
    ] {
        covis_cli::line(format_args!(
            "{name:<21} p50 {:.5}  p90 {:.5}  p99 {:.5}  max {:.5}",
            p.p50, p.p90, p.p99, p.max
        ))?;
    }
    Ok(())
}

fn read_all(a: &QuantisationError, shape: EmbeddingShape) -> Result<Vec<Embedding>, Error> {
    let size = shape.len() * a.dtype.size();
    let mut out = Vec::new();
    for path in &a.files {
        let bytes =
            std::fs::read(path).map_err(|e| format!("cannot read `{}`: {e}", path.display()))?;
        if bytes.is_empty() || bytes.len() % size != 0 {
            return Err(Error::from(format!(
                "`{}`: {} bytes is not a whole number of {shape} {} embeddings ({size} bytes each)",
                path.display(),
                bytes.len(),
                a.dtype
            )));
        }
        for (k, one) in bytes.chunks_exact(size).enumerate() {
            let e = Embedding::from_le_bytes(shape, a.dtype, one)
                .map_err(|e| format!("`{}`, embedding {k}: {e}", path.display()))?;
            out.push(e);
        }
    }
    Ok(out)
}

/// `n` embeddings of seeded N(0, 1) values, rounded to f16 as a camera pipeline sends them.
fn synthetic(shape: EmbeddingShape, n: usize, seed: u64) -> Result<Vec<Embedding>, Error> {
    let mut state = seed;
    let mut uniform = move || {
        // splitmix64: a seeded stream, the same on every machine.
        state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    };
    (0..n)
        .map(|_| {
            let values = (0..shape.len())
                .map(|_| {
                    // Box-Muller; 1 - u keeps the logarithm finite.
                    let (u, v) = (1.0 - uniform(), uniform());
                    let x = (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos();
                    half::f16::from_f64(x).to_f32()
                })
                .collect();
            Embedding::from_values(shape, values).map_err(Error::from)
        })
        .collect()
}

fn distance(a: &[f32; 3], b: &[f32; 3]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (f64::from(*x) - f64::from(*y)).powi(2))
        .sum::<f64>()
        .sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_and_distances() {
        let p = Percentiles::of((1..=100).map(f64::from).collect());
        assert_eq!((p.p50, p.p90, p.p99, p.max), (51.0, 90.0, 99.0, 100.0));
        assert_eq!(distance(&[3.0, 4.0, 0.0], &[0.0; 3]), 5.0);
    }

    #[test]
    fn synthetic_embeddings_are_seeded_and_standard() {
        let shape = EmbeddingShape {
            rows: 128,
            features: 24,
        };
        let a = synthetic(shape, 3, 7).unwrap();
        assert_eq!(a, synthetic(shape, 3, 7).unwrap());
        assert_ne!(a, synthetic(shape, 3, 8).unwrap());
        let v: Vec<f64> = a
            .iter()
            .flat_map(|e| e.values().iter().map(|&x| f64::from(x)))
            .collect();
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / v.len() as f64;
        assert!(
            mean.abs() < 0.05 && (var - 1.0).abs() < 0.05,
            "{mean} {var}"
        );
    }
}
