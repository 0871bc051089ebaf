//! The per-peer link figures (`docs/protocol.md`, "Link quality") against a seeded loss
//! pattern: the loss window, its missed counters, the missed total and the receive rate
//! equal what a reference computes from the datagrams that were let through.

mod common;

use std::collections::BTreeSet;

use common::*;
use covis_protocol::rng::Rng;
use covis_protocol::wire::Header;
use covis_protocol::{EndpointConfig, Event, Instant, PeerInfo, REPLAY_WINDOW};
use proptest::prelude::*;

/// What the figures must be, from the counters accepted in the sender's current epoch.
fn reference(accepted: &BTreeSet<u64>) -> (u64, u64, u64) {
    let (Some(&first), Some(&highest)) = (accepted.first(), accepted.last()) else {
        return (0, 0, 0);
    };
    let low = first.max((highest + 1).saturating_sub(REPLAY_WINDOW));
    let window = highest - low + 1;
    let seen = accepted.range(low..=highest).count() as u64;
    let missed_total = highest - first + 1 - accepted.len() as u64;
    (window, window - seen, missed_total)
}

fn counter(datagram: &[u8]) -> u64 {
    Header::parse(datagram).expect("a valid header").counter
}

fn the_peer(rx: &covis_protocol::Endpoint, now: Instant) -> PeerInfo {
    let peers = rx.peers(now);
    assert_eq!(peers.len(), 1);
    peers[0].clone()
}

/// Sends `messages` embeddings at 15 Hz from node 1 to node 2, each datagram lost with
/// probability `loss` (seeded), those of a message let through in a shuffled order; checks
/// the figures after every message. Returns the final peer and the counters accepted.
fn run(seed: u64, loss: f64, parity: u8, messages: u64) -> (PeerInfo, BTreeSet<u64>) {
    let config = EndpointConfig {
        parity_fragments: parity,
        ..naive()
    };
    let mut tx = endpoint_with(1, 1, key(7), config.clone());
    let mut rx = endpoint_with(2, 2, key(7), config);
    let mut rng = Rng::new(seed);
    let mut accepted = BTreeSet::new();
    let mut deliveries: Vec<u64> = Vec::new();
    for i in 0..messages {
        let now = at(i * 66);
        let mut through: Vec<Vec<u8>> = datagrams_of(&mut tx, now, covis_embedding(i))
            .into_iter()
            .filter(|_| !rng.chance(loss))
            .collect();
        for k in (1..through.len()).rev() {
            through.swap(k, rng.below_u64(k as u64 + 1) as usize);
        }
        for d in &through {
            accepted.insert(counter(d));
        }
        deliver(&mut rx, now, &through);
        for e in events(&mut rx) {
            if let Event::EmbeddingReceived(r) = e {
                deliveries.push(r.received_at.as_micros());
            }
        }
        if accepted.is_empty() {
            assert!(rx.peers(now).is_empty());
            continue;
        }
        let p = the_peer(&rx, now);
        let (window, missed, total) = reference(&accepted);
        assert_eq!(
            (p.loss_window, p.loss_missed, p.datagrams_missed),
            (window, missed, total),
            "after message {i}"
        );
        assert_eq!(rx.stats().datagrams_missed, total);
        // The receive rate a little later: deliveries in the whole second before the
        // current 100 ms interval.
        let later = now.as_micros() + rng.below_u64(200_000);
        let end = later / 100_000 * 100_000;
        let want = deliveries
            .iter()
            .filter(|&&t| t < end && t + 1_000_000 >= end)
            .count();
        assert_eq!(
            the_peer(&rx, Instant::from_micros(later)).receive_rate_hz,
            want as f64,
            "rate at {later} us"
        );
    }
    (the_peer(&rx, at(messages * 66)), accepted)
}

