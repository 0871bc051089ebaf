//! Decentralised shared-slot TDMA: in-band time sync, slots reserved in-band, conflicts
//! resolved by re-picking, shared cycles when the team outgrows the camera period, and
//! adaptive backoff from reception reports. `docs/scheduling.md` describes the algorithm.
//!
//! Geometry. A cycle has F slots, F = max(S, slot holders within two hops + 1), where S is
//! how many minimal slots fit in one camera period. In one collision domain (no node knows
//! of a node two hops away that it does not hear), while F <= S the cycle is exactly one
//! camera period and each slot is P / F long (each robot sends every camera frame, with
//! spare guard); beyond that slots have their minimal length and the cycle stretches to F
//! slots, so every robot's rate falls evenly towards capacity / N. Cycle c starts at network
//! time c * cycle length; slot k of it starts k slot lengths later.
//!
//! Across hops (this node or one of its peers knows of a node two hops away that it does
//! not hear: [`SCHEDULE_FLAG_MULTI_HOP`]) every slot has the minimal length, so that the
//! slot grid on network time is the same for every node, and cycles are powers of two (at
//! least the largest power of two <= S, at most the count above rounded up): a node's slot
//! number s recurs at every grid slot g = s (mod F), so two claims with different cycles
//! meet only where their slots agree modulo the shorter cycle ([`two_hop::overlaps`]), and
//! each node uses the shortest cycle in which its number meets no claim within two hops
//! ([`two_hop::shortest_cycle`]): its cycle follows its own two-hop neighbourhood, not the
//! team, and slot numbers repeat within it. A node in one collision domain never has a peer
//! across hops within two hops of it (see `docs/scheduling.md`), so the two geometries
//! never meet.
//!
//! Invariants:
//! - A node transmits only in its own slot, at most one message (or beacon) per slot
//!   instance, starting in the first half of the slot; the only exceptions are claims, the
//!   beacon announcing a pick and the answer to a conflict ([`Tdma::answer_conflict`]),
//!   sent at once.
//! - No single peer moves a node's network time by more than a bound: a node jumps forward
//!   only to the second most advanced estimate of itself and its live peers (corroborated:
//!   least-delay estimates, which never exceed the truth), slews beyond that towards the
//!   most advanced at most [`SLEW_PPM`], and steps back only when it is itself more than
//!   [`STEP_BACK_US`] ahead of the second most advanced (it is the odd one out). With one
//!   peer there is nothing to corroborate: the two follow the more advanced, forward only.
//!   A node holding a slot takes no time from listening peers (they adopt the team's).
//! - Announced network times beyond [`MAX_NETWORK_TIME_US`] are ignored, so network time
//!   never saturates and every slot computation stays far from overflow.
//! - The cycle counts a peer once it announces a slot. Listening peers that started with
//!   this node add slots only while they are about to pick ([`Tdma::about_to_pick`], at
//!   most [`LISTENING_COUNTS_FOR`] and two spreads of [`STAGGERED_LISTENERS_MAX`] minimal
//!   slots after they were first heard): at a cold start at most
//!   [`STAGGERED_LISTENERS_MAX`], for a node that joined a running team at most
//!   [`listening_room`], and newcomers to a running team none. A count announced by slot
//!   holders is taken only when two of them announce it, and then adds at most
//!   [`announced_margin`]. So no number of node ids and no single peer's count stretches a
//!   running node's cycle beyond the slot holders it hears plus those margins.
//! - No node keeps a slot that overlaps a slot it hears announced, or one its peers report
//!   for a node two hops away: across hops the shorter cycle of the two grows until they
//!   part, and where they hold the same number in the longest cycle (no growth parts them)
//!   the higher node id yields, as in one collision domain; a lower id that keeps seeing
//!   a conflict for [`UNANSWERED_CONFLICT`] cycles yields too (the two may judge it
//!   differently). An overlap that the shorter cycle has not ended after
//!   [`UNANSWERED_CONFLICT`] cycles and a report rotation is a conflict too: its holder
//!   may never hear of this node ([`Tdma::unresolved_overlap`]), and so is one of the
//!   same number (heard, or kept from a report: the lower id may be told of it too seldom
//!   to see it every cycle otherwise). A node that hears two peers with overlapping slots
//!   reports both first, flagged [`REPORT_FLAG_CONFLICT`]; across hops so is a peer lost
//!   at its pick whose claim a peer that hears it reports, with that claim and
//!   [`REPORT_FLAG_RELAYED`] ([`Tdma::conflicting_peers`]; at most [`MAX_LOST_REPORTED`] a
//!   block, in turn: [`Tdma::reported_conflicts`]). A claim that came relayed is never
//!   relayed again.
//! - Nodes two hops away add at most twice the slot holders heard directly to the count, and
//!   [`two_hop::MAX_TWO_HOP`] are remembered: a key holder's made-up reports are bounded.
//! - A node that has not listened for at least one cycle holds no slot. Its [`Phase`] is
//!   `Listening` (no slot, presence beacons only) until its first pick and `Holding` a slot
//!   from then on; a conflict or a shrunken cycle changes the slot, never the phase.
//! - Listeners' presence beacons take at most a tenth of the channel together, or one a
//!   camera period each if that is less ([`Tdma::presence_interval`]), and come at least
//!   four times in the reservation timeout a listener's announced count gives it.
//! - A first pick comes after the least listening time and, for a node that joined a
//!   running team, a whole cycle of the slot holders heard ([`Tdma::holders_cycle`]), plus
//!   the node's stagger: its random fraction of a camera period or, if longer, of one
//!   minimal slot per peer of its cold start heard (at most [`STAGGERED_LISTENERS_MAX`]);
//!   a cold start then picks about one node per slot ([`Tdma::stagger_wait`]).
//! - A slot beyond a shrunken cycle (one collision domain) is never transmitted in; its
//!   holder moves after a random delay ([`Tdma::move_beyond`]).
//! - A node keeping its slot in a conflict it heard directly answers with its claim at
//!   once, at most once a camera period ([`Tdma::answer_conflict`]).

mod parity;
mod two_hop;

use core::time::Duration;
use std::collections::BTreeMap;

use super::{Register, Scheduler, SchedulerKind, SchedulerState, SchedulerStatus, Setup};
use crate::airtime::Phy;
use crate::rng::Rng;
use crate::wire::{
    Header, Kind, ReceptionReport, ScheduleBlock, NO_SLOT, RECEPTION_REPORT_LEN,
    REPORT_FLAG_CONFLICT, REPORT_FLAG_MISSED, REPORT_FLAG_RELAYED, SCHEDULE_FIXED_LEN,
    SCHEDULE_FLAG_MULTI_HOP,
};
use crate::{Instant, NodeId};
use parity::{
    required_parity, Evidence, ParityControl, LONE_RISE_FACTOR, NEARLY_PERFECT, RAISE_AFTER_CYCLES,
};
use two_hop::{gcd, overlaps, shortest_cycle, Claim, TwoHop};

/// Reception reports carried per message (peers in conflict first, then rotating through
/// all peers heard). Nine keep the default message at five data fragments: the 110-byte
/// block leaves 1400 - 32 - 16 - 110 = 1242 bytes of room, and 6175 / 5 = 1235 fit.
pub(crate) const REPORTS_PER_BLOCK: usize = 9;
/// Bytes reserved for the schedule block in the first datagram of each message.
pub(crate) const SCHEDULE_BUDGET: usize =
    SCHEDULE_FIXED_LEN + RECEPTION_REPORT_LEN * REPORTS_PER_BLOCK;

/// Mean heard fraction (peers' reports on us) below which we send less: at most one in
/// three datagrams lost means congestion or collisions, not the odd lost frame.
const BACKOFF_BELOW: f64 = 0.67;
/// Cycles of a quiet schedule before reception reports are trusted (their window is about
/// four messages long).
const REPORT_LAG_CYCLES: u64 = 5;
/// Consecutive poor cycles before the backoff acts.
const BACKOFF_AFTER_CYCLES: u32 = 3;
/// Mean heard fraction at or above which we send more again.
const RECOVER_ABOVE: f64 = 0.85;

/// The most peers lost at their picks one block reports in conflict
/// ([`Tdma::reported_conflicts`], taken in turn): the rest of the block keeps rotating
/// through the peers heard, however many lost peers' claims a key holder makes up (each
/// costs it one beacon a minute).
const MAX_LOST_REPORTED: usize = REPORTS_PER_BLOCK / 2;

/// Cycles a conflict may last, seen by the lower id of the two, before it moves itself.
const UNANSWERED_CONFLICT: u64 = 4;

/// The longest report rotation taken from the gaps between a peer's reports on us, in our
/// cycles: a rotation through 576 peers at 9 a message, more than the about 496 a default
/// peer table can have heard within a minute (256 at a time, 4 new ids admitted a second).
/// A longer gap is taken as this long: it would hold a report on us fresh for as long
/// (a report from a rotation longer than this stands two of these, and lapses when the
/// next is missed).
const REPORT_GAP_MAX_CYCLES: u64 = 64;

/// The adaptive backoff never sends in fewer than half of its own slots.
const MIN_RATE_FRACTION: f64 = 0.5;

/// The most slots a cycle may have (a team of this many robots sends about once a
/// second at 6 Mbit/s); larger announced values are ignored.
const MAX_CYCLE_SLOTS: u16 = 1024;

/// Announced network times beyond this (2^62 us, about 146,000 years) are no clock's: they
/// are ignored, so that network time can never come near saturation.
pub(crate) const MAX_NETWORK_TIME_US: u64 = 1 << 62;

/// The most a node's network time moves towards an uncorroborated, more advanced peer, in
/// microseconds per second (1 ms/s: fifty times the worst relative drift of two +-20 ppm
/// clocks, so an honest fastest clock is tracked to within microseconds).
pub(crate) const SLEW_PPM: u64 = 1000;

/// A node more than this ahead of the second most advanced estimate steps back to it.
pub(crate) const STEP_BACK_US: i64 = 10_000;

/// How far network time slews after a silence: at most one second's worth.
const SLEW_ELAPSED_MAX_US: u64 = 1_000_000;

/// The window over which a node measures how fast its own offset to local time grows.
const DRIFT_WINDOW: Duration = Duration::from_secs(5);

/// Offset growth beyond this rate for two windows in a row is reported as drifting: far
/// above honest clocks (40 ppm between two) and below the slew limit, which a runaway team
/// time (a mixed `radio_link` setting, a peer pushing time) then runs at.
pub(crate) const DRIFT_WARN_PPM: i64 = 500;

/// In a cycle longer than one camera period, in one collision domain, a pick is among this
/// many free slots, those that start soonest ([`Tdma::pick_slot`]): few enough that the
/// first message follows soon, enough that two picks in one instant part seven times in
/// eight.
const SOONEST_FREE_SLOTS: usize = 8;
/// Slots from now before the first a pick prefers: its claim is heard, and its message in
/// hand, before the slot starts.
const PICK_LEAD_SLOTS: u16 = 2;

/// Slots the cycle of a node that joined a running team ([`Tdma::joined_running_team`])
/// keeps beyond the slot holders it hears (`held` of them, this node included) for
/// listening peers about to pick that started with it: a few robots started together
/// beside a team then pick without conflicts, and node ids that never pick add this much at
/// most to such a node's cycle. Newcomers to a running team get no room: one that finds the
/// cycle full counts itself and sees one slot more than the holders, picks that one, and its
/// claim makes everyone count it; so node ids that never pick, a key holder's made-up ones,
/// cost a running team nothing.
pub(crate) fn listening_room(held: u16) -> u16 {
    (held / 4).max(8)
}

/// How many slots beyond its own count a node takes from the counts slot holders announce
/// (they may hear a holder or two this node does not).
pub(crate) fn announced_margin(counted: u16) -> u16 {
    (counted / 16).max(1)
}

