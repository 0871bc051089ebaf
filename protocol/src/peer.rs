//! The peer table: per sender, its boot epoch, replay window and delivery state.
//!
//! Invariants:
//! - A datagram counter is accepted at most once per (node id, boot epoch): the window
//!   remembers the highest counter and which of the [`REPLAY_WINDOW`] counters below it
//!   were seen; anything older is refused.
//! - When an authenticated datagram shows a new boot epoch, the previous epoch is retired;
//!   the last [`RETIRED_EPOCHS`] retired epochs of each peer are refused from then on.
//! - Only a delivered message orders a peer's messages: a fragment of a message older than
//!   the newest one delivered is stale. A message that finished without delivery (given up,
//!   or failed decoding) holds back nothing; the [`REMEMBERED_UNDELIVERED`] highest of them
//!   are remembered, so that their own late fragments are dropped, not reassembled again.
//! - The table holds at most the configured number of peers. A peer that falls silent is
//!   reported lost but kept (so its retired epochs keep being refused) until its place is
//!   needed for a new sender; live peers are never evicted.

use std::collections::BTreeMap;

use crate::wire::ScheduleBlock;
use crate::{DropReason, Instant, NodeId};

/// How many counters, up to and including the highest, the replay window remembers: more
/// than the most fragments of one message, so no reordering within a message is refused.
pub const REPLAY_WINDOW: u64 = 256;
/// How many earlier boot epochs of each peer are remembered and refused.
pub const RETIRED_EPOCHS: usize = 8;
/// How many messages of each peer that finished without delivery (given up, or failed
/// decoding) are remembered, those with the highest sequence numbers: at 15 Hz eight
/// messages span half a second, more than a partial message is kept.
pub const REMEMBERED_UNDELIVERED: usize = 8;

/// A sliding window over datagram counters.
#[derive(Clone, Debug, Default)]
pub(crate) struct ReplayWindow {
    /// Highest counter accepted plus one; zero when none was.
    next: u64,
    /// Bit i (of 256; `low` holds 0..128, `high` 128..256) set: counter `next - 1 - i` was
    /// accepted.
    low: u128,
    high: u128,
}

impl ReplayWindow {
    /// Whether `counter` would be accepted. `u64::MAX` never is: senders stop before it.
    pub(crate) fn is_fresh(&self, counter: u64) -> bool {
        if counter == u64::MAX {
            return false;
        }
        if counter >= self.next {
            return true;
        }
        let age = self.next - 1 - counter;
        age < REPLAY_WINDOW && !self.bit(age)
    }

    fn bit(&self, age: u64) -> bool {
        if age < 128 {
            self.low & (1u128 << age) != 0
        } else {
            self.high & (1u128 << (age - 128)) != 0
        }
    }

    /// Marks `counter` as seen; call only after [`Self::is_fresh`] and authentication.
    pub(crate) fn mark(&mut self, counter: u64) {
        if counter >= self.next {
            let shift = counter - self.next + 1;
            if shift >= REPLAY_WINDOW {
                (self.low, self.high) = (0, 0);
            } else if shift >= 128 {
                (self.low, self.high) = (0, self.low << (shift - 128));
            } else {
                self.high = (self.high << shift) | (self.low >> (128 - shift));
                self.low <<= shift;
            }
            self.low |= 1;
            self.next = counter.saturating_add(1);
        } else {
            let age = self.next - 1 - counter;
            if age < 128 {
                self.low |= 1u128 << age;
            } else {
                self.high |= 1u128 << (age - 128);
            }
        }
    }
}

/// How a datagram's boot epoch relates to what we know of its sender.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum EpochStatus {
    /// The epoch we are tracking.
    Current,
    /// An epoch the sender has left behind.
    Retired,
    /// An epoch not seen before (a restart, or the first datagram).
    New,
}

