//! The datagram header and the schedule block: byte views with `parse` and `emit`.
//!
//! Layout (all integers big-endian; `docs/protocol.md` is the normative description):
//!
//! ```text
//! offset size field
//!  0     2    magic 0x43 0x56 ("CV")
//!  2     1    version (1)
//!  3     1    kind: 1 = embedding fragment, 2 = beacon
//!  4     1    flags: bit 0 SEALED, bit 1 SCHEDULE, bits 2-7 zero
//!  5     1    fragment index
//!  6     1    data fragment count (k)
//!  7     1    total fragment count (n = k + parity)
//!  8     4    sender node id
//! 12     8    sender boot epoch
//! 20     8    datagram counter
//! 28     4    message sequence number
//! 32          body: [schedule block if SCHEDULE] [fragment shard], encrypted when SEALED
//! end         trailer: 16-byte Poly1305 tag (SEALED) or CRC-32 (not SEALED)
//! ```
//!
//! Invariant: [`Header::parse`] accepts exactly the headers [`Header::emit`] can write; a
//! parsed header's fragment fields are consistent (`index < total`, `1 <= data <= total <=
//! MAX_TOTAL_FRAGMENTS` for fragments, all zero for beacons). No function here panics on any
//! input.

use crate::DropReason;

/// Byte offsets of the header's fields (the table above).
pub(crate) mod field {
    use core::ops::Range;

    /// A multi-byte field: its byte range.
    pub(crate) type Field = Range<usize>;

    pub(crate) const MAGIC: Field = 0..2;
    pub(crate) const VERSION: usize = 2;
    pub(crate) const KIND: usize = 3;
    pub(crate) const FLAGS: usize = 4;
    pub(crate) const FRAGMENT_INDEX: usize = 5;
    pub(crate) const DATA_FRAGMENTS: usize = 6;
    pub(crate) const TOTAL_FRAGMENTS: usize = 7;
    pub(crate) const NODE_ID: Field = 8..12;
    pub(crate) const BOOT_EPOCH: Field = 12..20;
    pub(crate) const COUNTER: Field = 20..28;
    pub(crate) const SEQUENCE: Field = 28..32;
    /// The bytes that start the sealing nonce: node id, boot epoch and counter.
    pub(crate) const NONCE: Field = NODE_ID.start..COUNTER.end;
}

/// Byte offsets of the schedule block's fields and of one reception report's.
mod schedule_field {
    use super::field::Field;

    pub(crate) const VERSION: usize = 0;
    pub(crate) const LENGTH: usize = 1;
    pub(crate) const NETWORK_TIME: Field = 2..10;
    pub(crate) const SLOT: Field = 10..12;
    pub(crate) const CYCLE_IN_USE: Field = 12..14;
    pub(crate) const CYCLE_SLOTS: Field = 14..16;
    pub(crate) const RATE: Field = 16..18;
    pub(crate) const FLAGS: usize = 18;
    pub(crate) const REPORT_COUNT: usize = 19;
    /// The reports follow; offsets within one report:
    pub(crate) const REPORT_NODE_ID: Field = 0..4;
    pub(crate) const REPORT_HEARD: usize = 4;
    pub(crate) const REPORT_FLAGS: usize = 5;
    pub(crate) const REPORT_SLOT: Field = 6..8;
    pub(crate) const REPORT_CYCLE: Field = 8..10;
}

/// The first two bytes of every covis datagram.
pub const MAGIC: [u8; 2] = *b"CV";
/// The wire version this crate speaks.
pub const VERSION: u8 = 1;
/// Length of the fixed header in bytes.
pub const HEADER_LEN: usize = field::SEQUENCE.end;
/// Length of the trailer of a sealed datagram (the Poly1305 tag).
pub const TAG_LEN: usize = 16;
/// Length of the trailer of an unauthenticated datagram (CRC-32).
pub const CRC_LEN: usize = 4;
/// The most fragments (data plus parity) one message may have.
pub const MAX_TOTAL_FRAGMENTS: u8 = 192;