/// A listening peer that started with this node (first heard before this node's first pick,
/// or within this long after it) is about to pick for this long after it was first heard
/// and two spreads of the first picks ([`Tdma::about_to_pick`]); one that listens on is not
/// counted in the cycle. At a cold start of many nodes, presence beacons collide and whole
/// cycles must be heard, so picks come late. A listening peer first heard later is a
/// newcomer to a running team and not counted at all (see [`listening_room`]).
const LISTENING_COUNTS_FOR: Duration = Duration::from_secs(1);

/// The most listening peers a cold start counts in its cycle, and the most peers its first
/// picks are spread for ([`Tdma::stagger_wait`], [`Tdma::about_to_pick`]): made-up node ids
/// stretch a cold start's cycle by at most this many slots, delay a first pick's stagger by
/// at most this many minimal slots (3 s at 6 Mbit/s), and count for at most
/// [`LISTENING_COUNTS_FOR`] and twice that.
const STAGGERED_LISTENERS_MAX: u16 = 256;

/// The presence beacons of a cold start's listeners together take at most one part in this
/// many of the channel's time ([`Tdma::presence_interval`]): one a camera period each from
/// 200 robots would take more than all of it at 6 Mbit/s, and the claims of the first picks
/// would be lost among them.
const PRESENCE_SHARE_INVERSE: u64 = 10;

/// Cycles a node in a cycle of `cycle_slots` slots takes to name every peer in its
/// reception reports once (REPORTS_PER_BLOCK per message, one message per cycle); at
/// least one.
fn report_rotation(cycle_slots: u16) -> u64 {
    u64::from(cycle_slots.max(1)).div_ceil(REPORTS_PER_BLOCK as u64)
}

/// A peer's reservation lapses after four cycles (and at least 250 ms) of silence; the
/// adaptive backoff never skips more than one slot in a row, so a live peer never lapses.
fn reservation_timeout_us(cycle_us: u64) -> u64 {
    cycle_us.saturating_mul(4).max(250_000)
}

/// A peer silent this long is forgotten by the scheduler.
const FORGET_AFTER: Duration = Duration::from_secs(60);

/// Longest random delay before a yielding node picks again.
const REPICK_DELAY_MAX_US: u64 = 20_000;

/// Configuration of the TDMA scheduler. `Default` needs no tuning. (The camera rate, which
/// sets the cycle, is [`crate::EndpointConfig::camera_rate_hz`]: every scheduler reads it.)
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TdmaConfig {
    /// Time added to each slot beyond the airtime of its datagrams with AIFS and the mean
    /// backoff, to absorb transmit jitter and time sync error (default 300 us, the p99 slot
    /// start error the daemon's transmit path is held to).
    pub guard: Duration,
    /// Quiet time before a node picks its first slot: at least this long (and, for a node
    /// that hears a slot holder within it, one whole cycle of the holders), then the node's
    /// stagger (default 100 ms; the stagger, a random fraction of a camera period or of one
    /// minimal slot per peer of its cold start heard, de-synchronises a cold start:
    /// docs/scheduling.md).
    pub listen: Duration,
    /// Whether the link is a radio (default): time sync then takes the frame's airtime at
    /// the configured PHY as the least delay from stamping to reception. On a
    /// wired link (Ethernet, veth, loopback) that delay is microseconds, and assuming
    /// airtime would make every peer look ahead and network time run fast; set false.
    pub radio_link: bool,
}

impl Default for TdmaConfig {
    fn default() -> Self {
        TdmaConfig {
            guard: Duration::from_micros(300),
            listen: Duration::from_micros(100_000),
            radio_link: true,
        }
    }
}

/// What this node knows of a peer's schedule and how well it hears it.
#[derive(Clone, Debug)]
struct PeerSchedule {
    slot: u16,
    /// The cycle the peer announces using, in slots (0 before its first block).
    cycle_in_use: u16,
    /// The cycle length the peer counts for its neighbourhood (0 before its first block).
    cycle_slots: u16,
    /// The peer knows of a node two hops away that it does not hear.
    multi_hop: bool,
    /// The peer was heard listening (a block with no slot): its picks came while we heard
    /// it, each announced at once, so we need not listen a whole cycle of it.
    seen_listening: bool,
    first_heard: Instant,
    last_heard: Instant,
    /// Least-delay estimates of (peer's network time - ours), current and previous bucket.
    offset_buckets: [i64; 2],
    bucket_started: Instant,
    /// Datagram counters for the reception report.
    last_counter: Option<u64>,
    expected: f64,
    received: f64,
    missed_recently: bool,
    /// The peer's latest report on us: (heard fraction 0..=255, MISSED, when).
    reports_us: Option<(u8, bool, Instant)>,
    /// The last two gaps between its reports naming us, newest first: how long its
    /// rotation through the peers it has heard takes.
    report_gaps: [Option<Duration>; 2],
    /// Parity fragments of the peer's latest message (n - k of its fragments), at most our
    /// configured maximum.
    parity: Option<u8>,
    /// When we first heard it announce the slot it announced last (none while it
    /// announces none): how long we heard it hold that slot ([`Tdma::lost_at_its_pick`]).
    holding_since: Option<Instant>,
}

impl PeerSchedule {
    /// A peer first heard at `now`: no slot, nothing counted yet.
    fn new(now: Instant) -> PeerSchedule {
        PeerSchedule {
            slot: NO_SLOT,
            cycle_in_use: 0,
            cycle_slots: 0,
            multi_hop: false,
            seen_listening: false,
            first_heard: now,
            last_heard: now,
            offset_buckets: [i64::MIN; 2],
            bucket_started: now,
            last_counter: None,
            expected: 0.0,
            received: 0.0,
            missed_recently: false,
            reports_us: None,
            report_gaps: [None; 2],
            parity: None,
            holding_since: None,
        }
    }

    /// Its report rotation as seen here, microseconds, from the last two gaps between its
    /// reports naming us, if known. A rotation through P peers at 9 a message names us
    /// every floor(P / 9) or ceil(P / 9) messages, so the longer of two gaps, unless it is
    /// twice the shorter or more: a report we missed, which adds a rotation to its gap,
    /// and the shorter one is then the rotation. (Natural gaps of 1 and 2 messages read
    /// as a miss, and the rotation as 1: the cycle's own estimate, and the 250 ms a report
    /// stands at least, cover most of that.)
    fn observed_rotation_us(&self) -> Option<u64> {
        match self
            .report_gaps
            .map(|g| g.map(crate::time::duration_micros))
        {
            [Some(a), Some(b)] => {
                let (short, long) = (a.min(b), a.max(b));
                Some(if long >= 2 * short { short } else { long })
            }
            [Some(a), None] => Some(a),
            _ => None,
        }
    }

    fn claim(&self) -> Claim {
        (self.slot, self.cycle_in_use)
    }

    /// The longest cycle the peer's fields imply, for its timeouts.
    fn longest_cycle(&self) -> u16 {
        self.cycle_slots.max(self.cycle_in_use).max(1)
    }

    fn heard(&self) -> u8 {
        if self.expected <= 0.0 {
            return 255;
        }
        ((self.received / self.expected).min(1.0) * 255.0).round() as u8
    }
}

/// Where a node is in its life: listening before its first pick, then holding a slot for
/// good (a conflict or a cycle change moves it to another slot, never back to listening).
#[derive(Clone, Debug, PartialEq)]
enum Phase {
    /// Listening before the first pick: sends presence beacons only.
    Listening {
        /// When listening began.
        started: Instant,
        /// When listening may end (extended until one whole cycle has been heard, and the
        /// stagger after it: [`Tdma::stagger_wait`]).
        until: Instant,
        /// When to announce our presence with a beacon (no slot), so that the team makes
        /// room for us before we pick.
        presence_at: Instant,
    },
    /// Holding a slot.
    Holding(Holding),
}

/// A held slot and its use.
#[derive(Clone, Debug, PartialEq)]
struct Holding {
    slot: u16,
    /// The slot was just picked: announce it with a beacon at once.
    claim_due: bool,
    /// A pick of another slot to come: after yielding in a conflict, or to move out of a
    /// shrunken cycle.
    repick: Option<Repick>,
    /// Start (network time) of the slot instance already used or skipped.
    done_instance: Option<u64>,
    /// Start (network time) of the slot instance the current message started in.
    sending_instance: Option<u64>,
}

/// A pending pick of another slot.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Repick {
    at: Instant,
    /// A move out of a shrunken cycle ([`Tdma::move_beyond`]), called off if the cycle grows
    /// back over the slot first; else a yield in a conflict.
    out_of_cycle: bool,
}

/// The cycle in use: how many slots, how long each is, and whether it is laid out across
/// hops (on the common grid, where a slot number is taken modulo the cycle).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Cycle {
    slots: u16,
    slot_us: u64,
    across_hops: bool,
}

impl Cycle {
    fn us(self) -> u64 {
        self.slot_us * u64::from(self.slots.max(1))
    }
}

/// What the slots are sized from for one parity count: the minimal slot (a nominal message
/// with that many parity datagrams, each with its access time, and the guard) and S, how
/// many of them fit in one camera period.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Sizing {
    min_slot_us: u64,
    slots_per_period: u16,
}

/// Across hops the shortest cycle: the largest power of two <= S, so that no node has more
/// than two slots per camera period.
fn hop_floor(sizing: Sizing) -> u16 {
    1u16 << (15 - sizing.slots_per_period.max(1).leading_zeros())
}

/// Across hops, the conflict test: `claim` holds `slot`'s number in a cycle of `longest`
/// slots (whatever cycle the claim announces).
fn same_number(slot: u16, claim: Claim, longest: u16) -> bool {
    overlaps(true, (slot, longest), (claim.0, longest))
}

/// Slot number `slot` in `cycle`: across hops the number modulo the cycle; in one collision
/// domain the number itself (one beyond a shrunken cycle has no instance, and is moved:
/// [`Tdma::move_beyond`]).
fn slot_in(slot: u16, cycle: Cycle) -> u16 {
    if cycle.across_hops {
        slot % cycle.slots.max(1)
    } else {
        slot
    }
}