/// What the endpoint knows of one peer.
#[derive(Clone, Debug)]
pub(crate) struct Peer {
    pub(crate) boot_epoch: u64,
    pub(crate) window: ReplayWindow,
    retired: [u64; RETIRED_EPOCHS],
    retired_len: usize,
    pub(crate) last_heard: Instant,
    /// Reported lost and not heard since.
    pub(crate) lost: bool,
    /// The newest message sequence delivered in the current epoch.
    pub(crate) delivered: Option<u32>,
    /// Messages of the current epoch that finished without delivery, with the reason their
    /// late fragments are dropped for: the [`REMEMBERED_UNDELIVERED`] highest sequences.
    undelivered: [Option<(u32, DropReason)>; REMEMBERED_UNDELIVERED],
    pub(crate) datagrams_accepted: u64,
    pub(crate) embeddings_received: u64,
    pub(crate) schedule: Option<ScheduleBlock>,
}

impl Peer {
    fn new(boot_epoch: u64, now: Instant) -> Peer {
        Peer {
            boot_epoch,
            window: ReplayWindow::default(),
            retired: [0; RETIRED_EPOCHS],
            retired_len: 0,
            last_heard: now,
            lost: false,
            delivered: None,
            undelivered: [None; REMEMBERED_UNDELIVERED],
            datagrams_accepted: 0,
            embeddings_received: 0,
            schedule: None,
        }
    }

    pub(crate) fn epoch_status(&self, epoch: u64) -> EpochStatus {
        if epoch == self.boot_epoch {
            EpochStatus::Current
        } else if self.retired[..self.retired_len].contains(&epoch) {
            EpochStatus::Retired
        } else {
            EpochStatus::New
        }
    }

    /// Moves to a new boot epoch, retiring the current one (the oldest retired epoch is
    /// forgotten when the list is full).
    pub(crate) fn restart(&mut self, epoch: u64) {
        if self.retired_len < RETIRED_EPOCHS {
            self.retired_len += 1;
        }
        self.retired.copy_within(0..RETIRED_EPOCHS - 1, 1);
        self.retired[0] = self.boot_epoch;
        self.boot_epoch = epoch;
        self.window = ReplayWindow::default();
        self.delivered = None;
        self.undelivered = [None; REMEMBERED_UNDELIVERED];
        self.schedule = None;
    }
}

/// How a message finished, for [`PeerTable::mark_done`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Finished {
    /// Delivered: older messages of the sender are stale from now on.
    Delivered,
    /// Reassembled but failed decoding: its late fragments are redundant.
    FailedDecoding,
    /// Given up (expired or evicted) before it completed: its late fragments are stale.
    GivenUp,
}

/// The result of looking a sender up.
pub(crate) enum Lookup<'a> {
    /// Known sender.
    Known(&'a mut Peer),
    /// Unknown sender, and there is room (possibly by forgetting a lost peer).
    Vacant,
    /// Unknown sender and the table is full of live peers.
    Full,
}

/// Peers by node id. A `BTreeMap` keeps iteration (and so event order) deterministic.
#[derive(Debug, Default)]
pub(crate) struct PeerTable {
    peers: BTreeMap<NodeId, Peer>,
    max_peers: usize,
}

impl PeerTable {
    pub(crate) fn new(max_peers: usize) -> PeerTable {
        PeerTable {
            peers: BTreeMap::new(),
            max_peers,
        }
    }