/// Flag bit: the body is sealed with XChaCha20-Poly1305 and a tag follows it.
pub const FLAG_SEALED: u8 = 0b0000_0001;
/// Flag bit: the body starts with a schedule block.
pub const FLAG_SCHEDULE: u8 = 0b0000_0010;
const KNOWN_FLAGS: u8 = FLAG_SEALED | FLAG_SCHEDULE;

/// What a datagram carries.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Kind {
    /// One fragment (data or parity shard) of an embedding message.
    EmbeddingFragment,
    /// Only a schedule block: scheduling information without an embedding.
    Beacon,
}

impl Kind {
    fn to_byte(self) -> u8 {
        match self {
            Kind::EmbeddingFragment => 1,
            Kind::Beacon => 2,
        }
    }

    fn from_byte(byte: u8) -> Option<Kind> {
        match byte {
            1 => Some(Kind::EmbeddingFragment),
            2 => Some(Kind::Beacon),
            _ => None,
        }
    }
}

/// The decoded fixed header of a datagram.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Header {
    /// What the datagram carries.
    pub kind: Kind,
    /// Whether the body is sealed (authenticated and encrypted).
    pub sealed: bool,
    /// Whether the body starts with a schedule block.
    pub has_schedule: bool,
    /// Index of this fragment within its message (`0..data_fragments` are data shards, the
    /// rest parity shards). Zero for beacons.
    pub fragment_index: u8,
    /// Number of data fragments (k) of the message. Zero for beacons.
    pub data_fragments: u8,
    /// Number of fragments, data plus parity (n). Zero for beacons.
    pub total_fragments: u8,
    /// The sender's node id.
    pub node_id: u32,
    /// The sender's boot epoch, random at each start.
    pub boot_epoch: u64,
    /// The sender's per-datagram counter within this boot epoch; never repeats.
    pub counter: u64,
    /// The message sequence number within this boot epoch. Zero for beacons.
    pub sequence: u32,
}

impl Header {
    /// The header of a sealed beacon (no fragment, a schedule block, sequence 0) from
    /// `node_id` in `boot_epoch` at datagram `counter`: the one shape every beacon has.
    #[must_use]
    pub const fn sealed_beacon(node_id: u32, boot_epoch: u64, counter: u64) -> Header {
        Header {
            kind: Kind::Beacon,
            sealed: true,
            has_schedule: true,
            fragment_index: 0,
            data_fragments: 0,
            total_fragments: 0,
            node_id,
            boot_epoch,
            counter,
            sequence: 0,
        }
    }

    /// Parses and checks the fixed header at the start of `datagram`.
    ///
    /// Checks magic, version, kind, flags and the consistency of the fragment fields; the
    /// body and trailer are not looked at.
    pub fn parse(datagram: &[u8]) -> Result<Header, DropReason> {
        let Some(b) = datagram.get(..HEADER_LEN) else {
            return Err(DropReason::Truncated);
        };
        if b[field::MAGIC] != MAGIC {
            return Err(DropReason::BadMagic);
        }
        if b[field::VERSION] != VERSION {
            return Err(DropReason::UnsupportedVersion);
        }
        let kind = Kind::from_byte(b[field::KIND]).ok_or(DropReason::UnknownKind)?;
        let flags = b[field::FLAGS];
        if flags & !KNOWN_FLAGS != 0 {
            return Err(DropReason::BadFlags);
        }
        let header = Header {
            kind,
            sealed: flags & FLAG_SEALED != 0,
            has_schedule: flags & FLAG_SCHEDULE != 0,
            fragment_index: b[field::FRAGMENT_INDEX],
            data_fragments: b[field::DATA_FRAGMENTS],
            total_fragments: b[field::TOTAL_FRAGMENTS],
            node_id: be_u32(&b[field::NODE_ID]),
            boot_epoch: be_u64(&b[field::BOOT_EPOCH]),
            counter: be_u64(&b[field::COUNTER]),
            sequence: be_u32(&b[field::SEQUENCE]),
        };
        if !header.fragment_fields_valid() {
            return Err(DropReason::BadFragmentFields);
        }
        if header.kind == Kind::Beacon && !header.has_schedule {
            return Err(DropReason::BadFragmentFields);
        }
        Ok(header)
    }

