//! `covis-tensor`: the one definition of an embedding tensor's element type ([`Dtype`]) and
//! shape ([`EmbeddingShape`]: S rows of F features, row-major), shared by `covis-protocol`
//! (which carries tensors) and `covis-inference` (which runs models on them). Neither of
//! those may depend on the other, so the vocabulary they share lives here, with no
//! dependencies of its own.
//!
//! Invariant: a [`Dtype`]'s name (`f16`, `f32`, `u8`) is its one spelling everywhere: the
//! local API, configuration, command lines and docs.

#![no_std]

use core::fmt;
use core::str::FromStr;

/// The element type of an embedding tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "lowercase"))]
pub enum Dtype {
    /// IEEE 754 half precision, 2 bytes (the deployed CoViS-Net embeddings).
    F16,
    /// IEEE 754 single precision, 4 bytes.
    F32,
    /// Unsigned bytes; value = scale\[f\] * byte + offset\[f\] for feature f (the
    /// quantization travels with the tensor).
    U8,
}

impl Dtype {
    /// Every element type.
    pub const ALL: [Dtype; 3] = [Dtype::F16, Dtype::F32, Dtype::U8];

    /// Bytes per element.
    pub const fn size(self) -> usize {
        match self {
            Dtype::F16 => 2,
            Dtype::F32 => 4,
            Dtype::U8 => 1,
        }
    }

    /// The element type's name: `f16`, `f32` or `u8`.
    pub const fn name(self) -> &'static str {
        match self {
            Dtype::F16 => "f16",
            Dtype::F32 => "f32",
            Dtype::U8 => "u8",
        }
    }
}

impl fmt::Display for Dtype {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A name that is not an element type's.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct UnknownDtype;

impl fmt::Display for UnknownDtype {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("unknown dtype (expected f16, f32 or u8)")
    }
}

impl core::error::Error for UnknownDtype {}

impl FromStr for Dtype {
    type Err = UnknownDtype;

    fn from_str(s: &str) -> Result<Dtype, UnknownDtype> {
        Dtype::ALL
            .into_iter()
            .find(|d| d.name() == s)
            .ok_or(UnknownDtype)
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
    pub const fn len(self) -> usize {
        self.rows * self.features
    }

    /// True when S or F is zero.
    pub const fn is_empty(self) -> bool {
        self.len() == 0
    }

    /// Bytes of the tensor in `dtype` (S * F * element size).
    pub const fn byte_len(self, dtype: Dtype) -> usize {
        self.len() * dtype.size()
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_back_and_sizes_are_the_elements() {
        for d in Dtype::ALL {
            assert_eq!(d.name().parse::<Dtype>(), Ok(d));
        }
        assert_eq!("bf16".parse::<Dtype>(), Err(UnknownDtype));
        assert_eq!(
            Dtype::ALL.map(Dtype::size),
            [2, 4, 1],
            "f16, f32 and u8 element sizes"
        );
        assert_eq!(EmbeddingShape::DEPLOYED.byte_len(Dtype::F16), 6144);
        assert!(EmbeddingShape {
            rows: 0,
            features: 24
        }
        .is_empty());
    }
}
