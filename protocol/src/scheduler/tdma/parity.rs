//! Adaptive parity: how many Reed-Solomon parity fragments (m) a sender adds to each message,
//! chosen from the reception reports its live peers send about it (`docs/scheduling.md`,
//! "Adaptive parity").
//!
//! The rule: take the worst fresh report of a live peer; at or above [`NEARLY_PERFECT`]
//! without MISSED it needs none; else, as a datagram loss probability p = 1 - heard / 255,
//! the required m is the smallest m <= the configured maximum for which
//! a message of k data fragments and m parity fragments, each lost independently with
//! probability p, is lost (more than m of its k + m fragments lost) with probability at most
//! [`MESSAGE_LOSS_TARGET`]; one more when that worst report, or any fresh one, carries the
//! MISSED flag (the peer missed datagrams in our last slot: losses come in bursts, and a
//! burst takes consecutive fragments of one message). A receiver that hears every datagram
//! (heard = 255) needs none.
//!
//! Hysteresis: the parity in use rises once a higher count has been required without a break
//! for the caller's raise interval (the Tdma scheduler's: [`RAISE_AFTER_CYCLES`] cycles and
//! two report rotations, [`LONE_RISE_FACTOR`] times that for a sender that hears its own
//! slot holders nearly perfectly), to the least count required in that interval, and falls by
//! one only after the required count has stayed below it for [`LOWER_AFTER`]; each further
//! step down needs another such quiet interval. A loss that ends (a collision while a
//! schedule settles) leaves the reporters' windows before the raise interval ends, and costs
//! no change of the slot length. While the schedule settles ([`Evidence::Settling`]) a raise
//! interval under way is suspended, not restarted (for at most one raise interval): on a
//! lossy channel the first sender to rise changes every sender's slot length, and a restart
//! would make the others wait a whole interval again; and the fraction of it done is kept
//! when its length changes ([`Rise`]), so that the longer cycle does not make them wait
//! longer. The price: what the reporters' windows remember of the settling can complete an
//! interval under way, one that a requirement from before the settling had begun.
//!
//! Invariants: the parity in use never exceeds the configured maximum, whatever any report
//! says; without a fresh report from a live peer it does not fall (no evidence). It starts
//! at none: on a clean channel the slot length then never changes, and a lossy one raises
//! it one raise interval after the first reports are taken.

use core::time::Duration;

use crate::Instant;

/// The largest message loss probability the chosen parity allows (1 %: the target of
/// 98 % complete embeddings with room for what the estimate misses).
pub(crate) const MESSAGE_LOSS_TARGET: f64 = 0.01;

/// A worst heard fraction at or above this (of 255; under 1.6 % of the datagrams missed in
/// the reporter's window of about 20) is hearing nearly perfectly: no parity. One datagram
/// lost now and then (a collision while a schedule settles) decays below it within about
/// 25 datagrams; steady loss of 2 % or more does not.
pub(crate) const NEARLY_PERFECT: u8 = 251;

/// How long the required parity must stay below the parity in use before one step down.
pub(crate) const LOWER_AFTER: Duration = Duration::from_secs(2);

/// Cycles a higher parity must be required without a break before it is taken, besides two
/// report rotations (the Tdma scheduler adds them: a reporter names us once per rotation,
/// and its latest report stands until the next, or the one after if we miss it). A
/// collision loses a whole message, and a reporter's window (weight 0.95 per datagram)
/// forgets a message of seven datagrams lost to above [`NEARLY_PERFECT`] only after about
/// 60 datagrams: twelve messages of five, and one for the message under way. A loss that
/// goes on outlasts it.
pub(crate) const RAISE_AFTER_CYCLES: u64 = 13;

