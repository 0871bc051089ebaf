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
//! - A new boot epoch replaces a known sender's current one only when it is shown newer
//!   (the endpoint decides, see `docs/protocol.md`); each peer keeps the newest network-time
//!   stamp its current epoch carried for that.
//! - A counter is accepted only up to [`COUNTER_JUMP_BASE`] plus what
//!   [`MAX_DATAGRAM_RATE_HZ`] allows since the sender was last heard beyond the window's
//!   highest: a counter from far ahead never moves the window.
//! - The table holds at most the configured number of peers. A peer that falls silent is
//!   reported lost but kept (so its retired epochs keep being refused) until its place is
//!   needed for a new sender; live peers are never evicted. New senders are admitted at
//!   most the table's size at once (a whole team starting together is let in at the first
//!   datagrams it sends) and [`ADMISSIONS_PER_SECOND`] after that.

use core::time::Duration;
use std::collections::BTreeMap;

use crate::auth::KeyId;
use crate::link::RateCounter;
use crate::time::duration_micros;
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
/// How far past the window's highest counter a datagram may always jump: more than the
/// datagrams of five of the largest messages (192 each) lost in a row.
pub const COUNTER_JUMP_BASE: u64 = 1024;
/// The most datagrams per second any sender is assumed to send (a node sends about 100 at
/// the defaults; 802.11 at 54 Mbit/s carries under 5 000 of 1400 bytes): beyond
/// [`COUNTER_JUMP_BASE`], a counter may jump by this rate times the time since the sender
/// was last heard.
pub const MAX_DATAGRAM_RATE_HZ: u64 = 10_000;
/// New senders admitted per second once the burst is spent.
pub const ADMISSIONS_PER_SECOND: u32 = 4;

/// A sliding window over datagram counters.
#[derive(Clone, Debug, Default)]
pub(crate) struct ReplayWindow {
    /// Highest counter accepted plus one; zero when none was.
    next: u64,
    /// The lowest counter accepted (meaningful once `next` is not zero).
    first: u64,
    /// Counters accepted.
    accepted: u64,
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

    /// Whether `counter` lies no further ahead of the highest accepted than the sender can
    /// have counted in `silence` (see [`COUNTER_JUMP_BASE`]). An empty window (a first
    /// datagram) takes any counter.
    pub(crate) fn is_plausible(&self, counter: u64, silence: Duration) -> bool {
        if self.next == 0 {
            return true;
        }
        let allowed = COUNTER_JUMP_BASE.saturating_add(
            duration_micros(silence).saturating_mul(MAX_DATAGRAM_RATE_HZ) / 1_000_000,
        );
        counter.saturating_sub(self.next) <= allowed
    }

    fn bit(&self, age: u64) -> bool {
        if age < 128 {
            self.low & (1u128 << age) != 0
        } else {
            self.high & (1u128 << (age - 128)) != 0
        }
    }

    /// Counters from the first accepted to the highest that were never accepted.
    pub(crate) fn missed(&self) -> u64 {
        (self.next - self.first).saturating_sub(self.accepted)
    }

    /// The loss window of `docs/protocol.md` ("Link quality"): the last up to
    /// [`REPLAY_WINDOW`] counters up to the highest accepted, none below the first accepted;
    /// returns how many counters it spans and how many of them were never accepted.
    pub(crate) fn loss(&self) -> (u64, u64) {
        if self.next == 0 {
            return (0, 0);
        }
        let span = (self.next - self.first).min(REPLAY_WINDOW);
        let mask = |bits: u64| match bits {
            0 => 0,
            1..=127 => (1u128 << bits) - 1,
            _ => u128::MAX,
        };
        let seen = (self.low & mask(span)).count_ones()
            + (self.high & mask(span.saturating_sub(128))).count_ones();
        (span, span - u64::from(seen))
    }

