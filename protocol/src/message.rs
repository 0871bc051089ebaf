//! The embedding message that the fragments of one sequence number carry.
//!
//! Layout (integers big-endian, floats IEEE 754 little-endian like the tensor):
//!
//! ```text
//! offset size      field
//!  0     4         message length M in bytes, this field included
//!  4     2         stream id
//!  6     8         capture time, microseconds of the sender's network time
//! 14     1         dtype: 1 = f16, 2 = f32, 3 = u8 with per-feature scale and offset
//! 15     2         S (rows), 1..=256
//! 17     2         F (features), 1..=96
//! 19     1         model id length L, 1..=32
//! 20     L         model id, printable ASCII (0x21..=0x7e)
//! 20+L   8F        u8 only: per feature, scale (f32) then offset (f32)
//! ...    S*F*size  tensor, row-major, little-endian
//! M      ...       zero padding up to k * shard length
//! ```
//!
//! Invariant: an [`Embedding`] always satisfies every rule above (it can only be built
//! through [`Embedding::new`] or [`decode`]), so [`encode`] cannot fail for lack of
//! validity, only for lack of room.

use core::fmt;

use crate::wire::{be_u16, be_u32, be_u64};
use crate::DropReason;

/// Byte offsets of the message's fixed fields (the table above).
mod field {
    use core::ops::Range;

    pub(crate) const LENGTH: Range<usize> = 0..4;
    pub(crate) const STREAM: Range<usize> = 4..6;
    pub(crate) const CAPTURE_TIME: Range<usize> = 6..14;
    pub(crate) const DTYPE: usize = 14;
    pub(crate) const ROWS: Range<usize> = 15..17;
    pub(crate) const FEATURES: Range<usize> = 17..19;
    pub(crate) const MODEL_ID_LEN: usize = 19;
    /// The model id starts here; quantisation and tensor follow it.
    pub(crate) const MODEL_ID: usize = 20;
    /// Length of one feature's quantisation: scale then offset, f32 each.
    pub(crate) const QUANTIZATION_LEN: usize = 8;
}

/// The largest S (rows) an embedding may have.
pub const MAX_ROWS: u16 = 256;
/// The largest F (features) an embedding may have.
pub const MAX_FEATURES: u16 = 96;
/// The longest model id in bytes.
pub const MAX_MODEL_ID_LEN: usize = 32;
/// Length of the message fields before the model id.
pub const MESSAGE_FIXED_LEN: usize = field::MODEL_ID;
/// The longest possible encoded message (f32, S = 256, F = 96, longest model id).
pub const MAX_MESSAGE_LEN: usize =
    MESSAGE_FIXED_LEN + MAX_MODEL_ID_LEN + MAX_ROWS as usize * MAX_FEATURES as usize * 4;

pub use covis_tensor::Dtype;

/// A dtype's code on the wire (the message's dtype byte).
fn dtype_code(dtype: Dtype) -> u8 {
    match dtype {
        Dtype::F16 => 1,
        Dtype::F32 => 2,
        Dtype::U8 => 3,
    }
}

/// The dtype for a wire code.
fn dtype_from_code(code: u8) -> Option<Dtype> {
    Dtype::ALL.into_iter().find(|&d| dtype_code(d) == code)
}

/// A model identifier such as `oyu1brtpe18`: 1 to 32 printable ASCII bytes, no spaces.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct ModelId {
    len: u8,
    bytes: [u8; MAX_MODEL_ID_LEN],
}

impl ModelId {
    /// Checks and wraps a model id.
    pub fn new(id: &str) -> Result<ModelId, EmbeddingError> {
        Self::from_bytes(id.as_bytes()).ok_or(EmbeddingError::BadModelId)
    }

    fn from_bytes(id: &[u8]) -> Option<ModelId> {
        if id.is_empty() || id.len() > MAX_MODEL_ID_LEN || !id.iter().all(u8::is_ascii_graphic) {
            return None;
        }
        let mut bytes = [0u8; MAX_MODEL_ID_LEN];
        bytes[..id.len()].copy_from_slice(id);
        Some(ModelId {
            len: id.len() as u8,
            bytes,
        })
    }

    /// The id as a string.
    pub fn as_str(&self) -> &str {
        // Only ASCII is ever stored, so this cannot fail.
        core::str::from_utf8(&self.bytes[..usize::from(self.len)]).unwrap_or("")
    }
}