/// How many raise intervals a lone rise waits: one required of a node that hears its own
/// slot holders nearly perfectly, in one collision domain (across hops every slot is sized for the
/// maximum already, and a rise costs no other node anything). The loss is then its
/// datagrams' alone (its slot hit now and then by a neighbour's overrun, a weak
/// transmitter, one receiver behind an obstacle), and every holder's slot grows with its
/// parity; a run of chance hits lasting one raise interval raised a node of 64 twice in
/// 10 s at 54 Mbit/s (each rise costing every slot a datagram for 3 s), one lasting four is
/// not seen. A lossy channel is heard as lossy by the node too, which then rises after one.
pub(crate) const LONE_RISE_FACTOR: u64 = 4;

/// The probability that a message of `k` data and `m` parity fragments, each lost
/// independently with probability `p`, cannot be decoded: more than `m` of its `k + m`
/// fragments lost.
pub(crate) fn message_loss(k: u8, m: u8, p: f64) -> f64 {
    let n = u32::from(k) + u32::from(m);
    let p = p.clamp(0.0, 1.0);
    // P(at most m lost), summing the binomial terms; the rest is the loss.
    let mut term = (1.0 - p).powi(n as i32); // j = 0
    let mut decodable = term;
    for j in 1..=u32::from(m) {
        term = if p >= 1.0 {
            0.0
        } else {
            term * f64::from(n - j + 1) / f64::from(j) * p / (1.0 - p)
        };
        decodable += term;
    }
    (1.0 - decodable).max(0.0)
}

/// The parity a message of `k` data fragments needs for the worst reported `heard` fraction
/// (0..=255), one more if a report carried MISSED, at most `max`.
pub(crate) fn required_parity(k: u8, worst_heard: u8, missed: bool, max: u8) -> u8 {
    if worst_heard >= NEARLY_PERFECT && !missed {
        return 0;
    }
    let p = 1.0 - f64::from(worst_heard) / 255.0;
    let binomial = (0..=max)
        .find(|&m| message_loss(k, m, p) <= MESSAGE_LOSS_TARGET)
        .unwrap_or(max);
    binomial.saturating_add(u8::from(missed)).min(max)
}

/// What the reception reports about this sender say at one evaluation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Evidence {
    /// The schedule is settling (the quiet window after a pick, a conflict or a change of
    /// the slot length): reports are not taken. A raise interval under way is suspended
    /// (the time neither counts nor breaks it) for at most one raise interval, after which
    /// it ends; the wait before a fall restarts.
    Settling,
    /// No fresh report of a live peer: no evidence. The parity holds, both intervals restart.
    NoReport,
    /// The parity the fresh reports require.
    Required(u8),
}

/// The parity in use and its hysteresis.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct ParityControl {
    /// The configured maximum.
    max: u8,
    /// The parity in use.
    current: u8,
    /// Since when the required parity has been below the parity in use.
    below_since: Option<Instant>,
    /// The raise interval under way: a higher count has been required since it began.
    rise: Option<Rise>,
}

/// A raise interval under way, counted in the caller's cycles: its time so far is rescaled
/// when the interval's length changes (the cycle grew or shrank), so a change of the slot
/// length neither shortens nor lengthens what is left of it in cycles.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Rise {
    /// The latest evaluation.
    at: Instant,
    /// How much of `interval` the requirement has lasted (time while settling not counted).
    elapsed: Duration,
    /// The raise interval at the latest evaluation.
    interval: Duration,
    /// The least count required since it began.
    least: u8,
    /// Since when the schedule has been settling, while it is.
    settling_since: Option<Instant>,
}

impl Rise {
    /// Counts the time since the latest evaluation, in an interval now `interval` long: the
    /// fraction of the interval done is kept when its length changes.
    fn count(&mut self, now: Instant, interval: Duration, required: u8) {
        let scaled = self
            .elapsed
            .as_micros()
            .saturating_mul(interval.as_micros())
            / self.interval.as_micros().max(1);
        self.elapsed = Duration::from_micros(u64::try_from(scaled).unwrap_or(u64::MAX))
            .saturating_add(now.saturating_duration_since(self.at));
        self.interval = interval;
        self.at = self.at.max(now);
        self.least = self.least.min(required);
        self.settling_since = None;
    }

