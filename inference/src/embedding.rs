//! Embeddings: S x F tensors (S rows of F features), row-major, as they travel (f16 or f32,
//! little-endian; or u8 with one `[scale, offset]` per feature, value = scale x byte +
//! offset). The protocol names the two dimensions the same way.
//!
//! u8 quantisation ([`Embedding::to_u8`]) is per feature over all rows: offset = the
//! feature's least value, scale = (greatest - least) / 255 (a constant feature gets scale 1
//! and bytes 0), byte = round((value - offset) / scale). Every value comes back within
//! scale / 2 (plus f32 rounding), the least one exactly.

use half::f16;

use crate::error::{Error, Result};

pub use covis_tensor::{Dtype, EmbeddingShape};

/// A u8 tensor is only meaningful with the per-feature quantization the wire carries beside
/// it: [`Embedding::from_u8`] and [`Embedding::to_u8`] take and give it.
fn u8_needs_quantization() -> Error {
    Error::Input("a u8 tensor needs its quantization: use from_u8 / to_u8".into())
}

/// One feature's u8 dequantisation, `[scale, offset]`: value = scale x byte + offset.
pub type FeatureQuantization = [f32; 2];

/// One embedding. Values are held as f32 (every f16 is exactly an f32, so an f16 embedding
/// goes to an f16 model unchanged) and are always finite.
#[derive(Debug, Clone, PartialEq)]
pub struct Embedding {
    shape: EmbeddingShape,
    values: Vec<f32>,
}

