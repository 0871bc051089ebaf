//! Reassembly of messages from their fragments, with Reed-Solomon recovery.
//!
//! A message of k data and m parity shards of equal length is complete as soon as any k
//! distinct shards are in; missing data shards are then recovered from the parity shards.
//!
//! Invariants:
//! - At most `max_partials` partial messages in all and `max_partials_per_peer` per sender
//!   are held, holding at most `max_bytes` of shard storage; spare buffers kept for reuse
//!   hold at most `max_bytes` more. Making room evicts the oldest partial.
//! - A partial older than `max_age` is given up. Given-up messages (expired or evicted) are
//!   reported through [`Reassembler::take_given_up`] so later fragments count as stale.
//! - Every fragment of one message must agree on k, n and shard length; the first one
//!   fixes them.
//! - Once warm, inserting a fragment does not allocate: buffers come from the spare pool
//!   and the Reed-Solomon decoder is reused.

use core::time::Duration;

use reed_solomon_simd::ReedSolomonDecoder;

use crate::stats::{bump, EndpointStats};
use crate::wire::Header;
use crate::{DropReason, Instant, NodeId};

/// Limits on the memory and time spent on incomplete messages.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ReassemblyLimits {
    /// Most partial messages held in all.
    pub max_partials: usize,
    /// Most partial messages held per sender.
    pub max_partials_per_peer: usize,
    /// Most bytes of shard storage held by partial messages.
    pub max_bytes: usize,
    /// A partial message older than this (since its first fragment) is given up: an
    /// embedding is stale by then.
    pub max_age: Duration,
}

impl Default for ReassemblyLimits {
    fn default() -> Self {
        ReassemblyLimits {
            max_partials: 64,
            max_partials_per_peer: 4,
            max_bytes: 4 << 20,
            max_age: Duration::from_millis(200),
        }
    }
}

/// Identifies one message: sender, its boot epoch and the sequence number.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct MessageKey {
    pub(crate) node: NodeId,
    pub(crate) epoch: u64,
    pub(crate) sequence: u32,
}

struct Partial {
    key: MessageKey,
    data_fragments: u8,
    total_fragments: u8,
    shard_len: usize,
    first_seen: Instant,
    have: [u64; 3],
    have_count: u8,
    data_have: u8,
    /// All shards, `total_fragments * shard_len` bytes, shard i at `i * shard_len`.
    shards: Vec<u8>,
}

impl Partial {
    fn has(&self, index: u8) -> bool {
        self.have[usize::from(index / 64)] & (1 << (index % 64)) != 0
    }
    fn set(&mut self, index: u8) {
        self.have[usize::from(index / 64)] |= 1 << (index % 64);
    }
}

/// What inserting a fragment did.
pub(crate) enum Insert {
    /// Stored; the message is not complete yet.
    Stored,
    /// The message is complete: its data area (k shards, padding included) is in the
    /// buffer, which the caller hands back through [`Reassembler::recycle`].
    Complete {
        data: Vec<u8>,
        data_len: usize,
        recovered: bool,
    },
}

/// Partial messages of all senders.
pub(crate) struct Reassembler {
    limits: ReassemblyLimits,
    partials: Vec<Partial>,
    spare: Vec<Vec<u8>>,
    bytes_held: usize,
    decoder: Option<ReedSolomonDecoder>,
    /// Messages expired or evicted since the caller last drained this.
    given_up: Vec<MessageKey>,
}

impl Reassembler {
    pub(crate) fn new(limits: ReassemblyLimits) -> Reassembler {
        Reassembler {
            partials: Vec::with_capacity(limits.max_partials),
            spare: Vec::new(),
            bytes_held: 0,
            decoder: None,
            given_up: Vec::with_capacity(limits.max_partials),
            limits,
        }
    }

    /// Bytes of shard storage held by partial messages.
    pub(crate) fn bytes_held(&self) -> usize {
        self.bytes_held
    }

