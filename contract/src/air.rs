//! The `covis-air` hub's envelope: daemons on 127.0.0.1 send their datagrams to the hub
//! wrapped in it, the hub delivers each surviving datagram wrapped in a DELIVER, and a
//! controller moves nodes with POSITION.
//!
//! # Envelope (UDP, all integers big-endian)
//! Every envelope starts with the 4 magic bytes `CVA1` and a kind byte:
//!
//! | kind | direction | body after the kind byte |
//! |---|---|---|
//! | `0x01` DATA | daemon -> hub | node id u32, then the datagram (at most [`MAX_MSDU_UDP_PAYLOAD`] bytes) |
//! | `0x02` HELLO | daemon -> hub | node id u32 (registers the source address, sends nothing) |
//! | `0x03` POSITION | controller -> hub | node id u32, x f64, y f64 (metres, IEEE 754) |
//! | `0x04` STATS | anyone -> hub | nothing; the hub answers with STATS-REPLY |
//! | `0x81` DELIVER | hub -> daemon | sender node id u32, arrival time u64 (microseconds on the hub's clock, since it started), then the datagram |
//! | `0x84` STATS-REPLY | hub -> asker | UTF-8 text, one `key=value` a line |
//!
//! Parsing never panics; anything that is not exactly one of these (short, wrong magic,
//! unknown kind, oversized, a non-finite position) parses as `None`.

pub use covis_protocol::airtime::MAX_MSDU_UDP_PAYLOAD;

/// The magic bytes every envelope starts with.
pub const MAGIC: [u8; 4] = *b"CVA1";
/// DATA: a daemon's datagram.
pub const KIND_DATA: u8 = 0x01;
/// HELLO: registers a node's address.
pub const KIND_HELLO: u8 = 0x02;
/// POSITION: moves a node.
pub const KIND_POSITION: u8 = 0x03;
/// STATS: asks for the hub's counters.
pub const KIND_STATS: u8 = 0x04;
/// DELIVER: a datagram that survived the medium, to one receiver.
pub const KIND_DELIVER: u8 = 0x81;
/// STATS-REPLY: the hub's counters as text.
pub const KIND_STATS_REPLY: u8 = 0x84;

/// Byte offsets of the envelope's fields.
mod field {
    use std::ops::{Range, RangeFrom};
    /// The magic bytes.
    pub const MAGIC: Range<usize> = 0..4;
    /// The kind byte.
    pub const KIND: usize = 4;
    /// The node id (DATA, HELLO, POSITION) or sender id (DELIVER).
    pub const NODE: Range<usize> = 5..9;
    /// DATA: the datagram.
    pub const DATA: RangeFrom<usize> = 9..;
    /// POSITION: x.
    pub const X: Range<usize> = 9..17;
    /// POSITION: y.
    pub const Y: Range<usize> = 17..25;
    /// DELIVER: the arrival time.
    pub const ARRIVAL: Range<usize> = 9..17;
    /// DELIVER: the datagram.
    pub const DELIVERED: RangeFrom<usize> = 17..;
}

/// Bytes before the datagram in a DATA envelope.
pub const DATA_HEADER_LEN: usize = field::DATA.start;
/// Bytes before the datagram in a DELIVER envelope.
pub const DELIVER_HEADER_LEN: usize = field::DELIVERED.start;
/// Bytes of a HELLO envelope.
const HELLO_LEN: usize = field::NODE.end;
/// Bytes of a POSITION envelope.
const POSITION_LEN: usize = field::Y.end;
/// Bytes of a STATS envelope.
const STATS_LEN: usize = field::KIND + 1;

/// A parsed envelope sent to the hub.
#[derive(Clone, Debug, PartialEq)]
pub enum Envelope<'a> {
    /// A daemon's datagram.
    Data {
        /// The sending node.
        node: u32,
        /// The datagram.
        datagram: &'a [u8],
    },
    /// A node registers its address.
    Hello {
        /// The node.
        node: u32,
    },
    /// A node moves.
    Position {
        /// The node.
        node: u32,
        /// Where to, metres.
        x: f64,
        /// Where to, metres.
        y: f64,
    },
    /// A request for the hub's counters.
    Stats,
}

fn be_u32(b: &[u8]) -> Option<u32> {
    Some(u32::from_be_bytes(b.get(field::NODE)?.try_into().ok()?))
}

fn be_f64(b: &[u8], at: std::ops::Range<usize>) -> Option<f64> {
    Some(f64::from_be_bytes(b.get(at)?.try_into().ok()?))
}

fn has_kind(bytes: &[u8], kind: u8) -> bool {
    bytes.get(field::MAGIC) == Some(&MAGIC[..]) && bytes.get(field::KIND) == Some(&kind)
}

impl<'a> Envelope<'a> {
    /// Parses an envelope sent to the hub; `None` if it is not a valid one.
    pub fn parse(bytes: &'a [u8]) -> Option<Envelope<'a>> {
        if bytes.get(field::MAGIC)? != MAGIC {
            return None;
        }
        match *bytes.get(field::KIND)? {
            KIND_DATA => {
                let datagram = bytes.get(field::DATA)?;
                (datagram.len() <= MAX_MSDU_UDP_PAYLOAD).then_some(Envelope::Data {
                    node: be_u32(bytes)?,
                    datagram,
                })
            }
            KIND_HELLO if bytes.len() == HELLO_LEN => Some(Envelope::Hello {
                node: be_u32(bytes)?,
            }),
            KIND_POSITION if bytes.len() == POSITION_LEN => {
                let (x, y) = (be_f64(bytes, field::X)?, be_f64(bytes, field::Y)?);
                (x.is_finite() && y.is_finite()).then_some(Envelope::Position {
                    node: be_u32(bytes)?,
                    x,
                    y,
                })
            }
            KIND_STATS if bytes.len() == STATS_LEN => Some(Envelope::Stats),
            _ => None,
        }
    }

    /// Writes the envelope's bytes (what a daemon or controller sends to the hub).
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::new();
        self.encode_into(&mut out);
        out
    }

