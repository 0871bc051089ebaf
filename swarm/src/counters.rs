//! A daemon's counters over a run in which it may be killed and restarted: each new daemon
//! counts from 0, so the run's totals are sums over the daemon's lifetimes.
//!
//! Invariant: a lifetime's count is added once, when it ends (or when it is read at the end
//! of the run); a count that was lost with its daemon adds nothing, never a negative amount.

use std::collections::BTreeMap;

use covis_contract::api::Status;
use covis_protocol::EndpointStats;

/// A counter of a daemon's status that survives restarts: the sum over its lifetimes of
/// what it counted inside the measured window.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub(crate) struct WindowCounter {
    done: u64,
    base: u64,
}

impl WindowCounter {
    /// The window opens with the daemon's counter at `value` (0 for a daemon that is down:
    /// its successor starts from 0).
    pub(crate) fn open(&mut self, value: u64) {
        *self = WindowCounter {
            done: 0,
            base: value,
        };
    }

    /// The daemon dies with its counter at `value` (None: unknown, its count is lost); its
    /// successor starts at 0.
    pub(crate) fn lifetime_ends(&mut self, value: Option<u64>) {
        self.done += value.map_or(0, |v| v.saturating_sub(self.base));
        self.base = 0;
    }

    /// The count inside the window, the running daemon's counter being at `value`.
    pub(crate) fn total(&self, value: u64) -> u64 {
        self.done + value.saturating_sub(self.base)
    }
}

/// The counters of a daemon's status the report takes over the measured window, each
/// summed over the daemon's lifetimes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub(crate) struct WindowCounts {
    /// Embeddings received.
    pub(crate) received: WindowCounter,
    /// Embeddings sent.
    pub(crate) sent: WindowCounter,
    /// Datagrams accepted.
    pub(crate) accepted: WindowCounter,
    /// Datagrams missed (`docs/protocol.md`, "Link quality").
    pub(crate) missed: WindowCounter,
}

/// Which endpoint counter each of [`WindowCounts`]' counters follows.
type Counted<'a> = [(&'a mut WindowCounter, fn(&EndpointStats) -> u64); 4];

impl WindowCounts {
    fn each(&mut self) -> Counted<'_> {
        [
            (&mut self.received, |s| s.embeddings_received),
            (&mut self.sent, |s| s.embeddings_sent),
            (&mut self.accepted, |s| s.datagrams_accepted),
            (&mut self.missed, |s| s.datagrams_missed),
        ]
    }

    /// The window opens with the daemon's status `now` (None: it is down).
    pub(crate) fn open(&mut self, now: Option<&Status>) {
        for (c, count) in self.each() {
            c.open(now.map_or(0, |s| count(&s.stats.endpoint)));
        }
    }

    /// The daemon dies, its last status `last` (None: unknown).
    pub(crate) fn lifetime_ends(&mut self, last: Option<&Status>) {
        for (c, count) in self.each() {
            c.lifetime_ends(last.map(|s| count(&s.stats.endpoint)));
        }
    }
}

/// Adds a status's drop counts to `into`.
pub(crate) fn merge_drops(into: &mut BTreeMap<String, u64>, status: &Status) {
    for (reason, n) in status.stats.endpoint.drops.iter().filter(|&(_, n)| n > 0) {
        *into.entry(reason.as_str().to_owned()).or_default() += n;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixtures::{drops, status};
    use covis_protocol::DropReason;

    #[test]
    fn a_window_counter_sums_the_lifetimes_inside_the_window() {
        let mut c = WindowCounter::default();
        // Counted 100 before the window opened: none of it is the window's.
        c.open(100);
        assert_eq!(c.total(130), 30);
        // Killed at 150; its successor counts from 0.
        c.lifetime_ends(Some(150));
        assert_eq!(c.total(0), 50);
        assert_eq!(c.total(20), 70);
        // The successor is killed too, its last count unknown: its 20 so far are lost.
        c.lifetime_ends(None);
        assert_eq!(c.total(5), 55);
        // Reopening forgets everything before.
        c.open(5);
        assert_eq!(c.total(5), 0);
    }

    #[test]
    fn a_window_opened_while_the_daemon_is_down_counts_its_successor_whole() {
        let mut c = WindowCounter::default();
        c.open(0);
        assert_eq!(c.total(40), 40);
        // A counter below the base (a successor read against an old base) is not negative.
        c.open(90);
        assert_eq!(c.total(10), 0);
        c.lifetime_ends(Some(10));
        assert_eq!(c.total(7), 7);
    }

    #[test]
    fn every_window_count_follows_its_own_counter() {
        let mut w = WindowCounts::default();
        let mut s = status();
        let e = &mut s.stats.endpoint;
        (e.embeddings_received, e.embeddings_sent) = (10, 20);
        (e.datagrams_accepted, e.datagrams_missed) = (30, 40);
        w.open(Some(&s));
        let e = &mut s.stats.endpoint;
        (e.embeddings_received, e.embeddings_sent) = (11, 22);
        (e.datagrams_accepted, e.datagrams_missed) = (33, 44);
        w.lifetime_ends(Some(&s));
        let got = [w.received, w.sent, w.accepted, w.missed].map(|c| c.total(0));
        assert_eq!(got, [1, 2, 3, 4]);
        w.open(None);
        assert_eq!(
            w.missed.total(5),
            5,
            "opened while down: the successor counts whole"
        );
    }

    #[test]
    fn drops_of_every_lifetime_are_summed_by_reason() {
        let mut merged = BTreeMap::new();
        let mut first = status();
        first.stats.endpoint.drops = drops(&[(DropReason::Stale, 3), (DropReason::AuthFailed, 1)]);
        let mut second = status();
        second.stats.endpoint.drops = drops(&[(DropReason::Stale, 2), (DropReason::Oversized, 4)]);
        merge_drops(&mut merged, &first);
        merge_drops(&mut merged, &second);
        let want: BTreeMap<String, u64> = [
            ("auth_failed".into(), 1),
            ("oversized".into(), 4),
            ("stale".into(), 5),
        ]
        .into();
        assert_eq!(merged, want);
    }
}
