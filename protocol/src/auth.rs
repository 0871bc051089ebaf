//! Sealing and opening datagrams: XChaCha20-Poly1305 under the swarm key, or, only when
//! explicitly chosen, an unauthenticated CRC-32.
//!
//! Sealed: the 32-byte header is the associated data, the body is encrypted, and the
//! 16-byte tag is the trailer. The 24-byte nonce is header bytes 8..28 (node id, boot epoch,
//! datagram counter) followed by four zero bytes, so it never repeats as long as no
//! (node id, boot epoch, counter) triple does; `docs/protocol.md` argues why.
//!
//! XChaCha20-Poly1305 is, by its definition, ChaCha20-Poly1305 (RFC 8439) under the
//! subkey HChaCha20(key, nonce bytes 0..16) with the 12-byte nonce 0^4 || nonce bytes
//! 16..24. The subkey's input is node id, boot epoch and the counter's upper half, so it
//! changes once per sender and boot (and per 2^32 datagrams): each key keeps the subkeys it
//! computed in a small fixed table, and the ChaCha20-Poly1305 under them is ring's (the
//! hand-tuned assembly BoringSSL uses), three to four times faster than the portable Rust
//! code. The test vectors and a cross-check against RustCrypto's `XChaCha20Poly1305`
//! (`tests/vectors.rs`) hold it to the same construction.
//!
//! During a key rotation the sealer holds a next key beside the current one: it opens with
//! either (at most two trials, the sender's last key first) and seals with the current one
//! until promoted, then with the next; retiring makes the next key current
//! (`docs/security.md`, "Key rotation").
//!
//! Invariant: `Sealer::open` returns a body only if the trailer verifies; nothing here
//! panics on any input.

use core::fmt;

use chacha20::hchacha;
use ring::aead::{Aad, LessSafeKey, Nonce, Tag, UnboundKey, CHACHA20_POLY1305};
use sha2::{Digest, Sha256};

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

/// A key's public name: the first four bytes of SHA-256 over `covis key id` and the key,
/// shown as 8 hexadecimal digits. Logs, `status` and the key rotation commands name keys
/// by it; it reveals nothing of the key and never travels on the wire.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct KeyId(pub u32);

impl fmt::Display for KeyId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:08x}", self.0)
    }
}

impl SwarmKey {
    /// This key's [`KeyId`].
    pub fn id(&self) -> KeyId {
        let digest = Sha256::new()
            .chain_update(b"covis key id")
            .chain_update(self.0)
            .finalize();
        KeyId(be_u32(&digest[..4]))
    }
}

/// Where a key rotation stands at one endpoint (`docs/security.md`, "Key rotation").
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KeyPhase {
    /// One key, for sending and receiving.
    Single,
    /// A next key is accepted on receipt; sending still uses the current key.
    ReceivingNext,
    /// Sending uses the next key (promoted); the current key is still accepted on receipt.
    SendingNext,
}

impl KeyPhase {
    /// The phase's name in the local API: `single`, `receiving_next`, `sending_next`.
    pub fn as_str(self) -> &'static str {
        match self {
            KeyPhase::Single => "single",
            KeyPhase::ReceivingNext => "receiving_next",
            KeyPhase::SendingNext => "sending_next",
        }
    }
}

/// The keys an endpoint holds, by id.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct KeyState {
    /// The current key.
    pub current: KeyId,
    /// The next key, if one is set.
    pub next: Option<KeyId>,
    /// Where the rotation stands.
    pub phase: KeyPhase,
}

impl KeyState {
    /// The key datagrams are sealed with.
    pub fn sending(&self) -> KeyId {
        match (self.phase, self.next) {
            (KeyPhase::SendingNext, Some(next)) => next,
            _ => self.current,
        }
    }
}

