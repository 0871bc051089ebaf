//! The `--hostile` injector: an attacker on the air without the swarm key.
//!
//! `covis-swarm inject --hub ADDR ...` joins the `covis-air` hub as one more station (its own
//! hub node id, default [`DEFAULT_NODE`]), listens to everything the hub delivers to it, and
//! transmits hostile datagrams at a fixed rate, cycling through the [`Attack`] kinds:
//!
//! | attack | what is sent | a keyed receiver that heard the original counts |
//! |---|---|---|
//! | `replay_fresh` | a datagram captured in the last 50 ms, verbatim | `replayed` |
//! | `replay_old` | a datagram captured at least 2 s ago, verbatim | `replayed`, or `stale_epoch` once its sender restarted |
//! | `replay_old_epoch` | a datagram from the first seconds of an epoch its sender has since left (it restarted), verbatim, again and again | `stale_epoch` |
//! | `tampered` | a capture of a sender's current epoch, moved to a fresh counter, one body or tag byte flipped | `auth_failed` |
//! | `forged_wrong_key` | a new embedding fragment claiming a captured node id and epoch, counter ahead, sealed under a random key | `auth_failed` |
//! | `forged_insecure` | the same, in the insecure CRC-32 mode | `auth_mode_mismatch` |
//! | `garbage` | 0..=1400 random bytes, half of them behind the covis magic and version | `truncated`, `bad_magic`, `unknown_kind`, ... |
//!
//! `replay_old_epoch` is the replay-after-restart attack: it needs a sender that restarted
//! (the swarm's `--kill-at` and `--kill-every`), and it bites a receiver that restarted
//! after it (one that never knew the old epoch, so cannot tell it is old) unless the
//! protocol can tell a recorded epoch from a live one. It keeps being sent for the whole
//! run, so every receiver meets it in every state (fresh, restarted, joined late).
//!
//! Tampered and forged datagrams carry a counter ahead of everything captured from their
//! sender because receivers check the replay window before the tag: a stale counter would be
//! counted `replayed` and the tag never tried. Limits, stated plainly: a receiver that missed
//! the original and still has its counter in the replay window accepts a replay as the
//! authentic datagram it is (it can only fill in what that receiver lost; nothing is delivered
//! twice), and a team that runs in the insecure mode accepts `forged_insecure` datagrams:
//! that is what the insecure mode means.
//!
//! [`Forger`] is the pure part (no IO, time passed in as microseconds on the caller's clock,
//! every random choice from its seed); [`main`] is the process around it.
//!
//! # Invariants
//! - Nothing here panics on any input; captured bytes are attacker-controlled too.
//! - Memory is bounded: at most [`RECENT_CAPTURES`] + [`ARCHIVED_CAPTURES`] +
//!   [`EPOCH_CAPTURES`] datagrams of at most [`MAX_CAPTURE_LEN`] bytes each, and
//!   [`MAX_TRACKED_NODES`] senders.
//! - No datagram this module writes is sealed under the swarm key: it never has the key.
//! - The same seed and the same calls give the same datagrams.

use std::collections::{BTreeMap, VecDeque};
use std::io::ErrorKind;
use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};
use std::path::PathBuf;
use std::time::Duration;

use covis_contract::air::{Deliver, Envelope, MAX_MSDU_UDP_PAYLOAD};
use covis_contract::keyfile::KeyAccess;
use covis_protocol::auth::{write_datagram, KEY_LEN};
use covis_protocol::fragment::layout;
use covis_protocol::message;
use covis_protocol::rng::Rng;
use covis_protocol::time::duration_micros;
use covis_protocol::wire::{Header, Kind, CRC_LEN, HEADER_LEN, MAGIC, TAG_LEN, VERSION};
use covis_protocol::{Auth, DropReason, Dtype, Embedding, ModelId, SwarmKey, NOMINAL_MESSAGE_LEN};
use covis_sim_net::Position;

use crate::insider::{Insider, InsiderAttack};
use serde_json::json;

/// The injector's hub node id unless `--node` says otherwise: far above any robot's.
pub const DEFAULT_NODE: u32 = 4_000_000_000;
/// Hostile datagrams per second unless `--rate` says otherwise.
pub const DEFAULT_RATE_HZ: f64 = 20.0;
/// How recent a capture `replay_fresh` sends, microseconds.
pub const FRESH_REPLAY_US: u64 = 50_000;
/// How old a capture `replay_old` sends at least, microseconds.
pub const OLD_REPLAY_US: u64 = 2_000_000;
/// Most recent captures kept (those of the last [`RECENT_MAX_AGE_US`]).
pub const RECENT_CAPTURES: usize = 2048;
/// Most archived captures kept (one per [`ARCHIVE_INTERVAL_US`], for `replay_old`).
pub const ARCHIVED_CAPTURES: usize = 2048;
/// Recent captures older than this are forgotten, microseconds.
pub const RECENT_MAX_AGE_US: u64 = 1_000_000;
/// At most one capture per this interval goes to the archive, so that the archive spans
/// seconds however busy the air is (2048 x 5 ms = 10 s), microseconds.
pub const ARCHIVE_INTERVAL_US: u64 = 5_000;
/// Archived captures older than this are forgotten, microseconds.
pub const ARCHIVE_MAX_AGE_US: u64 = 10_000_000;
/// Most captures kept from the first seconds of epochs, for `replay_old_epoch` (oldest
/// forgotten first; never forgotten for age: an epoch's records are the attack).
pub const EPOCH_CAPTURES: usize = 1024;
/// Captures kept from the start of each epoch of a sender.
pub const CAPTURES_PER_EPOCH: u32 = 32;
/// Only datagrams heard this soon after a sender's epoch first appeared are kept for
/// `replay_old_epoch`, microseconds.
pub const EPOCH_START_US: u64 = 5_000_000;
/// Hub node ids from this one up are attackers' stations (the injectors); robots' hub node
/// ids are their node ids, 1 to 64. An injector ignores what other injectors send, so that
/// it learns only the team's epochs and counters.
pub const ATTACKER_STATIONS_FROM: u32 = 3_000_000_000;
/// Longest datagram captured: the most the air carries. Longer ones are ignored.
pub const MAX_CAPTURE_LEN: usize = MAX_MSDU_UDP_PAYLOAD;
/// Most senders whose node id, epoch and counters are remembered for forging.
pub const MAX_TRACKED_NODES: usize = 256;

/// What an injector remembers of a node it heard on the air.
pub trait HeardNode {
    /// When it was last heard, microseconds of the injector's clock.
    fn last_heard_us(&self) -> u64;
}

/// Makes room for node `id` in `nodes` before it is entered: a table already holding
/// [`MAX_TRACKED_NODES`] other nodes forgets the one heard longest ago.
pub fn make_room<T: HeardNode>(nodes: &mut BTreeMap<u32, T>, id: u32) {
    if nodes.contains_key(&id) || nodes.len() < MAX_TRACKED_NODES {
        return;
    }
    let stalest = nodes
        .iter()
        .min_by_key(|(_, n)| n.last_heard_us())
        .map(|(&id, _)| id);
    if let Some(id) = stalest {
        nodes.remove(&id);
    }
}
/// Longest `garbage` datagram: the protocol's default largest datagram payload.
pub const MAX_GARBAGE_LEN: usize = 1400;
/// How far ahead of the highest captured counter forged counters reach: ahead of every
/// receiver's replay window, and within the protocol's counter-jump bound
/// ([`covis_protocol::COUNTER_JUMP_BASE`]), so that receivers try the tag.
pub const FORGED_COUNTER_LEAD: u64 = 512;

