//! The local API's framing (`docs/local-api.md`): every frame is
//!
//! ```text
//! header length u32 BE | payload length u32 BE | header (UTF-8 JSON object) | payload (bytes)
//! ```
//!
//! The header is at most [`MAX_HEADER`] bytes, the payload at most [`MAX_PAYLOAD`]. The
//! header's fields are the [`crate::api`] types; a [`Frame`] keeps it as a JSON object so
//! that a server can name the request in its reply even when the rest does not decode.

use std::fmt;
use std::io::{self, Read};

use covis_protocol::message::{MAX_FEATURES, MAX_ROWS};
use serde::de::DeserializeOwned;
use serde::Serialize;
use serde_json::{Map, Value};

/// Largest header accepted.
pub const MAX_HEADER: usize = 64 * 1024;
/// Largest payload accepted: the largest tensor, 256 x 96 f32 (96 KiB). A server holds no
/// more than one frame of a client's at a time, so this bounds its read buffers.
pub const MAX_PAYLOAD: usize = MAX_ROWS as usize * MAX_FEATURES as usize * 4;
/// Bytes of the two length fields before the header.
pub const PREFIX_LEN: usize = 8;

/// One frame: a JSON object and optional bytes.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// The header.
    pub header: Map<String, Value>,
    /// The payload (an embedding's tensor, or empty).
    pub payload: Vec<u8>,
}

impl Frame {
    /// The header as the typed message `T`.
    pub fn decode<T: DeserializeOwned>(&self) -> Result<T, serde_json::Error> {
        T::deserialize(&Value::Object(self.header.clone()))
    }
}

/// Why a frame could not be read.
#[derive(Debug)]
pub enum FrameError {
    /// The stream failed or ended inside a frame.
    Io(io::Error),
    /// A length over [`MAX_HEADER`] or [`MAX_PAYLOAD`].
    TooLarge {
        /// The header length given.
        header: usize,
        /// The payload length given.
        payload: usize,
    },
    /// The header is not JSON.
    NotJson(serde_json::Error),
    /// The header is JSON but not an object.
    NotObject,
}

impl fmt::Display for FrameError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FrameError::Io(e) => write!(f, "{e}"),
            FrameError::TooLarge { header, payload } => write!(
                f,
                "frame too large: header {header} bytes (max {MAX_HEADER}), payload {payload} (max {MAX_PAYLOAD})"
            ),
            FrameError::NotJson(e) => write!(f, "frame header is not JSON: {e}"),
            FrameError::NotObject => f.write_str("frame header is not a JSON object"),
        }
    }
}

impl std::error::Error for FrameError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            FrameError::Io(e) => Some(e),
            FrameError::NotJson(e) => Some(e),
            _ => None,
        }
    }
}

impl From<io::Error> for FrameError {
    fn from(e: io::Error) -> FrameError {
        FrameError::Io(e)
    }
}

/// Encodes a frame. A header that cannot be serialized (never one of the [`crate::api`]
/// types) is sent as `{}`.
pub fn encode<H: Serialize + ?Sized>(header: &H, payload: &[u8]) -> Vec<u8> {
    let h = serde_json::to_vec(header).unwrap_or_else(|_| b"{}".to_vec());
    let mut out = Vec::with_capacity(PREFIX_LEN + h.len() + payload.len());
    out.extend_from_slice(&(h.len() as u32).to_be_bytes());
    out.extend_from_slice(&(payload.len() as u32).to_be_bytes());
    out.extend_from_slice(&h);
    out.extend_from_slice(payload);
    out
}

/// The header and payload lengths of a frame's prefix, checked against the limits.
pub fn lengths(prefix: [u8; PREFIX_LEN]) -> Result<(usize, usize), FrameError> {
    let [h0, h1, h2, h3, p0, p1, p2, p3] = prefix;
    let header = u32::from_be_bytes([h0, h1, h2, h3]) as usize;
    let payload = u32::from_be_bytes([p0, p1, p2, p3]) as usize;
    if header > MAX_HEADER || payload > MAX_PAYLOAD {
        return Err(FrameError::TooLarge { header, payload });
    }
    Ok((header, payload))
}

