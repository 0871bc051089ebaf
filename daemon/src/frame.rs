//! The local API's framing (`docs/local-api.md`): every frame is
//!
//! ```text
//! header length u32 BE | payload length u32 BE | header (UTF-8 JSON object) | payload (bytes)
//! ```
//!
//! The header is at most [`MAX_HEADER`] bytes, the payload at most [`MAX_PAYLOAD`].

use std::io::{self, Read};

use serde_json::{Map, Value};
use tokio::io::{AsyncRead, AsyncReadExt};

/// Largest header accepted.
pub const MAX_HEADER: usize = 64 * 1024;
/// Largest payload accepted (the largest embedding, 256 x 96 f32, is 96 KiB).
pub const MAX_PAYLOAD: usize = 1 << 20;

/// One frame: a JSON object and optional bytes.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// The header.
    pub header: Map<String, Value>,
    /// The payload (an embedding's tensor, or empty).
    pub payload: Vec<u8>,
}

/// Encodes a frame.
pub fn encode(header: &Value, payload: &[u8]) -> Vec<u8> {
    let h = serde_json::to_vec(header).unwrap_or_else(|_| b"{}".to_vec());
    let mut out = Vec::with_capacity(8 + h.len() + payload.len());
    out.extend_from_slice(&(h.len() as u32).to_be_bytes());
    out.extend_from_slice(&(payload.len() as u32).to_be_bytes());
    out.extend_from_slice(&h);
    out.extend_from_slice(payload);
    out
}

fn lengths(prefix: [u8; 8]) -> io::Result<(usize, usize)> {
    let h = u32::from_be_bytes(prefix[..4].try_into().expect("4 bytes")) as usize;
    let p = u32::from_be_bytes(prefix[4..].try_into().expect("4 bytes")) as usize;
    if h > MAX_HEADER || p > MAX_PAYLOAD {
        return Err(io::Error::new(
            io::ErrorKind::InvalidData,
            format!("frame too large: header {h} bytes (max {MAX_HEADER}), payload {p} (max {MAX_PAYLOAD})"),
        ));
    }
    Ok((h, p))
}

fn parse(header: &[u8], payload: Vec<u8>) -> io::Result<Frame> {
    match serde_json::from_slice(header) {
        Ok(Value::Object(header)) => Ok(Frame { header, payload }),
        Ok(_) => Err(io::Error::new(
            io::ErrorKind::InvalidData,
            "frame header is not a JSON object",
        )),
        Err(e) => Err(io::Error::new(
            io::ErrorKind::InvalidData,
            format!("frame header is not JSON: {e}"),
        )),
    }
}

/// Reads one frame; `Ok(None)` at a clean end of stream.
pub async fn read_async<R: AsyncRead + Unpin>(r: &mut R) -> io::Result<Option<Frame>> {
    let mut prefix = [0u8; 8];
    match r.read_exact(&mut prefix).await {
        Ok(_) => {}
        Err(e) if e.kind() == io::ErrorKind::UnexpectedEof => return Ok(None),
        Err(e) => return Err(e),
    }
    let (h, p) = lengths(prefix)?;
    let mut header = vec![0u8; h];
    r.read_exact(&mut header).await?;
    let mut payload = vec![0u8; p];
    r.read_exact(&mut payload).await?;
    parse(&header, payload).map(Some)
}

/// Reads one frame, blocking; `Ok(None)` at a clean end of stream.
pub fn read_blocking<R: Read>(r: &mut R) -> io::Result<Option<Frame>> {
    let mut prefix = [0u8; 8];
    match r.read_exact(&mut prefix) {
        Ok(()) => {}
        Err(e) if e.kind() == io::ErrorKind::UnexpectedEof => return Ok(None),
        Err(e) => return Err(e),
    }
    let (h, p) = lengths(prefix)?;
    let mut header = vec![0u8; h];
    r.read_exact(&mut header)?;
    let mut payload = vec![0u8; p];
    r.read_exact(&mut payload)?;
    parse(&header, payload).map(Some)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn round_trip_and_limits() {
        let bytes = encode(&json!({"op": "status"}), &[1, 2, 3]);
        let f = read_blocking(&mut &bytes[..]).unwrap().unwrap();
        assert_eq!(f.header["op"], "status");
        assert_eq!(f.payload, vec![1, 2, 3]);
        assert!(read_blocking(&mut &[][..]).unwrap().is_none());
        let mut big = bytes.clone();
        big[4..8].copy_from_slice(&(MAX_PAYLOAD as u32 + 1).to_be_bytes());
        assert!(read_blocking(&mut &big[..]).is_err());
        let not_object = encode(&json!([1]), &[]);
        assert!(read_blocking(&mut &not_object[..]).is_err());
        assert!(read_blocking(&mut &bytes[..10]).is_err());
    }
}