pub(crate) struct Tdma {
    node_id: NodeId,
    rng: Rng,
    phy: Phy,
    period_us: u64,
    /// The slot sizing for each parity count 0..=the configured maximum.
    sizes: Vec<Sizing>,
    /// Whether the parity follows the reports ([`crate::EndpointConfig::adaptive_parity`]).
    adaptive_parity: bool,
    /// The parity in use (fixed: the configured count, never updated).
    parity: ParityControl,
    /// Data fragments of a nominal message (k), which the parity rule protects.
    data_fragments: u8,
    /// Parity fragments of this node's latest message (none before its first).
    sent_parity: Option<u8>,
    /// The parity slots were sized for at the latest cycle's evaluation: a change is a
    /// schedule change (the grid moves), whose losses the parity rule does not count.
    sized_for: u8,
    phase: Phase,
    /// The least time spent listening ([`TdmaConfig::listen`]).
    listen_min: Duration,
    /// This node's stagger: its random fraction of the spread of first picks, as
    /// microseconds of one camera period ([`Tdma::stagger_wait`]).
    stagger_us: u64,
    /// A presence beacon's airtime with its channel access, at its longest
    /// ([`Tdma::presence_interval`]).
    presence_beacon_us: u64,
    /// When this node first picked a slot: listening peers first heard well after it are
    /// newcomers ([`LISTENING_COUNTS_FOR`]).
    first_pick: Option<Instant>,
    /// Whether this node heard a slot holder before its least listening time was over: it
    /// joined a running team (a restart, or a robot added later), and so counts at most
    /// [`listening_room`] listeners, where the team's holders count none of them (they are
    /// newcomers to them). At a cold start nobody holds a slot that early.
    joined_running_team: bool,
    /// Local time of the latest publish: the camera's phase, for picking slots.
    last_publish: Option<Instant>,
    /// When `handle_timeout` is next needed: never later than the next own slot instance
    /// (what [`Tdma::before_wakeup`] relies on). Recomputed by every call that changes what
    /// the instance depends on; what changes with time alone has a wake-up of its own.
    wakeup: Option<Instant>,
    /// Network time = local time + offset.
    offset_us: i64,
    /// When network time was last adjusted: the slew limit counts from there.
    last_adjusted: Instant,
    /// Start of the current drift window and the offset then.
    drift_window: (Instant, i64),
    /// Consecutive drift windows whose offset grew faster than [`DRIFT_WARN_PPM`].
    drifting_windows: u32,
    /// The cycle length in use at the latest call given `now`, in microseconds.
    last_cycle_us: u64,
    /// See [`TdmaConfig::radio_link`].
    radio_link: bool,
    peers: BTreeMap<NodeId, PeerSchedule>,
    /// Nodes two hops away, from the peers' reports.
    two_hop: TwoHop,
    report_cursor: NodeId,
    /// Where the next block's turn through peers lost at their picks starts
    /// ([`Tdma::reported_conflicts`]).
    lost_cursor: NodeId,
    /// Fraction of own slots used (adaptive backoff), and the credit that spends it.
    rate_fraction: f64,
    credit: f64,
    last_evaluated_cycle: u64,
    /// Consecutive cycles with poor reports about us.
    poor_cycles: u32,
    /// When we last picked a slot or saw a conflict: reports lag the schedule by a few
    /// cycles, so the backoff ignores them until the schedule has been quiet that long.
    last_schedule_change: Instant,
    conflicts: u64,
    slot_picks: u64,
    /// A conflict this node (the lower id) has seen since, and last, without the other
    /// side moving: see [`UNANSWERED_CONFLICT`].
    unanswered_since: Option<(Instant, Instant)>,
    /// When this node last answered a conflict with its claim ([`Tdma::answer_conflict`]).
    conflict_answered: Option<Instant>,
    /// Across hops, an overlap of our slot with a claim that does not hold our number:
    /// see [`Tdma::lasting_overlap`].
    overlap: Option<Overlap>,
}

/// An overlap of our slot with `node`'s claim ([`Tdma::unresolved_overlap`]).
#[derive(Clone, Copy, Debug)]
struct Overlap {
    node: NodeId,
    /// Our slot number it overlaps: another slot, after a re-pick, is another overlap.
    slot: u16,
    since: Instant,
    /// When it was last taken for a conflict (once a cycle at most).
    taken: Option<Instant>,
}

impl Register for Tdma {
    const SCHEDULE_BUDGET: usize = SCHEDULE_BUDGET;

    fn new(setup: Setup) -> Tdma {
        let phy = setup.phy;
        let guard = crate::time::duration_micros(setup.tdma.guard);
        let period_us = 1_000_000 / u64::from(setup.camera_rate_hz.max(1));
        // Each datagram is budgeted its AIFS and the mean backoff, not the largest: the sum of
        // a slot's backoffs strays little from its mean, the guard covers the start error,
        // and on the rare overrun carrier sense defers the next holder (docs/scheduling.md).
        let sizes = (0..=setup.max_parity)
            .map(|m| {
                let airtime: f64 = setup
                    .message_datagrams(m)
                    .map(|len| phy.mean_access_us() + phy.udp_airtime_us(len) as f64)
                    .sum();
                let min_slot_us = (airtime.ceil() as u64 + guard).max(1);
                let slots = (period_us / min_slot_us).clamp(1, u64::from(u16::MAX - 1)) as u16;
                Sizing {
                    min_slot_us,
                    slots_per_period: slots,
                }
            })
            .collect();
        let mut rng = Rng::new(setup.seed ^ u64::from(setup.node_id.0).rotate_left(32));
        let stagger = rng.below_u64(period_us);
        let presence = rng.below_u64(crate::time::duration_micros(setup.tdma.listen) / 2 + 1);
        let listen = setup.now + setup.tdma.listen + Duration::from_micros(stagger);
        let presence_at = setup.now + Duration::from_micros(presence);
        let presence_beacon_us =
            phy.mean_access_us().ceil() as u64 + phy.udp_airtime_us(setup.beacon_datagram);
        Tdma {
            node_id: setup.node_id,
            rng,
            phy,
            period_us,
            sizes,
            adaptive_parity: setup.adaptive_parity,
            // Fixed parity is the maximum, never updated; adaptive starts at none.
            parity: ParityControl::new(
                setup.max_parity,
                if setup.adaptive_parity {
                    0
                } else {
                    setup.max_parity
                },
            ),
            data_fragments: u8::try_from(setup.data_datagrams.len()).unwrap_or(u8::MAX),
            sent_parity: None,
            sized_for: 0,
            phase: Phase::Listening {
                started: setup.now,
                until: listen,
                presence_at,
            },
            listen_min: setup.tdma.listen,
            stagger_us: stagger,
            presence_beacon_us,
            first_pick: None,
            joined_running_team: false,
            last_publish: None,
            wakeup: Some(presence_at.min(listen)),
            offset_us: 0,
            last_adjusted: setup.now,
            drift_window: (setup.now, 0),
            drifting_windows: 0,
            last_cycle_us: period_us,
            radio_link: setup.tdma.radio_link,
            peers: BTreeMap::new(),
            two_hop: TwoHop::default(),
            report_cursor: NodeId(0),
            lost_cursor: NodeId(0),
            rate_fraction: 1.0,
            credit: 1.0,
            last_evaluated_cycle: 0,
            poor_cycles: 0,
            last_schedule_change: setup.now,
            conflicts: 0,
            slot_picks: 0,
            unanswered_since: None,
            conflict_answered: None,
            overlap: None,
        }
    }
}

impl Tdma {
    /// The held slot, once listening is over.
    fn holding(&self) -> Option<&Holding> {
        match &self.phase {
            Phase::Listening { .. } => None,
            Phase::Holding(h) => Some(h),
        }
    }

    fn holding_mut(&mut self) -> Option<&mut Holding> {
        match &mut self.phase {
            Phase::Listening { .. } => None,
            Phase::Holding(h) => Some(h),
        }
    }

    /// The slot number held: the slot itself in one collision domain; across hops the
    /// slot is this number modulo the cycle ([`Tdma::slot_in`]).
    fn slot(&self) -> Option<u16> {
        self.holding().map(|h| h.slot)
    }

    /// In one collision domain: whether the held slot lies beyond `cycle` (it shrank), so
    /// that it never comes round. (Across hops every slot number has a slot in every cycle.)
    fn beyond(&self, now: Instant, cycle: Cycle) -> bool {
        self.slot().is_some_and(|s| s >= cycle.slots) && !self.multi_hop(now)
    }

    /// The slot held, in `cycle`.
    fn slot_in(&self, cycle: Cycle) -> Option<u16> {
        self.slot().map(|s| slot_in(s, cycle))
    }

    fn net(&self, now: Instant) -> u64 {
        (now.as_micros() as i64)
            .saturating_add(self.offset_us)
            .max(0) as u64
    }

    fn local(&self, net: u64) -> Instant {
        Instant::from_micros((net as i64).saturating_sub(self.offset_us).max(0) as u64)
    }

    /// See [`reservation_timeout_us`].
    fn reservation_timeout_us(&self, cycle_slots: u16) -> u64 {
        reservation_timeout_us(self.cycle_us(cycle_slots))
    }

    /// Whether a peer counts: heard within its reservation timeout (listening peers, which
    /// announce no slot yet, count too, so that the cycle has room for them when they join).
    fn live(&self, p: &PeerSchedule, now: Instant) -> bool {
        now.saturating_duration_since(p.last_heard)
            < Duration::from_micros(self.reservation_timeout_us(p.longest_cycle()))
    }

    /// How many peers this node has heard within the minute (every one it names in its
    /// reports' rotation, listeners too).
    fn peers_heard(&self) -> u16 {
        u16::try_from(self.peers.len()).unwrap_or(u16::MAX)
    }

    /// Whether a peer is live and announces a slot.
    fn is_live_holder(&self, p: &PeerSchedule, now: Instant) -> bool {
        p.slot != NO_SLOT && self.live(p, now)
    }

    /// Whether `node` is a peer heard directly within its reservation timeout.
    fn live_peer(&self, node: NodeId, now: Instant) -> bool {
        self.peers.get(&node).is_some_and(|p| self.live(p, now))
    }

    /// Whether `node` was heard directly within twice its reservation timeout: a peer that
    /// just left (or lapsed here a moment before it lapsed at the reporting peer) is not
    /// taken as a node two hops away, or a clique would see one whenever a robot leaves.
    fn heard_lately(&self, node: NodeId, now: Instant) -> bool {
        self.peers.get(&node).is_some_and(|p| {
            let timeout = self.reservation_timeout_us(p.longest_cycle());
            now.saturating_duration_since(p.last_heard) < Duration::from_micros(2 * timeout)
        })
    }

