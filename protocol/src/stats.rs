//! Why datagrams and messages are dropped, and the counters an endpoint keeps.
//!
//! One [`DropReason`] name is used everywhere: in code, in `docs/protocol.md`, in the
//! daemon's status output and in the simulator's reports (its [`DropReason::as_str`]).

use core::fmt;

/// Why an incoming datagram (or, for the message-level reasons, a reassembled message) was
/// not delivered. Every drop is counted under exactly one reason.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum DropReason {
    /// Shorter than the header plus trailer, or than its own fields claim.
    Truncated,
    /// Longer than the configured largest datagram payload.
    Oversized,
    /// Does not start with the covis magic.
    BadMagic,
    /// A wire version this endpoint does not speak.
    UnsupportedVersion,
    /// An unknown message kind.
    UnknownKind,
    /// Reserved flag bits set.
    BadFlags,
    /// Fragment index and counts inconsistent (count 0, count above the maximum, index past
    /// count, data count above total, odd or empty shard), or a beacon with fragment fields.
    BadFragmentFields,
    /// A sealed datagram at an insecure endpoint, or an unsealed one at an authenticated
    /// endpoint.
    AuthModeMismatch,
    /// The authentication tag does not verify: wrong key, forged or corrupted.
    AuthFailed,
    /// The CRC-32 of an unauthenticated datagram does not match: corrupted.
    BadChecksum,
    /// Our own datagram, looped back.
    OwnDatagram,
    /// A datagram counter already seen, or older than the replay window.
    Replayed,
    /// A boot epoch the sender has already left behind (a replay of its earlier life).
    StaleEpoch,
    /// A new sender while the peer table is full of live peers.
    PeerTableFull,
    /// A counter further ahead of the sender's replay window than the sender could have
    /// sent since it was last heard (see [`crate::MAX_DATAGRAM_RATE_HZ`]).
    CounterJump,
    /// A new sender beyond the admission rate (the peer table's size at once, then [`crate::ADMISSIONS_PER_SECOND`]).
    AdmissionLimited,
    /// A boot epoch not shown to be newer than the sender's current one: no network-time
    /// stamp later than the current epoch's newest (and recent), while the current epoch is
    /// still live.
    UnprovenEpoch,
    /// A malformed schedule block.
    BadSchedule,
    /// A fragment whose message counts or shard length differ from earlier fragments of the
    /// same message.
    FragmentConflict,
    /// A fragment of a message already delivered (normal when parity fragments trail), or
    /// of one that failed decoding.
    Redundant,
    /// A fragment of a message older than one already delivered, or given up on.
    Stale,
    /// A message too large for the configured reassembly memory.
    MessageTooLarge,
    /// A reassembled message whose fields are invalid.
    MalformedMessage,
    /// A reassembled message whose tensor byte count is not S x F x dtype size.
    TensorSizeMismatch,
    /// A reassembled f16 or f32 message with a NaN or infinite tensor value.
    NonFiniteTensor,
    /// A reassembled message whose capture time is older than the configured
    /// `max_embedding_age` by the receiver's network time.
    CaptureTooOld,
    /// A reassembled message whose capture time is more than the configured
    /// `max_capture_lead` ahead of the receiver's network time.
    CaptureInFuture,
}

impl DropReason {
    /// Every reason, in declaration order.
    pub const ALL: [DropReason; 27] = [
        DropReason::Truncated,
        DropReason::Oversized,
        DropReason::BadMagic,
        DropReason::UnsupportedVersion,
        DropReason::UnknownKind,
        DropReason::BadFlags,
        DropReason::BadFragmentFields,
        DropReason::AuthModeMismatch,
        DropReason::AuthFailed,
        DropReason::BadChecksum,
        DropReason::OwnDatagram,
        DropReason::Replayed,
        DropReason::StaleEpoch,
        DropReason::PeerTableFull,
        DropReason::CounterJump,
        DropReason::AdmissionLimited,
        DropReason::UnprovenEpoch,
        DropReason::BadSchedule,
        DropReason::FragmentConflict,
        DropReason::Redundant,
        DropReason::Stale,
        DropReason::MessageTooLarge,
        DropReason::MalformedMessage,
        DropReason::TensorSizeMismatch,
        DropReason::NonFiniteTensor,
        DropReason::CaptureTooOld,
        DropReason::CaptureInFuture,
    ];