    pub(crate) fn lookup(&mut self, node: NodeId) -> Lookup<'_> {
        if self.peers.contains_key(&node) {
            return match self.peers.get_mut(&node) {
                Some(p) => Lookup::Known(p),
                None => Lookup::Full,
            };
        }
        if self.peers.len() < self.max_peers || self.peers.values().any(|p| p.lost) {
            Lookup::Vacant
        } else {
            Lookup::Full
        }
    }

    /// Inserts a new peer; call only after [`Self::lookup`] returned `Vacant`. Forgets the
    /// longest-silent lost peer if the table is full.
    pub(crate) fn insert(&mut self, node: NodeId, boot_epoch: u64, now: Instant) -> &mut Peer {
        if self.peers.len() >= self.max_peers {
            let victim = self
                .peers
                .iter()
                .filter(|(_, p)| p.lost)
                .min_by_key(|(_, p)| p.last_heard)
                .map(|(&id, _)| id);
            if let Some(id) = victim {
                self.peers.remove(&id);
            }
        }
        self.peers.entry(node).or_insert(Peer::new(boot_epoch, now))
    }

    #[cfg(test)]
    pub(crate) fn get(&self, node: NodeId) -> Option<&Peer> {
        self.peers.get(&node)
    }

    pub(crate) fn get_mut(&mut self, node: NodeId) -> Option<&mut Peer> {
        self.peers.get_mut(&node)
    }

    /// Records how message `sequence` of `node` in `epoch` finished, if that is still the
    /// node's epoch.
    pub(crate) fn mark_done(&mut self, node: NodeId, epoch: u64, sequence: u32, how: Finished) {
        let Some(p) = self.peers.get_mut(&node).filter(|p| p.boot_epoch == epoch) else {
            return;
        };
        let late = match how {
            Finished::Delivered => {
                if p.delivered.is_none_or(|d| d < sequence) {
                    p.delivered = Some(sequence);
                }
                return;
            }
            Finished::FailedDecoding => DropReason::Redundant,
            Finished::GivenUp => DropReason::Stale,
        };
        if p.undelivered.iter().flatten().any(|&(q, _)| q == sequence) {
            return;
        }
        // An empty entry if there is one (`None` sorts first), else the lowest sequence.
        if let Some(entry) = p.undelivered.iter_mut().min_by_key(|e| e.map(|(q, _)| q)) {
            if entry.is_none_or(|(q, _)| q < sequence) {
                *entry = Some((sequence, late));
            }
        }
    }

    /// Why a fragment of message `sequence` from `peer` need not be reassembled, if so.
    pub(crate) fn already_done(peer: &Peer, sequence: u32) -> Option<DropReason> {
        match peer.delivered {
            Some(d) if d == sequence => return Some(DropReason::Redundant),
            Some(d) if d > sequence => return Some(DropReason::Stale),
            _ => {}
        }
        peer.undelivered
            .iter()
            .flatten()
            .find(|&&(q, _)| q == sequence)
            .map(|&(_, late)| late)
    }

    pub(crate) fn iter(&self) -> impl Iterator<Item = (NodeId, &Peer)> {
        self.peers.iter().map(|(&id, p)| (id, p))
    }

    pub(crate) fn len(&self) -> usize {
        self.peers.len()
    }

    /// When the next live peer will be due to be declared lost.
    pub(crate) fn next_loss(&self, timeout: core::time::Duration) -> Option<Instant> {
        self.peers
            .values()
            .filter(|p| !p.lost)
            .map(|p| p.last_heard + timeout)
            .min()
    }

    /// Marks peers silent for `timeout` as lost, calling `on_lost` for each.
    pub(crate) fn expire(
        &mut self,
        now: Instant,
        timeout: core::time::Duration,
        mut on_lost: impl FnMut(NodeId, u64),
    ) {
        for (&id, p) in self.peers.iter_mut() {
            if !p.lost && p.last_heard + timeout <= now {
                p.lost = true;
                on_lost(id, p.boot_epoch);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_accepts_each_counter_once_and_refuses_old_ones() {
        let mut w = ReplayWindow::default();
        for c in [0u64, 5, 3, 4, 300, 299, 173, 45, 140, 150] {
            assert!(w.is_fresh(c), "{c}");
            w.mark(c);
            assert!(!w.is_fresh(c), "{c} twice");
        }
        // The window covers 300 and the 255 counters below it: 45..=300.
        assert!(!w.is_fresh(44));
        assert!(w.is_fresh(46));
        assert!(!w.is_fresh(5));
        assert!(w.is_fresh(301));
        // Bits survive shifts across the two halves.
        w.mark(330);
        for c in [140, 150, 173, 299, 300, 330] {
            assert!(!w.is_fresh(c), "{c} after shift");
        }
        assert!(!w.is_fresh(74), "now below the window");
        assert!(w.is_fresh(151) && w.is_fresh(329));
        w.mark(330 + 200);
        assert!(!w.is_fresh(330) && w.is_fresh(331) && !w.is_fresh(173));
        assert!(!w.is_fresh(u64::MAX));
        w.mark(u64::MAX - 1);
        assert!(!w.is_fresh(u64::MAX - 1));
        assert!(
            !w.is_fresh(530),
            "a jump past the window forgets everything below"
        );
    }

    #[test]
    fn restarts_retire_epochs_and_forget_the_oldest() {
        let mut p = Peer::new(100, Instant::ZERO);
        assert_eq!(p.epoch_status(100), EpochStatus::Current);
        assert_eq!(p.epoch_status(101), EpochStatus::New);
        for e in 101..=(101 + RETIRED_EPOCHS as u64) {
            p.restart(e);
        }
        assert_eq!(
            p.epoch_status(101 + RETIRED_EPOCHS as u64),
            EpochStatus::Current
        );
        for e in 101..(101 + RETIRED_EPOCHS as u64) {
            assert_eq!(p.epoch_status(e), EpochStatus::Retired, "{e}");
        }
        assert_eq!(p.epoch_status(100), EpochStatus::New, "oldest forgotten");
    }

    #[test]
    fn only_delivery_orders_and_the_highest_undelivered_are_remembered() {
        use DropReason::{Redundant, Stale};
        let mut t = PeerTable::new(1);
        let node = NodeId(1);
        t.insert(node, 7, Instant::ZERO);
        let done = |t: &PeerTable, q| PeerTable::already_done(t.get(node).unwrap(), q);
        t.mark_done(node, 7, 1000, Finished::FailedDecoding);
        t.mark_done(node, 7, 900, Finished::GivenUp);
        assert_eq!(done(&t, 1000), Some(Redundant));
        assert_eq!(done(&t, 900), Some(Stale));
        assert_eq!(done(&t, 5), None, "nothing delivered holds back nothing");
        // Given up in any order: the highest REMEMBERED_UNDELIVERED of all are kept.
        for q in [13, 4, 11, 2, 9, 12, 3, 10] {
            t.mark_done(node, 7, q, Finished::GivenUp);
        }
        for q in [1000, 900, 13, 12, 11, 10, 9, 4] {
            assert!(done(&t, q).is_some(), "{q} remembered");
        }
        assert_eq!(done(&t, 3), None, "forgotten: lower than eight others");
        t.mark_done(node, 7, 8, Finished::Delivered);
        t.mark_done(node, 6, 20, Finished::Delivered); // another epoch: ignored
        assert_eq!(
            (done(&t, 8), done(&t, 3), done(&t, 14)),
            (Some(Redundant), Some(Stale), None)
        );
        t.get_mut(node).unwrap().restart(8);
        assert_eq!((done(&t, 8), done(&t, 1000)), (None, None));
    }

    #[test]
    fn full_table_forgets_lost_peers_only() {
        let mut t = PeerTable::new(2);
        t.insert(NodeId(1), 1, Instant::ZERO);
        t.insert(NodeId(2), 1, Instant::from_micros(5));
        assert!(matches!(t.lookup(NodeId(3)), Lookup::Full));
        let mut lost = Vec::new();
        t.expire(
            Instant::from_micros(1_000_002),
            core::time::Duration::from_secs(1),
            |id, _| lost.push(id),
        );
        assert_eq!(lost, vec![NodeId(1)]);
        assert!(matches!(t.lookup(NodeId(3)), Lookup::Vacant));
        t.insert(NodeId(3), 1, Instant::from_micros(1_000_002));
        assert_eq!(t.len(), 2);
        assert!(t.get(NodeId(1)).is_none());
    }
}
