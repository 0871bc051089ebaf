//! When datagrams may leave: the interface between the endpoint and its schedulers.
//!
//! The endpoint owns the message (what to send); a scheduler owns the timing (when), the
//! network time, and the scheduling fields each datagram carries. Schedulers see time only
//! as passed in and draw randomness only from the seed they are built with, so runs are
//! reproducible.

mod limeric;
mod naive;
mod tdma;

use core::fmt;
use core::str::FromStr;

use crate::airtime::Phy;
use crate::wire::{Header, ScheduleBlock};
use crate::{Instant, NodeId};

pub use tdma::TdmaConfig;

/// Which scheduler an endpoint runs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum SchedulerKind {
    /// Send every fragment of each published embedding at once and leave contention to the
    /// 802.11 MAC: what plain UDP broadcast or best-effort DDS does.
    Naive,
    /// Decentralised shared-slot TDMA with in-band time sync and adaptive backoff.
    #[default]
    Tdma,
    /// CSMA with LIMERIC linear rate control towards a target channel busy ratio.
    Limeric,
}

impl SchedulerKind {
    /// Every scheduler.
    pub const ALL: [SchedulerKind; 3] = [
        SchedulerKind::Naive,
        SchedulerKind::Tdma,
        SchedulerKind::Limeric,
    ];

    /// The scheduler's name in configuration files and reports.
    pub fn as_str(self) -> &'static str {
        match self {
            SchedulerKind::Naive => "naive",
            SchedulerKind::Tdma => "tdma",
            SchedulerKind::Limeric => "limeric",
        }
    }
}

impl fmt::Display for SchedulerKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for SchedulerKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        SchedulerKind::ALL
            .into_iter()
            .find(|k| k.as_str() == s)
            .ok_or_else(|| format!("unknown scheduler {s:?}; expected one of naive, tdma, limeric"))
    }
}

/// What a scheduler reports about itself, from [`crate::Endpoint::scheduler_status`].
#[derive(Clone, Debug, PartialEq)]
pub struct SchedulerStatus {
    /// Which scheduler.
    pub kind: SchedulerKind,
    /// `listening`, `active` (TDMA), `rate-controlled` (LIMERIC) or `unscheduled` (naive).
    pub state: &'static str,
    /// The slot this node transmits in, if any.
    pub slot: Option<u16>,
    /// Slots per cycle.
    pub cycle_slots: u16,
    /// Slot length in microseconds (0 when unscheduled).
    pub slot_us: u64,
    /// The rate at which this node may send embeddings, in hertz (0 when unlimited).
    pub rate_hz: f64,
    /// Network time minus local time, in microseconds.
    pub network_offset_us: i64,
    /// Slot conflicts detected.
    pub conflicts: u64,
    /// Times a new slot was picked (first pick, conflicts, cycle changes).
    pub slot_picks: u64,
}

/// What every scheduler is built from.
pub(crate) struct Setup {
    pub(crate) node_id: NodeId,
    pub(crate) phy: Phy,
    pub(crate) tdma: TdmaConfig,
    /// Bytes of each datagram of a nominal message, in send order.
    pub(crate) nominal_datagrams: Vec<usize>,
    pub(crate) seed: u64,
    pub(crate) now: Instant,
}

/// The timing policy behind an endpoint.
pub(crate) trait Scheduler: Send {
    /// The application published a new embedding at `now`.
    fn on_publish(&mut self, now: Instant);

    /// Whether a datagram of the message in hand may be written at `now`. The endpoint asks
    /// before every datagram, and only when it has one to send.
    fn transmit_permitted(&mut self, now: Instant) -> bool;

    /// Whether a beacon (a schedule block alone) should be written at `now`; asked between
    /// messages, with `has_message` when an embedding is waiting to be sent.
    fn beacon_due(&mut self, now: Instant, has_message: bool) -> bool;

    /// A datagram of `len` bytes was written at `now`; `end` when it ended its message (or
    /// was a beacon).
    fn on_transmit(&mut self, now: Instant, len: usize, end: bool);

    /// Fills the schedule block of the datagram about to be written at `now` (`first` for
    /// the first datagram of a message or a beacon); returns false to send none.
    fn fill_schedule(&mut self, now: Instant, first: bool, block: &mut ScheduleBlock) -> bool;

    /// An authenticated, fresh datagram of `len` bytes from `peer` arrived at `now`.
    fn on_datagram(
        &mut self,
        now: Instant,
        peer: NodeId,
        header: &Header,
        len: usize,
        schedule: Option<&ScheduleBlock>,
    );

    /// The network time at local time `now`, in microseconds.
    fn network_time(&self, now: Instant) -> u64;

    /// When the scheduler next needs [`Scheduler::handle_timeout`].
    fn poll_timeout(&self) -> Option<Instant>;

    /// Called at or after [`Scheduler::poll_timeout`].
    fn handle_timeout(&mut self, now: Instant);

    /// The scheduler's state for status reports.
    fn status(&self, now: Instant) -> SchedulerStatus;
}

/// Builds the scheduler for `kind`.
pub(crate) fn build(kind: SchedulerKind, setup: Setup) -> Box<dyn Scheduler> {
    match kind {
        SchedulerKind::Naive => Box::new(naive::Naive),
        SchedulerKind::Tdma => Box::new(tdma::Tdma::new(setup)),
        SchedulerKind::Limeric => Box::new(limeric::Limeric::new(setup)),
    }
}

/// Budget of the schedule block every scheduler of `kind` needs.
pub(crate) fn schedule_budget(kind: SchedulerKind) -> usize {
    match kind {
        SchedulerKind::Naive | SchedulerKind::Limeric => 0,
        SchedulerKind::Tdma => tdma::SCHEDULE_BUDGET,
    }
}