    /// Marks `counter` as seen; call only after [`Self::is_fresh`] and authentication.
    pub(crate) fn mark(&mut self, counter: u64) {
        if self.next == 0 || counter < self.first {
            self.first = counter;
        }
        self.accepted = self.accepted.saturating_add(1);
        if counter >= self.next {
            let shift = (counter - self.next).saturating_add(1);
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
    /// Its embeddings delivered, by time.
    pub(crate) delivery_rate: RateCounter,
    /// Counters its retired epochs missed.
    missed_retired: u64,
    pub(crate) schedule: Option<ScheduleBlock>,
    /// The latest network-time stamp (schedule block) of the current epoch, if any.
    pub(crate) newest_stamp: Option<u64>,
    /// The key its latest accepted datagram was sealed with: tried first for its next one.
    pub(crate) key: Option<KeyId>,
}

impl Peer {
    fn new(boot_epoch: u64, now: Instant) -> Peer {
        Peer {
            newest_stamp: None,
            key: None,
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
            delivery_rate: RateCounter::default(),
            missed_retired: 0,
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
        self.missed_retired = self.datagrams_missed();
        self.window = ReplayWindow::default();
        self.delivered = None;
        self.undelivered = [None; REMEMBERED_UNDELIVERED];
        self.schedule = None;
        self.newest_stamp = None;
    }

    /// Records an authentic datagram of it accepted at `now`, sealed with `key`.
    pub(crate) fn accepted(&mut self, now: Instant, key: Option<KeyId>) {
        self.last_heard = now;
        self.key = key;
        crate::stats::bump(&mut self.datagrams_accepted);
    }

    /// Counters below its highest accepted never accepted, over every epoch.
    pub(crate) fn datagrams_missed(&self) -> u64 {
        self.missed_retired.saturating_add(self.window.missed())
    }

    /// Records an accepted stamp of the current epoch.
    pub(crate) fn note_stamp(&mut self, stamp: u64) {
        self.newest_stamp = Some(self.newest_stamp.map_or(stamp, |s| s.max(stamp)));
    }
}

/// A token bucket over admissions of new senders: one token per place in the peer table,
/// refilled at [`ADMISSIONS_PER_SECOND`].
#[derive(Debug)]
struct Admission {
    /// Tokens, in millionths (one token = 1 000 000).
    micro_tokens: u64,
    /// The most tokens, in millionths.
    full: u64,
    refilled: Instant,
}

impl Admission {
    fn refill(&mut self, now: Instant) {
        let elapsed = duration_micros(now.saturating_duration_since(self.refilled));
        self.micro_tokens = self
            .micro_tokens
            .saturating_add(elapsed.saturating_mul(u64::from(ADMISSIONS_PER_SECOND)))
            .min(self.full);
        self.refilled = self.refilled.max(now);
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
    /// Unknown sender and the admission rate is spent.
    Limited,
}

/// Peers by node id. A `BTreeMap` keeps iteration (and so event order) deterministic.
#[derive(Debug)]
pub(crate) struct PeerTable {
    peers: BTreeMap<NodeId, Peer>,
    max_peers: usize,
    admission: Admission,
}

impl PeerTable {
    pub(crate) fn new(max_peers: usize, now: Instant) -> PeerTable {
        PeerTable {
            peers: BTreeMap::new(),
            max_peers,
            admission: {
                let full = u64::try_from(max_peers)
                    .unwrap_or(u64::MAX)
                    .saturating_mul(1_000_000);
                Admission {
                    micro_tokens: full,
                    full,
                    refilled: now,
                }
            },
        }
    }

    /// Looks `node` up at `now`; an unknown sender is `Limited` when no admission token
    /// is left (none is taken here: only [`Self::insert`], after authentication, takes
    /// one, so forgeries cannot spend them).
    pub(crate) fn lookup(&mut self, node: NodeId, now: Instant) -> Lookup<'_> {
        if self.peers.contains_key(&node) {
            return match self.peers.get_mut(&node) {
                Some(p) => Lookup::Known(p),
                None => Lookup::Full,
            };
        }
        if self.peers.len() >= self.max_peers && !self.peers.values().any(|p| p.lost) {
            return Lookup::Full;
        }
        self.admission.refill(now);
        if self.admission.micro_tokens < 1_000_000 {
            Lookup::Limited
        } else {
            Lookup::Vacant
        }
    }

    /// Inserts a new peer; call only after [`Self::lookup`] returned `Vacant`. Forgets the
    /// longest-silent lost peer if the table is full.
    pub(crate) fn insert(&mut self, node: NodeId, boot_epoch: u64, now: Instant) -> &mut Peer {
        self.admission.micro_tokens = self.admission.micro_tokens.saturating_sub(1_000_000);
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
    fn the_loss_window_is_the_example_of_the_protocol_doc() {
        // docs/protocol.md, "Link quality": 0 to 9 sent, 3 and 7 lost, 3 arrives late,
        // then 300 more all accepted.
        let mut w = ReplayWindow::default();
        assert_eq!((w.loss(), w.missed()), ((0, 0), 0));
        for c in (0..10).filter(|c| ![3, 7].contains(c)) {
            w.mark(c);
        }
        assert_eq!((w.loss(), w.missed()), ((10, 2), 2));
        w.mark(3);
        assert_eq!((w.loss(), w.missed()), ((10, 1), 1));
        for c in 10..310 {
            w.mark(c);
        }
        assert_eq!((w.loss(), w.missed()), ((REPLAY_WINDOW, 0), 1));
        // A window that starts late counts from its first counter; one earlier fills in.
        let mut w = ReplayWindow::default();
        w.mark(1000);
        w.mark(1003);
        assert_eq!((w.loss(), w.missed()), ((4, 2), 2));
        w.mark(998);
        assert_eq!((w.loss(), w.missed()), ((6, 3), 3));
        // Spans of 128 and 129 cross the bitmap's halves.
        let mut w = ReplayWindow::default();
        w.mark(0);
        w.mark(127);
        assert_eq!(w.loss(), (128, 126));
        w.mark(128);
        assert_eq!(w.loss(), (129, 126));
    }

    #[test]
    fn counters_may_jump_by_the_base_plus_the_rate_times_the_silence() {
        let mut w = ReplayWindow::default();
        assert!(
            w.is_plausible(u64::MAX - 1, Duration::ZERO),
            "a first counter"
        );
        w.mark(99);
        let now = Duration::ZERO;
        assert!(w.is_plausible(100 + COUNTER_JUMP_BASE, now));
        assert!(!w.is_plausible(101 + COUNTER_JUMP_BASE, now));
        let second = Duration::from_secs(1);
        assert!(w.is_plausible(100 + COUNTER_JUMP_BASE + MAX_DATAGRAM_RATE_HZ, second));
        assert!(!w.is_plausible(101 + COUNTER_JUMP_BASE + MAX_DATAGRAM_RATE_HZ, second));
        assert!(
            !w.is_plausible(1 << 62, Duration::MAX),
            "saturates, never overflows"
        );
        assert!(
            w.is_plausible(5, now),
            "below the window is the window's business"
        );
        // A first counter of 2^64 - 1 (a new epoch's window is not consulted) is marked
        // without overflow, and nothing is fresh after it.
        let mut w = ReplayWindow::default();
        w.mark(u64::MAX);
        assert!(!w.is_fresh(u64::MAX) && !w.is_fresh(u64::MAX - 1));
    }

    #[test]
    fn new_senders_are_admitted_in_a_burst_then_at_the_rate() {
        // The burst is the table's size: 300 of a table of 300 at once. Peers that fall
        // silent (lost) free their places, which new senders take at the rate.
        const BURST: u32 = 300;
        let mut t = PeerTable::new(BURST as usize, Instant::ZERO);
        let mut admitted = 0u32;
        for id in 0..BURST + 100 {
            if matches!(t.lookup(NodeId(id), Instant::ZERO), Lookup::Vacant) {
                t.insert(NodeId(id), 1, Instant::ZERO);
                admitted += 1;
            }
        }
        assert_eq!(admitted, BURST);
        for id in 0..BURST {
            if let Lookup::Known(p) = t.lookup(NodeId(id), Instant::ZERO) {
                p.lost = true;
            }
        }
        let later = Instant::from_micros(1_000_000);
        for id in BURST + 100..BURST + 300 {
            if matches!(t.lookup(NodeId(id), later), Lookup::Vacant) {
                t.insert(NodeId(id), 1, later);
                admitted += 1;
            }
        }
        assert_eq!(admitted, BURST + ADMISSIONS_PER_SECOND);
        // The four took the places of the longest-silent lost peers (ids 0-3, all equally
        // silent); the rest of the burst is still known.
        assert!(matches!(
            t.lookup(NodeId(BURST - 1), later),
            Lookup::Known(_)
        ));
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
        let mut t = PeerTable::new(1, Instant::ZERO);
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
        let mut t = PeerTable::new(2, Instant::ZERO);
        t.insert(NodeId(1), 1, Instant::ZERO);
        t.insert(NodeId(2), 1, Instant::from_micros(5));
        assert!(matches!(t.lookup(NodeId(3), Instant::ZERO), Lookup::Full));
        let mut lost = Vec::new();
        t.expire(
            Instant::from_micros(1_000_002),
            core::time::Duration::from_secs(1),
            |id, _| lost.push(id),
        );
        assert_eq!(lost, vec![NodeId(1)]);
        // A second on, the bucket (two places, both spent) has refilled a token.
        let later = Instant::from_micros(1_000_002);
        assert!(matches!(t.lookup(NodeId(3), later), Lookup::Vacant));
        t.insert(NodeId(3), 1, Instant::from_micros(1_000_002));
        assert_eq!(t.len(), 2);
        assert!(t.get(NodeId(1)).is_none());
    }
}