/// Why a key rotation step was refused. Its text is one line for the operator.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum KeyError {
    /// The endpoint runs without a key ([`Auth::Insecure`]).
    Insecure,
    /// A step that needs a next key, without one.
    NoNextKey,
    /// The next key given is the current key.
    NextIsCurrent(KeyId),
    /// Retiring before sending with the next key.
    NotPromoted {
        /// The current key, still used for sending.
        current: KeyId,
    },
    /// Removing or replacing the next key once sending uses it.
    Promoted {
        /// The next key, in use for sending.
        next: KeyId,
    },
    /// Retiring while live peers still seal with the current key.
    PeersOnCurrent {
        /// The current key.
        current: KeyId,
        /// The live peers whose latest datagram was sealed with it.
        peers: Vec<u32>,
    },
    /// A new current key that is neither the current nor the next one.
    Unrelated {
        /// The key given.
        given: KeyId,
        /// The keys held.
        held: KeyState,
    },
}

impl fmt::Display for KeyError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            KeyError::Insecure => f.write_str("running insecure (no swarm key): no key to rotate"),
            KeyError::NoNextKey => f.write_str(
                "no next key: set next_key_file in the configuration and reload (SIGHUP)",
            ),
            KeyError::NextIsCurrent(id) => {
                write!(
                    f,
                    "the next key is the current key {id}: make a new one with `covisd keygen`"
                )
            }
            KeyError::NotPromoted { current } => write!(
                f,
                "sending still uses the current key {current}: promote the next key first \
                 (`covisd key promote`)"
            ),
            KeyError::Promoted { next } => write!(
                f,
                "sending already uses the next key {next}: it can no longer be removed or \
                 replaced; finish the rotation by retiring the current key"
            ),
            KeyError::PeersOnCurrent { current, peers } => {
                let list: Vec<String> = peers.iter().map(u32::to_string).collect();
                write!(
                    f,
                    "live peers {} still seal with the current key {current}: promote the next \
                     key there first, or retire with --force to lock them out",
                    list.join(", ")
                )
            }
            KeyError::Unrelated { given, held } => {
                let next = held.next.map_or("none".to_owned(), |n| n.to_string());
                write!(
                    f,
                    "key_file now holds key {given}, neither the current key {} nor the next \
                     key {next}: a new key enters as next_key_file (docs/security.md, \"Key \
                     rotation\")",
                    held.current
                )
            }
        }
    }
}

impl std::error::Error for KeyError {}

/// One key and the HChaCha20 subkeys computed under it.
struct Keyed {
    key: SwarmKey,
    id: KeyId,
    subkeys: Box<[Option<Subkey>; SUBKEY_SLOTS]>,
}

/// Slots of a key's subkey table: sets of two chosen by node id, the most recently used
/// first. Its memory is fixed whatever arrives (about 6 KiB): a forged or new sender only
/// evicts an entry, which costs one HChaCha20 (about 0.3 us) when its owner next arrives.
const SUBKEY_SLOTS: usize = 128;

/// Length of HChaCha20's input: the first 16 nonce bytes (node id, boot epoch, the
/// counter's upper half).
const SUBKEY_INPUT_LEN: usize = 16;

/// One HChaCha20 subkey and the input it was computed from.
#[derive(Clone, Copy)]
struct Subkey {
    input: [u8; SUBKEY_INPUT_LEN],
    key: [u8; KEY_LEN],
}

impl Keyed {
    fn new(key: &SwarmKey) -> Keyed {
        Keyed {
            subkeys: Box::new([None; SUBKEY_SLOTS]),
            id: key.id(),
            key: key.clone(),
        }
    }

