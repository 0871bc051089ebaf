//! How well each peer's datagrams reach this endpoint: the figures of `docs/protocol.md`,
//! "Link quality".
//!
//! - Loss: every datagram a sender writes, fragment or beacon, takes the next counter of its
//!   boot epoch, so the counters it has used up to the highest one accepted here are known.
//!   The loss window is the sender's last up to [`crate::REPLAY_WINDOW`] counters up to and
//!   including the highest accepted, none below the first accepted in its current epoch; the
//!   loss rate is the fraction of them never accepted (lost on the air, or refused by a
//!   receive check). The replay window's bitmap holds exactly which were accepted.
//! - Missed: over every epoch, the counters below a sender's highest accepted that were never
//!   accepted (a late datagram filling its gap takes one off again).
//! - Receive rate: embeddings delivered from the peer in the [`RATE_INTERVALS`] whole
//!   intervals of [`RATE_INTERVAL`] before the one `now` falls in (one second), per second.
//!
//! Invariants: fixed memory per peer, nothing allocated per datagram; no input panics.

use core::time::Duration;

use crate::time::duration_micros;
use crate::{Instant, PeerInfo};

/// The receive rate's counting interval: intervals start at whole multiples of it on the
/// endpoint's clock.
pub const RATE_INTERVAL: Duration = Duration::from_millis(100);
/// Whole intervals the receive rate counts over (together one second).
pub const RATE_INTERVALS: u64 = 10;

/// Slots kept: the counted intervals and the current one.
const SLOTS: usize = RATE_INTERVALS as usize + 1;

/// Events (embeddings delivered) per [`RATE_INTERVAL`], for the last [`RATE_INTERVALS`]
/// intervals and the current one.
#[derive(Clone, Debug, Default)]
pub(crate) struct RateCounter {
    counts: [u32; SLOTS],
    /// The interval (time / [`RATE_INTERVAL`]) of the latest event counted.
    newest: u64,
}

/// The interval `now` falls in.
fn interval(now: Instant) -> u64 {
    now.as_micros() / duration_micros(RATE_INTERVAL)
}

impl RateCounter {
    /// Counts one event at `now` (an earlier `now` than the latest counts in the latest
    /// interval: the caller's clock is monotonic).
    pub(crate) fn record(&mut self, now: Instant) {
        let q = interval(now);
        if q > self.newest {
            let from = (self.newest + 1).max(q.saturating_sub(RATE_INTERVALS));
            for i in from..=q {
                self.counts[slot(i)] = 0;
            }
            self.newest = q;
        }
        let c = &mut self.counts[slot(self.newest)];
        *c = c.saturating_add(1);
    }

    /// Events per second in the [`RATE_INTERVALS`] whole intervals before the one `now`
    /// falls in.
    pub(crate) fn per_second(&self, now: Instant) -> f64 {
        let q = interval(now);
        let counted: u64 = (q.saturating_sub(RATE_INTERVALS)..q)
            .filter(|&i| i <= self.newest && self.newest - i < SLOTS as u64)
            .map(|i| u64::from(self.counts[slot(i)]))
            .sum();
        counted as f64 / (RATE_INTERVALS as f64 * RATE_INTERVAL.as_secs_f64())
    }
}

fn slot(interval: u64) -> usize {
    (interval % SLOTS as u64) as usize
}

/// The loss rate of `missed` counters out of a window of `window` (0 for an empty window).
pub fn loss_rate(missed: u64, window: u64) -> f64 {
    if window == 0 {
        0.0
    } else {
        missed as f64 / window as f64
    }
}

/// The loss rate of the peers not lost, pooled: their windows' missed counters over their
/// windows' counters together (0 when no live peer has a window).
pub fn pooled_loss_rate(peers: &[PeerInfo]) -> f64 {
    let live = peers.iter().filter(|p| !p.lost);
    let (missed, window) = live.fold((0u64, 0u64), |(m, w), p| {
        (
            m.saturating_add(p.loss_missed),
            w.saturating_add(p.loss_window),
        )
    });
    loss_rate(missed, window)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(ms: u64) -> Instant {
        Instant::from_micros(ms * 1000)
    }

    #[test]
    fn the_rate_counts_the_whole_second_before_the_current_interval() {
        // Against a count of the events themselves, at times from a seeded generator.
        let mut rng = crate::rng::Rng::new(3);
        let mut r = RateCounter::default();
        let mut times = Vec::new();
        let mut t = 0;
        for _ in 0..2000 {
            // Bursts, gaps and silences longer than the window.
            t += match rng.below_u64(10) {
                0 => 1500 + rng.below_u64(3000),
                1..=3 => 0,
                _ => rng.below_u64(120),
            };
            r.record(ms(t));
            times.push(t);
            let now = t + rng.below_u64(300);
            let end = now / 100 * 100;
            let start = end.saturating_sub(1000);
            let want = times.iter().filter(|&&x| x >= start && x < end).count();
            assert_eq!(r.per_second(ms(now)), want as f64, "at {now} ms");
        }
        assert_eq!(r.per_second(ms(t + 1100)), 0.0, "silent for a second");
        // An instant before the newest counts in the newest interval.
        let newest = r.per_second(ms(t + 100));
        r.record(ms(10));
        assert_eq!(r.per_second(ms(t + 100)), newest + 1.0);
        r.record(Instant::MAX);
        assert_eq!(
            r.per_second(Instant::MAX),
            0.0,
            "no overflow at the end of time"
        );
    }

    #[test]
    fn an_empty_window_has_no_loss() {
        assert_eq!(loss_rate(0, 0), 0.0);
        assert_eq!(loss_rate(64, 256), 0.25);
    }
}