impl fmt::Debug for ModelId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

impl fmt::Display for ModelId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Per-feature dequantisation of a u8 tensor: value = scale * byte + offset.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Quantization {
    /// Multiplier.
    pub scale: f32,
    /// Additive offset.
    pub offset: f32,
}

/// Why an embedding could not be built.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EmbeddingError {
    /// The model id is empty, longer than 32 bytes or not printable ASCII.
    BadModelId,
    /// S is 0 or above 256, or F is 0 or above 96.
    BadShape,
    /// The tensor's byte count is not S x F x the dtype's size.
    TensorSizeMismatch {
        /// S x F x size.
        expected: usize,
        /// What was given.
        actual: usize,
    },
    /// u8 needs exactly F finite (scale, offset) pairs; other dtypes need none.
    BadQuantization,
}

impl fmt::Display for EmbeddingError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            EmbeddingError::BadModelId => {
                f.write_str("model id must be 1 to 32 printable ASCII bytes without spaces")
            }
            EmbeddingError::BadShape => write!(
                f,
                "shape must be S in 1..={MAX_ROWS} rows and F in 1..={MAX_FEATURES} features"
            ),
            EmbeddingError::TensorSizeMismatch { expected, actual } => write!(
                f,
                "tensor has {actual} bytes but S x F x dtype size is {expected}"
            ),
            EmbeddingError::BadQuantization => f.write_str(
                "a u8 tensor needs one finite (scale, offset) pair per feature; f16 and f32 need none",
            ),
        }
    }
}

impl std::error::Error for EmbeddingError {}

/// One image embedding with its metadata, always valid (see the module invariant).
#[derive(Clone, Debug, PartialEq)]
pub struct Embedding {
    stream: u16,
    capture_time_us: u64,
    model_id: ModelId,
    dtype: Dtype,
    rows: u16,
    features: u16,
    quantization: Vec<Quantization>,
    tensor: Vec<u8>,
}

impl Embedding {
    /// Builds an embedding after checking shape, tensor size and quantisation.
    ///
    /// `capture_time_us` is in the sender's network time; `quantization` must hold one pair
    /// per feature for [`Dtype::U8`] and be empty otherwise.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        stream: u16,
        capture_time_us: u64,
        model_id: ModelId,
        dtype: Dtype,
        rows: u16,
        features: u16,
        quantization: Vec<Quantization>,
        tensor: Vec<u8>,
    ) -> Result<Embedding, EmbeddingError> {
        if rows == 0 || rows > MAX_ROWS || features == 0 || features > MAX_FEATURES {
            return Err(EmbeddingError::BadShape);
        }
        let expected = usize::from(rows) * usize::from(features) * dtype.size();
        if tensor.len() != expected {
            return Err(EmbeddingError::TensorSizeMismatch {
                expected,
                actual: tensor.len(),
            });
        }
        let quantization_ok = match dtype {
            Dtype::U8 => {
                quantization.len() == usize::from(features)
                    && quantization
                        .iter()
                        .all(|q| q.scale.is_finite() && q.offset.is_finite())
            }
            Dtype::F16 | Dtype::F32 => quantization.is_empty(),
        };
        if !quantization_ok {
            return Err(EmbeddingError::BadQuantization);
        }
        Ok(Embedding {
            stream,
            capture_time_us,
            model_id,
            dtype,
            rows,
            features,
            quantization,
            tensor,
        })
    }

    /// The stream id (a robot may publish several streams, e.g. one per camera).
    pub fn stream(&self) -> u16 {
        self.stream
    }
    /// Capture time in microseconds of the sender's network time.
    pub fn capture_time_us(&self) -> u64 {
        self.capture_time_us
    }
    /// The model that produced the embedding.
    pub fn model_id(&self) -> ModelId {
        self.model_id
    }
    /// The element type.
    pub fn dtype(&self) -> Dtype {
        self.dtype
    }
    /// S, the number of rows.
    pub fn rows(&self) -> u16 {
        self.rows
    }
    /// F, the number of features per row.
    pub fn features(&self) -> u16 {
        self.features
    }
    /// Per-feature dequantisation (u8 only; empty otherwise).
    pub fn quantization(&self) -> &[Quantization] {
        &self.quantization
    }
    /// The tensor bytes, row-major, little-endian.
    pub fn tensor(&self) -> &[u8] {
        &self.tensor
    }
    /// Consumes the embedding, returning the tensor bytes.
    pub fn into_tensor(self) -> Vec<u8> {
        self.tensor
    }

    /// Whether every tensor value is finite: no f16 or f32 NaN or infinity (an exponent of
    /// all ones). A u8 tensor always is: its quantisation is checked finite when built.
    pub fn is_finite(&self) -> bool {
        let Some((lane, mask)) = exponent_mask(self.dtype) else {
            return true;
        };
        // This runs on every message sent and received, so eight bytes at a time: per
        // lane, t = (bits & mask) ^ mask is zero exactly when the exponent is all ones, and
        // (t - 1) & !t has the lane's top bit set exactly when t is zero (t's own top bit is
        // clear, so no lane borrows unless a lane below it is zero: the answer is exact).
        let spread = |x: u64| (0..8 / lane).fold(0u64, |w, i| w | x << (i * lane * 8));
        let (mask_word, ones, tops) = (spread(mask), spread(1), spread(1 << (lane * 8 - 1)));
        let (words, rest) = self.tensor.as_chunks::<8>();
        let full = words.iter().fold(false, |any, word| {
            let t = (u64::from_le_bytes(*word) & mask_word) ^ mask_word;
            any | (t.wrapping_sub(ones) & !t & tops != 0)
        });
        !full && exponent_full_at(rest, lane, mask).is_none()
    }

    /// The index of the first NaN or infinite tensor value, if any (the slow path behind
    /// [`Embedding::is_finite`], for saying which element it was).
    pub fn first_non_finite(&self) -> Option<usize> {
        if self.is_finite() {
            return None;
        }
        let (lane, mask) = exponent_mask(self.dtype)?;
        exponent_full_at(&self.tensor, lane, mask)
    }

    /// Length of the encoded message.
    pub fn encoded_len(&self) -> usize {
        MESSAGE_FIXED_LEN
            + usize::from(self.model_id.len)
            + field::QUANTIZATION_LEN * self.quantization.len()
            + self.tensor.len()
    }
}

