//! Embeddings: S x F tensors (S rows of F features), row-major, as they travel (f16 or f32,
//! little-endian). The protocol names the two dimensions the same way.

use half::f16;

use crate::error::{Error, Result};

pub use covis_tensor::{Dtype, EmbeddingShape};

/// Models take f16 or f32 tensors; a u8 tensor is only meaningful with the per-feature
/// quantization the wire carries beside it, so the caller dequantizes it first.
fn u8_needs_quantization() -> Error {
    Error::Input("a u8 tensor needs its quantization: dequantize it to f32 first".into())
}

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
}