    fn fragment_fields_valid(&self) -> bool {
        match self.kind {
            Kind::Beacon => {
                self.fragment_index == 0
                    && self.data_fragments == 0
                    && self.total_fragments == 0
                    && self.sequence == 0
            }
            Kind::EmbeddingFragment => {
                self.data_fragments >= 1
                    && self.data_fragments <= self.total_fragments
                    && self.total_fragments <= MAX_TOTAL_FRAGMENTS
                    && self.fragment_index < self.total_fragments
            }
        }
    }

    /// Writes the header into the first [`HEADER_LEN`] bytes of `out`.
    ///
    /// Returns `None` if `out` is too short.
    #[must_use]
    pub fn emit(&self, out: &mut [u8]) -> Option<()> {
        let b = out.get_mut(..HEADER_LEN)?;
        b[field::MAGIC].copy_from_slice(&MAGIC);
        b[field::VERSION] = VERSION;
        b[field::KIND] = self.kind.to_byte();
        b[field::FLAGS] = if self.sealed { FLAG_SEALED } else { 0 }
            | if self.has_schedule { FLAG_SCHEDULE } else { 0 };
        b[field::FRAGMENT_INDEX] = self.fragment_index;
        b[field::DATA_FRAGMENTS] = self.data_fragments;
        b[field::TOTAL_FRAGMENTS] = self.total_fragments;
        b[field::NODE_ID].copy_from_slice(&self.node_id.to_be_bytes());
        b[field::BOOT_EPOCH].copy_from_slice(&self.boot_epoch.to_be_bytes());
        b[field::COUNTER].copy_from_slice(&self.counter.to_be_bytes());
        b[field::SEQUENCE].copy_from_slice(&self.sequence.to_be_bytes());
        Some(())
    }

    /// Length of the trailer this header implies.
    pub fn trailer_len(&self) -> usize {
        if self.sealed {
            TAG_LEN
        } else {
            CRC_LEN
        }
    }
}

/// Schedule block version 2 (version 1, without two-hop reports, is refused).
pub const SCHEDULE_VERSION: u8 = 2;
/// Length of the fixed part of a version 2 schedule block.
pub const SCHEDULE_FIXED_LEN: usize = schedule_field::REPORT_COUNT + 1;
/// Length of one reception report in a schedule block.
pub const RECEPTION_REPORT_LEN: usize = schedule_field::REPORT_CYCLE.end;
/// The most reception reports one schedule block can carry (its length is one byte).
pub const MAX_RECEPTION_REPORTS: usize = (255 - SCHEDULE_FIXED_LEN) / RECEPTION_REPORT_LEN;
/// Slot value meaning "no slot".
pub const NO_SLOT: u16 = u16::MAX;
/// Schedule block flag bit: the sender knows of a node two hops away that it does not hear
/// itself (its neighbourhood is not one collision domain).
pub const SCHEDULE_FLAG_MULTI_HOP: u8 = 0b0000_0001;
const KNOWN_SCHEDULE_FLAGS: u8 = SCHEDULE_FLAG_MULTI_HOP;
/// Reception report flag bit 0: datagrams of that node were missed in its last slot.
pub const REPORT_FLAG_MISSED: u8 = 0b0000_0001;
/// Reception report flag bit 1: another node the reporter hears holds a slot that overlaps
/// this node's (a conflict only the reporter, in the middle, can see).
pub const REPORT_FLAG_CONFLICT: u8 = 0b0000_0010;
/// Reception report flag bit 2: the reporter no longer hears this node itself (it heard it
/// within the last minute); the slot and cycle are what the reporter's peers report of it.
/// Sent only with [`REPORT_FLAG_CONFLICT`]. A receiver keeps such a claim like any other
/// (unless a first-hand report that still holds says otherwise), but never relays it again:
/// claims relayed in turn would keep each other alive.
pub const REPORT_FLAG_RELAYED: u8 = 0b0000_0100;