    /// The claims of nodes two hops away that this node does not hear itself.
    fn two_hop_claims(&self, now: Instant) -> impl Iterator<Item = (NodeId, Claim)> + '_ {
        self.two_hop
            .current(now)
            .filter(move |(id, _)| !self.live_peer(*id, now))
            .map(|(id, r)| (id, r.claim))
    }

    /// Whether this node knows of a node two hops away that it does not hear: what it
    /// announces as [`SCHEDULE_FLAG_MULTI_HOP`].
    fn knows_two_hop(&self, now: Instant) -> bool {
        self.two_hop_claims(now).next().is_some()
    }

    /// Whether the cycle is laid out across hops (the module doc's geometry): this node or
    /// a live peer knows of a node two hops away.
    fn multi_hop(&self, now: Instant) -> bool {
        self.knows_two_hop(now)
            || self
                .peers
                .values()
                .any(|p| p.multi_hop && self.live(p, now))
    }

    /// Our own count of the slots the team needs, at least S: see [`Tdma::needed_slots`].
    /// This is what we announce.
    fn counted_slots(&self, now: Instant) -> u16 {
        let s = self.sizing(now, self.multi_hop(now)).slots_per_period;
        self.needed_slots(now).clamp(s, MAX_CYCLE_SLOTS)
    }

    /// The configured maximum parity (fixed: the count).
    fn parity_max(&self) -> u8 {
        (self.sizes.len() - 1) as u8
    }

    /// The sizing for the largest parity: the slots across hops, and the longest cycles
    /// timeouts are counted in.
    fn largest(&self) -> Sizing {
        self.sizes[self.sizes.len() - 1]
    }

    /// The parity count slots are sized for: across hops the configured maximum (nodes two
    /// hops away cannot be observed); else the largest of this node's latest message and
    /// its live slot holders' latest messages, which every node of one collision domain
    /// learns from the same fragments (before any is known: the parity in use). Every node of
    /// a team should have the same parity setting, as every other protocol setting.
    fn slot_parity(&self, now: Instant, multi_hop: bool) -> u8 {
        let max = self.parity_max();
        // Fixed parity: every message carries the maximum, and peers count at most that.
        if multi_hop || !self.adaptive_parity {
            return max;
        }
        self.peers
            .values()
            .filter(|p| self.is_live_holder(p, now))
            .filter_map(|p| p.parity)
            .chain(self.sent_parity)
            .max()
            .unwrap_or(self.parity.current())
            .min(max)
    }

    /// The slot sizing in force: see [`Tdma::slot_parity`].
    fn sizing(&self, now: Instant, multi_hop: bool) -> Sizing {
        self.sizes[usize::from(self.slot_parity(now, multi_hop))]
    }

    /// What the reports about us say: the parity they require ([`required_parity`]), from
    /// the latest report of each live peer that is fresh: younger than two of its report
    /// rotations (it names REPORTS_PER_BLOCK peers per message, one message per cycle) and at
    /// least 250 ms. [`Evidence::NoReport`] without any; [`Evidence::Settling`] while the
    /// schedule has not been quiet (no pick, conflict or change of the slot length) for
    /// [`REPORT_LAG_CYCLES`]: losses from a schedule settling are not the channel's, parity
    /// does not cure them, and counting them would let every change of the slot length cause
    /// the next. (What the reporters' windows and rotations still remember of it then ends
    /// within a raise interval that starts after it; one suspended by the settling may end
    /// sooner, on a requirement that was there before the settling.)
    fn parity_evidence(&self, now: Instant) -> Evidence {
        // Reports lag the schedule by their window; a stale one, standing for one or two of
        // its reporter's rotations, lasts less than the raise interval (Tdma::raise_after),
        // unless made-up ids that only the reporter hears lengthen its rotation.
        let cycle_us = self.cycle(now).us();
        let quiet = Duration::from_micros(REPORT_LAG_CYCLES * cycle_us);
        if now.saturating_duration_since(self.last_schedule_change) < quiet {
            return Evidence::Settling;
        }
        let most_us = REPORT_GAP_MAX_CYCLES * cycle_us;
        let fresh = |p: &PeerSchedule, at: Instant| {
            now.saturating_duration_since(at) < self.report_fresh_for(p, most_us)
        };
        let Some((worst, missed)) = self
            .peers
            .values()
            .filter(|p| self.live(p, now))
            .filter_map(|p| p.reports_us.filter(|&(_, _, at)| fresh(p, at)))
            .fold(None, |acc: Option<(u8, bool)>, (heard, missed, _)| {
                let (w, m) = acc.unwrap_or((255, false));
                Some((w.min(heard), m || missed))
            })
        else {
            return Evidence::NoReport;
        };
        Evidence::Required(required_parity(
            self.data_fragments,
            worst,
            missed,
            self.parity_max(),
        ))
    }

    /// How long a higher parity must be required before it is taken: [`RAISE_AFTER_CYCLES`]
    /// of this node's cycles and two report rotations of ceil(H / 9) cycles, H the larger
    /// of our cycle's slots and the peers we have heard (a reporter names every peer it has
    /// heard in turn, and in one collision domain has heard about as many). A reporter's
    /// latest report stands until its next, a rotation later, or two if we miss the next
    /// ([`Tdma::report_fresh_for`], which takes each reporter's own rotation from its
    /// gaps). A lone rise (this node hears its slot holders nearly perfectly, in one
    /// collision domain: across hops every slot is sized for the maximum already) waits
    /// [`LONE_RISE_FACTOR`] times that; lone-ness is judged only for `evidence` that counts
    /// towards a rise. While the schedule settles the interval given is the base one, the
    /// most a rise under way stays suspended: the reporters' memory, the same for every
    /// node.
    fn raise_after(&self, now: Instant, evidence: Evidence) -> Duration {
        let cycle = self.cycle(now);
        let rising = matches!(evidence, Evidence::Required(r) if r > self.parity.current());
        // A reporter rotates through every peer it has heard: in one collision domain about
        // as many as this node has (listeners and a key holder's made-up ids among them),
        // and its reports on us stand two such rotations.
        let rotation_us = report_rotation(cycle.slots.max(self.peers_heard())) * cycle.us();
        let lone = rising && !self.multi_hop(now) && self.hears_peers_nearly_perfectly(now);
        let factor = if lone { LONE_RISE_FACTOR } else { 1 };
        let interval_us = RAISE_AFTER_CYCLES * cycle.us() + 2 * rotation_us;
        Duration::from_micros(interval_us * factor)
    }

    /// How long `p`'s latest report on us stands: two of its report rotations, at least
    /// 250 ms. A rotation is ceil(F / 9) of its cycles, F its longest cycle, or what its
    /// reports' gaps show if longer: it names [`REPORTS_PER_BLOCK`] peers a message, all it
    /// has heard in turn, listeners among them, which this node cannot count (made-up ids
    /// that only the reporter hears lengthen its rotation as much as any). What its gaps
    /// show is taken as at most `most_us` ([`REPORT_GAP_MAX_CYCLES`] of our cycles).
    fn report_fresh_for(&self, p: &PeerSchedule, most_us: u64) -> Duration {
        let cycle = p.longest_cycle();
        let estimate = report_rotation(cycle) * self.cycle_us(cycle);
        let observed = p.observed_rotation_us().map_or(0, |o| o.min(most_us));
        Duration::from_micros((2 * observed.max(estimate)).max(250_000))
    }

    /// Whether this node hears its live slot holders nearly perfectly: the mean of what it
    /// reports of them is at least [`NEARLY_PERFECT`] (listeners, a key holder's made-up ids
    /// among them, do not count). Then the channel around it needs no
    /// parity, and reports that require parity of it speak of its own datagrams (its slot
    /// hit by a neighbour's overrun, a weak transmitter), which every holder's slot would
    /// grow for ([`LONE_RISE_FACTOR`]).
    fn hears_peers_nearly_perfectly(&self, now: Instant) -> bool {
        let (sum, count) = self
            .peers
            .values()
            .filter(|p| p.expected > 0.0 && self.is_live_holder(p, now))
            .fold((0u64, 0u64), |(sum, count), p| {
                (sum + u64::from(p.heard()), count + 1)
            });
        count > 0 && sum >= u64::from(NEARLY_PERFECT) * count
    }

    /// Every live peer announcing a slot and us, plus the listening peers about to pick that
    /// started with us, at most [`STAGGERED_LISTENERS_MAX`] of them at a cold start and
    /// [`listening_room`] once this node has joined a running team (so that node ids which
    /// never hold a slot cannot stretch a running team's cycle); not yet raised to S.
    fn needed_slots(&self, now: Instant) -> u16 {
        // A pass of its own over the peers, made only when a listening peer is live: a
        // running team has none, and this runs for every cycle computed.
        let mut about_to_pick = None;
        let (mut held, mut listening) = (1u16, 0u16);
        for p in self.peers.values().filter(|p| self.live(p, now)) {
            if p.slot != NO_SLOT {
                held = held.saturating_add(1);
            } else if now.saturating_duration_since(p.first_heard)
                < *about_to_pick.get_or_insert_with(|| self.about_to_pick(now))
                && self.started_with_us(p)
            {
                listening = listening.saturating_add(1);
            }
        }
        // Holders two hops away, at most twice those heard directly (a key holder's
        // made-up reports stretch the cycle by that much at most).
        let beyond = self.two_hop_claims(now).count().min(2 * usize::from(held));
        let held = held.saturating_add(beyond as u16);
        let room = if self.joined_running_team {
            listening_room(held)
        } else {
            STAGGERED_LISTENERS_MAX
        };
        held.saturating_add(listening.min(room))
    }

    /// Whether peer `p` started with this node: first heard before our first pick or within
    /// [`LISTENING_COUNTS_FOR`] after it. Any other is a newcomer to a running team.
    fn started_with_us(&self, p: &PeerSchedule) -> bool {
        self.first_pick
            .is_none_or(|at| p.first_heard <= at + LISTENING_COUNTS_FOR)
    }

    /// How long after it is first heard a listening peer that started with us counts as
    /// about to pick: [`LISTENING_COUNTS_FOR`] and twice the spread of a cold start's first
    /// picks: one camera period, or one minimal slot per live peer that started with us if
    /// longer (at most [`STAGGERED_LISTENERS_MAX`]), over which such a peer picks at its
    /// stagger. The same for a listening and a
    /// holding node of one cold start (the peers that started with them); not longer when
    /// the cycle grows; and never longer than [`LISTENING_COUNTS_FOR`] plus two spreads of
    /// [`STAGGERED_LISTENERS_MAX`] minimal slots (7 s at 6 Mbit/s), whatever the listeners
    /// send. A node that joined a running team counts its few co-joiners for
    /// [`LISTENING_COUNTS_FOR`] and two camera periods.
    fn about_to_pick(&self, now: Instant) -> Duration {
        LISTENING_COUNTS_FOR
            + Duration::from_micros(2 * self.first_picks_spread_us(self.cohort(now)))
    }

    /// The live peers that started with this node, holding or listening, at most
    /// [`STAGGERED_LISTENERS_MAX`]; none for a node that joined a running team.
    fn cohort(&self, now: Instant) -> u64 {
        if self.joined_running_team {
            return 0;
        }
        self.peers
            .values()
            .filter(|p| self.live(p, now) && self.started_with_us(p))
            .count()
            .min(usize::from(STAGGERED_LISTENERS_MAX)) as u64
    }

    /// The next time something the wake-up depends on changes with no datagram heard:
    /// a live peer's reservation lapsing, a listening peer no longer counting as about to
    /// pick ([`Tdma::needed_slots`]), or a report of a node two hops away running out.
    /// Later than `now` (a live peer's lapse always is), or `None`. One pass over the
    /// peers: this runs for every schedule block heard.
    fn next_change(&self, now: Instant) -> Option<Instant> {
        // Computed only if a listening peer is live, as in `needed_slots`.
        let mut about_to_pick = None;
        let peers = self
            .peers
            .values()
            .filter(|p| self.live(p, now))
            .flat_map(|p| {
                let timeout = self.reservation_timeout_us(p.longest_cycle());
                let lapse = p.last_heard + Duration::from_micros(timeout);
                let listening_ends = (p.slot == NO_SLOT)
                    .then(|| {
                        p.first_heard
                            + *about_to_pick.get_or_insert_with(|| self.about_to_pick(now))
                    })
                    .filter(|&t| t > now);
                [Some(lapse), listening_ends]
            });
        let reports_end = self.two_hop.current(now).map(|(_, r)| Some(r.until));
        peers.chain(reports_end).flatten().min()
    }

    /// The slots the cycle must have room for: our count or the count at least two live slot holders announce
    /// (the second largest), so that a growing team agrees within one cycle, and a
    /// shrinking one as soon as every count has dropped (all after the same reservation
    /// timeout). One holder's count alone is not taken (a key holder could announce any),
    /// and a corroborated one only up to the slots we need plus [`announced_margin`]: a peer
    /// may hear a holder or two we do not, never many more. The margin is on the slots we
    /// need, not on S: a cycle with spare slots in its camera period keeps its period.
    fn wanted_slots(&self, now: Instant) -> u16 {
        let needed = self.needed_slots(now);
        let justified = needed.saturating_add(announced_margin(needed));
        let (mut largest, mut corroborated) = (0u16, 0u16);
        for p in self.peers.values() {
            if p.slot == NO_SLOT || !self.live(p, now) {
                continue;
            }
            if p.cycle_slots > largest {
                corroborated = largest;
                largest = p.cycle_slots;
            } else if p.cycle_slots > corroborated {
                corroborated = p.cycle_slots;
            }
        }
        needed.max(corroborated.min(justified))
    }

    /// Across hops: the longest cycle, the count of [`Tdma::wanted_slots`] rounded up to a
    /// power of two, at least [`hop_floor`]. A node uses a shorter one where its slot
    /// number allows ([`Tdma::cycle`]).
    fn longest_hop_cycle(&self, now: Instant) -> u16 {
        self.wanted_slots(now)
            .max(self.hop_floor(now))
            .checked_next_power_of_two()
            .map_or(MAX_CYCLE_SLOTS, |f| f.min(MAX_CYCLE_SLOTS))
    }

    /// Across hops: the shortest cycle this node may use, [`hop_floor`] or the power of two
    /// above the slot holders it hears and itself if more (at most `longest`). Those nodes
    /// are all within two hops of each other, so no two of them may share a grid slot: in a
    /// shorter cycle this node would take more than its share of its own neighbourhood, and
    /// a neighbour hemmed in by such cycles would find room only in a far longer one.
    fn shortest_hop_cycle(&self, now: Instant, longest: u16) -> u16 {
        let heard = self
            .peers
            .values()
            .filter(|p| self.is_live_holder(p, now))
            .count();
        let share = u16::try_from(heard + 1)
            .unwrap_or(u16::MAX)
            .checked_next_power_of_two()
            .unwrap_or(MAX_CYCLE_SLOTS);
        share.max(self.hop_floor(now)).min(longest)
    }

    /// The cycle in use. In one collision domain F = [`Tdma::wanted_slots`], at least S.
    ///
    /// Across hops every slot is minimal and F is the shortest power of two, from
    /// [`hop_floor`] up to [`Tdma::longest_hop_cycle`], in which this node's slot number
    /// overlaps no claim within two hops ([`shortest_cycle`]): each node sends as often as
    /// its own two-hop neighbourhood leaves room for (the longest cycle while it holds no
    /// slot, or when every cycle overlaps: then the conflict rule moves one of the two).
    fn cycle(&self, now: Instant) -> Cycle {
        let multi_hop = self.multi_hop(now);
        let sizing = self.sizing(now, multi_hop);
        if multi_hop {
            let longest = self.longest_hop_cycle(now);
            let slots = self.slot().map_or(longest, |slot| {
                // Collected once: the search walks them once per cycle length tried.
                let claims: Vec<Claim> = self.claims(now).collect();
                let shortest = self.shortest_hop_cycle(now, longest);
                shortest_cycle(slot, claims.iter().copied(), shortest, longest).unwrap_or(longest)
            });
            Cycle {
                slots,
                slot_us: sizing.min_slot_us,
                across_hops: true,
            }
        } else {
            let slots = self
                .wanted_slots(now)
                .clamp(sizing.slots_per_period, MAX_CYCLE_SLOTS);
            Cycle {
                slots,
                slot_us: self.slot_us(sizing, slots),
                across_hops: false,
            }
        }
    }

    fn slot_us(&self, sizing: Sizing, cycle_slots: u16) -> u64 {
        (self.period_us / u64::from(cycle_slots.max(1))).max(sizing.min_slot_us)
    }

    /// A cycle of `cycle_slots` slots sized for the largest parity: what timeouts count in.
    fn cycle_us(&self, cycle_slots: u16) -> u64 {
        self.slot_us(self.largest(), cycle_slots) * u64::from(cycle_slots.max(1))
    }

    /// Whether `now` is before the wake-up last computed: then no own slot instance has
    /// begun, since the wake-up is never later than the next one and everything the
    /// instance depends on either recomputes the wake-up when it changes or, when it changes
    /// with time alone, has a wake-up of its own ([`Tdma::next_change`]). It spares the
    /// passes over the peers that the cycle costs on every transmit poll (the simulator polls
    /// after every datagram received, the daemon after every batch).
    fn before_wakeup(&self, now: Instant) -> bool {
        self.wakeup.is_some_and(|w| now < w)
    }

    /// Start (network time) of this node's slot instance that is current or next at `net`:
    /// the current one while inside its first half, else the next. None while listening,
    /// and for a slot beyond a shrunken cycle (it waits to move).
    fn own_instance(&self, net: u64, cycle: Cycle) -> Option<u64> {
        let holding = self.holding()?;
        let slot = slot_in(holding.slot, cycle);
        if slot >= cycle.slots {
            return None;
        }
        let slot_us = cycle.slot_us;
        let cycle_us = cycle.us();
        let start = (net / cycle_us) * cycle_us + u64::from(slot) * slot_us;
        let instance = if start + slot_us / 2 <= net {
            start + cycle_us
        } else {
            start
        };
        Some(if holding.done_instance == Some(instance) {
            instance + cycle_us
        } else {
            instance
        })
    }

    /// The slot claims within two hops: every live peer's and those reported for nodes two
    /// hops away.
    fn claims(&self, now: Instant) -> impl Iterator<Item = Claim> + '_ {
        self.claims_by_node(now).map(|(_, c)| c)
    }

    /// [`Tdma::claims`] with the node holding each.
    fn claims_by_node(&self, now: Instant) -> impl Iterator<Item = (NodeId, Claim)> + '_ {
        self.peers
            .iter()
            .filter(move |(_, p)| self.live(p, now))
            .map(|(&id, p)| (id, p.claim()))
            .chain(self.two_hop_claims(now))
    }

    /// Across hops the shortest cycle any node uses ([`hop_floor`] of the slot sizing).
    fn hop_floor(&self, now: Instant) -> u16 {
        hop_floor(self.sizing(now, true))
    }

    /// Picks a slot at random among those that overlap no claim within two hops (SOTDMA
    /// candidate set, extended to two hops) and announces it at once with a beacon (the
    /// claim), so that two nodes picking at nearly the same time see each other within a
    /// millisecond, not a cycle.
    fn pick_slot(&mut self, now: Instant) {
        let cycle = self.cycle(now);
        let cycle_slots = cycle.slots;
        let multi_hop = self.multi_hop(now);
        let taken: Vec<Claim> = self.claims(now).collect();
        let mut free: Vec<u16> = if multi_hop {
            self.roomiest_slots(now, &taken)
        } else {
            (0..cycle_slots)
                .filter(|&s| {
                    Some(s) != self.slot() && !taken.iter().any(|&c| overlaps(false, (s, 0), c))
                })
                .collect()
        };
        // Freshness: while the cycle is one camera period, prefer the slots that start
        // soonest after our camera frames, so an embedding waits as little as possible;
        // pick at random among the best third of the free slots, so that nodes with similar
        // camera phases still spread out. In a longer cycle of one collision domain every
        // slot follows some frame closely: there pick among the SOONEST_FREE_SLOTS that
        // start soonest after PICK_LEAD_SLOTS from now, so that the first message follows
        // the pick within a few slots, not up to a whole cycle later, and a cold start's
        // picks, about one a slot, fill the cycle in the order it runs.
        let one_period = !multi_hop && cycle_slots <= self.sizing(now, multi_hop).slots_per_period;
        let preferred = if one_period {
            let keep = free.len().div_ceil(3);
            self.last_publish.map(|at| (self.net(at), keep))
        } else {
            let lead = u64::from(PICK_LEAD_SLOTS) * cycle.slot_us;
            (!multi_hop).then(|| (self.net(now) + lead, SOONEST_FREE_SLOTS))
        };
        if let Some((from, keep)) = preferred {
            let (slot_us, cycle_us) = (cycle.slot_us, cycle.us());
            free.sort_by_key(|&s| (u64::from(s) * slot_us + cycle_us - from % cycle_us) % cycle_us);
            free.truncate(keep);
        }
        let slot = if free.is_empty() {
            self.rng.below_u64(u64::from(cycle_slots)) as u16
        } else {
            free[self.rng.below_u64(free.len() as u64) as usize]
        };
        self.first_pick.get_or_insert(now);
        // A message under way keeps its instance (it ends when that instance does).
        let sending_instance = self.holding().and_then(|h| h.sending_instance);
        self.phase = Phase::Holding(Holding {
            slot,
            claim_due: true,
            repick: None,
            done_instance: None,
            sending_instance,
        });
        self.last_schedule_change = now;
        self.slot_picks += 1;
    }

    /// Across hops: the slot numbers below the longest cycle this node may use that allow
    /// the shortest cycle (so the fastest rate; [`shortest_cycle`]); when every number
    /// overlaps some claim even in the longest cycle, those that overlap the fewest.
    fn roomiest_slots(&self, now: Instant, taken: &[Claim]) -> Vec<u16> {
        let longest = self.longest_hop_cycle(now);
        let floor = self.shortest_hop_cycle(now, longest);
        // Rank: the shortest cycle the slot number allows; else (it overlaps a claim even
        // in the longest: a conflict, which the higher id of the two ends by moving)
        // after every such slot number, fewer overlaps first.
        let rank = |slot: u16| {
            shortest_cycle(slot, taken.iter().copied(), floor, longest).map_or_else(
                || {
                    let mine = (slot, longest);
                    let n = taken.iter().filter(|&&c| overlaps(true, mine, c)).count();
                    usize::from(longest) + n
                },
                usize::from,
            )
        };
        let mut best = (usize::MAX, Vec::new());
        for slot in (0..longest).filter(|&s| Some(s) != self.slot()) {
            // The same slot number in the longest cycle: a conflict at once.
            if taken.iter().any(|&c| same_number(slot, c, longest)) {
                continue;
            }
            let r = rank(slot);
            if r < best.0 {
                best = (r, vec![slot]);
            } else if r == best.0 {
                best.1.push(slot);
            }
        }
        best.1
    }

    /// Records a conflict with `peer`; the node with the higher id yields after a random
    /// delay of up to one cycle, so that two conflicting nodes do not both move.
    fn conflict(&mut self, now: Instant, peer: NodeId) {
        self.conflicts += 1;
        self.last_schedule_change = now;
        // The lower id keeps its slot, unless the conflict outlasts UNANSWERED_CONFLICT
        // cycles: across hops two nodes with different longest cycles can judge one overlap
        // differently, and the higher id may never see it.
        let cycle_us = self.cycle(now).us();
        let unanswered = Duration::from_micros(UNANSWERED_CONFLICT * cycle_us);
        let lower_gives_way = self.node_id < peer
            && match self.unanswered_since {
                Some((since, last)) if now.saturating_duration_since(last) < unanswered => {
                    self.unanswered_since = Some((since, now));
                    now.saturating_duration_since(since) >= unanswered
                }
                _ => {
                    self.unanswered_since = Some((now, now));
                    false
                }
            };
        let yields = (self.node_id > peer || lower_gives_way)
            && self.holding().is_some_and(|h| h.repick.is_none());
        if yields {
            self.unanswered_since = None;
            // Claims make the new choice known at once, so a short random delay is enough
            // to keep several yielding nodes from choosing in the same instant.
            let cycle = self.cycle(now).us();
            let delay = self.rng.below_u64(cycle.min(REPICK_DELAY_MAX_US));
            if let Some(h) = self.holding_mut() {
                h.repick = Some(Repick {
                    at: now + Duration::from_micros(delay),
                    out_of_cycle: false,
                });
            }
        }
    }

    /// Answers a conflict with a peer heard directly when this node keeps its slot: its
    /// claim goes out at once, so that the peer, which missed it (a claim lost in a
    /// collision), yields within milliseconds instead of at our next slot instance, up to a
    /// whole cycle later. At most once a camera period, so that a peer claiming our slot
    /// over and over draws at most one beacon a camera period from us.
    fn answer_conflict(&mut self, now: Instant) {
        let period = Duration::from_micros(self.period_us);
        if self
            .conflict_answered
            .is_some_and(|at| now.saturating_duration_since(at) < period)
        {
            return;
        }
        let Some(h) = self.holding_mut().filter(|h| h.repick.is_none()) else {
            return;
        };
        h.claim_due = true;
        self.conflict_answered = Some(now);
    }

    /// When the cycle shrank under our slot (peers left, or listeners stopped counting),
    /// draws when to move into a free slot: at random over one minimal slot per live holder
    /// beyond the cycle and ourselves, so that the holders one shrink moves pick about one a
    /// slot, each claim heard before the next pick (all at once, they chose among the same
    /// free slots, and many chose alike). Every holder beyond is counted in the cycle, so the
    /// delay stays under one cycle. A move still pending when the cycle has grown back over
    /// our slot is called off: the slot comes round again.
    fn move_beyond(&mut self, now: Instant) {
        let Some(h) = self.holding() else {
            return;
        };
        let pending = h.repick;
        let cycle = self.cycle(now);
        let beyond = self.beyond(now, cycle);
        if !beyond && pending.is_some_and(|r| r.out_of_cycle) {
            if let Some(h) = self.holding_mut() {
                h.repick = None;
            }
        } else if beyond && pending.is_none() {
            let holders_beyond = self
                .peers
                .values()
                .filter(|p| p.slot >= cycle.slots && self.is_live_holder(p, now))
                .count() as u64;
            let delay = self.rng.below_u64((holders_beyond + 1) * cycle.slot_us);
            if let Some(h) = self.holding_mut() {
                h.repick = Some(Repick {
                    at: now + Duration::from_micros(delay),
                    out_of_cycle: true,
                });
            }
        }
    }

    /// Once per cycle: note a change of the slot length as a schedule change, and adapt the
    /// rate fraction to how well peers say they hear us.
    fn adapt_rate(&mut self, now: Instant) {
        let cycle_us = self.cycle(now).us();
        let cycle = self.net(now) / cycle_us;
        if cycle == self.last_evaluated_cycle {
            return;
        }
        self.last_evaluated_cycle = cycle;
        let sized_for = self.slot_parity(now, self.multi_hop(now));
        if sized_for != self.sized_for {
            self.sized_for = sized_for;
            self.last_schedule_change = now;
        }
        // Forget peers silent for a minute, and what they reported: the maps stay as small
        // as the neighbourhood.
        self.peers
            .retain(|_, p| now.saturating_duration_since(p.last_heard) < FORGET_AFTER);
        let peers = &self.peers;
        self.two_hop.prune(now, |via| !peers.contains_key(&via));
        let quiet = Duration::from_micros(REPORT_LAG_CYCLES * cycle_us);
        if now.saturating_duration_since(self.last_schedule_change) < quiet {
            self.poor_cycles = 0;
            return;
        }
        let fresh = Duration::from_micros(2 * cycle_us);
        let reports: Vec<f64> = self
            .peers
            .values()
            .filter_map(|p| p.reports_us)
            .filter(|&(_, _, at)| now.saturating_duration_since(at) < fresh)
            .map(|(heard, _, _)| f64::from(heard) / 255.0)
            .collect();
        if reports.is_empty() {
            return;
        }
        let mean = reports.iter().sum::<f64>() / reports.len() as f64;
        if mean < BACKOFF_BELOW {
            // Back off only when it persists: a slot conflict being resolved is not
            // congestion, and backing off for it would slow convergence.
            self.poor_cycles += 1;
            if self.poor_cycles >= BACKOFF_AFTER_CYCLES {
                self.rate_fraction = (self.rate_fraction * 0.8).max(MIN_RATE_FRACTION);
            }
        } else {
            self.poor_cycles = 0;
            if mean >= RECOVER_ABOVE {
                self.rate_fraction = (self.rate_fraction + 0.25).min(1.0);
            }
        }
    }

    /// Whether a message started in a slot instance may go on at `now`. Once that instance
    /// has ended (the caller was preempted past it between two fragments), it is closed so
    /// that the next own slot opens normally: never a node silenced by one late wakeup.
    fn finish_instance(&mut self, now: Instant) -> bool {
        let Some(instance) = self.holding().and_then(|h| h.sending_instance) else {
            return false;
        };
        if self.net(now) < instance + self.cycle(now).slot_us {
            return true;
        }
        if let Some(h) = self.holding_mut() {
            h.sending_instance = None;
            h.done_instance = Some(instance);
        }
        self.refresh_wakeup(now);
        false
    }

    /// Ends listening with a first pick once its time is up: the least listening time and,
    /// after joining a running team, one whole cycle of the slot holders heard
    /// ([`Tdma::holders_cycle`]), then the stagger ([`Tdma::stagger_wait`]); else listens
    /// on until then.
    fn finish_listening(&mut self, now: Instant) {
        let Phase::Listening {
            started,
            until,
            presence_at,
        } = self.phase
        else {
            return;
        };
        if until > now {
            return;
        }
        let needed =
            started + self.listen_min.max(self.holders_cycle(now)) + self.stagger_wait(now);
        if needed > now {
            self.phase = Phase::Listening {
                started,
                until: needed,
                presence_at,
            };
        } else {
            self.pick_slot(now);
        }
    }

    /// A whole cycle of the slot holders heard, in which each announces its claim once: the
    /// longest cycle a live holder announces using, at most our own (which counts the
    /// holders we hear, so one holder's announcement cannot make us listen longer); zero
    /// with none. Not our own cycle alone: at a cold start that counts the listeners about
    /// to pick, which announce nothing before they pick, and the first pickers would wait
    /// a cycle of listeners for nothing. Holders we heard listening count not: their
    /// claims came while we listened. At a cold start (no holder heard within our least
    /// listening time: [`Tdma::joined_running_team`]) zero: every holder picked while we
    /// listened and announced its claim at once. The wait would catch only the claims lost
    /// in collisions a cycle before our pick, never those of the picks just before it,
    /// which a cold start has at every moment; the conflict rule ends either kind
    /// ([`Tdma::answer_conflict`]). One early holder heard only in its slot made every
    /// listener of a 200-robot cold start wait its cycle, 1.2 to 2.4 s, and the picks
    /// bunched after it.
    fn holders_cycle(&self, now: Instant) -> Duration {
        if !self.joined_running_team {
            return Duration::ZERO;
        }
        let longest = self
            .peers
            .values()
            .filter(|p| !p.seen_listening && self.is_live_holder(p, now))
            .map(|p| self.cycle_us(p.cycle_in_use))
            .max()
            .unwrap_or(0);
        Duration::from_micros(longest.min(self.cycle(now).us()))
    }

    /// The stagger: how long after its least listening time and a whole cycle this node
    /// picks. Its random fraction of a camera period or, at a crowded cold start, of one
    /// minimal slot (sized for the largest parity) per peer of the cold start heard
    /// ([`Tdma::cohort`]; after joining a running team, per listening peer heard: its
    /// co-joiners). Picks then come about one per slot, each claim heard before the next
    /// pick, so the cycle grows with the holders instead of everyone picking at once from a
    /// view of almost nobody. Holders count with the listeners: a spread that shrank as
    /// they picked crowded the last listeners of a 200-robot cold start into what was left
    /// of it, several picks a slot.
    fn stagger_wait(&self, now: Instant) -> Duration {
        let starting = if self.joined_running_team {
            self.listening_heard(now)
        } else {
            self.cohort(now)
        };
        let spread = self.first_picks_spread_us(starting);
        let wait =
            u128::from(self.stagger_us) * u128::from(spread) / u128::from(self.period_us.max(1));
        Duration::from_micros(u64::try_from(wait).unwrap_or(u64::MAX))
    }

    /// The time over which `listeners` nodes starting together spread their first picks:
    /// one camera period, or one minimal slot (sized for the largest parity) per listener
    /// if that is longer. (Half or a quarter of a slot each, tried: cold starts of 200
    /// settled later, with collisions, or collapsed.)
    fn first_picks_spread_us(&self, listeners: u64) -> u64 {
        self.period_us.max(listeners * self.largest().min_slot_us)
    }

    /// The live listening peers heard, at most [`STAGGERED_LISTENERS_MAX`].
    fn listening_heard(&self, now: Instant) -> u64 {
        self.peers
            .values()
            .filter(|p| p.slot == NO_SLOT && self.live(p, now))
            .count()
            .min(usize::from(STAGGERED_LISTENERS_MAX)) as u64
    }

    /// Whether a listening node's presence beacon is due at `now`; if so, when the next one
    /// is. Each also refreshes the cycle its peers' silence is judged by
    /// (`max_peer_silence`), which no slot instance refreshes while listening:
    /// at a cold start it counts the listeners, whose presence beacons come that far apart.
    fn presence_due(&mut self, now: Instant) -> bool {
        let Phase::Listening { presence_at, .. } = self.phase else {
            return false;
        };
        if presence_at > now {
            return false;
        }
        self.last_cycle_us = self.cycle(now).us();
        let next = now + self.presence_interval(now);
        if let Phase::Listening { presence_at, .. } = &mut self.phase {
            *presence_at = next;
        }
        true
    }

    /// How long after a presence beacon a listening node sends its next: one camera period,
    /// or, with many listeners heard, long enough that the listeners' beacons (ours
    /// included) take at most [`PRESENCE_SHARE_INVERSE`]'s part of the channel, drawn at
    /// random in [0.5, 1.5) of that so that beacons sent together part. Never beyond a
    /// quarter of the reservation timeout our announced count gives us at a peer, so that a
    /// peer that misses a beacon or two of ours still counts us.
    fn presence_interval(&mut self, now: Instant) -> Duration {
        let paced_us =
            (self.listening_heard(now) + 1) * self.presence_beacon_us * PRESENCE_SHARE_INVERSE;
        if paced_us <= self.period_us {
            return Duration::from_micros(self.period_us);
        }
        let drawn = paced_us / 2 + self.rng.below_u64(paced_us);
        let most = self.reservation_timeout_us(self.counted_slots(now)) / 4;
        Duration::from_micros(drawn.min(most).max(self.period_us))
    }

    /// Recomputes when `handle_timeout` is next needed: the end of listening, the next own
    /// slot instance, a pending re-pick, or the next reservation to lapse.
    fn refresh_wakeup(&mut self, now: Instant) {
        let repick_at = match &self.phase {
            Phase::Listening {
                until, presence_at, ..
            } => {
                self.wakeup = Some((*presence_at).min(*until));
                return;
            }
            Phase::Holding(h) if h.claim_due => {
                self.wakeup = Some(now);
                return;
            }
            Phase::Holding(h) => h.repick.map(|r| r.at),
        };
        let cycle = self.cycle(now);
        self.last_cycle_us = cycle.us();
        if self.beyond(now, cycle) {
            // The cycle shrank under our slot without a lapse to wake us (reports of nodes
            // two hops away ran out, or the geometry changed): that slot never comes round,
            // and a wake-up computed from it moves ahead with every datagram heard. Move
            // when the move is due (or draw its time now), unless the cycle grows back first.
            let change = self.next_change(now);
            self.wakeup = [Some(repick_at.unwrap_or(now)), change]
                .into_iter()
                .flatten()
                .min();
            return;
        }
        let next_slot = self
            .own_instance(self.net(now), cycle)
            .map(|net| self.local(net).max(now));
        let change = self.next_change(now);
        self.wakeup = [next_slot, repick_at, change].into_iter().flatten().min();
    }

    fn time_sync(&mut self, now: Instant, peer: NodeId, len: usize, block: &ScheduleBlock) {
        // Least delay from stamping to reception: the frame's airtime on a radio (a frame
        // that finds the medium idle for its IFS goes out at once, without waiting one: a
        // TDMA slot's first frame, after the guard, nearly always does), nothing worth
        // counting on a wire. A larger one makes samples exceed the true offset, and max
        // consensus then runs the team's time fast.
        let delay = if self.radio_link {
            self.phy.udp_airtime_us(len) as i64
        } else {
            0
        };
        if block.network_time_us > MAX_NETWORK_TIME_US {
            return;
        }
        // Both times are below 2^63: the difference cannot overflow.
        let sample = (block.network_time_us as i64)
            .saturating_add(delay)
            .saturating_sub(self.net(now) as i64);
        let Some(p) = self.peers.get_mut(&peer) else {
            return;
        };
        let estimate = p.offset_buckets[0].max(p.offset_buckets[1]);
        if sample < estimate.saturating_sub(STEP_BACK_US) {
            // The peer stepped back (it was the odd one out): its older, more advanced
            // samples no longer hold, and must not corroborate anyone else's.
            p.offset_buckets = [i64::MIN; 2];
            p.bucket_started = now;
        } else if now.saturating_duration_since(p.bucket_started) >= Duration::from_millis(500) {
            p.offset_buckets = [i64::MIN, p.offset_buckets[0]];
            p.bucket_started = now;
        }
        p.offset_buckets[0] = p.offset_buckets[0].max(sample);
        self.adjust_time(now);
    }

    /// Moves network time by the corroborated estimate (see the module invariants): the
    /// second most advanced of 0 (this node) and every live peer's least-delay estimate, or
    /// the most advanced when only one peer is heard, then a slew towards the most advanced.
    /// Once this node holds a slot, listening peers' estimates are not counted.
    fn adjust_time(&mut self, now: Instant) {
        // A node holding a slot follows only peers holding one: a listening peer has yet to
        // adopt the team's time, and must not drag a settled schedule towards its own.
        let settled = self.slot().is_some();
        // The two most advanced estimates, this node's own (0) among them, and how many.
        let (mut most_advanced, mut second, mut count) = (0i64, i64::MIN, 1usize);
        let estimates = self
            .peers
            .values()
            .filter(|p| self.live(p, now) && !(settled && p.slot == NO_SLOT))
            .map(|p| p.offset_buckets[0].max(p.offset_buckets[1]))
            .filter(|&e| e != i64::MIN);
        for e in estimates {
            count += 1;
            if e > most_advanced {
                second = most_advanced;
                most_advanced = e;
            } else if e > second {
                second = e;
            }
        }
        let corroborated = if count >= 3 { second } else { most_advanced };
        let elapsed = now
            .as_micros()
            .saturating_sub(self.last_adjusted.as_micros())
            .min(SLEW_ELAPSED_MAX_US);
        self.last_adjusted = now;
        let slew = (elapsed * SLEW_PPM / 1_000_000) as i64;
        let step = if corroborated < -STEP_BACK_US {
            corroborated
        } else {
            corroborated.max(most_advanced.min(slew)).max(0)
        };
        if step == 0 {
            return;
        }
        self.offset_us = self.offset_us.saturating_add(step);
        for q in self.peers.values_mut() {
            for b in q.offset_buckets.iter_mut().filter(|b| **b != i64::MIN) {
                *b = b.saturating_sub(step);
            }
        }
        if step < 0 {
            // Slot instances already used now lie ahead: forget them, so that neither a
            // message in hand nor a used instance outlives the step.
            if let Some(h) = self.holding_mut() {
                h.sending_instance = None;
                h.done_instance = None;
            }
        }
    }

    /// Once per drift window: whether this node's offset to local time grew faster than
    /// [`DRIFT_WARN_PPM`], and for how many windows in a row.
    fn watch_drift(&mut self, now: Instant) {
        let (started, offset) = self.drift_window;
        let elapsed = now.saturating_duration_since(started);
        if elapsed < DRIFT_WINDOW {
            return;
        }
        let elapsed_us = i64::try_from(crate::time::duration_micros(elapsed)).unwrap_or(i64::MAX);
        let grown = self.offset_us.saturating_sub(offset);
        let fast = grown > elapsed_us.saturating_mul(DRIFT_WARN_PPM) / 1_000_000;
        self.drifting_windows = if fast {
            self.drifting_windows.saturating_add(1)
        } else {
            0
        };
        self.drift_window = (now, self.offset_us);
    }

    /// Takes in a peer's schedule block: its reservation, its report on us, a time sync
    /// sample, and a conflict check.
    fn use_schedule(
        &mut self,
        now: Instant,
        peer: NodeId,
        header: &Header,
        len: usize,
        block: &ScheduleBlock,
    ) {
        let Some(entry) = self.peers.get_mut(&peer) else {
            return;
        };
        // Values past the largest team a cycle is built for are a faulty peer's, not a
        // schedule: they would stretch everybody's cycle to minutes.
        let sane = |slot: u16| {
            if slot < MAX_CYCLE_SLOTS {
                slot
            } else {
                NO_SLOT
            }
        };
        let slot = sane(block.slot);
        if slot == NO_SLOT {
            entry.holding_since = None;
        } else if slot != entry.slot || entry.holding_since.is_none() {
            entry.holding_since = Some(now);
        }
        entry.slot = slot;
        entry.cycle_in_use = block.cycle_in_use.min(MAX_CYCLE_SLOTS);
        entry.cycle_slots = block.cycle_slots.min(MAX_CYCLE_SLOTS);
        entry.multi_hop = block.flags & SCHEDULE_FLAG_MULTI_HOP != 0;
        if let Some(r) = block.reports.iter().find(|r| r.node_id == self.node_id.0) {
            if let Some((_, _, before)) = entry.reports_us {
                let gap = now.saturating_duration_since(before).min(FORGET_AFTER);
                entry.report_gaps = [Some(gap), entry.report_gaps[0]];
            }
            entry.reports_us = Some((r.heard, r.flags & REPORT_FLAG_MISSED != 0, now));
        }
        self.time_sync(now, peer, len, block);
        let relayed = self.learn_two_hop(now, peer, block);
        if self.slot().is_none() {
            return;
        }
        // Conflicts: a peer announcing a slot that overlaps ours, or starting a message (its
        // first fragment) inside our slot, or a node two hops away holding one. (Reported
        // nodes were just learnt: the geometry is the one across hops now.)
        let collides = self.collides(now);
        let announced = collides((sane(block.slot), block.cycle_in_use));
        let relayed_conflict = relayed
            .into_iter()
            .filter(|&(_, claim)| collides(claim))
            .map(|(node, _)| node)
            .min();
        let cycle = self.cycle(now);
        let Some(mine) = self.slot_in(cycle) else {
            return;
        };
        let net = self.net(now);
        let my_start = (net / cycle.us()) * cycle.us() + u64::from(mine) * cycle.slot_us;
        let starts_in_mine = header.kind == Kind::EmbeddingFragment
            && header.fragment_index == 0
            && net > my_start + self.phy.udp_airtime_us(len)
            && net < my_start + cycle.slot_us / 2;
        if announced || starts_in_mine {
            self.conflict(now, peer);
            self.answer_conflict(now);
        }
        if let Some(other) = relayed_conflict {
            self.conflict(now, other);
        }
        if let Some(other) = self.lasting_overlap(now, cycle) {
            self.conflict(now, other);
        }
    }

    /// Across hops, a claim within two hops that overlaps ours in the cycle we use, in a
    /// cycle some other number avoids (a cycle with no factor in common with ours, 1 or a
    /// single-domain 5, meets every number): the lowest such node id, with our longest
    /// cycle. The holder of the shorter cycle ends an overlap of another number by growing,
    /// if it knows of us; it may not, since while the two overlap it transmits in every
    /// instance of our slot and never hears us, and the node between may hear only the
    /// stronger of the two. The same number is a conflict when a report of it arrives,
    /// which the higher id yields at once; but the higher id may not know of it, and the
    /// lower id, which moves only after seeing the conflict for [`UNANSWERED_CONFLICT`]
    /// cycles without a break, is told of it once a rotation of its reporter's, often less
    /// often than that: the stored claim keeps that conflict in view.
    fn unresolved_overlap(&self, now: Instant, cycle: Cycle) -> Option<(NodeId, u16)> {
        let mine = (self.slot()?, cycle.slots);
        let longest = self.longest_hop_cycle(now);
        let node = self
            .claims_by_node(now)
            .filter(|&(_, c)| gcd(longest, c.1) > 1 && overlaps(true, mine, c))
            .map(|(id, _)| id)
            .min()?;
        Some((node, longest))
    }

    /// The node of an [`Tdma::unresolved_overlap`] of our slot that has lasted
    /// [`UNANSWERED_CONFLICT`] of our cycles and a report rotation of our longest (a holder
    /// told of us by a report has grown by then): it is then a conflict
    /// ([`Tdma::conflict`]), taken once a cycle while it lasts.
    fn lasting_overlap(&mut self, now: Instant, cycle: Cycle) -> Option<NodeId> {
        let found = cycle
            .across_hops
            .then(|| self.unresolved_overlap(now, cycle))
            .flatten()
            .zip(self.slot());
        let Some(((node, longest), slot)) = found else {
            self.overlap = None;
            return None;
        };
        let o = match self.overlap {
            Some(o) if o.node == node && o.slot == slot => o,
            _ => Overlap {
                node,
                slot,
                since: now,
                taken: None,
            },
        };
        let lasted = (UNANSWERED_CONFLICT + report_rotation(longest)) * cycle.us();
        let due = o
            .taken
            .map_or(o.since + Duration::from_micros(lasted), |at| {
                at + Duration::from_micros(cycle.us())
            });
        let take = now >= due;
        self.overlap = Some(Overlap {
            taken: if take { Some(now) } else { o.taken },
            ..o
        });
        take.then_some(node)
    }

    /// Takes in `peer`'s reports on nodes this node does not hear itself (two hops away),
    /// and returns those to test for a conflict, with their claims (not a relayed one that
    /// a first-hand report still overrides: [`TwoHop::insert`]).
    fn learn_two_hop(
        &mut self,
        now: Instant,
        peer: NodeId,
        block: &ScheduleBlock,
    ) -> Vec<(NodeId, Claim)> {
        // The peer names each node it hears every few messages (REPORTS_PER_BLOCK at a
        // time): its reports hold for four of those rotations, each about one cycle long.
        let rotations = report_rotation(block.cycle_slots).min(8);
        let mut relayed: Vec<(NodeId, Claim)> = Vec::new();
        for r in &block.reports {
            let node = NodeId(r.node_id);
            // Only slot holders matter two hops away (a listening node claims nothing).
            // Slot numbers past the largest cycle are a faulty peer's, as in use_schedule.
            if r.slot >= MAX_CYCLE_SLOTS || node == self.node_id || self.heard_lately(node, now) {
                continue;
            }
            let cycle = self.cycle_us(r.cycle_slots.clamp(1, MAX_CYCLE_SLOTS));
            let until = now + Duration::from_micros(reservation_timeout_us(cycle) * rotations);
            if self.two_hop.insert(r, peer, now, until) {
                relayed.push((node, (r.slot, r.cycle_slots)));
            }
        }
        relayed
    }

    /// Whether our slot and a claim conflict. In one collision domain: the same slot.
    /// Across hops: the same slot number modulo the longest cycle we may use; other
    /// overlaps end by the shorter cycle growing ([`Tdma::cycle`]). Two nodes whose longest
    /// cycles differ can judge one overlap differently, so a lower id that keeps seeing a
    /// conflict moves itself after [`UNANSWERED_CONFLICT`] cycles ([`Tdma::conflict`]).
    /// (A test built once, for the claims of one block.)
    fn collides(&self, now: Instant) -> impl Fn(Claim) -> bool {
        let slot = self.slot();
        let longest = self.multi_hop(now).then(|| self.longest_hop_cycle(now));
        move |claim| match (slot, longest) {
            (None, _) => false,
            (Some(s), None) => overlaps(false, (s, 0), claim),
            (Some(s), Some(l)) => same_number(s, claim, l),
        }
    }

    /// Whether we lost `p` (heard within the minute, its reservation lapsed) within its
    /// reservation timeout of hearing it announce its slot, or never heard it hold one:
    /// its slot has met another's here since about its first instance, as two neighbours
    /// in one slot do. A robot that drove out of range was heard holding its slot longer,
    /// and its claim, which its new neighbours still report, is no longer ours to relay.
    fn lost_at_its_pick(&self, p: &PeerSchedule) -> bool {
        let timeout = Duration::from_micros(self.reservation_timeout_us(p.longest_cycle()));
        p.holding_since
            .is_none_or(|since| p.last_heard.saturating_duration_since(since) < timeout)
    }

    /// The neighbours whose slot claims overlap another neighbour's, in id order, with
    /// their claims: they may not hear each other, and only this node sees the conflict.
    /// Neighbours are the live slot holders, and across hops also the peers lost but heard
    /// within the minute whose claims peers that hear them still report (first hand): two
    /// neighbours in one slot collide here in every instance of it, so this node hears
    /// neither, and only the reports tell it what they hold.
    fn conflicting_peers(&self, now: Instant) -> Vec<(NodeId, Claim)> {
        let multi_hop = self.multi_hop(now);
        let mut holders: Vec<(NodeId, Claim)> = self
            .peers
            .iter()
            .filter(|(_, p)| self.is_live_holder(p, now))
            .map(|(&id, p)| (id, p.claim()))
            .collect();
        if multi_hop {
            let lost = self
                .two_hop
                .current(now)
                .filter(|(id, r)| r.first_hand && !self.live_peer(*id, now))
                .filter(|(id, _)| self.peers.get(id).is_some_and(|p| self.lost_at_its_pick(p)))
                .map(|(id, r)| (id, r.claim));
            holders.extend(lost);
            holders.sort_unstable_by_key(|&(id, _)| id);
        }
        holders
            .iter()
            .filter(|&&(id, claim)| {
                holders
                    .iter()
                    .any(|&(other, c)| other != id && overlaps(multi_hop, claim, c))
            })
            .copied()
            .collect()
    }

    /// The conflicts this block reports ([`Tdma::conflicting_peers`]): every live one, and
    /// at most [`MAX_LOST_REPORTED`] peers lost at their picks, taken in turn from where
    /// the last block's left off, so that no id, made up or not, hides another's. In id
    /// order.
    fn reported_conflicts(&mut self, now: Instant) -> Vec<(NodeId, Claim)> {
        let (mut reported, mut lost): (Vec<_>, Vec<_>) = self
            .conflicting_peers(now)
            .into_iter()
            .partition(|&(id, _)| self.live_peer(id, now));
        lost.sort_unstable_by_key(|&(id, _)| (id < self.lost_cursor, id));
        lost.truncate(MAX_LOST_REPORTED);
        if let Some(&(last, _)) = lost.last() {
            self.lost_cursor = NodeId(last.0.wrapping_add(1));
        }
        reported.extend(lost);
        reported.sort_unstable_by_key(|&(id, _)| id);
        reported
    }

    fn track_reception(p: &mut PeerSchedule, counter: u64) {
        let gap = match p.last_counter {
            Some(last) if counter > last => counter - last,
            Some(_) => return, // reordered: already counted as missed
            None => 1,
        };
        // An exponentially weighted window of about 20 datagrams (four messages).
        let decay = 0.95f64.powi(gap.min(1000) as i32);
        p.expected = p.expected * decay + gap as f64;
        p.received = p.received * decay + 1.0;
        p.missed_recently = gap > 1;
        p.last_counter = Some(counter);
    }
}

