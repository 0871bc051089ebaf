//! Sealing and opening datagrams: XChaCha20-Poly1305 under the swarm key, or, only when
//! explicitly chosen, an unauthenticated CRC-32.
//!
//! Sealed: the 32-byte header is the associated data, the body is encrypted, and the
//! 16-byte tag is the trailer. The 24-byte nonce is header bytes 8..28 (node id, boot epoch,
//! datagram counter) followed by four zero bytes, so it never repeats as long as no
//! (node id, boot epoch, counter) triple does; `docs/protocol.md` argues why.
//!
//! Invariant: [`Sealer::open`] returns a body only if the trailer verifies; nothing here
//! panics on any input.

use core::fmt;

use chacha20poly1305::aead::inout::InOutBuf;
use chacha20poly1305::{AeadInOut, KeyInit, Tag, XChaCha20Poly1305, XNonce};

use crate::wire::{be_u32, field, Header, CRC_LEN, HEADER_LEN, TAG_LEN};
use crate::DropReason;

/// Length of a swarm key in bytes.
pub const KEY_LEN: usize = 32;

/// The secret every robot of a team shares. Its `Debug` output never shows the key.
#[derive(Clone, PartialEq, Eq)]
pub struct SwarmKey([u8; KEY_LEN]);

impl SwarmKey {
    /// Wraps 32 key bytes.
    pub fn from_bytes(bytes: [u8; KEY_LEN]) -> SwarmKey {
        SwarmKey(bytes)
    }

    /// The key bytes.
    pub fn as_bytes(&self) -> &[u8; KEY_LEN] {
        &self.0
    }

    /// Parses a key file: 64 hexadecimal digits, optionally surrounded by whitespace.
    pub fn parse_key_file(contents: &[u8]) -> Result<SwarmKey, KeyFileError> {
        let text = contents.trim_ascii();
        if text.len() != 2 * KEY_LEN {
            return Err(KeyFileError::WrongLength(text.len()));
        }
        let mut key = [0u8; KEY_LEN];
        for (byte, pair) in key.iter_mut().zip(text.chunks_exact(2)) {
            let digit = |c: u8| (c as char).to_digit(16).ok_or(KeyFileError::NotHex);
            *byte = (digit(pair[0])? * 16 + digit(pair[1])?) as u8;
        }
        Ok(SwarmKey(key))
    }

    /// The key as a key file's contents: 64 lowercase hexadecimal digits and a newline.
    pub fn to_key_file(&self) -> String {
        let mut s: String = self.0.iter().map(|b| format!("{b:02x}")).collect();
        s.push('\n');
        s
    }
}

impl fmt::Debug for SwarmKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("SwarmKey(<redacted>)")
    }
}

/// Why a key file was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KeyFileError {
    /// Not 64 characters once whitespace is trimmed (the length found).
    WrongLength(usize),
    /// A character is not a hexadecimal digit.
    NotHex,
}

impl fmt::Display for KeyFileError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            KeyFileError::WrongLength(n) => write!(
                f,
                "a swarm key file holds 64 hexadecimal digits, this one holds {n} characters"
            ),
            KeyFileError::NotHex => f.write_str("a swarm key file holds only hexadecimal digits"),
        }
    }
}

impl std::error::Error for KeyFileError {}

/// How datagrams are protected.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Auth {
    /// Authenticated and encrypted under the swarm key (the default everywhere).
    SwarmKey(SwarmKey),
    /// INSECURE: no authentication and no encryption, only a CRC-32 against corruption.
    /// Anyone in radio range can read the embeddings and forge datagrams. Exists for
    /// debugging with packet captures; choose it only explicitly.
    Insecure,
}

/// Seals outgoing and opens incoming datagrams for one [`Auth`] mode.
pub(crate) struct Sealer {
    cipher: Option<XChaCha20Poly1305>,
}

impl Sealer {
    pub(crate) fn new(auth: &Auth) -> Sealer {
        let cipher = match auth {
            Auth::SwarmKey(key) => Some(XChaCha20Poly1305::new(&(*key.as_bytes()).into())),
            Auth::Insecure => None,
        };
        Sealer { cipher }
    }

    /// Whether outgoing datagrams are sealed.
    pub(crate) fn seals(&self) -> bool {
        self.cipher.is_some()
    }

    /// Length of the trailer this mode appends.
    pub(crate) fn trailer_len(&self) -> usize {
        if self.seals() {
            TAG_LEN
        } else {
            CRC_LEN
        }
    }

