//! CSMA with LIMERIC linear rate control (Kenney, Bansal, Rohrs, IEEE TVT 2011), the
//! strongest published decentralised baseline, with parameters derived for this traffic in
//! `docs/scheduling.md`.
//!
//! Every [`UPDATE_US`] each node measures the channel busy ratio (CBR) it can see and moves its
//! own airtime share towards a target: `share <- (1 - ALPHA) share + BETA (TARGET - CBR)`,
//! clamped to [0, the share of sending every camera frame]. It then sends its newest
//! embedding at most every `airtime of one message / share`, and contention is left to the
//! MAC. Invariant: the send rate never exceeds the camera rate, and a stale embedding is
//! never sent (the endpoint keeps only the newest).

use core::time::Duration;
use std::collections::BTreeMap;

use super::{Register, Scheduler, SchedulerKind, SchedulerState, SchedulerStatus, Setup};
use crate::airtime::Phy;
use crate::rng::Rng;
use crate::wire::{Header, ScheduleBlock};
use crate::{Instant, NodeId};

/// Control interval (LIMERIC's 200 ms).
pub(crate) const UPDATE_US: u64 = 200_000;
/// Weight of the node's own share (LIMERIC alpha): small, so that the equilibrium load stays
/// near the target for teams of 8 and more.
const ALPHA: f64 = 0.01;
/// Gain on the distance to the target (LIMERIC beta): 1/64, so that alpha + K beta < 2 (the
/// stability bound) for every team up to 64 robots, and the loop settles within about
/// 4 s at K = 8.
const BETA: f64 = 1.0 / 64.0;
/// Target channel busy ratio, counting decoded frames and the frames peers' counters show
/// were sent but not decoded.
const TARGET_CBR: f64 = 0.6;
/// The share never falls below this fraction of the camera-rate share (one embedding every
/// few seconds), so that a node stays visible and recovers when the channel frees.
const MIN_SHARE_FRACTION: f64 = 0.02;
/// Longest counter gap counted as missed airtime (a longer one is a restart or a long
/// absence, not the channel).
const MAX_GAP: u64 = 64;

pub(crate) struct Limeric {
    phy: Phy,
    /// Airtime of one message with DIFS and mean backoff, microseconds.
    message_us: f64,
    max_share: f64,
    share: f64,
    /// Airtime seen (received and sent) in the current interval, microseconds.
    busy_us: f64,
    interval_start: Instant,
    next_update: Instant,
    /// When the last message went out (None before the first).
    last_send: Option<Instant>,
    /// This gap's random factor in [0.5, 1.5): without it nodes at equal rates keep their
    /// phases, and two that collide once collide every time.
    jitter: f64,
    rng: Rng,
    /// Set while a published embedding waits for `next_send`.
    waiting: bool,
    /// Per peer: its last datagram counter and length, to count what we missed.
    last_heard: BTreeMap<NodeId, (u64, usize)>,
    cbr: f64,
}

impl Register for Limeric {
    const SCHEDULE_BUDGET: usize = 0;

    fn new(setup: Setup) -> Limeric {
        let phy = setup.phy;
        let message_us: f64 = setup
            .message_datagrams(setup.max_parity)
            .map(|len| phy.mean_access_us() + phy.udp_airtime_us(len) as f64)
            .sum::<f64>()
            .max(1.0);
        let camera_hz = f64::from(setup.camera_rate_hz.max(1));
        let max_share = (camera_hz * message_us / 1e6).min(1.0);
        Limeric {
            phy,
            message_us,
            max_share,
            // Start at the fair share of a small team rather than flooding at once.
            share: max_share / 2.0,
            busy_us: 0.0,
            interval_start: setup.now,
            next_update: setup.now + Duration::from_micros(UPDATE_US),
            last_send: None,
            jitter: 1.0,
            rng: Rng::new(setup.seed ^ u64::from(setup.node_id.0).rotate_left(17)),
            waiting: false,
            last_heard: BTreeMap::new(),
            cbr: 0.0,
        }
    }
}

impl Limeric {
    fn airtime_us(&self, len: usize) -> f64 {
        (self.phy.difs_us() + self.phy.udp_airtime_us(len)) as f64
    }

    fn rate_hz(&self) -> f64 {
        self.share * 1e6 / self.message_us
    }

    /// The earliest start of the next message at the current share.
    fn next_send(&self) -> Instant {
        self.last_send.map_or(Instant::ZERO, |last| {
            last + Duration::from_micros((self.jitter * self.message_us / self.share) as u64)
        })
    }
}

impl Scheduler for Limeric {
    fn on_publish(&mut self, _now: Instant) {
        self.waiting = true;
    }

    fn transmit_permitted(&mut self, now: Instant) -> bool {
        now >= self.next_send()
    }

    fn beacon_due(&mut self, _now: Instant, _has_message: bool) -> bool {
        false
    }

    fn on_transmit(&mut self, now: Instant, len: usize, end: bool) {
        self.busy_us += self.airtime_us(len);
        if end {
            self.waiting = false;
            self.last_send = Some(now);
            self.jitter = 0.5 + self.rng.f64();
        }
    }

    fn fill_schedule(&mut self, _: Instant, _: bool, _: &mut ScheduleBlock) -> bool {
        false
    }

    fn on_datagram(
        &mut self,
        _now: Instant,
        peer: NodeId,
        header: &Header,
        len: usize,
        _schedule: Option<&ScheduleBlock>,
    ) {
        // The datagrams a peer sent that we did not decode (its counter skipped them) were
        // on the air too, most of them in collisions: count them busy, or the controller
        // would read a collapsing channel as an idle one (the STDMA pitfall).
        let missed = match self.last_heard.insert(peer, (header.counter, len)) {
            Some((last, _)) if header.counter > last => (header.counter - last - 1).min(MAX_GAP),
            _ => 0,
        };
        self.busy_us += (missed + 1) as f64 * self.airtime_us(len);
    }

    fn network_time(&self, now: Instant) -> u64 {
        now.as_micros()
    }

    fn poll_timeout(&self) -> Option<Instant> {
        Some(if self.waiting {
            self.next_update.min(self.next_send())
        } else {
            self.next_update
        })
    }

    fn handle_timeout(&mut self, now: Instant) {
        if now < self.next_update {
            return;
        }
        let elapsed = now
            .saturating_duration_since(self.interval_start)
            .as_micros() as f64;
        self.cbr = (self.busy_us / elapsed.max(1.0)).min(1.0);
        self.share = ((1.0 - ALPHA) * self.share + BETA * (TARGET_CBR - self.cbr))
            .clamp(self.max_share * MIN_SHARE_FRACTION, self.max_share);
        self.busy_us = 0.0;
        self.interval_start = now;
        self.next_update = now + Duration::from_micros(UPDATE_US);
    }

    fn status(&self, _now: Instant) -> SchedulerStatus {
        SchedulerStatus {
            rate_hz: self.rate_hz(),
            ..SchedulerStatus::unslotted(SchedulerKind::Limeric, SchedulerState::RateControlled)
        }
    }
}