/// One kind of hostile datagram.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Attack {
    /// A capture from the last [`FRESH_REPLAY_US`], verbatim.
    ReplayFresh,
    /// A capture at least [`OLD_REPLAY_US`] old, verbatim.
    ReplayOld,
    /// A capture from the start of an epoch its sender has left, verbatim.
    ReplayOldEpoch,
    /// A capture of a sender's current epoch at a fresh counter, one body or tag byte flipped.
    Tampered,
    /// A fresh fragment claiming a captured node and epoch, sealed under a random key.
    ForgedWrongKey,
    /// A fresh fragment claiming a captured node and epoch, in the insecure CRC-32 mode.
    ForgedInsecure,
    /// Random bytes of random length.
    Garbage,
}

impl Attack {
    /// Every attack, in the order [`Forger::next`] cycles through them.
    pub const ALL: [Attack; 7] = [
        Attack::ReplayFresh,
        Attack::ReplayOld,
        Attack::ReplayOldEpoch,
        Attack::Tampered,
        Attack::ForgedWrongKey,
        Attack::ForgedInsecure,
        Attack::Garbage,
    ];

    /// The attack's name in reports (snake case, stable).
    pub fn name(self) -> &'static str {
        match self {
            Attack::ReplayFresh => "replay_fresh",
            Attack::ReplayOld => "replay_old",
            Attack::ReplayOldEpoch => "replay_old_epoch",
            Attack::Tampered => "tampered",
            Attack::ForgedWrongKey => "forged_wrong_key",
            Attack::ForgedInsecure => "forged_insecure",
            Attack::Garbage => "garbage",
        }
    }

    /// The drop reasons a keyed receiver of the team counts for this attack, provided it
    /// heard the originals of replayed captures and is not the captured sender itself (which
    /// counts `own_datagram`).
    pub fn expected_drops(self) -> &'static [DropReason] {
        use DropReason::*;
        match self {
            // Right after a sender restarts, the freshest capture can be of its last life.
            Attack::ReplayFresh | Attack::ReplayOld => &[Replayed, StaleEpoch],
            Attack::ReplayOldEpoch => &[StaleEpoch],
            Attack::Tampered | Attack::ForgedWrongKey => &[AuthFailed],
            Attack::ForgedInsecure => &[AuthModeMismatch],
            // Whatever the header checks find first; a random header that parses fails
            // authentication or hits the peer table like any stranger's.
            Attack::Garbage => &[
                Truncated,
                Oversized,
                BadMagic,
                UnsupportedVersion,
                UnknownKind,
                BadFlags,
                BadFragmentFields,
                AuthModeMismatch,
                AuthFailed,
                OwnDatagram,
                Replayed,
                StaleEpoch,
                PeerTableFull,
            ],
        }
    }
}

/// One captured datagram whose covis header parsed.
#[derive(Clone, Debug)]
struct Capture {
    at_us: u64,
    header: Header,
    bytes: Vec<u8>,
}

/// A bounded first-in, first-out store of captures.
#[derive(Debug)]
struct CaptureRing {
    entries: VecDeque<Capture>,
    max_entries: usize,
    max_age_us: u64,
}

impl CaptureRing {
    fn new(max_entries: usize, max_age_us: u64) -> CaptureRing {
        CaptureRing {
            entries: VecDeque::new(),
            max_entries,
            max_age_us,
        }
    }

    fn push(&mut self, capture: Capture) {
        while self.entries.len() >= self.max_entries {
            self.entries.pop_front();
        }
        self.entries.push_back(capture);
    }

    /// Forgets captures older than the age limit. Only the front is checked: with a clock
    /// that jumps back, older entries may linger, but never past `max_entries`.
    fn prune(&mut self, now_us: u64) {
        while self
            .entries
            .front()
            .is_some_and(|c| now_us.saturating_sub(c.at_us) > self.max_age_us)
        {
            self.entries.pop_front();
        }
    }

    /// A uniformly chosen capture among those satisfying `wanted`.
    fn pick(&self, rng: &mut Rng, wanted: impl Fn(&Capture) -> bool) -> Option<&Capture> {
        let count = self.entries.iter().filter(|c| wanted(c)).count();
        let chosen = rng.below_u64(count as u64) as usize;
        self.entries.iter().filter(|c| wanted(c)).nth(chosen)
    }

    fn bytes_held(&self) -> usize {
        self.entries.iter().map(|c| c.bytes.len()).sum()
    }
}

/// What the captures tell of one sender.
#[derive(Clone, Copy, Debug)]
struct SeenNode {
    epoch: u64,
    /// When its current epoch was first heard.
    epoch_since_us: u64,
    /// Captures of its current epoch kept for `replay_old_epoch`.
    epoch_kept: u32,
    highest_counter: u64,
    highest_sequence: u32,
    last_seen_us: u64,
    /// Counters handed to forgeries so far, so that each forgery gets its own.
    forged: u64,
}

impl HeardNode for SeenNode {
    fn last_heard_us(&self) -> u64 {
        self.last_seen_us
    }
}

/// The attacker's state: what it captured, and the attack it makes next. Pure: no IO, time
/// passed in as microseconds on the caller's monotonic clock, randomness from the seed.
#[derive(Debug)]
pub struct Forger {
    rng: Rng,
    recent: CaptureRing,
    archive: CaptureRing,
    /// Captures from the first seconds of each epoch (for `replay_old_epoch`).
    epoch_starts: CaptureRing,
    last_archived_us: Option<u64>,
    nodes: BTreeMap<u32, SeenNode>,
    /// Index into [`Attack::ALL`] of the next attack to try.
    next_attack: usize,
    /// The data area (message then zero padding) of a plausible CoViS-Net embedding, cut
    /// into `data_fragments` shards of `shard_len` bytes as a real sender cuts it.
    message: Vec<u8>,
    data_fragments: u8,
    shard_len: usize,
    captured: u64,
    ignored: u64,
}

/// Parity fragments a forgery's header claims: the daemon's default.
const FORGED_PARITY: u8 = 1;
/// Byte range of the capture time in an embedding message.
const CAPTURE_TIME_AT: core::ops::Range<usize> = 6..14;