    /// Bytes held by partial messages and spare buffers together.
    pub(crate) fn bytes_reserved(&self) -> usize {
        self.bytes_held + self.spare.iter().map(Vec::capacity).sum::<usize>()
    }

    /// Number of partial messages.
    pub(crate) fn partial_count(&self) -> usize {
        self.partials.len()
    }

    /// Stores one fragment. `header` has already been checked (fragment fields valid) and
    /// authenticated; `shard` is the fragment's payload.
    pub(crate) fn insert(
        &mut self,
        now: Instant,
        header: &Header,
        shard: &[u8],
        stats: &mut EndpointStats,
    ) -> Result<Insert, DropReason> {
        let key = MessageKey {
            node: NodeId(header.node_id),
            epoch: header.boot_epoch,
            sequence: header.sequence,
        };
        let pos = match self.partials.iter().position(|p| p.key == key) {
            Some(pos) => {
                let p = &self.partials[pos];
                if p.data_fragments != header.data_fragments
                    || p.total_fragments != header.total_fragments
                    || p.shard_len != shard.len()
                {
                    return Err(DropReason::FragmentConflict);
                }
                if p.has(header.fragment_index) {
                    return Err(DropReason::Redundant);
                }
                pos
            }
            None => self.start(now, key, header, shard.len(), stats)?,
        };
        let p = &mut self.partials[pos];
        let at = usize::from(header.fragment_index) * p.shard_len;
        p.shards[at..at + p.shard_len].copy_from_slice(shard);
        p.set(header.fragment_index);
        p.have_count += 1;
        if header.fragment_index < p.data_fragments {
            p.data_have += 1;
        }
        if p.have_count < p.data_fragments {
            return Ok(Insert::Stored);
        }
        let p = self.partials.swap_remove(pos);
        self.bytes_held -= p.shards.len();
        let recovered = p.data_have < p.data_fragments;
        let mut p = p;
        if recovered {
            if let Err(reason) = self.recover(&mut p) {
                self.recycle(p.shards);
                return Err(reason);
            }
        }
        let data_len = usize::from(p.data_fragments) * p.shard_len;
        Ok(Insert::Complete {
            data: p.shards,
            data_len,
            recovered,
        })
    }

    /// Creates the partial for a message's first fragment, making room as the limits say.
    fn start(
        &mut self,
        now: Instant,
        key: MessageKey,
        header: &Header,
        shard_len: usize,
        stats: &mut EndpointStats,
    ) -> Result<usize, DropReason> {
        let need = usize::from(header.total_fragments) * shard_len;
        if need > self.limits.max_bytes {
            return Err(DropReason::MessageTooLarge);
        }
        let same_peer = |p: &Partial| p.key.node == key.node;
        while self.partials.iter().filter(|p| same_peer(p)).count()
            >= self.limits.max_partials_per_peer
        {
            self.evict_oldest(Some(key.node));
            bump(&mut stats.reassembly_evicted);
        }
        while self.partials.len() >= self.limits.max_partials
            || self.bytes_held + need > self.limits.max_bytes
        {
            self.evict_oldest(None);
            bump(&mut stats.reassembly_evicted);
        }
        let mut shards = self.take_buffer(need);
        shards.resize(need, 0);
        self.bytes_held += need;
        self.partials.push(Partial {
            key,
            data_fragments: header.data_fragments,
            total_fragments: header.total_fragments,
            shard_len,
            first_seen: now,
            have: [0; 3],
            have_count: 0,
            data_have: 0,
            shards,
        });
        Ok(self.partials.len() - 1)
    }

    fn take_buffer(&mut self, need: usize) -> Vec<u8> {
        let best = self
            .spare
            .iter()
            .enumerate()
            .filter(|(_, b)| b.capacity() >= need)
            .min_by_key(|(_, b)| b.capacity())
            .map(|(i, _)| i);
        let mut buf = match best {
            Some(i) => self.spare.swap_remove(i),
            None => self.spare.pop().unwrap_or_default(),
        };
        buf.clear();
        buf
    }