/// Writes `embedding` as a message at the start of `out`, returning its length, or `None`
/// if `out` is shorter than [`Embedding::encoded_len`].
#[must_use]
pub fn encode(embedding: &Embedding, out: &mut [u8]) -> Option<usize> {
    let len = embedding.encoded_len();
    let b = out.get_mut(..len)?;
    let id_len = usize::from(embedding.model_id.len);
    b[field::LENGTH].copy_from_slice(&(len as u32).to_be_bytes()); // len <= MAX_MESSAGE_LEN
    b[field::STREAM].copy_from_slice(&embedding.stream.to_be_bytes());
    b[field::CAPTURE_TIME].copy_from_slice(&embedding.capture_time_us.to_be_bytes());
    b[field::DTYPE] = dtype_code(embedding.dtype);
    b[field::ROWS].copy_from_slice(&embedding.rows.to_be_bytes());
    b[field::FEATURES].copy_from_slice(&embedding.features.to_be_bytes());
    b[field::MODEL_ID_LEN] = embedding.model_id.len;
    let mut at = field::MODEL_ID + id_len;
    b[field::MODEL_ID..at].copy_from_slice(&embedding.model_id.bytes[..id_len]);
    for (q, out) in embedding
        .quantization
        .iter()
        .zip(b[at..].chunks_exact_mut(field::QUANTIZATION_LEN))
    {
        let (scale, offset) = out.split_at_mut(4);
        scale.copy_from_slice(&q.scale.to_le_bytes());
        offset.copy_from_slice(&q.offset.to_le_bytes());
    }
    at += field::QUANTIZATION_LEN * embedding.quantization.len();
    b[at..].copy_from_slice(&embedding.tensor);
    Some(len)
}