    /// The reason's name in reports and metrics (snake case).
    pub fn as_str(self) -> &'static str {
        match self {
            DropReason::Truncated => "truncated",
            DropReason::Oversized => "oversized",
            DropReason::BadMagic => "bad_magic",
            DropReason::UnsupportedVersion => "unsupported_version",
            DropReason::UnknownKind => "unknown_kind",
            DropReason::BadFlags => "bad_flags",
            DropReason::BadFragmentFields => "bad_fragment_fields",
            DropReason::AuthModeMismatch => "auth_mode_mismatch",
            DropReason::AuthFailed => "auth_failed",
            DropReason::BadChecksum => "bad_checksum",
            DropReason::OwnDatagram => "own_datagram",
            DropReason::Replayed => "replayed",
            DropReason::StaleEpoch => "stale_epoch",
            DropReason::PeerTableFull => "peer_table_full",
            DropReason::CounterJump => "counter_jump",
            DropReason::AdmissionLimited => "admission_limited",
            DropReason::UnprovenEpoch => "unproven_epoch",
            DropReason::BadSchedule => "bad_schedule",
            DropReason::FragmentConflict => "fragment_conflict",
            DropReason::Redundant => "redundant",
            DropReason::Stale => "stale",
            DropReason::MessageTooLarge => "message_too_large",
            DropReason::MalformedMessage => "malformed_message",
            DropReason::TensorSizeMismatch => "tensor_size_mismatch",
            DropReason::NonFiniteTensor => "non_finite_tensor",
            DropReason::CaptureTooOld => "capture_too_old",
            DropReason::CaptureInFuture => "capture_in_future",
        }
    }

    fn index(self) -> usize {
        self as usize
    }
}

impl fmt::Display for DropReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A counter per [`DropReason`].
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct DropCounts([u64; DropReason::ALL.len()]);

impl DropCounts {
    /// Counts one drop.
    pub fn add(&mut self, reason: DropReason) {
        let c = &mut self.0[reason.index()];
        *c = c.saturating_add(1);
    }

    /// The count for one reason.
    pub fn get(&self, reason: DropReason) -> u64 {
        self.0[reason.index()]
    }

    /// All drops.
    pub fn total(&self) -> u64 {
        self.0.iter().fold(0, |a, &b| a.saturating_add(b))
    }

    /// Every reason with its count, zeros included, in declaration order.
    pub fn iter(&self) -> impl Iterator<Item = (DropReason, u64)> + '_ {
        DropReason::ALL.iter().map(|&r| (r, self.get(r)))
    }
}

/// With the `serde` feature, drop counts are a map from reason name ([`DropReason::as_str`])
/// to count, non-zero reasons only; an unknown reason name is an error, never dropped.
#[cfg(feature = "serde")]
mod drop_counts_serde {
    use super::{DropCounts, DropReason};
    use serde::de::{Error, MapAccess, Visitor};
    use serde::ser::SerializeMap;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    impl Serialize for DropCounts {
        fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
            let non_zero = self.0.iter().filter(|&&n| n > 0).count();
            let mut map = serializer.serialize_map(Some(non_zero))?;
            for (reason, n) in self.iter().filter(|&(_, n)| n > 0) {
                map.serialize_entry(reason.as_str(), &n)?;
            }
            map.end()
        }
    }

    struct DropCountsVisitor;

    impl<'de> Visitor<'de> for DropCountsVisitor {
        type Value = DropCounts;

        fn expecting(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
            f.write_str("a map from drop reason names to counts")
        }

        fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<DropCounts, A::Error> {
            let mut counts = DropCounts::default();
            while let Some((name, n)) = map.next_entry::<String, u64>()? {
                let reason = DropReason::ALL
                    .iter()
                    .find(|r| r.as_str() == name)
                    .ok_or_else(|| A::Error::custom(format!("unknown drop reason {name:?}")))?;
                counts.0[reason.index()] = n;
            }
            Ok(counts)
        }
    }

    impl<'de> Deserialize<'de> for DropCounts {
        fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<DropCounts, D::Error> {
            deserializer.deserialize_map(DropCountsVisitor)
        }
    }
}