#[test]
fn the_loss_rate_follows_a_seeded_loss_pattern() {
    // 250 messages of 5 data and 1 parity datagrams: 1500 counters. Each figure lies
    // within four standard deviations of the pattern's rate (the seeds fix the outcome).
    let sigmas = |loss: f64, n: u64| 4.0 * (loss * (1.0 - loss) / n as f64).sqrt();
    for (seed, loss) in [(1, 0.0), (2, 0.05), (3, 0.2), (4, 0.5)] {
        let (p, accepted) = run(seed, loss, 1, 250);
        let span = accepted.last().unwrap() - accepted.first().unwrap() + 1;
        let total = p.datagrams_missed as f64 / span as f64;
        assert!(
            (total - loss).abs() <= sigmas(loss, span),
            "seed {seed}: {total} of {loss}"
        );
        assert_eq!(p.loss_window, REPLAY_WINDOW, "seed {seed}");
        if loss == 0.0 {
            assert_eq!((p.loss_rate(), p.datagrams_missed), (0.0, 0));
            assert_eq!(p.receive_rate_hz, 15.0, "15 Hz all delivered");
        } else {
            let off = (p.loss_rate() - loss).abs();
            assert!(
                off <= sigmas(loss, REPLAY_WINDOW),
                "seed {seed}: {}",
                p.loss_rate()
            );
        }
    }
}

#[test]
fn a_late_datagram_fills_its_gap_and_a_restart_keeps_the_missed_total() {
    let mut tx = endpoint(1, 1);
    let mut rx = endpoint(2, 2);
    let d: Vec<Vec<u8>> = (0..3)
        .flat_map(|i| datagrams_of(&mut tx, at(i * 66), covis_embedding(i)))
        .collect();
    let n = d.len() as u64;
    // Everything but the second datagram, then the second.
    let (second, rest): (Vec<_>, Vec<_>) =
        d.iter().cloned().enumerate().partition(|(i, _)| *i == 1);
    let rest: Vec<Vec<u8>> = rest.into_iter().map(|(_, d)| d).collect();
    deliver(&mut rx, at(200), &rest);
    let p = the_peer(&rx, at(200));
    assert_eq!(
        (p.loss_window, p.loss_missed, p.datagrams_missed),
        (n, 1, 1)
    );
    deliver(&mut rx, at(201), &[second[0].1.clone()]);
    let p = the_peer(&rx, at(201));
    assert_eq!(
        (p.loss_window, p.loss_missed, p.datagrams_missed),
        (n, 0, 0)
    );
    assert_eq!(rx.stats().datagrams_missed, 0);
    // Two lost, then the sender restarts: its new epoch's window starts afresh, the
    // missed total goes on.
    let more: Vec<Vec<u8>> = (3..5)
        .flat_map(|i| datagrams_of(&mut tx, at(i * 66), covis_embedding(i)))
        .collect();
    deliver(&mut rx, at(400), &more[2..]);
    assert_eq!(the_peer(&rx, at(400)).datagrams_missed, 2);
    let mut restarted = endpoint(1, 5);
    let fresh = datagrams_of(&mut restarted, at(2500), covis_embedding(50));
    deliver(&mut rx, at(2500), &fresh);
    let p = the_peer(&rx, at(2500));
    assert_eq!(p.boot_epoch, 5);
    assert_eq!((p.loss_window, p.loss_missed), (fresh.len() as u64, 0));
    assert_eq!((p.datagrams_missed, rx.stats().datagrams_missed), (2, 2));
    // A run of more than the window lost: the window is all but the latest.
    let burst: Vec<Vec<u8>> = (51..120)
        .flat_map(|i| {
            let now = at(2500 + i);
            datagrams_of(&mut restarted, now, covis_embedding_at(i, now.as_micros()))
        })
        .collect();
    assert!(burst.len() as u64 > REPLAY_WINDOW);
    deliver(&mut rx, at(2700), &burst[burst.len() - 1..]);
    let p = the_peer(&rx, at(2700));
    assert_eq!(
        (p.loss_window, p.loss_missed),
        (REPLAY_WINDOW, REPLAY_WINDOW - 1)
    );
    assert_eq!(p.datagrams_missed, 2 + burst.len() as u64 - 1);
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 8,
        rng_seed: proptest::test_runner::RngSeed::Fixed(15),
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    /// Any seed, loss probability and parity: the figures equal the reference after every
    /// message (checked inside `run`).
    #[test]
    fn the_figures_match_the_reference_for_any_pattern(
        seed in any::<u64>(),
        loss in 0.0f64..0.9,
        parity in 0u8..3,
    ) {
        run(seed, loss, parity, 50);
    }
}