/// A frame from its header bytes and payload.
pub fn parse(header: &[u8], payload: Vec<u8>) -> Result<Frame, FrameError> {
    match serde_json::from_slice(header) {
        Ok(Value::Object(header)) => Ok(Frame { header, payload }),
        Ok(_) => Err(FrameError::NotObject),
        Err(e) => Err(FrameError::NotJson(e)),
    }
}

/// Reads one frame, blocking; `Ok(None)` at a clean end of stream.
pub fn read_blocking<R: Read>(r: &mut R) -> Result<Option<Frame>, FrameError> {
    let mut prefix = [0u8; PREFIX_LEN];
    match r.read_exact(&mut prefix) {
        Ok(()) => {}
        Err(e) if e.kind() == io::ErrorKind::UnexpectedEof => return Ok(None),
        Err(e) => return Err(e.into()),
    }
    let (h, p) = lengths(prefix)?;
    let mut header = vec![0u8; h];
    r.read_exact(&mut header)?;
    let mut payload = vec![0u8; p];
    r.read_exact(&mut payload)?;
    parse(&header, payload).map(Some)
}

/// Reads one frame on tokio; `Ok(None)` at a clean end of stream.
#[cfg(feature = "tokio")]
pub async fn read_async<R: tokio::io::AsyncRead + Unpin>(
    r: &mut R,
) -> Result<Option<Frame>, FrameError> {
    use tokio::io::AsyncReadExt;
    let mut prefix = [0u8; PREFIX_LEN];
    match r.read_exact(&mut prefix).await {
        Ok(_) => {}
        Err(e) if e.kind() == io::ErrorKind::UnexpectedEof => return Ok(None),
        Err(e) => return Err(e.into()),
    }
    let (h, p) = lengths(prefix)?;
    let mut header = vec![0u8; h];
    r.read_exact(&mut header).await?;
    let mut payload = vec![0u8; p];
    r.read_exact(&mut payload).await?;
    parse(&header, payload).map(Some)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn numbers_survive_a_round_trip_exactly() {
        // Found by the `frame` fuzz target: without serde_json's correctly rounded float
        // parser, 270e49 read, written and read again came back one unit off.
        let first = read_blocking(&mut &b"\0\0\0\x0f\0\0\0\0{\"on\":[270e49]}"[..])
            .unwrap()
            .unwrap();
        let again = encode(&first.header, &first.payload);
        let back = read_blocking(&mut &again[..]).unwrap().unwrap();
        assert_eq!(back, first);
    }

    #[test]
    fn round_trip_and_limits() {
        let bytes = encode(&json!({"op": "status"}), &[1, 2, 3]);
        assert_eq!(&bytes[..8], &[0, 0, 0, 15, 0, 0, 0, 3]);
        let f = read_blocking(&mut &bytes[..]).unwrap().unwrap();
        assert_eq!(f.header["op"], "status");
        assert_eq!(f.payload, vec![1, 2, 3]);
        assert!(read_blocking(&mut &[][..]).unwrap().is_none());
        let mut big = bytes.clone();
        big[4..8].copy_from_slice(&(MAX_PAYLOAD as u32 + 1).to_be_bytes());
        assert!(matches!(
            read_blocking(&mut &big[..]),
            Err(FrameError::TooLarge { .. })
        ));
        let not_object = encode(&json!([1]), &[]);
        assert!(matches!(
            read_blocking(&mut &not_object[..]),
            Err(FrameError::NotObject)
        ));
        let mut not_json = bytes.clone();
        not_json[8] = b'x';
        assert!(matches!(
            read_blocking(&mut &not_json[..]),
            Err(FrameError::NotJson(_))
        ));
        assert!(matches!(
            read_blocking(&mut &bytes[..10]),
            Err(FrameError::Io(_))
        ));
    }
}