/// Counters of an endpoint. All counters saturate; none ever wraps.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct EndpointStats {
    /// Datagrams written by `poll_transmit`.
    pub datagrams_sent: u64,
    /// Beacons (schedule block only) written by `poll_transmit`.
    pub beacons_sent: u64,
    /// Embedding messages whose every fragment was written.
    pub embeddings_sent: u64,
    /// Published embeddings replaced by a newer one before all their fragments went out.
    pub embeddings_superseded: u64,
    /// Datagrams passed to `handle_datagram`.
    pub datagrams_received: u64,
    /// Datagrams that passed every check (authenticated, fresh, well-formed).
    pub datagrams_accepted: u64,
    /// Datagrams of accepted senders never accepted: counters below each sender's highest
    /// accepted one, from its first accepted, in every epoch (`docs/protocol.md`, "Link
    /// quality"; a late datagram that fills its gap takes one off again).
    #[cfg_attr(feature = "serde", serde(default))]
    pub datagrams_missed: u64,
    /// Embeddings delivered as `EmbeddingReceived`.
    pub embeddings_received: u64,
    /// Delivered embeddings that needed parity fragments to be recovered.
    pub embeddings_recovered: u64,
    /// Partial messages given up because they grew older than the reassembly age limit.
    pub reassembly_expired: u64,
    /// Partial messages evicted to stay within the reassembly count and byte limits.
    pub reassembly_evicted: u64,
    /// Partial messages abandoned because a newer message of the same sender completed.
    pub reassembly_superseded: u64,
    /// Events discarded because the caller did not poll them in time (oldest first).
    pub events_dropped: u64,
    /// Drops by reason.
    pub drops: DropCounts,
}

/// A histogram of durations in whole microseconds: 1 us bins up to a ceiling, then one
/// overflow bin. For timing figures (slot start error, hub lateness) that drivers report.
#[derive(Clone, Debug)]
pub struct MicrosHistogram {
    bins: Vec<u64>,
    count: u64,
    max_us: u64,
}

impl MicrosHistogram {
    /// A histogram with 1 us bins up to `ceiling_us` (larger samples share the last bin).
    pub fn new(ceiling_us: usize) -> MicrosHistogram {
        MicrosHistogram {
            bins: vec![0; ceiling_us + 1],
            count: 0,
            max_us: 0,
        }
    }

    /// Records one sample.
    pub fn record(&mut self, us: u64) {
        let last = self.bins.len() - 1;
        self.bins[(us as usize).min(last)] += 1;
        self.count += 1;
        self.max_us = self.max_us.max(us);
    }

    /// Samples recorded.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// The smallest value at or above a fraction `q` of the samples (0 with no samples).
    pub fn quantile(&self, q: f64) -> u64 {
        let target = ((q.clamp(0.0, 1.0) * self.count as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (us, &n) in self.bins.iter().enumerate() {
            seen += n;
            if seen >= target {
                return us as u64;
            }
        }
        0
    }

    /// The largest sample.
    pub fn max(&self) -> u64 {
        self.max_us
    }
}

/// Moves a counter by what a quantity it sums changed by, from `from` to `to`, saturating.
pub(crate) fn adjust(counter: &mut u64, from: u64, to: u64) {
    *counter = if to >= from {
        counter.saturating_add(to - from)
    } else {
        counter.saturating_sub(from - to)
    };
}

/// Adds one to a counter, saturating.
pub(crate) fn bump(counter: &mut u64) {
    *counter = counter.saturating_add(1);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_unique_and_indices_match() {
        let mut names: Vec<_> = DropReason::ALL.iter().map(|r| r.as_str()).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), DropReason::ALL.len());
        for (i, r) in DropReason::ALL.iter().enumerate() {
            assert_eq!(r.index(), i);
        }
        let mut c = DropCounts::default();
        c.add(DropReason::Stale);
        c.add(DropReason::Stale);
        c.add(DropReason::BadMagic);
        assert_eq!(c.get(DropReason::Stale), 2);
        assert_eq!(c.total(), 3);
        assert_eq!(c.iter().count(), DropReason::ALL.len());
    }

    #[test]
    fn histogram_quantiles_and_overflow() {
        let mut h = MicrosHistogram::new(1000);
        assert_eq!(h.quantile(0.99), 0);
        for us in 1..=100 {
            h.record(us);
        }
        h.record(5_000_000);
        assert_eq!(h.count(), 101);
        assert_eq!(
            (h.quantile(0.5), h.quantile(0.99), h.max()),
            (51, 100, 5_000_000)
        );
        assert_eq!(h.quantile(1.0), 1000, "the overflow bin");
    }
}