/// Decodes a reassembled message (`bytes` is the whole data area, padding included).
///
/// Everything is checked: the length field against the data area, the padding is zero,
/// dtype, shape, model id, quantisation, and the tensor byte count against S x F x dtype
/// ([`DropReason::TensorSizeMismatch`]); any other fault is [`DropReason::MalformedMessage`].
pub fn decode(bytes: &[u8]) -> Result<Embedding, DropReason> {
    use DropReason::MalformedMessage as Bad;
    let fixed = bytes.get(..MESSAGE_FIXED_LEN).ok_or(Bad)?;
    let len = usize::try_from(be_u32(&fixed[field::LENGTH])).map_err(|_| Bad)?;
    if len < MESSAGE_FIXED_LEN || len > bytes.len() || bytes[len..].iter().any(|&b| b != 0) {
        return Err(Bad);
    }
    let stream = be_u16(&fixed[field::STREAM]);
    let capture_time_us = be_u64(&fixed[field::CAPTURE_TIME]);
    let dtype = dtype_from_code(fixed[field::DTYPE]).ok_or(Bad)?;
    let rows = be_u16(&fixed[field::ROWS]);
    let features = be_u16(&fixed[field::FEATURES]);
    if rows == 0 || rows > MAX_ROWS || features == 0 || features > MAX_FEATURES {
        return Err(Bad);
    }
    let id_len = usize::from(fixed[field::MODEL_ID_LEN]);
    let msg = &bytes[..len];
    let mut at = field::MODEL_ID + id_len;
    let model_id = msg
        .get(field::MODEL_ID..at)
        .and_then(ModelId::from_bytes)
        .ok_or(Bad)?;
    let mut quantization = Vec::new();
    if dtype == Dtype::U8 {
        let q_len = field::QUANTIZATION_LEN * usize::from(features);
        let q = msg.get(at..at + q_len).ok_or(Bad)?;
        quantization.extend(
            q.chunks_exact(field::QUANTIZATION_LEN)
                .map(|c| Quantization {
                    scale: f32::from_le_bytes([c[0], c[1], c[2], c[3]]),
                    offset: f32::from_le_bytes([c[4], c[5], c[6], c[7]]),
                }),
        );
        at += q.len();
    }
    let tensor = msg.get(at..).ok_or(Bad)?.to_vec();
    Embedding::new(
        stream,
        capture_time_us,
        model_id,
        dtype,
        rows,
        features,
        quantization,
        tensor,
    )
    .map_err(|e| match e {
        EmbeddingError::TensorSizeMismatch { .. } => DropReason::TensorSizeMismatch,
        _ => Bad,
    })
}

/// An f16 or f32 tensor's lane size in bytes and the mask of its exponent bits (NaN or
/// infinity: all of them set); `None` for u8, whose values are always finite.
fn exponent_mask(dtype: Dtype) -> Option<(usize, u64)> {
    match dtype {
        Dtype::F16 => Some((2, 0x7c00)),
        Dtype::F32 => Some((4, 0x7f80_0000)),
        Dtype::U8 => None,
    }
}

