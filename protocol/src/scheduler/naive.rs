//! The plain-broadcast baseline: no timing of its own, no schedule block, no network time
//! beyond the local clock.

use super::{Register, Scheduler, SchedulerKind, SchedulerState, SchedulerStatus, Setup};
use crate::wire::{Header, ScheduleBlock};
use crate::{Instant, NodeId};

/// Sends every datagram as soon as it exists.
pub(crate) struct Naive;

impl Register for Naive {
    const SCHEDULE_BUDGET: usize = 0;
    fn new(_setup: Setup) -> Naive {
        Naive
    }
}

impl Scheduler for Naive {
    fn on_publish(&mut self, _now: Instant) {}
    fn transmit_permitted(&mut self, _now: Instant) -> bool {
        true
    }
    fn beacon_due(&mut self, _now: Instant, _has_message: bool) -> bool {
        false
    }
    fn on_transmit(&mut self, _now: Instant, _len: usize, _end: bool) {}
    fn fill_schedule(&mut self, _: Instant, _: bool, _: &mut ScheduleBlock) -> bool {
        false
    }
    fn on_datagram(
        &mut self,
        _: Instant,
        _: NodeId,
        _: &Header,
        _: usize,
        _: Option<&ScheduleBlock>,
    ) {
    }
    fn network_time(&self, now: Instant) -> u64 {
        now.as_micros()
    }
    fn poll_timeout(&self) -> Option<Instant> {
        None
    }
    fn handle_timeout(&mut self, _now: Instant) {}
    fn status(&self, _now: Instant) -> SchedulerStatus {
        SchedulerStatus::unslotted(SchedulerKind::Naive, SchedulerState::Unscheduled)
    }
}
