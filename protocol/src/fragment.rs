//! Splitting an embedding message into k equal data shards and m Reed-Solomon parity shards.
//!
//! Invariants: every shard of a message has the same even, non-zero length (the
//! Reed-Solomon code needs an even length); the data shards hold the message followed by
//! zero padding; `k + m <= MAX_TOTAL_FRAGMENTS`. The message is encoded and the parity
//! computed once, when the message is loaded; each datagram then only copies one shard.

use reed_solomon_simd::ReedSolomonEncoder;

use crate::message::{self, Embedding};
use crate::wire::MAX_TOTAL_FRAGMENTS;

/// How a message of `message_len` bytes is cut when each datagram has room for `room`
/// shard bytes: (data fragment count k, shard length). `None` if it needs more than
/// `MAX_TOTAL_FRAGMENTS - parity` data fragments or `room` is below 2.
#[must_use]
pub fn layout(message_len: usize, room: usize, parity: u8) -> Option<(u8, usize)> {
    let room = room & !1;
    if room == 0 || message_len == 0 {
        return None;
    }
    let k = message_len.div_ceil(room);
    if k + usize::from(parity) > usize::from(MAX_TOTAL_FRAGMENTS) {
        return None;
    }
    let shard_len = message_len.div_ceil(k).next_multiple_of(2);
    Some((k as u8, shard_len))
}

/// The message being sent: its shards and the next one to go out.
#[derive(Default)]
pub(crate) struct Outgoing {
    pub(crate) sequence: u32,
    pub(crate) data_fragments: u8,
    pub(crate) total_fragments: u8,
    pub(crate) shard_len: usize,
    /// All shards, shard i at `i * shard_len`.
    shards: Vec<u8>,
    /// Index of the next shard to send; `total_fragments` when all have gone.
    pub(crate) next: u8,
    encoder: Option<ReedSolomonEncoder>,
}

impl Outgoing {
    /// Whether shards remain to be sent.
    pub(crate) fn in_progress(&self) -> bool {
        self.next < self.total_fragments
    }

    /// Abandons the rest of the current message.
    pub(crate) fn abandon(&mut self) {
        self.next = self.total_fragments;
    }

    /// Encodes `embedding` as message `sequence` into k data and `parity` parity shards.
    /// Returns false (and loads nothing) if the layout does not fit; the endpoint's
    /// configuration check makes that impossible for any valid embedding.
    pub(crate) fn load(
        &mut self,
        embedding: &Embedding,
        sequence: u32,
        room: usize,
        parity: u8,
    ) -> bool {
        let len = embedding.encoded_len();
        let Some((k, shard_len)) = layout(len, room, parity) else {
            return false;
        };
        let n = k + parity;
        let data_len = usize::from(k) * shard_len;
        self.shards.clear();
        self.shards.resize(usize::from(n) * shard_len, 0);
        if message::encode(embedding, &mut self.shards[..data_len]).is_none() {
            return false;
        }
        if parity > 0 && !self.compute_parity(usize::from(k), usize::from(parity), shard_len) {
            return false;
        }
        self.sequence = sequence;
        self.data_fragments = k;
        self.total_fragments = n;
        self.shard_len = shard_len;
        self.next = 0;
        true
    }

    fn compute_parity(&mut self, k: usize, m: usize, shard_len: usize) -> bool {
        let encoder = match &mut self.encoder {
            Some(e) => e.reset(k, m, shard_len).map(|()| e),
            slot => ReedSolomonEncoder::new(k, m, shard_len).map(|e| slot.insert(e)),
        };
        let Ok(encoder) = encoder else {
            return false;
        };
        let (data, parity) = self.shards.split_at_mut(k * shard_len);
        for shard in data.chunks_exact(shard_len) {
            if encoder.add_original_shard(shard).is_err() {
                return false;
            }
        }
        let Ok(result) = encoder.encode() else {
            return false;
        };
        for (out, shard) in parity
            .chunks_exact_mut(shard_len)
            .zip(result.recovery_iter())
        {
            out.copy_from_slice(shard);
        }
        true
    }

    /// Shard `index`.
    pub(crate) fn shard(&self, index: u8) -> &[u8] {
        let at = usize::from(index) * self.shard_len;
        &self.shards[at..at + self.shard_len]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn covis_embedding_takes_five_datagrams_at_1400_bytes() {
        // 1400 - 32 header - 16 tag = 1352 bytes of room; 6175-byte message.
        assert_eq!(layout(6175, 1352, 0), Some((5, 1236)));
        assert_eq!(layout(6175, 1352, 1), Some((5, 1236)));
    }

    #[test]
    fn layout_edges() {
        assert_eq!(layout(1, 1352, 0), Some((1, 2)));
        assert_eq!(layout(10, 1, 0), None);
        assert_eq!(layout(0, 100, 0), None);
        assert_eq!(layout(192 * 100, 100, 0), Some((192, 100)));
        assert_eq!(layout(192 * 100, 100, 1), None);
        assert_eq!(layout(101, 101, 0), Some((2, 52)));
        for len in 1..3000 {
            for room in [2usize, 3, 64, 999, 1352] {
                if let Some((k, shard)) = layout(len, room, 0) {
                    assert!(shard % 2 == 0 && shard <= room && usize::from(k) * shard >= len);
                }
            }
        }
    }
}