impl Scheduler for Tdma {
    fn on_publish(&mut self, now: Instant) {
        self.last_publish = Some(now);
    }

    fn transmit_permitted(&mut self, now: Instant) -> bool {
        if self.holding().is_none() {
            return false;
        }
        let net = self.net(now);
        if self.finish_instance(now) {
            // The rest of a message started in this slot instance.
            return true;
        }
        if self.before_wakeup(now) {
            return false;
        }
        let Some(instance) = self.own_instance(net, self.cycle(now)) else {
            return false;
        };
        if net < instance {
            return false;
        }
        // Adaptive backoff: spend the rate fraction as credit, one message per unit.
        self.credit = (self.credit + self.rate_fraction).min(2.0);
        let Phase::Holding(h) = &mut self.phase else {
            return false;
        };
        if self.credit < 1.0 {
            h.done_instance = Some(instance);
            self.refresh_wakeup(now);
            return false;
        }
        h.sending_instance = Some(instance);
        self.credit -= 1.0;
        true
    }

    fn beacon_due(&mut self, now: Instant, has_message: bool) -> bool {
        // A message cut short by the end of its slot (the caller was late) is over.
        self.finish_instance(now);
        if matches!(self.phase, Phase::Listening { .. }) {
            return self.presence_due(now);
        }
        match &mut self.phase {
            Phase::Holding(h) if h.claim_due => {
                // A new slot is announced at once, not at its first use, so that nodes
                // picking just after us see it.
                h.claim_due = false;
                return true;
            }
            Phase::Holding(_) if has_message => return false,
            _ => {}
        }
        if self.before_wakeup(now) {
            return false;
        }
        let net = self.net(now);
        let Some(instance) = self
            .own_instance(net, self.cycle(now))
            .filter(|&instance| net >= instance)
        else {
            return false;
        };
        if let Some(h) = self.holding_mut() {
            h.sending_instance = Some(instance);
        }
        true
    }