/// One reception report: how well the reporting node hears another node, and the slot it
/// hears that node hold.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct ReceptionReport {
    /// The node being reported on.
    pub node_id: u32,
    /// Fraction of that node's recent datagrams received, scaled to 0..=255.
    pub heard: u8,
    /// Report flags: [`REPORT_FLAG_MISSED`], [`REPORT_FLAG_CONFLICT`],
    /// [`REPORT_FLAG_RELAYED`]; other bits are reserved, sent as zero and ignored.
    pub flags: u8,
    /// The slot that node announced, as the reporter last heard it (with
    /// [`REPORT_FLAG_RELAYED`]: as the reporter's peers report it), or [`NO_SLOT`].
    pub slot: u16,
    /// The cycle (in slots) that node announced using; zero when unknown.
    pub cycle_slots: u16,
}

/// The scheduling fields a datagram may carry (schedule block version 2).
///
/// The meaning of the slot fields belongs to the scheduler; the codec only carries them.
#[derive(Clone, Debug, Default, PartialEq, Eq, Hash)]
pub struct ScheduleBlock {
    /// The sender's network time when the datagram was sent, in microseconds.
    pub network_time_us: u64,
    /// The slot the sender is transmitting in, or [`NO_SLOT`].
    pub slot: u16,
    /// The cycle length in slots the sender uses (its slot recurs every this many slots);
    /// zero when unknown.
    pub cycle_in_use: u16,
    /// The cycle length in slots the sender counts for its two-hop neighbourhood; zero when
    /// unknown.
    pub cycle_slots: u16,
    /// The sender's embedding send rate in hundredths of a hertz.
    pub rate_centihertz: u16,
    /// Block flags: [`SCHEDULE_FLAG_MULTI_HOP`]; the other bits must be zero.
    pub flags: u8,
    /// Reception reports, at most [`MAX_RECEPTION_REPORTS`].
    pub reports: Vec<ReceptionReport>,
}

impl ScheduleBlock {
    /// Length of this block on the wire.
    pub fn wire_len(&self) -> usize {
        SCHEDULE_FIXED_LEN + RECEPTION_REPORT_LEN * self.reports.len().min(MAX_RECEPTION_REPORTS)
    }

    /// Makes `self` equal to `other`, reusing `self`'s report storage.
    pub fn copy_from(&mut self, other: &ScheduleBlock) {
        self.network_time_us = other.network_time_us;
        self.slot = other.slot;
        self.cycle_in_use = other.cycle_in_use;
        self.cycle_slots = other.cycle_slots;
        self.rate_centihertz = other.rate_centihertz;
        self.flags = other.flags;
        self.reports.clear();
        self.reports.extend_from_slice(&other.reports);
    }

