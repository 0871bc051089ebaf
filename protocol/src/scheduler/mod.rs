//! When datagrams may leave: the interface between the endpoint and its schedulers.
//!
//! The endpoint owns the message (what to send); a scheduler owns the timing (when) and
//! the scheduling fields each datagram carries. Schedulers see time only as passed in and
//! draw randomness only from the seed they are built with, so runs are reproducible.

use crate::wire::{Header, ScheduleBlock};
use crate::{Instant, NodeId};

/// Which scheduler an endpoint runs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum SchedulerKind {
    /// Send every fragment of each published embedding at once and leave contention to the
    /// 802.11 MAC: what plain UDP broadcast or best-effort DDS does.
    #[default]
    Naive,
}

impl SchedulerKind {
    /// The scheduler's name in configuration files and reports.
    pub fn as_str(self) -> &'static str {
        match self {
            SchedulerKind::Naive => "naive",
        }
    }
}

/// The timing policy behind an endpoint.
pub(crate) trait Scheduler: Send {
    /// The application published a new embedding at `now`.
    fn on_publish(&mut self, now: Instant);

    /// Whether a datagram of the message in hand may be written at `now`. The endpoint asks
    /// before every datagram, and only when it has one to send.
    fn transmit_permitted(&mut self, now: Instant) -> bool;

    /// Bytes to reserve in every datagram for the schedule block (0 for none).
    fn schedule_budget(&self) -> usize;

    /// Fills the schedule block of the datagram about to be written at `now`; returns false
    /// to send none.
    fn fill_schedule(&mut self, now: Instant, block: &mut ScheduleBlock) -> bool;

    /// An authenticated, fresh datagram from `peer` arrived at `now`.
    fn on_datagram(
        &mut self,
        now: Instant,
        peer: NodeId,
        header: &Header,
        schedule: Option<&ScheduleBlock>,
    );

    /// When the scheduler next needs [`Scheduler::handle_timeout`].
    fn poll_timeout(&self) -> Option<Instant>;

    /// Called at or after [`Scheduler::poll_timeout`].
    fn handle_timeout(&mut self, now: Instant);
}

/// Builds the scheduler for `kind`, starting at `now`. `seed` feeds any randomness it draws.
pub(crate) fn build(kind: SchedulerKind, _seed: u64, _now: Instant) -> Box<dyn Scheduler> {
    match kind {
        SchedulerKind::Naive => Box::new(Naive),
    }
}

/// The plain-broadcast baseline: no timing of its own, no schedule block.
struct Naive;

impl Scheduler for Naive {
    fn on_publish(&mut self, _now: Instant) {}
    fn transmit_permitted(&mut self, _now: Instant) -> bool {
        true
    }
    fn schedule_budget(&self) -> usize {
        0
    }
    fn fill_schedule(&mut self, _now: Instant, _block: &mut ScheduleBlock) -> bool {
        false
    }
    fn on_datagram(&mut self, _: Instant, _: NodeId, _: &Header, _: Option<&ScheduleBlock>) {}
    fn poll_timeout(&self) -> Option<Instant> {
        None
    }
    fn handle_timeout(&mut self, _now: Instant) {}
}