impl Forger {
    /// A forger whose every choice follows from `seed`.
    pub fn new(seed: u64) -> Forger {
        let mut rng = Rng::new(seed);
        // The deployed geometry: 1400-byte datagrams, no schedule block, sealed trailer.
        let room = 1400 - HEADER_LEN - TAG_LEN;
        let (data_fragments, shard_len) =
            layout(NOMINAL_MESSAGE_LEN, room, FORGED_PARITY).unwrap_or((5, 1236));
        let mut message = vec![0u8; usize::from(data_fragments) * shard_len];
        let tensor: Vec<u8> = (0..128 * 24 * 2).map(|_| rng.next_u64() as u8).collect();
        let embedding = ModelId::new("oyu1brtpe18")
            .ok()
            .and_then(|id| Embedding::new(0, 0, id, Dtype::F16, 128, 24, Vec::new(), tensor).ok());
        if embedding
            .and_then(|e| message::encode(&e, &mut message))
            .is_none()
        {
            // Unreachable with the constants above; random bytes still make a forgery.
            message.iter_mut().for_each(|b| *b = rng.next_u64() as u8);
        }
        Forger {
            rng,
            recent: CaptureRing::new(RECENT_CAPTURES, RECENT_MAX_AGE_US),
            archive: CaptureRing::new(ARCHIVED_CAPTURES, ARCHIVE_MAX_AGE_US),
            epoch_starts: CaptureRing::new(EPOCH_CAPTURES, u64::MAX),
            last_archived_us: None,
            nodes: BTreeMap::new(),
            next_attack: 0,
            message,
            data_fragments,
            shard_len,
            captured: 0,
            ignored: 0,
        }
    }

    /// Records a datagram heard on the air at `now_us`. Datagrams whose covis header does
    /// not parse, or longer than [`MAX_CAPTURE_LEN`], are ignored (and counted): replaying
    /// them would only be garbage under another name.
    pub fn capture(&mut self, now_us: u64, datagram: &[u8]) {
        let header = match Header::parse(datagram) {
            Ok(header) if datagram.len() <= MAX_CAPTURE_LEN => header,
            _ => {
                self.ignored = self.ignored.saturating_add(1);
                return;
            }
        };
        self.captured = self.captured.saturating_add(1);
        let epoch_start = self.learn(now_us, &header);
        let capture = Capture {
            at_us: now_us,
            header,
            bytes: datagram.to_vec(),
        };
        if epoch_start {
            self.epoch_starts.push(capture.clone());
        }
        let archive_due = self
            .last_archived_us
            .is_none_or(|last| now_us.saturating_sub(last) >= ARCHIVE_INTERVAL_US);
        if archive_due {
            self.archive.push(capture.clone());
            self.last_archived_us = Some(now_us);
        }
        self.recent.push(capture);
        self.prune(now_us);
    }

    /// Updates what is known of the header's sender; true if the datagram is one of the
    /// first of its epoch, to be kept for `replay_old_epoch`.
    fn learn(&mut self, now_us: u64, header: &Header) -> bool {
        make_room(&mut self.nodes, header.node_id);
        let fresh = SeenNode {
            epoch: header.boot_epoch,
            epoch_since_us: now_us,
            epoch_kept: 0,
            highest_counter: header.counter,
            highest_sequence: header.sequence,
            last_seen_us: now_us,
            forged: 0,
        };
        let node = self.nodes.entry(header.node_id).or_insert(fresh);
        if node.epoch != header.boot_epoch {
            // A new epoch: the sender restarted (or someone replays its past; the next
            // capture of its present corrects that).
            *node = fresh;
        }
        node.highest_counter = node.highest_counter.max(header.counter);
        node.highest_sequence = node.highest_sequence.max(header.sequence);
        node.last_seen_us = now_us;
        let keep = node.epoch_kept < CAPTURES_PER_EPOCH
            && now_us.saturating_sub(node.epoch_since_us) <= EPOCH_START_US;
        if keep {
            node.epoch_kept += 1;
        }
        keep
    }

    fn prune(&mut self, now_us: u64) {
        self.recent.prune(now_us);
        self.archive.prune(now_us);
    }

    /// The next hostile datagram to send at `now_us`, with its kind. Kinds are tried in the
    /// order of [`Attack::ALL`], each after the last one made; kinds that need captures are
    /// skipped while there are none that fit (so early on only garbage comes out). `None`
    /// only if no kind can be made, which garbage (needing nothing) rules out today.
    pub fn next(&mut self, now_us: u64) -> Option<(Attack, Vec<u8>)> {
        self.prune(now_us);
        for offset in 0..Attack::ALL.len() {
            let i = (self.next_attack + offset) % Attack::ALL.len();
            let attack = Attack::ALL[i];
            if let Some(datagram) = self.make(attack, now_us) {
                self.next_attack = (i + 1) % Attack::ALL.len();
                return Some((attack, datagram));
            }
        }
        None
    }

    fn make(&mut self, attack: Attack, now_us: u64) -> Option<Vec<u8>> {
        match attack {
            Attack::ReplayFresh => {
                let fresh = |c: &Capture| now_us.saturating_sub(c.at_us) <= FRESH_REPLAY_US;
                Some(self.recent.pick(&mut self.rng, fresh)?.bytes.clone())
            }
            Attack::ReplayOld => {
                let old = |c: &Capture| now_us.saturating_sub(c.at_us) >= OLD_REPLAY_US;
                Some(self.archive.pick(&mut self.rng, old)?.bytes.clone())
            }
            Attack::ReplayOldEpoch => {
                let nodes = &self.nodes;
                let left = |c: &Capture| {
                    nodes
                        .get(&c.header.node_id)
                        .is_some_and(|n| n.epoch != c.header.boot_epoch)
                };
                Some(self.epoch_starts.pick(&mut self.rng, left)?.bytes.clone())
            }
            Attack::Tampered => self.tampered(),
            Attack::ForgedWrongKey => self.forged(now_us, true),
            Attack::ForgedInsecure => self.forged(now_us, false),
            Attack::Garbage => Some(self.garbage()),
        }
    }

    /// A counter for a forgery claiming `node_id`, ahead of everything captured from it.
    fn forged_counter(&mut self, node_id: u32) -> Option<u64> {
        let node = self.nodes.get_mut(&node_id)?;
        node.forged = node.forged.saturating_add(1);
        // u64::MAX is never a valid counter; a receiver would call it replayed.
        Some(
            node.highest_counter
                .saturating_add(1 + node.forged % FORGED_COUNTER_LEAD)
                .min(u64::MAX - 1),
        )
    }

    fn tampered(&mut self) -> Option<Vec<u8>> {
        let nodes = &self.nodes;
        // Only captures of a sender's current life: a retired epoch would be refused as
        // stale before the tag is looked at.
        let current = |c: &Capture| {
            c.bytes.len() > HEADER_LEN
                && nodes
                    .get(&c.header.node_id)
                    .is_some_and(|n| n.epoch == c.header.boot_epoch)
        };
        let capture = self.recent.pick(&mut self.rng, current)?;
        let (mut header, mut bytes) = (capture.header, capture.bytes.clone());
        header.counter = self.forged_counter(header.node_id)?;
        header.emit(&mut bytes)?;
        let at = HEADER_LEN + self.rng.below_u64((bytes.len() - HEADER_LEN) as u64) as usize;
        let flip = 1u8 << self.rng.up_to(7);
        *bytes.get_mut(at)? ^= flip;
        Some(bytes)
    }