    /// The ChaCha20-Poly1305 key and nonce that XChaCha20-Poly1305 under this key uses
    /// for the datagram whose header starts `header` (at least [`HEADER_LEN`] bytes).
    fn chacha(&mut self, header: &[u8]) -> Option<(LessSafeKey, Nonce)> {
        let (input, tail) = header.get(field::NONCE)?.split_at(SUBKEY_INPUT_LEN);
        let input: [u8; SUBKEY_INPUT_LEN] = input.try_into().ok()?;
        let node = u32::from_be_bytes(input[..4].try_into().ok()?);
        // Fibonacci hashing: node ids are often small and consecutive.
        let shift = u32::BITS - SUBKEY_SLOTS.trailing_zeros();
        let set = (node.wrapping_mul(0x9E37_79B9) >> shift) as usize & !1;
        let ways = &mut self.subkeys[set..set + 2];
        let subkey = match ways
            .iter()
            .position(|w| w.is_some_and(|w| w.input == input))
        {
            Some(0) => ways[0]?.key,
            Some(_) => {
                ways.swap(0, 1);
                ways[0]?.key
            }
            None => {
                let key: [u8; KEY_LEN] =
                    hchacha::<chacha20::R20>(self.key.as_bytes().into(), &input.into()).into();
                ways[1] = ways[0];
                ways[0] = Some(Subkey { input, key });
                key
            }
        };
        // 0^4, then the XNonce's last 8 bytes: the counter's lower half and four zeros.
        let mut nonce = [0u8; 12];
        nonce[4..4 + tail.len()].copy_from_slice(tail);
        let key = UnboundKey::new(&CHACHA20_POLY1305, &subkey).ok()?;
        Some((LessSafeKey::new(key), Nonce::assume_unique_for_key(nonce)))
    }
}

/// Seals outgoing and opens incoming datagrams for one [`Auth`] mode: under the current
/// key, and during a rotation under the next key too (at most two keys are tried per
/// datagram, the one its sender last used first).
pub(crate) struct Sealer {
    current: Option<Keyed>,
    next: Option<Keyed>,
    send_next: bool,
}

impl Sealer {
    pub(crate) fn new(auth: &Auth) -> Sealer {
        let current = match auth {
            Auth::SwarmKey(key) => Some(Keyed::new(key)),
            Auth::Insecure => None,
        };
        Sealer {
            current,
            next: None,
            send_next: false,
        }
    }

    /// Whether outgoing datagrams are sealed.
    pub(crate) fn seals(&self) -> bool {
        self.current.is_some()
    }

    /// The keys held; `None` when insecure.
    pub(crate) fn state(&self) -> Option<KeyState> {
        let current = self.current.as_ref()?.id;
        let next = self.next.as_ref().map(|k| k.id);
        let phase = match (next, self.send_next) {
            (None, _) => KeyPhase::Single,
            (Some(_), false) => KeyPhase::ReceivingNext,
            (Some(_), true) => KeyPhase::SendingNext,
        };
        Some(KeyState {
            current,
            next,
            phase,
        })
    }

    /// Sets, replaces or removes (`None`) the next key; refused once sending uses it.
    pub(crate) fn set_next(&mut self, key: Option<&SwarmKey>) -> Result<(), KeyError> {
        let state = self.state().ok_or(KeyError::Insecure)?;
        let id = key.map(SwarmKey::id);
        if id == state.next {
            return Ok(());
        }
        if let (KeyPhase::SendingNext, Some(next)) = (state.phase, state.next) {
            return Err(KeyError::Promoted { next });
        }
        if id == Some(state.current) {
            return Err(KeyError::NextIsCurrent(state.current));
        }
        self.next = key.map(Keyed::new);
        Ok(())
    }

    /// Seals with the next key from now on (again: no change).
    pub(crate) fn promote(&mut self) -> Result<KeyId, KeyError> {
        self.state().ok_or(KeyError::Insecure)?;
        let next = self.next.as_ref().ok_or(KeyError::NoNextKey)?.id;
        self.send_next = true;
        Ok(next)
    }

    /// Drops the current key and makes the next one current; it must be in use for sending.
    pub(crate) fn retire(&mut self) -> Result<KeyId, KeyError> {
        let state = self.state().ok_or(KeyError::Insecure)?;
        if state.phase != KeyPhase::SendingNext {
            return Err(match state.phase {
                KeyPhase::Single => KeyError::NoNextKey,
                _ => KeyError::NotPromoted {
                    current: state.current,
                },
            });
        }
        self.current = self.next.take();
        self.send_next = false;
        Ok(state.current)
    }

    /// Whether `key` is the current key (`Some(false)`: the next one; `None`: neither).
    pub(crate) fn is_current(&self, key: &SwarmKey) -> Option<bool> {
        let held = |k: &Option<Keyed>| k.as_ref().is_some_and(|k| k.key == *key);
        if held(&self.current) {
            Some(true)
        } else {
            held(&self.next).then_some(false)
        }
    }