    /// Parses a schedule block at the start of `body`, returning it and its length.
    ///
    /// Any version other than [`SCHEDULE_VERSION`] (version 1 included) is refused with
    /// [`DropReason::BadSchedule`] before any other byte is read, as are reserved flag bits.
    /// Reuses `reports` storage of `into` so a warm receive path does not allocate.
    pub fn parse_into(body: &[u8], into: &mut ScheduleBlock) -> Result<usize, DropReason> {
        use schedule_field as f;
        let (Some(&version), Some(&len)) = (body.get(f::VERSION), body.get(f::LENGTH)) else {
            return Err(DropReason::BadSchedule);
        };
        if version != SCHEDULE_VERSION {
            return Err(DropReason::BadSchedule);
        }
        let len = usize::from(len);
        let Some(b) = body.get(..len) else {
            return Err(DropReason::BadSchedule);
        };
        if len < SCHEDULE_FIXED_LEN {
            return Err(DropReason::BadSchedule);
        }
        let count = usize::from(b[f::REPORT_COUNT]);
        if len != SCHEDULE_FIXED_LEN + RECEPTION_REPORT_LEN * count
            || b[f::FLAGS] & !KNOWN_SCHEDULE_FLAGS != 0
        {
            return Err(DropReason::BadSchedule);
        }
        into.network_time_us = be_u64(&b[f::NETWORK_TIME]);
        into.slot = be_u16(&b[f::SLOT]);
        into.cycle_in_use = be_u16(&b[f::CYCLE_IN_USE]);
        into.cycle_slots = be_u16(&b[f::CYCLE_SLOTS]);
        into.rate_centihertz = be_u16(&b[f::RATE]);
        into.flags = b[f::FLAGS];
        into.reports.clear();
        for r in b[SCHEDULE_FIXED_LEN..].chunks_exact(RECEPTION_REPORT_LEN) {
            into.reports.push(ReceptionReport {
                node_id: be_u32(&r[f::REPORT_NODE_ID]),
                heard: r[f::REPORT_HEARD],
                flags: r[f::REPORT_FLAGS],
                slot: be_u16(&r[f::REPORT_SLOT]),
                cycle_slots: be_u16(&r[f::REPORT_CYCLE]),
            });
        }
        Ok(len)
    }

    /// Writes the block at the start of `out`, returning its length, or `None` if `out` is
    /// too short. Reports past [`MAX_RECEPTION_REPORTS`] are not written, nor reserved flag
    /// bits.
    #[must_use]
    pub fn emit(&self, out: &mut [u8]) -> Option<usize> {
        let len = self.wire_len();
        let b = out.get_mut(..len)?;
        use schedule_field as f;
        let count = self.reports.len().min(MAX_RECEPTION_REPORTS);
        b[f::VERSION] = SCHEDULE_VERSION;
        b[f::LENGTH] = len as u8; // wire_len() <= 255 by MAX_RECEPTION_REPORTS
        b[f::NETWORK_TIME].copy_from_slice(&self.network_time_us.to_be_bytes());
        b[f::SLOT].copy_from_slice(&self.slot.to_be_bytes());
        b[f::CYCLE_IN_USE].copy_from_slice(&self.cycle_in_use.to_be_bytes());
        b[f::CYCLE_SLOTS].copy_from_slice(&self.cycle_slots.to_be_bytes());
        b[f::RATE].copy_from_slice(&self.rate_centihertz.to_be_bytes());
        b[f::FLAGS] = self.flags & KNOWN_SCHEDULE_FLAGS;
        b[f::REPORT_COUNT] = count as u8;
        for (r, out) in self.reports[..count]
            .iter()
            .zip(b[SCHEDULE_FIXED_LEN..].chunks_exact_mut(RECEPTION_REPORT_LEN))
        {
            out[f::REPORT_NODE_ID].copy_from_slice(&r.node_id.to_be_bytes());
            out[f::REPORT_HEARD] = r.heard;
            out[f::REPORT_FLAGS] = r.flags;
            out[f::REPORT_SLOT].copy_from_slice(&r.slot.to_be_bytes());
            out[f::REPORT_CYCLE].copy_from_slice(&r.cycle_slots.to_be_bytes());
        }
        Some(len)
    }
}

pub(crate) fn be_u16(b: &[u8]) -> u16 {
    u16::from_be_bytes([b[0], b[1]])
}

pub(crate) fn be_u32(b: &[u8]) -> u32 {
    u32::from_be_bytes([b[0], b[1], b[2], b[3]])
}