    /// Protects a datagram whose header and plaintext body are already in
    /// `datagram[..HEADER_LEN + body_len]` and writes the trailer after them. Returns the
    /// datagram's length, or `None` if `datagram` has no room for the trailer.
    pub(crate) fn seal(&self, datagram: &mut [u8], body_len: usize) -> Option<usize> {
        let end = HEADER_LEN + body_len;
        let total = end + self.trailer_len();
        let datagram = datagram.get_mut(..total)?;
        match &self.cipher {
            Some(cipher) => {
                let (header, rest) = datagram.split_at_mut(HEADER_LEN);
                let (body, trailer) = rest.split_at_mut(body_len);
                let tag = cipher
                    .encrypt_inout_detached(&nonce(header), header, body.into())
                    .ok()?;
                trailer.copy_from_slice(&tag);
            }
            None => {
                let crc = crc32fast::hash(&datagram[..end]);
                datagram[end..].copy_from_slice(&crc.to_be_bytes());
            }
        }
        Some(total)
    }

    /// Verifies `datagram` (whose header parsed as `header`) and returns its plaintext body,
    /// decrypted into `scratch` when sealed.
    pub(crate) fn open<'a>(
        &self,
        header: &Header,
        datagram: &'a [u8],
        scratch: &'a mut [u8],
    ) -> Result<&'a [u8], DropReason> {
        if header.sealed != self.seals() {
            return Err(DropReason::AuthModeMismatch);
        }
        let body_end = datagram
            .len()
            .checked_sub(header.trailer_len())
            .filter(|&end| end >= HEADER_LEN)
            .ok_or(DropReason::Truncated)?;
        let (covered, trailer) = datagram.split_at(body_end);
        match &self.cipher {
            Some(cipher) => {
                let body = &covered[HEADER_LEN..];
                let out = scratch.get_mut(..body.len()).ok_or(DropReason::Oversized)?;
                let tag = Tag::try_from(trailer).map_err(|_| DropReason::Truncated)?;
                let buf = InOutBuf::new(body, out).map_err(|_| DropReason::Oversized)?;
                cipher
                    .decrypt_inout_detached(&nonce(covered), &covered[..HEADER_LEN], buf, &tag)
                    .map_err(|_| DropReason::AuthFailed)?;
                Ok(&scratch[..body.len()])
            }
            None => {
                let expected = be_u32(trailer);
                if crc32fast::hash(covered) != expected {
                    return Err(DropReason::BadChecksum);
                }
                Ok(&covered[HEADER_LEN..])
            }
        }
    }
}

/// Writes a whole datagram into `out`: `header` (its `sealed` flag must say whether `auth`
/// seals), then `body` protected under `auth`. Returns its length, or `None` if `out` is
/// too short or the flag disagrees. The endpoint writes its datagrams the same way; this is
/// for tools that craft them (test vectors, fuzz corpora, fault injectors).
#[must_use]
pub fn write_datagram(auth: &Auth, header: &Header, body: &[u8], out: &mut [u8]) -> Option<usize> {
    let sealer = Sealer::new(auth);
    if header.sealed != sealer.seals() {
        return None;
    }
    header.emit(out)?;
    out.get_mut(HEADER_LEN..HEADER_LEN + body.len())?
        .copy_from_slice(body);
    sealer.seal(out, body.len())
}

/// The nonce for the datagram whose header starts `header`: node id, boot epoch and
/// counter (bytes 8..28), then four zeros.
fn nonce(header: &[u8]) -> XNonce {
    let mut n = [0u8; 24];
    n[..field::NONCE.len()].copy_from_slice(&header[field::NONCE]);
    XNonce::from(n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn key_file_round_trip_and_errors() {
        let key = SwarmKey::from_bytes(core::array::from_fn(|i| (i as u8).wrapping_mul(9)));
        let file = key.to_key_file();
        assert_eq!(file.len(), 65);
        assert_eq!(SwarmKey::parse_key_file(file.as_bytes()), Ok(key.clone()));
        assert_eq!(
            SwarmKey::parse_key_file(format!("  {}\r\n", file.to_uppercase()).as_bytes()),
            Ok(key)
        );
        assert_eq!(
            SwarmKey::parse_key_file(b"abcd"),
            Err(KeyFileError::WrongLength(4))
        );
        assert_eq!(
            SwarmKey::parse_key_file("g".repeat(64).as_bytes()),
            Err(KeyFileError::NotHex)
        );
        assert_eq!(
            format!("{:?}", SwarmKey::from_bytes([7; 32])),
            "SwarmKey(<redacted>)"
        );
    }
}