    /// Takes an evaluation while the schedule settles: the time since the latest evaluation
    /// is not counted. Whether the interval is still suspended (it ends once the settling
    /// has lasted `interval`: what was required before it is then too old to build on).
    fn suspend(&mut self, now: Instant, interval: Duration) -> bool {
        self.at = self.at.max(now);
        let since = *self.settling_since.get_or_insert(now);
        now.saturating_duration_since(since) < interval
    }
}

impl ParityControl {
    /// Starts at `initial` (at most `max`).
    pub(crate) fn new(max: u8, initial: u8) -> ParityControl {
        ParityControl {
            max,
            current: initial.min(max),
            below_since: None,
            rise: None,
        }
    }

    /// The parity in use.
    pub(crate) fn current(&self) -> u8 {
        self.current
    }

    /// Takes the `evidence` at `now` and returns the parity in use. Once a higher count than
    /// the parity in use has been required without a break for `raise_after`, the parity
    /// rises to the least count required in that time; a requirement equal to the parity in
    /// use, or below it, or no report, restarts the interval. The time counted: at each
    /// evaluation that requires a higher count, the time since the previous evaluation
    /// (whatever it was), the fraction done kept when `raise_after` changes; while the
    /// schedule settles, none ([`Evidence::Settling`]).
    pub(crate) fn update(&mut self, now: Instant, evidence: Evidence, raise_after: Duration) -> u8 {
        let required = match evidence {
            Evidence::Settling => {
                self.below_since = None;
                if self
                    .rise
                    .as_mut()
                    .is_some_and(|r| !r.suspend(now, raise_after))
                {
                    self.rise = None;
                }
                return self.current;
            }
            Evidence::NoReport => {
                self.below_since = None;
                self.rise = None;
                return self.current;
            }
            Evidence::Required(r) => r.min(self.max),
        };
        if required == self.current {
            self.below_since = None;
            self.rise = None;
        } else if required > self.current {
            self.below_since = None;
            let rise = self.rise.get_or_insert(Rise {
                at: now,
                elapsed: Duration::ZERO,
                interval: raise_after,
                least: required,
                settling_since: None,
            });
            rise.count(now, raise_after, required);
            if rise.elapsed >= raise_after {
                self.current = rise.least;
                self.rise = None;
            }
        } else {
            self.rise = None;
            match self.below_since {
                None => self.below_since = Some(now),
                Some(since) if now.saturating_duration_since(since) >= LOWER_AFTER => {
                    self.current -= 1;
                    self.below_since = (required < self.current).then_some(now);
                }
                Some(_) => {}
            }
        }
        self.current
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The raise interval the tests of the hysteresis use.
    const RAISE: Duration = Duration::from_millis(500);

    fn at(ms: u64) -> Instant {
        Instant::from_micros(ms * 1000)
    }

    #[test]
    fn message_loss_is_the_binomial_tail() {
        assert_eq!(message_loss(5, 0, 0.0), 0.0);
        assert!((message_loss(5, 0, 0.05) - (1.0 - 0.95f64.powi(5))).abs() < 1e-12);
        // m = 1: 1 - P(0 of 6) - P(1 of 6).
        let want = 1.0 - 0.95f64.powi(6) - 6.0 * 0.05 * 0.95f64.powi(5);
        assert!((message_loss(5, 1, 0.05) - want).abs() < 1e-12);
        assert!(message_loss(5, 3, 1.0) > 0.999);
    }

    #[test]
    fn the_required_parity_follows_the_worst_receiver_within_the_maximum() {
        // A receiver hearing everything needs none; one lost datagram in the window some.
        assert_eq!(required_parity(5, 255, false, 4), 0);
        assert_eq!(required_parity(5, 251, false, 4), 0);
        assert_eq!(required_parity(5, 250, false, 4), 1);
        assert_eq!(required_parity(5, 254, true, 4), 2);
        // 5 % loss: m = 1 leaves 3.3 % of messages lost, m = 2 0.4 %.
        assert_eq!(required_parity(5, 242, false, 4), 2);
        assert_eq!(required_parity(5, 242, true, 4), 3);
        // Whatever is reported, never more than the maximum.
        assert_eq!(required_parity(5, 0, true, 2), 2);
        assert_eq!(required_parity(5, 0, true, 0), 0);
    }

    #[test]
    fn parity_rises_after_the_raise_interval_and_falls_one_step_per_quiet_interval() {
        let mut c = ParityControl::new(3, 3);
        assert_eq!(c.current(), 3);
        // No evidence: no change.
        assert_eq!(c.update(at(0), Evidence::NoReport, RAISE), 3);
        assert_eq!(c.update(at(10), Evidence::Required(0), RAISE), 3);
        assert_eq!(c.update(at(2009), Evidence::Required(0), RAISE), 3);
        assert_eq!(c.update(at(2010), Evidence::Required(0), RAISE), 2);
        assert_eq!(c.update(at(4009), Evidence::Required(0), RAISE), 2);
        assert_eq!(c.update(at(4010), Evidence::Required(0), RAISE), 1);
        // A loss required for the whole raise interval raises it to the least count required
        // in it, within the maximum.
        assert_eq!(c.update(at(4020), Evidence::Required(9), RAISE), 1);
        assert_eq!(c.update(at(4519), Evidence::Required(9), RAISE), 1);
        assert_eq!(c.update(at(4520), Evidence::Required(9), RAISE), 3);
        // A single good report starts the interval; a bad one in it restarts it.
        assert_eq!(c.update(at(5000), Evidence::Required(1), RAISE), 3);
        assert_eq!(c.update(at(6000), Evidence::Required(3), RAISE), 3);
        assert_eq!(c.update(at(7000), Evidence::Required(1), RAISE), 3);
        assert_eq!(c.update(at(8999), Evidence::Required(1), RAISE), 3);
        assert_eq!(c.update(at(9000), Evidence::Required(1), RAISE), 2);
        assert_eq!(c.update(at(11_000), Evidence::Required(1), RAISE), 1);
        assert_eq!(c.update(at(20_000), Evidence::Required(1), RAISE), 1);
    }

    #[test]
    fn a_loss_that_ends_within_the_raise_interval_changes_nothing() {
        let mut c = ParityControl::new(2, 0);
        // Required for 499 ms, then not: the parity (and the slot length) stays.
        assert_eq!(c.update(at(0), Evidence::Required(2), RAISE), 0);
        assert_eq!(c.update(at(499), Evidence::Required(1), RAISE), 0);
        assert_eq!(c.update(at(600), Evidence::Required(0), RAISE), 0);
        assert_eq!(c.update(at(1200), Evidence::Required(1), RAISE), 0);
        // A gap without evidence restarts the interval too.
        assert_eq!(c.update(at(1500), Evidence::NoReport, RAISE), 0);
        assert_eq!(c.update(at(1900), Evidence::Required(1), RAISE), 0);
        assert_eq!(c.update(at(2399), Evidence::Required(1), RAISE), 0);
        assert_eq!(c.update(at(2400), Evidence::Required(1), RAISE), 1);
        // One report asking for more at the interval's end takes only what was required
        // throughout; a requirement equal to the parity in use restarts the interval.
        assert_eq!(c.update(at(3000), Evidence::Required(2), RAISE), 1);
        assert_eq!(c.update(at(3300), Evidence::Required(1), RAISE), 1);
        assert_eq!(c.update(at(3400), Evidence::Required(2), RAISE), 1);
        assert_eq!(c.update(at(3899), Evidence::Required(2), RAISE), 1);
        assert_eq!(c.update(at(3900), Evidence::Required(2), RAISE), 2);
        let mut c = ParityControl::new(2, 0);
        assert_eq!(c.update(at(0), Evidence::Required(1), RAISE), 0);
        assert_eq!(c.update(at(499), Evidence::Required(1), RAISE), 0);
        assert_eq!(c.update(at(500), Evidence::Required(2), RAISE), 1);
    }

    #[test]
    fn the_schedule_settling_suspends_the_raise_interval() {
        let mut c = ParityControl::new(2, 0);
        // 300 ms required, 400 ms settling (another holder's parity moved the slot length),
        // then required again: 200 ms more complete the interval.
        assert_eq!(c.update(at(0), Evidence::Required(2), RAISE), 0);
        assert_eq!(c.update(at(300), Evidence::Required(2), RAISE), 0);
        assert_eq!(c.update(at(310), Evidence::Settling, RAISE), 0);
        assert_eq!(c.update(at(700), Evidence::Settling, RAISE), 0);
        assert_eq!(c.update(at(899), Evidence::Required(2), RAISE), 0);
        assert_eq!(c.update(at(900), Evidence::Required(2), RAISE), 2);
        // What is left of an interval is counted in cycles: it lasted 400 ms of 500, and the
        // cycle then doubled, so 200 ms of the new 1000 ms are left.
        let mut c = ParityControl::new(2, 0);
        let longer = 2 * RAISE;
        assert_eq!(c.update(at(0), Evidence::Required(1), RAISE), 0);
        assert_eq!(c.update(at(400), Evidence::Required(1), RAISE), 0);
        assert_eq!(c.update(at(410), Evidence::Settling, longer), 0);
        assert_eq!(c.update(at(1000), Evidence::Settling, longer), 0);
        assert_eq!(c.update(at(1199), Evidence::Required(1), longer), 0);
        assert_eq!(c.update(at(1200), Evidence::Required(1), longer), 1);
        // Settling never raises by itself, and no report after it restarts the interval.
        let mut c = ParityControl::new(2, 0);
        assert_eq!(c.update(at(0), Evidence::Settling, RAISE), 0);
        assert_eq!(c.update(at(10), Evidence::Required(1), RAISE), 0);
        assert_eq!(c.update(at(400), Evidence::Settling, RAISE), 0);
        assert_eq!(c.update(at(2000), Evidence::NoReport, RAISE), 0);
        assert_eq!(c.update(at(2100), Evidence::Required(1), RAISE), 0);
        assert_eq!(c.update(at(2599), Evidence::Required(1), RAISE), 0);
        assert_eq!(c.update(at(2600), Evidence::Required(1), RAISE), 1);
        // A requirement that ended before the settling is not resumed after it.
        assert_eq!(c.update(at(3000), Evidence::Required(2), RAISE), 1);
        assert_eq!(c.update(at(3400), Evidence::Required(1), RAISE), 1);
        assert_eq!(c.update(at(3450), Evidence::Settling, RAISE), 1);
        assert_eq!(c.update(at(4000), Evidence::Required(2), RAISE), 1);
        assert_eq!(c.update(at(4499), Evidence::Required(2), RAISE), 1);
        assert_eq!(c.update(at(4500), Evidence::Required(2), RAISE), 2);
        // A settling that lasts a whole raise interval ends the interval under way.
        let mut c = ParityControl::new(2, 0);
        assert_eq!(c.update(at(0), Evidence::Required(1), RAISE), 0);
        assert_eq!(c.update(at(400), Evidence::Required(1), RAISE), 0);
        assert_eq!(c.update(at(410), Evidence::Settling, RAISE), 0);
        assert_eq!(c.update(at(910), Evidence::Settling, RAISE), 0);
        assert_eq!(c.update(at(1000), Evidence::Required(1), RAISE), 0);
        assert_eq!(c.update(at(1499), Evidence::Required(1), RAISE), 0);
        assert_eq!(c.update(at(1500), Evidence::Required(1), RAISE), 1);
        // Settling restarts the wait before a fall.
        assert_eq!(c.update(at(1600), Evidence::Required(0), RAISE), 1);
        assert_eq!(c.update(at(3000), Evidence::Settling, RAISE), 1);
        assert_eq!(c.update(at(3100), Evidence::Required(0), RAISE), 1);
        assert_eq!(c.update(at(5099), Evidence::Required(0), RAISE), 1);
        assert_eq!(c.update(at(5100), Evidence::Required(0), RAISE), 0);
    }
}