    fn on_transmit(&mut self, now: Instant, _len: usize, end: bool) {
        if end {
            if let Some(h) = self.holding_mut() {
                h.done_instance = h.sending_instance.take().or(h.done_instance);
            }
            self.refresh_wakeup(now);
        }
    }

    fn fill_schedule(&mut self, now: Instant, first: bool, block: &mut ScheduleBlock) -> bool {
        if !first {
            return false;
        }
        let cycle = self.cycle(now);
        // Across hops the slot number itself: receivers take every grid slot equal to it
        // modulo the cycle, and learn from it which cycle would separate us.
        let slot = self.slot().unwrap_or(NO_SLOT);
        block.network_time_us = self.net(now);
        block.slot = slot;
        block.cycle_in_use = cycle.slots;
        block.cycle_slots = self.counted_slots(now);
        block.flags = if self.knows_two_hop(now) {
            SCHEDULE_FLAG_MULTI_HOP
        } else {
            0
        };
        let rate = self.rate_fraction * 1e6 / cycle.us() as f64;
        block.rate_centihertz = (rate * 100.0).round().min(f64::from(u16::MAX)) as u16;
        block.reports.clear();
        // Peers whose slots overlap first (the conflict only this node may see), then
        // rotate through the peers heard, REPORTS_PER_BLOCK at a time.
        let conflicting = self.reported_conflicts(now);
        let in_conflict = |id: &NodeId| conflicting.iter().any(|(c, _)| c == id);
        let after: Vec<NodeId> = self
            .peers
            .range(self.report_cursor..)
            .chain(self.peers.range(..self.report_cursor))
            .filter(|(id, p)| p.last_counter.is_some() && !in_conflict(id))
            .map(|(&id, _)| id)
            .take(REPORTS_PER_BLOCK.saturating_sub(conflicting.len()))
            .collect();
        let first = conflicting
            .iter()
            .take(REPORTS_PER_BLOCK)
            .map(|&(id, c)| (id, Some(c)));
        for (id, conflict) in first.chain(after.iter().map(|&id| (id, None))) {
            let p = &self.peers[&id];
            let live = self.live(p, now);
            let mut flags = if p.missed_recently {
                REPORT_FLAG_MISSED
            } else {
                0
            };
            if conflict.is_some() {
                flags |= REPORT_FLAG_CONFLICT;
                if !live {
                    flags |= REPORT_FLAG_RELAYED;
                }
            }
            let (slot, cycle_slots) =
                conflict.unwrap_or(if live { p.claim() } else { (NO_SLOT, 0) });
            block.reports.push(ReceptionReport {
                node_id: id.0,
                heard: p.heard(),
                flags,
                slot,
                cycle_slots,
            });
        }
        if let Some(last) = after.last() {
            self.report_cursor = NodeId(last.0.wrapping_add(1));
        }
        true
    }