    /// The key datagrams are sealed with.
    fn sending(&mut self) -> Option<&mut Keyed> {
        match (&mut self.next, self.send_next) {
            (Some(next), true) => Some(next),
            _ => self.current.as_mut(),
        }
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
    pub(crate) fn seal(&mut self, datagram: &mut [u8], body_len: usize) -> Option<usize> {
        let end = HEADER_LEN + body_len;
        let total = end + self.trailer_len();
        let datagram = datagram.get_mut(..total)?;
        match self.sending() {
            Some(keyed) => {
                let (header, rest) = datagram.split_at_mut(HEADER_LEN);
                let (body, trailer) = rest.split_at_mut(body_len);
                let (key, nonce) = keyed.chacha(header)?;
                let tag = key
                    .seal_in_place_separate_tag(nonce, Aad::from(&*header), body)
                    .ok()?;
                trailer.copy_from_slice(tag.as_ref());
            }
            None => {
                let crc = crc32fast::hash(&datagram[..end]);
                datagram[end..].copy_from_slice(&crc.to_be_bytes());
            }
        }
        Some(total)
    }

    /// Verifies `datagram` (whose header parsed as `header`) and returns its plaintext body,
    /// decrypted into `scratch` when sealed, with the id of the key that opened it. The key
    /// `hint` (its sender's last) is tried first; at most two keys are tried.
    pub(crate) fn open<'a>(
        &mut self,
        header: &Header,
        datagram: &'a [u8],
        scratch: &'a mut [u8],
        hint: Option<KeyId>,
    ) -> Result<(&'a [u8], Option<KeyId>), DropReason> {
        if header.sealed != self.seals() {
            return Err(DropReason::AuthModeMismatch);
        }
        let body_end = datagram
            .len()
            .checked_sub(header.trailer_len())
            .filter(|&end| end >= HEADER_LEN)
            .ok_or(DropReason::Truncated)?;
        let (covered, trailer) = datagram.split_at(body_end);
        let (aad, body) = covered.split_at(HEADER_LEN);
        let Some(current) = &mut self.current else {
            let expected = be_u32(trailer);
            if crc32fast::hash(covered) != expected {
                return Err(DropReason::BadChecksum);
            }
            return Ok((body, None));
        };
        let tag: [u8; TAG_LEN] = trailer.try_into().map_err(|_| DropReason::Truncated)?;
        let out = scratch.get_mut(..body.len()).ok_or(DropReason::Oversized)?;
        let mut order = [Some(current), self.next.as_mut()];
        if order[1].as_ref().map(|k| k.id) == hint {
            order.swap(0, 1);
        }
        for keyed in order.into_iter().flatten() {
            // `aad` is a whole header, so this cannot fail; were it to, nothing opened.
            let Some((key, nonce)) = keyed.chacha(aad) else {
                return Err(DropReason::AuthFailed);
            };
            // Opening works in place, and a failed trial leaves `out` unspecified.
            out.copy_from_slice(body);
            let opened =
                key.open_in_place_separate_tag(nonce, Aad::from(aad), Tag::from(tag), out, 0..);
            if opened.is_ok() {
                return Ok((&scratch[..body.len()], Some(keyed.id)));
            }
        }
        Err(DropReason::AuthFailed)
    }
}

