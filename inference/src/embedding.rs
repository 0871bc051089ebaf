//! Embeddings: S x F tensors (S rows of F features), row-major, as they travel (f16 or f32,
//! little-endian). The protocol names the two dimensions the same way.

use std::fmt;
use std::str::FromStr;

use half::f16;

use crate::error::{Error, Result};

/// The element type of a tensor on the wire or at a model's input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Dtype {
    /// IEEE 754 half precision (the deployed CoViS-Net embeddings).
    F16,
    /// IEEE 754 single precision.
    F32,
}

impl Dtype {
    /// Bytes per element.
    pub fn size(self) -> usize {
        match self {
            Dtype::F16 => 2,
            Dtype::F32 => 4,
        }
    }

    /// `"f16"` or `"f32"`.
    pub fn name(self) -> &'static str {
        match self {
            Dtype::F16 => "f16",
            Dtype::F32 => "f32",
        }
    }
}

impl fmt::Display for Dtype {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Dtype {
    type Err = Error;
    fn from_str(s: &str) -> Result<Dtype> {
        match s {
            "f16" | "float16" => Ok(Dtype::F16),
            "f32" | "float32" => Ok(Dtype::F32),
            other => Err(Error::Input(format!(
                "unknown dtype `{other}` (expected f16 or f32)"
            ))),
        }
    }
}

/// The shape of one embedding: `rows` rows (S) of `features` values (F).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct EmbeddingShape {
    /// Rows per embedding (S; the model's tokens).
    pub rows: usize,
    /// Features per row (F).
    pub features: usize,
}

impl EmbeddingShape {
    /// The deployed CoViS-Net model's shape, 128 x 24.
    pub const DEPLOYED: EmbeddingShape = EmbeddingShape {
        rows: 128,
        features: 24,
    };

    /// Values per embedding (S * F).
    pub fn len(self) -> usize {
        self.rows * self.features
    }

    /// True when S or F is zero.
    pub fn is_empty(self) -> bool {
        self.len() == 0
    }
}

impl Default for EmbeddingShape {
    fn default() -> Self {
        EmbeddingShape::DEPLOYED
    }
}

impl fmt::Display for EmbeddingShape {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}x{}", self.rows, self.features)
    }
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

    /// The wire bytes in `dtype` (f16 rounds to nearest).
    pub fn to_le_bytes(&self, dtype: Dtype) -> Vec<u8> {
        match dtype {
            Dtype::F16 => self
                .values
                .iter()
                .flat_map(|v| f16::from_f32(*v).to_le_bytes())
                .collect(),
            Dtype::F32 => self.values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        }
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
            let bytes = e.to_le_bytes(dtype);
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
        let mut bytes = e.to_le_bytes(Dtype::F16);
        bytes[..2].copy_from_slice(&inf);
        assert!(Embedding::from_le_bytes(SHAPE, Dtype::F16, &bytes).is_err());
        assert_eq!("f16".parse::<Dtype>().unwrap(), Dtype::F16);
        assert!("bf16".parse::<Dtype>().is_err());
    }
}