    fn on_datagram(
        &mut self,
        now: Instant,
        peer: NodeId,
        header: &Header,
        len: usize,
        schedule: Option<&ScheduleBlock>,
    ) {
        let max_parity = self.parity_max();
        let before = self.peers.get(&peer).map(|p| (self.live(p, now), p.parity));
        let entry = self
            .peers
            .entry(peer)
            .or_insert_with(|| PeerSchedule::new(now));
        entry.last_heard = now;
        if header.kind == Kind::EmbeddingFragment {
            let parity = header.total_fragments.saturating_sub(header.data_fragments);
            entry.parity = Some(parity.min(max_parity));
        }
        Self::track_reception(entry, header.counter);
        let unchanged = before == Some((true, entry.parity));
        let was_live = before.is_some_and(|(live, _)| live);
        if !was_live {
            // Back from a lapse, by whichever datagram: how long we have heard it hold its
            // slot counts afresh (its next block sets it again).
            entry.holding_since = None;
        }
        if let Some(block) = schedule {
            // Heard listening since it was last live; one back from a lapse starts afresh
            // (a claim made while we did not hear it is not one we heard).
            entry.seen_listening = (was_live && entry.seen_listening) || block.slot == NO_SLOT;
        }
        // Heard directly now: what others report of it no longer counts as two hops away.
        let was_two_hops = self.two_hop.remove(peer);
        if let Some(block) = schedule {
            self.use_schedule(now, peer, header, len, block);
            if let Phase::Listening { started, .. } = self.phase {
                let holds = self.peers.get(&peer).is_some_and(|p| p.slot != NO_SLOT);
                self.joined_running_team |= holds && now < started + self.listen_min;
            }
        } else if unchanged && !was_two_hops {
            // A live peer's datagram without a schedule block (five in six of a message's)
            // changes nothing the wake-up is computed from but that peer's lapse, which
            // it only moves later: the wake-up may come early, never late, and is then
            // recomputed. (What changes with time alone is a wake-up of its own:
            // `next_change`.) Recomputing it costs passes over the peers.
            return;
        }
        self.refresh_wakeup(now);
    }