/// Writes a whole datagram into `out`: `header` (its `sealed` flag must say whether `auth`
/// seals), then `body` protected under `auth`. Returns its length, or `None` if `out` is
/// too short or the flag disagrees. The endpoint writes its datagrams the same way; this is
/// for tools that craft them (test vectors, fuzz corpora, fault injectors).
#[must_use]
pub fn write_datagram(auth: &Auth, header: &Header, body: &[u8], out: &mut [u8]) -> Option<usize> {
    let mut sealer = Sealer::new(auth);
    if header.sealed != sealer.seals() {
        return None;
    }
    header.emit(out)?;
    out.get_mut(HEADER_LEN..HEADER_LEN + body.len())?
        .copy_from_slice(body);
    sealer.seal(out, body.len())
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

    #[test]
    fn key_ids_name_keys_without_showing_them() {
        let (a, b) = (SwarmKey::from_bytes([1; 32]), SwarmKey::from_bytes([2; 32]));
        assert_eq!(a.id(), SwarmKey::from_bytes([1; 32]).id());
        assert_ne!(a.id(), b.id());
        let shown = a.id().to_string();
        assert_eq!(shown.len(), 8);
        assert!(!a.to_key_file().contains(&shown));
        // SHA-256 of "covis key id" and 32 bytes of 1, its first four bytes.
        assert_eq!(shown, "6875284c");
    }

    /// A datagram of `body_len` bytes from `node`, `epoch`, `counter`, sealed by `sealer`.
    fn sealed(sealer: &mut Sealer, node: u32, epoch: u64, counter: u64, fill: u8) -> Vec<u8> {
        let header = Header::sealed_beacon(node, epoch, counter);
        let body_len = 40 + (counter % 1200) as usize;
        let mut datagram = vec![fill; HEADER_LEN + body_len + TAG_LEN];
        header.emit(&mut datagram).unwrap();
        assert_eq!(sealer.seal(&mut datagram, body_len), Some(datagram.len()));
        datagram
    }

    /// The same datagram opened by RustCrypto's XChaCha20-Poly1305, an independent
    /// implementation of the construction: the plaintext body, or `None`.
    fn reference_open(key: &SwarmKey, datagram: &[u8]) -> Option<Vec<u8>> {
        use chacha20poly1305::{AeadInOut, KeyInit, XChaCha20Poly1305};
        let cipher = XChaCha20Poly1305::new(&(*key.as_bytes()).into());
        let mut nonce = [0u8; 24];
        nonce[..20].copy_from_slice(&datagram[field::NONCE]);
        let (covered, tag) = datagram.split_at(datagram.len() - TAG_LEN);
        let mut body = covered[HEADER_LEN..].to_vec();
        let tag = chacha20poly1305::Tag::try_from(tag).ok()?;
        let aad = &covered[..HEADER_LEN];
        cipher
            .decrypt_inout_detached(&nonce.into(), aad, body.as_mut_slice().into(), &tag)
            .ok()?;
        Some(body)
    }

    #[test]
    fn cached_subkeys_give_xchacha20_poly1305_for_any_sender_mix() {
        // 200 senders (more than the table holds: they evict each other), two epochs each,
        // counters on both sides of 2^32 (the subkey's input changes there), interleaved.
        let key = SwarmKey::from_bytes(core::array::from_fn(|i| (i as u8).wrapping_mul(31)));
        let auth = Auth::SwarmKey(key.clone());
        let (mut tx, mut rx) = (Sealer::new(&auth), Sealer::new(&auth));
        let mut state = 0x2545_F491_4F6C_DD1Du64;
        for round in 0..4000u64 {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let node = (state % 200) as u32 * 0x0101;
            let epoch = (state >> 8) % 2;
            let counter = (1u64 << 32) - 2 + (state >> 16) % 4 + round;
            let datagram = sealed(&mut tx, node, epoch, counter, round as u8);
            let body = reference_open(&key, &datagram).expect("the reference opens it");
            assert!(body.iter().all(|&b| b == round as u8));
            let header = Header::parse(&datagram).unwrap();
            let mut scratch = [0u8; 2048];
            let (opened, id) = rx.open(&header, &datagram, &mut scratch, None).unwrap();
            assert_eq!((opened, id), (&body[..], Some(key.id())));
            // Any flipped bit is refused, and refusing leaves the table correct.
            let mut forged = datagram.clone();
            forged[(state % datagram.len() as u64) as usize] ^= 1 << (round % 8);
            let refused = Header::parse(&forged)
                .map_or(true, |h| rx.open(&h, &forged, &mut scratch, None).is_err());
            assert!(refused, "round {round}: a forged datagram opened");
        }
    }
}