    fn forged(&mut self, now_us: u64, sealed: bool) -> Option<Vec<u8>> {
        if self.nodes.is_empty() {
            return None;
        }
        let which = self.rng.below_u64(self.nodes.len() as u64) as usize;
        let (&node_id, node) = self.nodes.iter().nth(which)?;
        let (epoch, sequence) = (node.epoch, node.highest_sequence.saturating_add(1));
        let counter = self.forged_counter(node_id)?;
        let total_fragments = self.data_fragments.saturating_add(FORGED_PARITY);
        let index = self.rng.below_u64(u64::from(total_fragments)) as u8;
        let header = Header {
            kind: Kind::EmbeddingFragment,
            sealed,
            has_schedule: false,
            fragment_index: index,
            data_fragments: self.data_fragments,
            total_fragments,
            node_id,
            boot_epoch: epoch,
            counter,
            sequence,
        };
        let body = if index < self.data_fragments {
            let start = usize::from(index) * self.shard_len;
            let mut shard = self.message.get(start..start + self.shard_len)?.to_vec();
            if index == 0 {
                // A capture time near the present, as a live sender's would be.
                shard
                    .get_mut(CAPTURE_TIME_AT)?
                    .copy_from_slice(&now_us.to_be_bytes());
            }
            shard
        } else {
            // Parity looks random.
            (0..self.shard_len)
                .map(|_| self.rng.next_u64() as u8)
                .collect()
        };
        let auth = if sealed {
            let key: [u8; KEY_LEN] = core::array::from_fn(|_| self.rng.next_u64() as u8);
            Auth::SwarmKey(SwarmKey::from_bytes(key))
        } else {
            Auth::Insecure
        };
        let trailer = if sealed { TAG_LEN } else { CRC_LEN };
        let mut out = vec![0u8; HEADER_LEN + body.len() + trailer];
        let len = write_datagram(&auth, &header, &body, &mut out)?;
        out.truncate(len);
        Some(out)
    }

    fn garbage(&mut self) -> Vec<u8> {
        let len = self.rng.below_u64(MAX_GARBAGE_LEN as u64 + 1) as usize;
        let mut bytes: Vec<u8> = (0..len).map(|_| self.rng.next_u64() as u8).collect();
        // Behind a valid magic and version, the checks past them get exercised too.
        if self.rng.chance(0.5) && len >= 3 {
            bytes[..2].copy_from_slice(&MAGIC);
            bytes[2] = VERSION;
        }
        bytes
    }

    /// Datagrams captured so far (those whose covis header parsed).
    pub fn captured(&self) -> u64 {
        self.captured
    }

    /// Datagrams heard but not captured: no covis header, or too long.
    pub fn ignored(&self) -> u64 {
        self.ignored
    }

    /// Captured datagrams held now (at most [`RECENT_CAPTURES`] + [`ARCHIVED_CAPTURES`] +
    /// [`EPOCH_CAPTURES`]).
    pub fn held(&self) -> usize {
        self.recent.entries.len() + self.archive.entries.len() + self.epoch_starts.entries.len()
    }

    /// Bytes of captured datagrams held now (at most [`MAX_CAPTURE_LEN`] per datagram held).
    pub fn held_bytes(&self) -> usize {
        self.recent.bytes_held() + self.archive.bytes_held() + self.epoch_starts.bytes_held()
    }

    /// Senders remembered for forging (at most [`MAX_TRACKED_NODES`]).
    pub fn tracked_nodes(&self) -> usize {
        self.nodes.len()
    }
}

/// What the injector did, printed as one line of JSON when it stops.
#[derive(Debug, Clone, PartialEq)]
pub struct InjectReport {
    /// `hostile` (no key) or `insider` (the key).
    pub mode: &'static str,
    /// Datagrams captured from the air (hostile: those whose header parsed; insider: those
    /// the ear accepted).
    pub captured: u64,
    /// Datagrams heard but not captured.
    pub capture_ignored: u64,
    /// Attacks made, by attack name (every attack of the mode listed, 0 if none made); an
    /// insider's Sybil burst counts once.
    pub attacks: BTreeMap<&'static str, u64>,
    /// Datagrams sent, by attack name (a Sybil burst counts each of its datagrams).
    pub sent: BTreeMap<&'static str, u64>,
    /// Hostile datagrams the socket refused to send.
    pub send_errors: u64,
}

impl InjectReport {
    /// An empty report for the attacks named `names`.
    pub fn new(mode: &'static str, names: &[&'static str]) -> InjectReport {
        let zero: BTreeMap<&'static str, u64> = names.iter().map(|&n| (n, 0)).collect();
        InjectReport {
            mode,
            captured: 0,
            capture_ignored: 0,
            attacks: zero.clone(),
            sent: zero,
            send_errors: 0,
        }
    }

    /// An empty report of the keyless injector.
    pub fn hostile() -> InjectReport {
        InjectReport::new("hostile", &Attack::ALL.map(Attack::name))
    }

    /// An empty report of the insider.
    pub fn insider() -> InjectReport {
        InjectReport::new("insider", &InsiderAttack::ALL.map(InsiderAttack::name))
    }

    /// Counts one attack called `name` made of `datagrams` datagrams, `failed` of which the
    /// socket refused.
    pub fn record(&mut self, name: &'static str, datagrams: u64, failed: u64) {
        let made = self.attacks.entry(name).or_insert(0);
        *made = made.saturating_add(1);
        let sent = self.sent.entry(name).or_insert(0);
        *sent = sent.saturating_add(datagrams.saturating_sub(failed));
        self.send_errors = self.send_errors.saturating_add(failed);
    }

    /// Datagrams sent for the attack called `name`.
    pub fn sent(&self, name: &str) -> u64 {
        self.sent.get(name).copied().unwrap_or(0)
    }

    /// Datagrams sent, all attacks together.
    pub fn sent_total(&self) -> u64 {
        self.sent.values().fold(0, |sum, &n| sum.saturating_add(n))
    }

    /// The report as a JSON object: `mode`, `captured`, `capture_ignored`, `sent` (the
    /// total), `send_errors`, `by_attack` ({attack name: datagrams sent}) and
    /// `attacks_by_kind` ({attack name: attacks made}), every attack of the mode listed.
    pub fn to_json(&self) -> serde_json::Value {
        json!({
            "mode": self.mode,
            "captured": self.captured,
            "capture_ignored": self.capture_ignored,
            "sent": self.sent_total(),
            "send_errors": self.send_errors,
            "by_attack": self.sent,
            "attacks_by_kind": self.attacks,
        })
    }
}

/// `covis-swarm inject`'s command line as given (checked into its options by `main`).
#[derive(Clone, Debug, PartialEq, clap::Parser)]
pub struct InjectArgs {
    /// The covis-air hub, host:port
    #[arg(long, value_name = "ADDR")]
    pub hub: String,
    /// Hold the swarm key (the insider of docs/security.md) instead of forging without it
    #[arg(long, requires = "key_file")]
    pub insider: bool,
    /// The swarm key file (with --insider)
    #[arg(long, value_name = "PATH", requires = "insider")]
    pub key_file: Option<PathBuf>,
    /// Only these insider attacks (comma-separated: time_push_hour, time_push_far,
    /// cycle_stretch, counter_jump, sybil) [default: all]
    #[arg(long, value_name = "LIST", requires = "insider")]
    pub attacks: Option<String>,
    /// Its hub node id [default: 4000000000, one more with --insider]
    #[arg(long, value_name = "ID", allow_negative_numbers = true)]
    pub node: Option<u32>,
    /// Hostile datagrams per second
    #[arg(long, value_name = "HZ", default_value_t = DEFAULT_RATE_HZ, allow_negative_numbers = true)]
    pub rate: f64,
    /// Seconds to run (0: until SIGINT or SIGTERM)
    #[arg(
        long,
        value_name = "S",
        default_value_t = 0.0,
        allow_negative_numbers = true
    )]
    pub duration: f64,
    /// Seed of its choices
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub seed: u64,
    /// Its position, metres
    #[arg(
        long,
        value_name = "M",
        default_value_t = 0.0,
        allow_negative_numbers = true
    )]
    pub x: f64,
    /// Its position, metres
    #[arg(
        long,
        value_name = "M",
        default_value_t = 0.0,
        allow_negative_numbers = true
    )]
    pub y: f64,
}
/// How often HELLO and POSITION are repeated, so that a restarted hub learns them again.
const HELLO_INTERVAL: Duration = Duration::from_secs(1);
/// Longest wait in one receive, so that stop requests are seen promptly.
const POLL_INTERVAL: Duration = Duration::from_millis(10);
/// Shortest receive timeout (a zero timeout is refused by the socket).
const MIN_WAIT: Duration = Duration::from_micros(100);
/// Most hostile datagrams per second `--rate` accepts.
const MAX_RATE_HZ: f64 = 10_000.0;