    fn message_parity(&mut self, now: Instant, configured: u8) -> u8 {
        let m = if self.adaptive_parity {
            let evidence = self.parity_evidence(now);
            self.parity
                .update(now, evidence, self.raise_after(now, evidence))
        } else {
            configured
        };
        self.sent_parity = Some(m);
        m
    }

    fn network_time(&self, now: Instant) -> u64 {
        self.net(now)
    }

    fn poll_timeout(&self) -> Option<Instant> {
        self.wakeup
    }

    fn handle_timeout(&mut self, now: Instant) {
        self.finish_listening(now);
        self.move_beyond(now);
        if self
            .holding()
            .and_then(|h| h.repick)
            .is_some_and(|r| r.at <= now)
        {
            self.pick_slot(now);
        }
        self.adapt_rate(now);
        self.watch_drift(now);
        self.refresh_wakeup(now);
    }

    fn status(&self, now: Instant) -> SchedulerStatus {
        let cycle = self.cycle(now);
        SchedulerStatus {
            kind: SchedulerKind::Tdma,
            state: match self.phase {
                Phase::Listening { .. } => SchedulerState::Listening,
                Phase::Holding(_) => SchedulerState::Active,
            },
            slot: self.slot_in(cycle),
            cycle_slots: cycle.slots,
            slot_us: cycle.slot_us,
            rate_hz: self.rate_fraction * 1e6 / cycle.us() as f64,
            network_offset_us: self.offset_us,
            conflicts: self.conflicts,
            slot_picks: self.slot_picks,
            network_time_drifting: self.drifting_windows >= 2,
            two_hop_nodes: self.two_hop_claims(now).count().min(usize::from(u16::MAX)) as u16,
            multi_hop: self.multi_hop(now),
            parity: self.sent_parity.unwrap_or(self.parity.current()),
            slot_parity: self.slot_parity(now, self.multi_hop(now)),
        }
    }

    fn max_peer_silence(&self) -> Duration {
        // The reservation timeout: a live peer is never lost while its slot is reserved.
        Duration::from_micros(reservation_timeout_us(self.last_cycle_us))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A peer whose last two report gaps (newest first) are `gaps` milliseconds.
    fn reporter(gaps: [Option<u64>; 2]) -> PeerSchedule {
        let mut p = PeerSchedule::new(Instant::from_micros(0));
        p.report_gaps = gaps.map(|g| g.map(Duration::from_millis));
        p
    }

    #[test]
    fn a_rotation_is_the_longer_gap_unless_a_report_was_missed() {
        let rotation = |gaps| reporter(gaps).observed_rotation_us();
        assert_eq!(rotation([None, None]), None);
        assert_eq!(rotation([Some(300), None]), Some(300_000));
        // A rotation through 31 peers at 9 a message: every 3 or 4 messages.
        assert_eq!(rotation([Some(300), Some(400)]), Some(400_000));
        assert_eq!(rotation([Some(400), Some(300)]), Some(400_000));
        // Through 19 to 26: every 2 or 3, not a miss.
        assert_eq!(rotation([Some(200), Some(300)]), Some(300_000));
        // One report missed: its gap holds two rotations.
        assert_eq!(rotation([Some(800), Some(400)]), Some(400_000));
        assert_eq!(rotation([Some(300), Some(700)]), Some(300_000));
    }
}