impl Embedding {
    /// An embedding from S * F row-major values; they must all be finite.
    pub fn from_values(shape: EmbeddingShape, values: Vec<f32>) -> Result<Embedding> {
        if shape.is_empty() || values.len() != shape.len() {
            return Err(Error::Input(format!(
                "embedding of shape {shape} needs {} values, got {}",
                shape.len(),
                values.len()
            )));
        }
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(Error::Input(format!(
                "embedding value {i} (row {}, feature {}) is {}",
                i / shape.features,
                i % shape.features,
                values[i]
            )));
        }
        Ok(Embedding { shape, values })
    }

    /// An embedding from its wire bytes: S * F little-endian values of `dtype`.
    pub fn from_le_bytes(shape: EmbeddingShape, dtype: Dtype, bytes: &[u8]) -> Result<Embedding> {
        if bytes.len() != shape.len() * dtype.size() {
            return Err(Error::Input(format!(
                "an embedding of shape {shape} in {dtype} is {} bytes, got {}",
                shape.len() * dtype.size(),
                bytes.len()
            )));
        }
        let values = match dtype {
            Dtype::U8 => return Err(u8_needs_quantization()),
            Dtype::F16 => bytes
                .chunks_exact(2)
                .map(|b| f16::from_le_bytes([b[0], b[1]]).to_f32())
                .collect(),
            Dtype::F32 => bytes
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect(),
        };
        Embedding::from_values(shape, values)
    }

    /// The wire bytes in `dtype` (f16 rounds to nearest). Refuses u8, whose quantization
    /// this crate does not choose.
    pub fn to_le_bytes(&self, dtype: Dtype) -> Result<Vec<u8>> {
        Ok(match dtype {
            Dtype::U8 => return Err(u8_needs_quantization()),
            Dtype::F16 => self
                .values
                .iter()
                .flat_map(|v| f16::from_f32(*v).to_le_bytes())
                .collect(),
            Dtype::F32 => self.values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        })
    }

    /// An embedding from a u8 tensor (S * F bytes, row-major) and one `[scale, offset]` per
    /// feature; the values must come out finite.
    pub fn from_u8(
        shape: EmbeddingShape,
        bytes: &[u8],
        quantization: &[FeatureQuantization],
    ) -> Result<Embedding> {
        if bytes.len() != shape.len() || quantization.len() != shape.features {
            return Err(Error::Input(format!(
                "a u8 embedding of shape {shape} is {} bytes and {} [scale, offset] pairs, got \
                 {} and {}",
                shape.len(),
                shape.features,
                bytes.len(),
                quantization.len()
            )));
        }
        let values = bytes
            .iter()
            .enumerate()
            .map(|(i, &b)| {
                let [scale, offset] = quantization[i % shape.features];
                // In f64: scale x 255 alone may pass f32::MAX where the sum does not.
                (f64::from(scale) * f64::from(b) + f64::from(offset)) as f32
            })
            .collect();
        Embedding::from_values(shape, values)
    }

    /// The u8 tensor and its per-feature `[scale, offset]` (module docs: the rule).
    pub fn to_u8(&self) -> (Vec<u8>, Vec<FeatureQuantization>) {
        let f = self.shape.features;
        let quantization: Vec<FeatureQuantization> = (0..f)
            .map(|feature| {
                let column = self.values.iter().skip(feature).step_by(f);
                let (lo, hi) = column.fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &v| {
                    (lo.min(v), hi.max(v))
                });
                // f32 cannot hold every span of finite values (f32::MAX - f32::MIN): f64 can.
                let scale = ((f64::from(hi) - f64::from(lo)) / 255.0) as f32;
                [if scale > 0.0 { scale } else { 1.0 }, lo]
            })
            .collect();
        let bytes = self
            .values
            .iter()
            .enumerate()
            .map(|(i, &v)| {
                let [scale, offset] = quantization[i % f];
                (((f64::from(v) - f64::from(offset)) / f64::from(scale)).round()).clamp(0.0, 255.0)
                    as u8
            })
            .collect();
        (bytes, quantization)
    }

    /// The embedding's shape.
    pub fn shape(&self) -> EmbeddingShape {
        self.shape
    }

    /// The S * F values, row-major.
    pub fn values(&self) -> &[f32] {
        &self.values
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SHAPE: EmbeddingShape = EmbeddingShape {
        rows: 2,
        features: 3,
    };

    #[test]
    fn wire_bytes_round_trip_and_bad_input_is_an_error() {
        let e = Embedding::from_values(SHAPE, vec![0.5, -1.0, 2.0, 0.0, 65504.0, -0.25]).unwrap();
        for dtype in [Dtype::F16, Dtype::F32] {
            let bytes = e.to_le_bytes(dtype).unwrap();
            assert_eq!(bytes.len(), 6 * dtype.size());
            assert_eq!(Embedding::from_le_bytes(SHAPE, dtype, &bytes).unwrap(), e);
        }
        let err = Embedding::from_le_bytes(SHAPE, Dtype::F16, &[0; 11])
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("an embedding of shape 2x3 in f16 is 12 bytes, got 11"),
            "{err}"
        );
        let err = Embedding::from_values(SHAPE, vec![0.0; 5])
            .unwrap_err()
            .to_string();
        assert!(err.contains("needs 6 values, got 5"), "{err}");
        let err = Embedding::from_values(SHAPE, vec![0.0, 0.0, 0.0, 0.0, f32::NAN, 0.0])
            .unwrap_err()
            .to_string();
        assert!(err.contains("value 4 (row 1, feature 1) is NaN"), "{err}");
        // f16 infinity (from an overflowing sender) is rejected too.
        let inf = half::f16::INFINITY.to_le_bytes();
        let mut bytes = e.to_le_bytes(Dtype::F16).unwrap();
        bytes[..2].copy_from_slice(&inf);
        assert!(Embedding::from_le_bytes(SHAPE, Dtype::F16, &bytes).is_err());
        assert_eq!("f16".parse::<Dtype>().unwrap(), Dtype::F16);
        assert!("bf16".parse::<Dtype>().is_err());
    }

    #[test]
    fn u8_comes_back_within_half_a_step_and_bad_input_is_an_error() {
        let e = Embedding::from_values(SHAPE, vec![0.5, -1.0, 2.0, 0.0, 65504.0, 2.0]).unwrap();
        let (bytes, q) = e.to_u8();
        assert_eq!(bytes.len(), 6);
        // Feature 2 is constant: scale 1, every byte 0, the value exact.
        assert_eq!(q[2], [1.0, 2.0]);
        let back = Embedding::from_u8(SHAPE, &bytes, &q).unwrap();
        for (i, (a, b)) in e.values().iter().zip(back.values()).enumerate() {
            let step = q[i % 3][0];
            assert!(
                (a - b).abs() <= step / 2.0 * 1.0001,
                "{i}: {a} -> {b} (step {step})"
            );
        }
        // The least value of each feature is exact; a lone non-zero value in a column of
        // zeros (the oracle's pose terms) comes back to within f32 rounding.
        assert_eq!(back.values()[1], -1.0);
        assert!((back.values()[4] - 65504.0).abs() <= 65504.0 * 1e-6);
        // Extremes: the widest span f32 holds.
        let wide = Embedding::from_values(
            SHAPE,
            vec![f32::MAX, f32::MIN, 0.0, f32::MIN, f32::MAX, 0.0],
        )
        .unwrap();
        let (bytes, q) = wide.to_u8();
        assert_eq!(&bytes[..2], &[255, 0]);
        assert!(q.iter().all(|[s, o]| s.is_finite() && o.is_finite()));
        let back = Embedding::from_u8(SHAPE, &bytes, &q).unwrap();
        assert_eq!(&back.values()[..2], &[f32::MAX, f32::MIN]);
        let err = Embedding::from_u8(SHAPE, &[0; 6], &[[1.0, 0.0]; 2])
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("6 bytes and 3 [scale, offset] pairs, got 6 and 2"),
            "{err}"
        );
        let err = Embedding::from_u8(SHAPE, &[255; 6], &[[f32::MAX, f32::MAX]; 3])
            .unwrap_err()
            .to_string();
        assert!(err.contains("is inf"), "{err}");
    }
}