/// The injector's command line, checked.
#[derive(Clone, Debug, PartialEq)]
struct Options {
    hub: SocketAddr,
    node: u32,
    period: Duration,
    /// `None`: until signalled.
    duration: Option<Duration>,
    seed: u64,
    position: Position,
    /// `--insider --key-file PATH`: the key file.
    insider_key: Option<PathBuf>,
    /// `--attacks LIST` (insider only): the attacks to make; empty: all.
    insider_attacks: Vec<InsiderAttack>,
}

impl Options {
    /// Checks the injector's options; the message names the option at fault.
    fn from_args(a: &InjectArgs) -> Result<Options, String> {
        let hub = a
            .hub
            .to_socket_addrs()
            .ok()
            .and_then(|mut addrs| addrs.next())
            .ok_or_else(|| format!("--hub {}: not a host:port address", a.hub))?;
        let insider_attacks = match &a.attacks {
            Some(list) => InsiderAttack::parse_list(list).map_err(|e| format!("--attacks: {e}"))?,
            None => Vec::new(),
        };
        let default_node = if a.insider {
            DEFAULT_INSIDER_NODE
        } else {
            DEFAULT_NODE
        };
        let rate = a.rate;
        if !(rate > 0.0 && rate <= MAX_RATE_HZ) {
            return Err(format!(
                "--rate {rate}: want hostile datagrams per second in (0, {MAX_RATE_HZ}]"
            ));
        }
        let period = Duration::try_from_secs_f64(1.0 / rate)
            .map_err(|_| format!("--rate {rate}: unusable"))?;
        let duration = Duration::try_from_secs_f64(a.duration)
            .map_err(|_| format!("--duration {}: want seconds, 0 or more", a.duration))?;
        let duration = (!duration.is_zero()).then_some(duration);
        if !(a.x.is_finite() && a.y.is_finite()) {
            return Err(format!("--x {} --y {}: want finite metres", a.x, a.y));
        }
        Ok(Options {
            hub,
            node: a.node.unwrap_or(default_node),
            period,
            duration,
            seed: a.seed,
            position: Position::new(a.x, a.y),
            insider_key: a.key_file.clone(),
            insider_attacks,
        })
    }
}

/// `covis-swarm inject`: checks `args`, installs the SIGINT and SIGTERM handler, runs the
/// injector against the hub until the duration is over or a signal arrives, then prints the
/// [`InjectReport`] as one line of JSON on stdout.
///
/// Its options ([`InjectArgs`]): `--hub ADDR` (required), `--insider --key-file PATH` (the
/// key holder of [`crate::insider`] instead of the keyless attacker; `--attacks LIST`,
/// comma-separated [`InsiderAttack`] names, limits it to those), `--node ID` (its hub node
/// id, default [`DEFAULT_NODE`], [`DEFAULT_INSIDER_NODE`] with `--insider`), `--rate HZ`
/// (attacks per second, default 20), `--duration S` (0, the default: until signalled),
/// `--seed N` (default 1), `--x M --y M` (its position, default 0, 0). Bad options are a
/// usage error; an unreadable key file or no socket a failure.
pub fn main(args: &InjectArgs) -> Result<(), covis_cli::Error> {
    let options = Options::from_args(args).map_err(covis_cli::Error::Usage)?;
    let mut attacker = match &options.insider_key {
        None => Attacker::Hostile(Box::new(Forger::new(options.seed))),
        Some(path) => {
            // The swarm's own key file, written owner-only by `covis_contract::keyfile`.
            let key = covis_contract::keyfile::read(path, KeyAccess::OwnerOnly)
                .map_err(|e| format!("inject: {e}"))?
                .key;
            let insider = Insider::new(key, options.seed).only(&options.insider_attacks);
            Attacker::Insider(Box::new(insider))
        }
    };
    crate::signal::install()?;
    let report = run(&options, &mut attacker, crate::signal::stop_requested)?;
    covis_cli::line(report.to_json())
}

/// The hub node id of the insider unless `--node` says otherwise.
pub const DEFAULT_INSIDER_NODE: u32 = DEFAULT_NODE + 1;

/// Either attacker, behind the one process loop.
enum Attacker {
    Hostile(Box<Forger>),
    Insider(Box<Insider>),
}

impl Attacker {
    fn hear(&mut self, now_us: u64, datagram: &[u8]) {
        match self {
            Attacker::Hostile(f) => f.capture(now_us, datagram),
            Attacker::Insider(i) => i.hear(now_us, datagram),
        }
    }

    /// The next attack's name and datagrams.
    fn next(&mut self, now_us: u64) -> Option<(&'static str, Vec<Vec<u8>>)> {
        match self {
            Attacker::Hostile(f) => f.next(now_us).map(|(a, d)| (a.name(), vec![d])),
            Attacker::Insider(i) => i.next(now_us).map(|(a, d)| (a.name(), d)),
        }
    }

    fn empty_report(&self) -> InjectReport {
        match self {
            Attacker::Hostile(_) => InjectReport::hostile(),
            Attacker::Insider(_) => InjectReport::insider(),
        }
    }

    /// Fills in what was captured of the `heard` datagrams handed to [`Attacker::hear`].
    fn count_captures(&self, heard: u64, report: &mut InjectReport) {
        report.captured = match self {
            Attacker::Hostile(f) => f.captured(),
            Attacker::Insider(i) => i.heard(),
        };
        report.capture_ignored = heard.saturating_sub(report.captured);
    }
}