/// The index of the first little-endian `lane`-byte value in `bytes` whose `mask` bits are
/// all set.
fn exponent_full_at(bytes: &[u8], lane: usize, mask: u64) -> Option<usize> {
    bytes.chunks_exact(lane).position(|v| {
        let bits = v.iter().rev().fold(0u64, |w, &b| w << 8 | u64::from(b));
        bits & mask == mask
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    #[test]
    fn non_finite_elements_are_found_wherever_they_are() {
        let tensor_of = |dtype: Dtype, element: &[u8], at: usize| {
            let size = dtype.size();
            let mut t = vec![0u8; 4 * 3 * size];
            // Largest finite values everywhere else.
            for c in t.chunks_exact_mut(size) {
                match dtype {
                    Dtype::F16 => c.copy_from_slice(&0x7bffu16.to_le_bytes()),
                    _ => c.copy_from_slice(&f32::MAX.to_le_bytes()),
                }
            }
            t[at * size..(at + 1) * size].copy_from_slice(element);
            Embedding::new(0, 0, ModelId::new("m").unwrap(), dtype, 4, 3, Vec::new(), t).unwrap()
        };
        let f16_inf = 0x7c00u16.to_le_bytes();
        let f16_nan = 0xfe01u16.to_le_bytes();
        let f16_max = 0xfbffu16.to_le_bytes();
        for at in [0, 5, 11] {
            assert!(
                !tensor_of(Dtype::F16, &f16_inf, at).is_finite(),
                "f16 inf at {at}"
            );
            assert!(
                !tensor_of(Dtype::F16, &f16_nan, at).is_finite(),
                "f16 nan at {at}"
            );
            assert!(
                tensor_of(Dtype::F16, &f16_max, at).is_finite(),
                "f16 -max at {at}"
            );
            let inf = f32::NEG_INFINITY.to_le_bytes();
            let nan = f32::NAN.to_le_bytes();
            assert!(
                !tensor_of(Dtype::F32, &inf, at).is_finite(),
                "f32 -inf at {at}"
            );
            assert!(
                !tensor_of(Dtype::F32, &nan, at).is_finite(),
                "f32 nan at {at}"
            );
            let min = f32::MIN_POSITIVE.to_le_bytes();
            assert!(
                tensor_of(Dtype::F32, &min, at).is_finite(),
                "f32 min at {at}"
            );
        }
    }

    #[test]
    fn the_word_at_a_time_check_agrees_with_each_value_on_its_own() {
        // Every f16 bit pattern, and f32 patterns around the exponent's edges, at each
        // position of a tensor whose length is not a multiple of eight bytes (so both the
        // word loop and the remainder are exercised), among finite neighbours with high bits.
        let check = |dtype: Dtype, value: &[u8], elements: usize, at: usize, finite: bool| {
            let size = dtype.size();
            let mut t: Vec<u8> = (0..elements * size)
                .map(|i| 0x3b ^ (i as u8 & 0x83))
                .collect();
            t[at * size..(at + 1) * size].copy_from_slice(value);
            let e = Embedding::new(
                0,
                0,
                ModelId::new("m").unwrap(),
                dtype,
                elements as u16,
                1,
                Vec::new(),
                t,
            )
            .unwrap();
            assert_eq!(e.is_finite(), finite, "{dtype:?} {value:02x?} at {at}");
            assert_eq!(e.first_non_finite(), (!finite).then_some(at));
        };
        for bits in 0..=u16::MAX {
            let finite = bits & 0x7c00 != 0x7c00;
            for at in [0, 3, 4] {
                check(Dtype::F16, &bits.to_le_bytes(), 5, at, finite);
            }
        }
        for exponent in [0u32, 1, 0xfe, 0xff] {
            for low in [0u32, 1, 0x40_0000, 0x7f_ffff] {
                let bits = exponent << 23 | low | (low & 1) << 31;
                for at in [0, 1, 2] {
                    check(Dtype::F32, &bits.to_le_bytes(), 3, at, exponent != 0xff);
                }
            }
        }
    }

    /// A 128 x 24 f16 embedding like the deployed CoViS-Net model's, with a recognisable
    /// byte pattern.
    pub(crate) fn covis_embedding(capture_time_us: u64) -> Embedding {
        let tensor = (0..128 * 24 * 2).map(|i| (i * 7 + 3) as u8).collect();
        Embedding::new(
            3,
            capture_time_us,
            ModelId::new("oyu1brtpe18").unwrap(),
            Dtype::F16,
            128,
            24,
            Vec::new(),
            tensor,
        )
        .unwrap()
    }

    fn u8_embedding() -> Embedding {
        let q = (0..4)
            .map(|f| Quantization {
                scale: 0.5 + f as f32,
                offset: -1.0,
            })
            .collect();
        Embedding::new(
            1,
            9,
            ModelId::new("q").unwrap(),
            Dtype::U8,
            2,
            4,
            q,
            vec![1, 2, 3, 4, 5, 6, 7, 8],
        )
        .unwrap()
    }

    fn round_trip(e: &Embedding, padding: usize) -> Result<Embedding, DropReason> {
        let mut buf = vec![0u8; e.encoded_len() + padding];
        assert_eq!(encode(e, &mut buf), Some(e.encoded_len()));
        decode(&buf)
    }

    #[test]
    fn layout_of_each_field() {
        let e = u8_embedding();
        let mut buf = vec![0u8; e.encoded_len()];
        encode(&e, &mut buf).unwrap();
        assert_eq!(&buf[0..4], &(e.encoded_len() as u32).to_be_bytes());
        assert_eq!(&buf[4..6], &[0, 1]);
        assert_eq!(&buf[6..14], &9u64.to_be_bytes());
        assert_eq!(buf[14], 3);
        assert_eq!(&buf[15..17], &[0, 2]);
        assert_eq!(&buf[17..19], &[0, 4]);
        assert_eq!(buf[19], 1);
        assert_eq!(buf[20], b'q');
        assert_eq!(&buf[21..25], &0.5f32.to_le_bytes());
        assert_eq!(&buf[25..29], &(-1.0f32).to_le_bytes());
        assert_eq!(&buf[buf.len() - 8..], &[1, 2, 3, 4, 5, 6, 7, 8]);
    }

    #[test]
    fn round_trips_with_and_without_padding() {
        for e in [covis_embedding(123_456), u8_embedding()] {
            assert_eq!(round_trip(&e, 0).as_ref(), Ok(&e));
            assert_eq!(round_trip(&e, 17).as_ref(), Ok(&e));
        }
        assert_eq!(covis_embedding(0).encoded_len(), 20 + 11 + 6144);
    }

    #[test]
    fn construction_checks() {
        let id = ModelId::new("m").unwrap();
        let mk = |dtype, rows, features, q: Vec<Quantization>, n| {
            Embedding::new(0, 0, id, dtype, rows, features, q, vec![0; n])
        };
        assert_eq!(
            mk(Dtype::F16, 0, 1, vec![], 0),
            Err(EmbeddingError::BadShape)
        );
        assert_eq!(
            mk(Dtype::F16, 257, 1, vec![], 514),
            Err(EmbeddingError::BadShape)
        );
        assert_eq!(
            mk(Dtype::F16, 1, 97, vec![], 194),
            Err(EmbeddingError::BadShape)
        );
        assert_eq!(
            mk(Dtype::F32, 2, 3, vec![], 23),
            Err(EmbeddingError::TensorSizeMismatch {
                expected: 24,
                actual: 23
            })
        );
        let q = Quantization {
            scale: 1.0,
            offset: 0.0,
        };
        assert_eq!(
            mk(Dtype::U8, 1, 2, vec![q], 2),
            Err(EmbeddingError::BadQuantization)
        );
        assert_eq!(
            mk(Dtype::F16, 1, 1, vec![q], 2),
            Err(EmbeddingError::BadQuantization)
        );
        let nan = Quantization {
            scale: f32::NAN,
            offset: 0.0,
        };
        assert_eq!(
            mk(Dtype::U8, 1, 1, vec![nan], 1),
            Err(EmbeddingError::BadQuantization)
        );
        assert!(mk(
            Dtype::F32,
            MAX_ROWS,
            MAX_FEATURES,
            vec![],
            MAX_ROWS as usize * 96 * 4
        )
        .is_ok());
        assert_eq!(ModelId::new(""), Err(EmbeddingError::BadModelId));
        assert_eq!(ModelId::new("a b"), Err(EmbeddingError::BadModelId));
        assert_eq!(
            ModelId::new(&"x".repeat(33)),
            Err(EmbeddingError::BadModelId)
        );
        assert_eq!(ModelId::new(&"x".repeat(32)).unwrap().as_str().len(), 32);
    }

    #[test]
    fn decode_rejections() {
        let e = covis_embedding(5);
        let mut good = vec![0u8; e.encoded_len() + 4];
        encode(&e, &mut good).unwrap();
        let bad = |f: &dyn Fn(&mut Vec<u8>)| {
            let mut b = good.clone();
            f(&mut b);
            decode(&b)
        };
        use DropReason::{MalformedMessage, TensorSizeMismatch};
        assert_eq!(decode(&good[..10]), Err(MalformedMessage));
        assert_eq!(
            bad(&|b| b[3] = b[3].wrapping_add(20)),
            Err(MalformedMessage)
        ); // past the data
        assert_eq!(bad(&|b| *b.last_mut().unwrap() = 1), Err(MalformedMessage)); // padding
        assert_eq!(bad(&|b| b[14] = 7), Err(MalformedMessage)); // dtype
        assert_eq!(
            bad(&|b| b[15..17].copy_from_slice(&[1, 1])),
            Err(MalformedMessage)
        ); // S
        assert_eq!(
            bad(&|b| b[17..19].copy_from_slice(&[0, 0])),
            Err(MalformedMessage)
        ); // F
        assert_eq!(bad(&|b| b[19] = 0), Err(MalformedMessage)); // model id length
        assert_eq!(bad(&|b| b[20] = b' '), Err(MalformedMessage)); // model id byte
        assert_eq!(
            bad(&|b| b[17..19].copy_from_slice(&[0, 23])),
            Err(TensorSizeMismatch)
        );
    }
}