    /// Hands a buffer back for reuse, keeping the spare pool within its byte bound.
    pub(crate) fn recycle(&mut self, buf: Vec<u8>) {
        let spare_bytes: usize = self.spare.iter().map(Vec::capacity).sum();
        if spare_bytes + buf.capacity() <= self.limits.max_bytes
            && self.spare.len() < self.limits.max_partials
        {
            self.spare.push(buf);
        }
    }

    fn evict_oldest(&mut self, of: Option<NodeId>) {
        let victim = self
            .partials
            .iter()
            .enumerate()
            .filter(|(_, p)| of.is_none_or(|n| p.key.node == n))
            .min_by_key(|(_, p)| p.first_seen)
            .map(|(i, _)| i);
        if let Some(i) = victim {
            self.remove(i, true);
        }
    }

    fn remove(&mut self, i: usize, give_up: bool) {
        let p = self.partials.swap_remove(i);
        if give_up {
            self.given_up.push(p.key);
        }
        self.bytes_held -= p.shards.len();
        self.recycle(p.shards);
    }

    /// Restores missing data shards from parity shards. The partial has at least k shards.
    fn recover(&mut self, p: &mut Partial) -> Result<(), DropReason> {
        let k = usize::from(p.data_fragments);
        let m = usize::from(p.total_fragments) - k;
        let len = p.shard_len;
        let decoder = match &mut self.decoder {
            Some(d) => d.reset(k, m, len).map(|()| d),
            slot => ReedSolomonDecoder::new(k, m, len).map(|d| slot.insert(d)),
        }
        .map_err(|_| DropReason::BadFragmentFields)?;
        for i in 0..p.total_fragments {
            if !p.has(i) {
                continue;
            }
            let i = usize::from(i);
            let shard = &p.shards[i * len..(i + 1) * len];
            let added = if i < k {
                decoder.add_original_shard(i, shard)
            } else {
                decoder.add_recovery_shard(i - k, shard)
            };
            added.map_err(|_| DropReason::BadFragmentFields)?;
        }
        let result = decoder
            .decode()
            .map_err(|_| DropReason::BadFragmentFields)?;
        for (i, shard) in result.restored_original_iter() {
            p.shards[i * len..(i + 1) * len].copy_from_slice(shard);
        }
        Ok(())
    }

    /// Drops the partials of `node` in `epoch` with a sequence below `sequence` (they would
    /// be delivered out of order); returns how many.
    pub(crate) fn supersede(&mut self, node: NodeId, epoch: u64, sequence: u32) -> u64 {
        self.drop_where(false, |p| {
            p.key.node == node && p.key.epoch == epoch && p.key.sequence < sequence
        })
    }

    /// Drops every partial of `node` not in `epoch` (the peer restarted); returns how many.
    pub(crate) fn drop_other_epochs(&mut self, node: NodeId, epoch: u64) -> u64 {
        self.drop_where(false, |p| p.key.node == node && p.key.epoch != epoch)
    }

    fn drop_where(&mut self, give_up: bool, doomed: impl Fn(&Partial) -> bool) -> u64 {
        let mut n = 0;
        let mut i = 0;
        while i < self.partials.len() {
            if doomed(&self.partials[i]) {
                self.remove(i, give_up);
                n += 1;
            } else {
                i += 1;
            }
        }
        n
    }

    /// Gives up partials older than the age limit; returns how many.
    pub(crate) fn expire(&mut self, now: Instant) -> u64 {
        let max_age = self.limits.max_age;
        self.drop_where(true, |p| p.first_seen + max_age <= now)
    }

    /// Takes the messages given up (expired or evicted) since the last call.
    pub(crate) fn take_given_up(&mut self) -> impl Iterator<Item = MessageKey> + '_ {
        self.given_up.drain(..)
    }

    /// When the oldest partial will expire.
    pub(crate) fn next_expiry(&self) -> Option<Instant> {
        self.partials
            .iter()
            .map(|p| p.first_seen + self.limits.max_age)
            .min()
    }
}