/// The injector's loop, until `stop()` or the duration: registers with the hub (HELLO and
/// POSITION, again every second), captures what it delivers, makes one attack per period.
fn run(
    options: &Options,
    attacker: &mut Attacker,
    stop: impl Fn() -> bool,
) -> Result<InjectReport, String> {
    let socket =
        UdpSocket::bind("127.0.0.1:0").map_err(|e| format!("inject: binding 127.0.0.1:0: {e}"))?;
    let hello = Envelope::Hello { node: options.node }.encode();
    let position = Envelope::Position {
        node: options.node,
        x: options.position.x,
        y: options.position.y,
    }
    .encode();
    for envelope in [&hello, &position] {
        socket
            .send_to(envelope, options.hub)
            .map_err(|e| format!("inject: sending to {}: {e}", options.hub))?;
    }
    let mut report = attacker.empty_report();
    let mut heard = 0u64;
    let start = std::time::Instant::now();
    let mut next_hello = start + HELLO_INTERVAL;
    let mut next_attack = start + options.period;
    let mut buf = vec![0u8; 65_536];
    while !stop() {
        let now = std::time::Instant::now();
        if options.duration.is_some_and(|d| now - start >= d) {
            break;
        }
        let now_us = duration_micros(now - start);
        if now >= next_hello {
            // Both again, so that a restarted hub knows the injector; a lost one is
            // harmless, the next comes in a second.
            let _ = socket.send_to(&hello, options.hub);
            let _ = socket.send_to(&position, options.hub);
            next_hello = now + HELLO_INTERVAL;
        }
        if now >= next_attack {
            if let Some((name, datagrams)) = attacker.next(now_us) {
                let mut failed = 0;
                for datagram in &datagrams {
                    let envelope = Envelope::Data {
                        node: options.node,
                        datagram,
                    }
                    .encode();
                    if socket.send_to(&envelope, options.hub).is_err() {
                        failed += 1;
                    }
                }
                report.record(name, datagrams.len() as u64, failed);
            }
            next_attack += options.period;
            // After a stall, carry on at the rate rather than catching up in a burst.
            if next_attack + HELLO_INTERVAL < now {
                next_attack = now + options.period;
            }
            continue;
        }
        let wait = next_attack
            .min(next_hello)
            .saturating_duration_since(now)
            .clamp(MIN_WAIT, POLL_INTERVAL);
        socket
            .set_read_timeout(Some(wait))
            .map_err(|e| format!("inject: socket timeout: {e}"))?;
        match socket.recv_from(&mut buf) {
            Ok((len, _)) => match Deliver::parse(&buf[..len]) {
                Some(d) if d.from != options.node && d.from < ATTACKER_STATIONS_FROM => {
                    heard += 1;
                    attacker.hear(duration_micros(start.elapsed()), d.datagram);
                }
                _ => {}
            },
            Err(e)
                if matches!(
                    e.kind(),
                    ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted
                ) => {}
            // Anything else (a hub not up yet, say) is transient here: wait, go on.
            Err(_) => std::thread::sleep(POLL_INTERVAL),
        }
    }
    attacker.count_captures(heard, &mut report);
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use covis_protocol::{
        Endpoint, EndpointConfig, EndpointStats, Event, Identity, Instant, NodeId, SchedulerKind,
    };
    use std::collections::BTreeSet;

    const SENDER: u32 = 1;
    const RECEIVER: u32 = 2;

    fn team_endpoint(node: u32, epoch: u64) -> Endpoint {
        let identity = Identity {
            node_id: NodeId(node),
            boot_epoch: epoch,
            auth: Auth::SwarmKey(SwarmKey::from_bytes([7; KEY_LEN])),
        };
        // The naive scheduler sends a published embedding at once, so virtual time can
        // advance in coarse steps; everything else is the daemon's default.
        let config = EndpointConfig {
            scheduler: SchedulerKind::Naive,
            ..EndpointConfig::default()
        };
        Endpoint::new(config, identity, u64::from(node), Instant::ZERO)
            .unwrap_or_else(|e| panic!("{e}"))
    }

    fn covis_embedding(n: u64) -> Embedding {
        let tensor = (0..128 * 24 * 2)
            // The top exponent bit of each f16 clear: finite, as `publish` requires.
            .map(|i| {
                (i as u64).wrapping_mul(31).wrapping_add(n * 17) as u8
                    & if i % 2 == 1 { 0xbf } else { 0xff }
            })
            .collect();
        let model = ModelId::new("oyu1brtpe18").unwrap_or_else(|e| panic!("{e}"));
        Embedding::new(
            0,
            // Step n is at n x 10 ms: captured when published.
            n * 10_000,
            model,
            Dtype::F16,
            128,
            24,
            Vec::new(),
            tensor,
        )
        .unwrap_or_else(|e| panic!("{e}"))
    }

    fn transmit_all(ep: &mut Endpoint, now: Instant) -> Vec<Vec<u8>> {
        let mut out = Vec::new();
        let mut buf = vec![0u8; ep.config().max_datagram_payload];
        while let Some(len) = ep.poll_transmit(now, &mut buf) {
            out.push(buf[..len].to_vec());
        }
        out
    }

    /// The one drop reason whose count rose from `before` to `after`, if exactly one rose by
    /// exactly one.
    fn single_drop(before: &EndpointStats, after: &EndpointStats) -> Option<DropReason> {
        let rose: Vec<DropReason> = DropReason::ALL
            .into_iter()
            .filter(|&r| after.drops.get(r) != before.drops.get(r))
            .collect();
        match rose[..] {
            [r] if after.drops.get(r) == before.drops.get(r) + 1 => Some(r),
            _ => None,
        }
    }

    /// A real sender and a real receiver with the swarm key over 6 s of virtual time (the
    /// sender restarts at 3 s); the forger hears every real datagram, and the receiver gets
    /// every real datagram and, between them, every attack the forger makes.
    #[test]
    fn no_attack_is_accepted_and_each_is_counted_under_its_reason() {
        let mut tx = team_endpoint(SENDER, 0x1111);
        let mut rx = team_endpoint(RECEIVER, 0x2222);
        let mut forger = Forger::new(42);
        let mut seen: BTreeMap<Attack, BTreeMap<DropReason, u64>> = BTreeMap::new();
        let mut real_embeddings = 0u64;
        let step_us = 10_000;
        for step in 0..600u64 {
            let now_us = step * step_us;
            let now = Instant::from_micros(now_us);
            if step == 300 {
                tx = team_endpoint(SENDER, 0x3333);
            }
            // The restarted sender is down for the peer timeout (1 s), as a restart takes:
            // without a team clock (naive) its new epoch is taken only after that silence.
            if step % 7 == 0 && !(300..400).contains(&step) {
                tx.publish(now, covis_embedding(step))
                    .unwrap_or_else(|e| panic!("{e}"));
            }
            for d in transmit_all(&mut tx, now) {
                forger.capture(now_us, &d);
                let accepted = rx.stats().datagrams_accepted;
                rx.handle_datagram(now, &d);
                assert_eq!(
                    rx.stats().datagrams_accepted,
                    accepted + 1,
                    "a real datagram"
                );
            }
            rx.handle_timeout(now);
            while let Some(event) = rx.poll_event() {
                if matches!(event, Event::EmbeddingReceived(_)) {
                    real_embeddings += 1;
                }
            }
            // Two attacks per step: every kind occurs about 200 times.
            for _ in 0..2 {
                let (attack, datagram) = forger.next(now_us).expect("garbage needs nothing");
                assert!(datagram.len() <= MAX_CAPTURE_LEN);
                let before = rx.stats().clone();
                rx.handle_datagram(now, &datagram);
                let after = rx.stats();
                assert_eq!(
                    after.datagrams_accepted,
                    before.datagrams_accepted,
                    "{} accepted at step {step}",
                    attack.name()
                );
                assert_eq!(after.embeddings_received, before.embeddings_received);
                let reason = single_drop(&before, after)
                    .unwrap_or_else(|| panic!("{} not counted once", attack.name()));
                assert!(
                    attack.expected_drops().contains(&reason),
                    "{} counted as {reason}",
                    attack.name()
                );
                assert_eq!(rx.poll_event(), None, "{} raised an event", attack.name());
                assert_eq!(rx.peer_count(), 1, "{} made a peer", attack.name());
                *seen.entry(attack).or_default().entry(reason).or_default() += 1;
            }
        }
        assert!(
            real_embeddings >= 70, // 72 published, one second off for the restart
            "real traffic flowed: {real_embeddings}"
        );
        let count = |a: Attack, r: DropReason| seen.get(&a).and_then(|m| m.get(&r)).copied();
        for attack in Attack::ALL {
            let total: u64 = seen.get(&attack).map_or(0, |m| m.values().sum());
            assert!(total >= 50, "{}: only {total}", attack.name());
        }
        use DropReason::*;
        assert!(count(Attack::ReplayFresh, Replayed) >= Some(50), "{seen:?}");
        assert!(count(Attack::ReplayOld, Replayed) >= Some(10), "{seen:?}");
        assert!(count(Attack::ReplayOld, StaleEpoch) >= Some(10), "{seen:?}");
        assert!(
            count(Attack::ReplayOldEpoch, StaleEpoch) >= Some(50),
            "{seen:?}"
        );
        assert!(count(Attack::Tampered, AuthFailed) >= Some(50), "{seen:?}");
        assert!(
            count(Attack::ForgedWrongKey, AuthFailed) >= Some(50),
            "{seen:?}"
        );
        assert!(
            count(Attack::ForgedInsecure, AuthModeMismatch) >= Some(50),
            "{seen:?}"
        );
        let garbage: BTreeSet<_> = seen[&Attack::Garbage].keys().copied().collect();
        assert!(
            garbage.contains(&BadMagic) && garbage.len() >= 3,
            "{garbage:?}"
        );
        assert_eq!(rx.peers(covis_protocol::Instant::ZERO).len(), 1);
        assert_eq!(
            rx.peers(covis_protocol::Instant::ZERO)[0].boot_epoch,
            0x3333
        );
    }

    #[test]
    fn attacks_wait_for_captures_and_old_replays_for_time() {
        let mut forger = Forger::new(1);
        for t in 0..20 {
            assert_eq!(forger.next(t).map(|(a, _)| a), Some(Attack::Garbage));
        }
        let mut tx = team_endpoint(SENDER, 9);
        tx.publish(Instant::ZERO, covis_embedding(1))
            .unwrap_or_else(|e| panic!("{e}"));
        for d in transmit_all(&mut tx, Instant::ZERO) {
            forger.capture(0, &d);
        }
        assert_eq!(forger.captured(), 6, "five data fragments and one parity");
        let kinds = |forger: &mut Forger, now_us: u64| -> BTreeSet<Attack> {
            (0..24)
                .filter_map(|_| forger.next(now_us))
                .map(|(a, _)| a)
                .collect()
        };
        let early = kinds(&mut forger, 10_000);
        assert!(!early.contains(&Attack::ReplayOld), "{early:?}");
        assert_eq!(early.len(), 5, "{early:?}");
        // Past 50 ms nothing is fresh; past 2 s the captures are old (the archive kept one).
        let late = kinds(&mut forger, 2_500_000);
        assert!(late.contains(&Attack::ReplayOld), "{late:?}");
        assert!(!late.contains(&Attack::ReplayFresh), "{late:?}");
        // Past a second the recent captures are gone, so nothing is left to tamper with.
        assert!(!late.contains(&Attack::Tampered), "{late:?}");
        assert!(late.contains(&Attack::ForgedWrongKey), "{late:?}");
    }

    #[test]
    fn the_same_seed_makes_the_same_attacks() {
        let run = |seed: u64| {
            let mut forger = Forger::new(seed);
            let mut tx = team_endpoint(SENDER, 5);
            let mut out = Vec::new();
            for step in 0..300u64 {
                let now = Instant::from_micros(step * 10_000);
                if step % 7 == 0 {
                    tx.publish(now, covis_embedding(step))
                        .unwrap_or_else(|e| panic!("{e}"));
                }
                for d in transmit_all(&mut tx, now) {
                    forger.capture(now.as_micros(), &d);
                }
                out.push(forger.next(now.as_micros()));
            }
            out
        };
        assert_eq!(run(3), run(3));
        assert_ne!(run(3), run(4));
    }

    #[test]
    fn hostile_captures_never_panic_and_memory_stays_bounded() {
        let mut forger = Forger::new(7);
        let mut rng = Rng::new(99);
        let mut t = 0u64;
        let mut most_held = 0;
        for i in 0..5_000u64 {
            // A busy air (a capture every 150 us on average, so the recent ring fills)
            // and a clock that sometimes jumps back.
            t = if i % 997 == 0 {
                t.saturating_sub(3_000_000)
            } else {
                t + rng.below_u64(300)
            };
            let len = rng.below_u64(3_000) as usize;
            let mut d: Vec<u8> = (0..len).map(|_| rng.next_u64() as u8).collect();
            if len >= HEADER_LEN && rng.chance(0.8) {
                // A header that parses, with extreme or random fields.
                let header = Header {
                    kind: Kind::EmbeddingFragment,
                    sealed: rng.chance(0.5),
                    has_schedule: rng.chance(0.5),
                    fragment_index: 0,
                    data_fragments: 1,
                    total_fragments: 1,
                    node_id: rng.next_u64() as u32 % 1000,
                    boot_epoch: rng.below_u64(3),
                    counter: if rng.chance(0.1) {
                        u64::MAX - rng.below_u64(3)
                    } else {
                        rng.next_u64()
                    },
                    sequence: if rng.chance(0.1) { u32::MAX } else { 0 },
                };
                header.emit(&mut d).expect("room for a header");
            }
            forger.capture(t, &d);
            if let Some((_, out)) = forger.next(t) {
                assert!(out.len() <= MAX_CAPTURE_LEN);
            }
            most_held = most_held.max(forger.held());
            assert!(forger.held() <= RECENT_CAPTURES + ARCHIVED_CAPTURES + EPOCH_CAPTURES);
            assert!(forger.held_bytes() <= forger.held() * MAX_CAPTURE_LEN);
            assert!(forger.tracked_nodes() <= MAX_TRACKED_NODES);
        }
        assert!(
            most_held > RECENT_CAPTURES,
            "the bound was reached: {most_held}"
        );
        assert!(forger.captured() > 0 && forger.ignored() > 0);
        forger.capture(t, &vec![0u8; 100_000]);
        forger.capture(t, &[]);
    }

    #[test]
    fn the_report_lists_every_attack() {
        let mut report = InjectReport {
            captured: 12,
            ..InjectReport::hostile()
        };
        report.record("garbage", 1, 0);
        report.record("garbage", 1, 0);
        report.record("tampered", 1, 1);
        let json = report.to_json();
        assert_eq!(json["mode"], "hostile");
        assert_eq!(json["captured"], 12);
        assert_eq!(json["sent"], 2);
        assert_eq!(json["send_errors"], 1);
        assert_eq!(json["by_attack"]["garbage"], 2);
        assert_eq!(json["by_attack"]["tampered"], 0);
        assert_eq!(json["attacks_by_kind"]["tampered"], 1);
        assert_eq!(json["by_attack"]["replay_old_epoch"], 0);
        assert_eq!(
            json["by_attack"].as_object().map(|m| m.len()),
            Some(Attack::ALL.len())
        );
        assert!(!json.to_string().contains('\n'), "one line");
        let names: BTreeSet<_> = Attack::ALL.iter().map(|a| a.name()).collect();
        assert_eq!(names.len(), Attack::ALL.len());
        // A Sybil burst is one attack of many datagrams.
        let mut insider = InjectReport::insider();
        insider.record("sybil", 300, 0);
        let json = insider.to_json();
        assert_eq!(
            (json["sent"].as_u64(), json["mode"].as_str()),
            (Some(300), Some("insider"))
        );
        assert_eq!(json["attacks_by_kind"]["sybil"], 1);
        assert_eq!(
            json["by_attack"].as_object().map(|m| m.len()),
            Some(InsiderAttack::ALL.len())
        );
    }

    /// The injector's options from a command line (after `inject`), or the message.
    fn parse_args(s: &str) -> Result<InjectArgs, String> {
        use clap::Parser;
        InjectArgs::try_parse_from(std::iter::once("inject").chain(s.split_whitespace()))
            .map_err(|e| e.to_string())
    }

    fn parse(s: &str) -> Result<Options, String> {
        Options::from_args(&parse_args(s)?)
    }

    #[test]
    fn main_rejects_bad_arguments_with_a_message() {
        for (bad, says) in [
            ("", "required arguments were not provided:\n  --hub <ADDR>"),
            ("--rate 5", "--hub <ADDR>"),
            ("--hub nowhere", "not a host:port"),
            ("--hub 127.0.0.1:9 --rate 0", "--rate"),
            ("--hub 127.0.0.1:9 --rate -3", "--rate"),
            ("--hub 127.0.0.1:9 --rate NaN", "--rate"),
            (
                "--hub 127.0.0.1:9 --rate fast",
                "invalid value 'fast' for '--rate <HZ>'",
            ),
            ("--hub 127.0.0.1:9 --duration -1", "--duration"),
            ("--hub 127.0.0.1:9 --duration inf", "--duration"),
            ("--hub 127.0.0.1:9 --node -1", "'--node <ID>'"),
            (
                "--hub 127.0.0.1:9 --seed x",
                "invalid value 'x' for '--seed <N>'",
            ),
            ("--hub 127.0.0.1:9 --x inf", "finite"),
            (
                "--hub 127.0.0.1:9 --colour red",
                "unexpected argument '--colour'",
            ),
            (
                "--hub 127.0.0.1:9 --rate",
                "a value is required for '--rate <HZ>'",
            ),
            ("now --hub 127.0.0.1:9", "unexpected argument 'now'"),
            ("--hub 127.0.0.1:9 --insider", "--key-file <PATH>"),
            ("--hub 127.0.0.1:9 --key-file k", "--insider"),
            ("--hub 127.0.0.1:9 --attacks sybil", "--insider"),
            (
                "--hub 127.0.0.1:9 --insider --key-file k --attacks jam",
                "unknown insider attack",
            ),
        ] {
            let message = parse(bad).expect_err(bad);
            assert!(message.contains(says), "`{bad}`: {message}");
        }
        let unreadable = "--hub 127.0.0.1:9 --insider --key-file /nonexistent/swarm.key";
        let message = main(&parse_args(unreadable).unwrap()).expect_err(unreadable);
        assert!(
            message.to_string().contains("/nonexistent/swarm.key"),
            "{message}"
        );
        let good =
            parse("--hub 127.0.0.1:9 --node 7 --rate 50 --duration 1.5 --seed 3 --x 1 --y -2")
                .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(good.period, Duration::from_millis(20));
        assert_eq!(good.duration, Some(Duration::from_millis(1500)));
        assert_eq!((good.node, good.seed), (7, 3));
        let defaults = parse("--hub 127.0.0.1:9").unwrap_or_else(|e| panic!("{e}"));
        assert_eq!((defaults.node, defaults.duration), (DEFAULT_NODE, None));
        assert_eq!(defaults.period, Duration::from_millis(50));
        let insider =
            parse("--hub 127.0.0.1:9 --insider --key-file k").unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(insider.node, DEFAULT_INSIDER_NODE);
        assert_eq!(insider.insider_key, Some(PathBuf::from("k")));
    }

    /// The process loop against a stand-in hub on localhost: it registers, places itself,
    /// captures what the hub delivers, and sends attacks in DATA envelopes under its node id.
    #[test]
    fn the_injector_talks_to_a_hub_over_udp() {
        let hub = UdpSocket::bind("127.0.0.1:0").unwrap_or_else(|e| panic!("{e}"));
        let options = parse(&format!(
            "--hub {} --node 77 --rate 100 --duration 0.5 --x 3 --y 4",
            hub.local_addr().unwrap_or_else(|e| panic!("{e}"))
        ))
        .unwrap_or_else(|e| panic!("{e}"));
        let injector = std::thread::spawn(move || {
            let mut attacker = Attacker::Hostile(Box::new(Forger::new(options.seed)));
            run(&options, &mut attacker, || false)
        });
        let mut tx = team_endpoint(SENDER, 5);
        tx.publish(Instant::ZERO, covis_embedding(1))
            .unwrap_or_else(|e| panic!("{e}"));
        let real = transmit_all(&mut tx, Instant::ZERO);
        hub.set_read_timeout(Some(Duration::from_secs(5)))
            .unwrap_or_else(|e| panic!("{e}"));
        let (mut hellos, mut positions, mut data) = (0, 0, 0);
        let mut buf = vec![0u8; 65_536];
        // Until the injector has been silent for 300 ms (it runs 0.5 s), answer every
        // envelope with a real datagram, as if a robot had just transmitted.
        while let Ok((len, from)) = hub.recv_from(&mut buf) {
            match Envelope::parse(&buf[..len]) {
                Some(Envelope::Hello { node: 77 }) => hellos += 1,
                Some(Envelope::Position { node: 77, x, y }) => {
                    assert_eq!((x, y), (3.0, 4.0));
                    positions += 1;
                }
                Some(Envelope::Data { node: 77, .. }) => data += 1,
                other => panic!("unexpected envelope {other:?}"),
            }
            let mut deliver = Vec::new();
            Deliver {
                from: SENDER,
                arrival_us: 0,
                datagram: &real[data % real.len()],
            }
            .encode_into(&mut deliver);
            let _ = hub.send_to(&deliver, from);
            hub.set_read_timeout(Some(Duration::from_millis(300)))
                .unwrap_or_else(|e| panic!("{e}"));
        }
        let report = injector
            .join()
            .unwrap_or_else(|_| panic!("injector panicked"))
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!((hellos, positions), (1, 1));
        assert!(data >= 10, "{data} DATA envelopes in 0.5 s at 100 Hz");
        assert!(report.captured >= 1, "{report:?}");
        assert_eq!(report.sent_total(), data as u64);
        assert_eq!(report.send_errors, 0);
    }
}