pub(crate) fn be_u64(b: &[u8]) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[..8]);
    u64::from_be_bytes(a)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fragment_header() -> Header {
        Header {
            kind: Kind::EmbeddingFragment,
            sealed: true,
            has_schedule: false,
            fragment_index: 2,
            data_fragments: 5,
            total_fragments: 6,
            node_id: 0x0102_0304,
            boot_epoch: 0x1112_1314_1516_1718,
            counter: 0x2122_2324_2526_2728,
            sequence: 0x3132_3334,
        }
    }

    fn emitted(h: &Header) -> [u8; HEADER_LEN] {
        let mut b = [0u8; HEADER_LEN];
        h.emit(&mut b).unwrap();
        b
    }

    #[test]
    fn every_field_sits_where_documented() {
        let b = emitted(&fragment_header());
        assert_eq!(
            b,
            [
                0x43, 0x56, 1, 1, 0x01, 2, 5, 6, 1, 2, 3, 4, 0x11, 0x12, 0x13, 0x14, 0x15, 0x16,
                0x17, 0x18, 0x21, 0x22, 0x23, 0x24, 0x25, 0x26, 0x27, 0x28, 0x31, 0x32, 0x33, 0x34
            ]
        );
        assert_eq!(Header::parse(&b), Ok(fragment_header()));
    }

    #[test]
    fn each_flag_round_trips() {
        for (sealed, has_schedule, byte) in [
            (false, false, 0),
            (true, false, 1),
            (false, true, 2),
            (true, true, 3),
        ] {
            let h = Header {
                sealed,
                has_schedule,
                ..fragment_header()
            };
            let b = emitted(&h);
            assert_eq!(b[4], byte);
            assert_eq!(Header::parse(&b), Ok(h));
        }
    }

    #[test]
    fn header_rejections_carry_their_reason() {
        let good = emitted(&fragment_header());
        let with = |i: usize, v: u8| {
            let mut b = good;
            b[i] = v;
            Header::parse(&b)
        };
        assert_eq!(Header::parse(&good[..31]), Err(DropReason::Truncated));
        assert_eq!(with(0, b'X'), Err(DropReason::BadMagic));
        assert_eq!(with(2, 2), Err(DropReason::UnsupportedVersion));
        assert_eq!(with(3, 0), Err(DropReason::UnknownKind));
        assert_eq!(with(3, 9), Err(DropReason::UnknownKind));
        assert_eq!(with(4, 0x04), Err(DropReason::BadFlags));
        assert_eq!(with(6, 0), Err(DropReason::BadFragmentFields)); // k = 0
        assert_eq!(with(7, 0), Err(DropReason::BadFragmentFields)); // n = 0
        assert_eq!(with(7, 255), Err(DropReason::BadFragmentFields)); // n absurd
        assert_eq!(with(5, 6), Err(DropReason::BadFragmentFields)); // index past count
        assert_eq!(with(6, 7), Err(DropReason::BadFragmentFields)); // k > n
        assert!(with(7, MAX_TOTAL_FRAGMENTS).is_ok());
        assert_eq!(
            with(7, MAX_TOTAL_FRAGMENTS + 1),
            Err(DropReason::BadFragmentFields)
        );
    }

    #[test]
    fn beacons_have_zero_fragment_fields_and_a_schedule() {
        let beacon = Header {
            kind: Kind::Beacon,
            has_schedule: true,
            fragment_index: 0,
            data_fragments: 0,
            total_fragments: 0,
            sequence: 0,
            ..fragment_header()
        };
        let b = emitted(&beacon);
        assert_eq!(b[3], 2);
        assert_eq!(Header::parse(&b), Ok(beacon));
        let no_schedule = emitted(&Header {
            has_schedule: false,
            ..beacon
        });
        assert_eq!(
            Header::parse(&no_schedule),
            Err(DropReason::BadFragmentFields)
        );
        let with_fragment = emitted(&Header {
            total_fragments: 1,
            ..beacon
        });
        assert_eq!(
            Header::parse(&with_fragment),
            Err(DropReason::BadFragmentFields)
        );
    }

    fn block() -> ScheduleBlock {
        ScheduleBlock {
            network_time_us: 0x0102_0304_0506_0708,
            slot: 7,
            cycle_in_use: 16,
            cycle_slots: 11,
            rate_centihertz: 1500,
            flags: SCHEDULE_FLAG_MULTI_HOP,
            reports: vec![
                ReceptionReport {
                    node_id: 42,
                    heard: 255,
                    flags: 0,
                    slot: 3,
                    cycle_slots: 16,
                },
                ReceptionReport {
                    node_id: 43,
                    heard: 17,
                    flags: REPORT_FLAG_MISSED | REPORT_FLAG_CONFLICT,
                    slot: NO_SLOT,
                    cycle_slots: 0,
                },
            ],
        }
    }

    #[test]
    fn schedule_block_layout_and_round_trip() {
        let mut b = [0u8; 64];
        let len = block().emit(&mut b).unwrap();
        assert_eq!(len, 40);
        assert_eq!(
            b[..len],
            [
                2, 40, 1, 2, 3, 4, 5, 6, 7, 8, 0, 7, 0, 16, 0, 11, 0x05, 0xdc, 1, 2, 0, 0, 0, 42,
                255, 0, 0, 3, 0, 16, 0, 0, 0, 43, 17, 3, 0xff, 0xff, 0, 0
            ]
        );
        let mut parsed = ScheduleBlock::default();
        assert_eq!(ScheduleBlock::parse_into(&b, &mut parsed), Ok(40));
        assert_eq!(parsed, block());
    }

    #[test]
    fn schedule_block_rejections() {
        let mut b = [0u8; 64];
        let len = block().emit(&mut b).unwrap();
        let mut into = ScheduleBlock::default();
        let mut bad = |f: &dyn Fn(&mut [u8])| {
            let mut c = b;
            f(&mut c);
            ScheduleBlock::parse_into(&c[..len], &mut into)
        };
        assert_eq!(bad(&|c| c[0] = 1), Err(DropReason::BadSchedule));
        assert_eq!(bad(&|c| c[0] = 3), Err(DropReason::BadSchedule));
        assert_eq!(bad(&|c| c[1] = 50), Err(DropReason::BadSchedule));
        assert_eq!(bad(&|c| c[1] = 5), Err(DropReason::BadSchedule));
        assert_eq!(bad(&|c| c[18] = 0x02), Err(DropReason::BadSchedule));
        assert_eq!(bad(&|c| c[19] = 3), Err(DropReason::BadSchedule));
        assert_eq!(
            ScheduleBlock::parse_into(&b[..1], &mut into),
            Err(DropReason::BadSchedule)
        );
    }

    #[test]
    fn a_version_1_block_is_refused() {
        // What a version 1 sender writes: version 1, 19 + 6R bytes (here R = 1).
        let v1 = [
            1u8, 25, 0, 0, 0, 0, 0, 0x0f, 0x44, 0x34, 0, 3, 0, 3, 0, 8, 0x05, 0xdc, 1, 0, 0, 0, 7,
            0xfa, 0,
        ];
        let mut into = ScheduleBlock::default();
        assert_eq!(
            ScheduleBlock::parse_into(&v1, &mut into),
            Err(DropReason::BadSchedule)
        );
    }

    #[test]
    fn schedule_block_caps_reports() {
        let mut many = block();
        many.reports = vec![ReceptionReport::default(); MAX_RECEPTION_REPORTS + 5];
        let mut b = [0u8; 300];
        let len = many.emit(&mut b).unwrap();
        assert!(len <= 255);
        let mut parsed = ScheduleBlock::default();
        ScheduleBlock::parse_into(&b, &mut parsed).unwrap();
        assert_eq!(parsed.reports.len(), MAX_RECEPTION_REPORTS);
    }
}