    /// Writes the envelope's bytes into `out` (cleared first): a caller sending many keeps
    /// one buffer.
    pub fn encode_into(&self, out: &mut Vec<u8>) {
        out.clear();
        out.extend_from_slice(&MAGIC);
        match self {
            Envelope::Data { node, datagram } => {
                out.push(KIND_DATA);
                out.extend_from_slice(&node.to_be_bytes());
                out.extend_from_slice(datagram);
            }
            Envelope::Hello { node } => {
                out.push(KIND_HELLO);
                out.extend_from_slice(&node.to_be_bytes());
            }
            Envelope::Position { node, x, y } => {
                out.push(KIND_POSITION);
                out.extend_from_slice(&node.to_be_bytes());
                out.extend_from_slice(&x.to_be_bytes());
                out.extend_from_slice(&y.to_be_bytes());
            }
            Envelope::Stats => out.push(KIND_STATS),
        }
    }
}

/// A DELIVER envelope as a daemon receives it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Deliver<'a> {
    /// The sending node.
    pub from: u32,
    /// When the datagram's last bit arrived, microseconds on the hub's clock.
    pub arrival_us: u64,
    /// The datagram.
    pub datagram: &'a [u8],
}

impl<'a> Deliver<'a> {
    /// Parses a DELIVER envelope; `None` if it is not one.
    pub fn parse(bytes: &'a [u8]) -> Option<Deliver<'a>> {
        if !has_kind(bytes, KIND_DELIVER) {
            return None;
        }
        Some(Deliver {
            from: be_u32(bytes)?,
            arrival_us: u64::from_be_bytes(bytes.get(field::ARRIVAL)?.try_into().ok()?),
            datagram: bytes.get(field::DELIVERED)?,
        })
    }

    /// Writes the envelope into `out` (cleared first).
    pub fn encode_into(&self, out: &mut Vec<u8>) {
        out.clear();
        out.extend_from_slice(&MAGIC);
        out.push(KIND_DELIVER);
        out.extend_from_slice(&self.from.to_be_bytes());
        out.extend_from_slice(&self.arrival_us.to_be_bytes());
        out.extend_from_slice(self.datagram);
    }
}

/// Parses a STATS-REPLY envelope; its text, or `None` if it is not one.
pub fn parse_stats_reply(bytes: &[u8]) -> Option<&[u8]> {
    has_kind(bytes, KIND_STATS_REPLY).then(|| &bytes[STATS_LEN..])
}

/// Writes a STATS-REPLY envelope carrying `text`.
pub fn encode_stats_reply(text: &str) -> Vec<u8> {
    let mut out = MAGIC.to_vec();
    out.push(KIND_STATS_REPLY);
    out.extend_from_slice(text.as_bytes());
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn envelopes_round_trip_and_bad_ones_are_refused() {
        let cases = [
            Envelope::Data {
                node: 7,
                datagram: &[1, 2, 3],
            },
            Envelope::Hello { node: 9 },
            Envelope::Position {
                node: 1,
                x: 2.5,
                y: -3.0,
            },
            Envelope::Stats,
        ];
        for e in &cases {
            let bytes = e.encode();
            assert_eq!(Envelope::parse(&bytes).as_ref(), Some(e));
            for cut in 0..bytes.len().min(DATA_HEADER_LEN) {
                assert_eq!(Envelope::parse(&bytes[..cut]), None, "{e:?} cut at {cut}");
            }
        }
        assert_eq!(
            Envelope::Hello { node: 0x0102_0304 }.encode(),
            b"CVA1\x02\x01\x02\x03\x04"
        );
        let nan = Envelope::Position {
            node: 1,
            x: f64::NAN,
            y: 0.0,
        };
        assert_eq!(Envelope::parse(&nan.encode()), None);
        let mut big = Envelope::Data {
            node: 1,
            datagram: &[],
        }
        .encode();
        big.resize(DATA_HEADER_LEN + MAX_MSDU_UDP_PAYLOAD, 0);
        assert!(Envelope::parse(&big).is_some());
        big.push(0);
        assert_eq!(Envelope::parse(&big), None);
        assert_eq!(Envelope::parse(b"CVA1\x7f"), None);
        assert_eq!(Envelope::parse(b"XVA1\x02\0\0\0\x01"), None);
        assert_eq!(Envelope::parse(b"CVA1\x04\0"), None);
        let mut out = Vec::new();
        let d = Deliver {
            from: 3,
            arrival_us: 123_456,
            datagram: b"hi",
        };
        d.encode_into(&mut out);
        assert_eq!(out.len(), DELIVER_HEADER_LEN + 2);
        assert_eq!(Deliver::parse(&out), Some(d));
        assert_eq!(Deliver::parse(&out[..10]), None);
        assert_eq!(Deliver::parse(&Envelope::Stats.encode()), None);
        let reply = encode_stats_reply("nodes=3\n");
        assert_eq!(parse_stats_reply(&reply), Some(&b"nodes=3\n"[..]));
        assert_eq!(parse_stats_reply(&out), None);
    }
}
