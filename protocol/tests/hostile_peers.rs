//! Attacks by recorded traffic and by key holders on the protocol state machine, each
//! reproduced and the defence asserted (`docs/protocol.md`: "Boot epochs", "Freshness",
//! "Counters", "Admission"). Deterministic: one shared virtual clock, lossless delivery.

mod common;

use common::*;
use covis_protocol::wire::{Header, Kind};
use covis_protocol::{DropReason, SchedulerKind};
use covis_protocol::{
    Dtype, Embedding, Endpoint, EndpointConfig, Event, Identity, Instant, ModelId, NodeId,
    PublishError, ReceivedEmbedding, ADMISSIONS_PER_SECOND,
};

/// The camera period at the default 15 Hz, and the driver's time step, microseconds.
const PERIOD_US: u64 = 66_667;
const STEP_US: u64 = 100;

fn drops(ep: &Endpoint, reason: DropReason) -> u64 {
    ep.stats().drops.get(reason)
}

/// A node of the team (the defaults: tdma, sealed under `key(7)`) started at `start_us`.
fn node_at(node: u32, epoch: u64, config: EndpointConfig, start_us: u64) -> Endpoint {
    let identity = Identity {
        node_id: NodeId(node),
        boot_epoch: epoch,
        auth: key(7),
    };
    let now = Instant::from_micros(start_us);
    Endpoint::new(config, identity, u64::from(node) ^ epoch, now).expect("valid config")
}

/// What a run of [`run`] produced: every datagram sent (by sender index) and, per node,
/// the embeddings it received.
struct Run {
    sent: Vec<(usize, Vec<u8>)>,
    received: Vec<Vec<ReceivedEmbedding>>,
}

impl Run {
    /// The embeddings node `j` received from `peer`.
    fn from(&self, j: usize, peer: u32) -> usize {
        self.received[j]
            .iter()
            .filter(|r| r.peer == NodeId(peer))
            .count()
    }
}

/// Runs `team` over `[from_us, to_us)` on one clock and one lossless channel: each node
/// publishes every camera period (captured at its network time) and every datagram reaches
/// every other node in the step it was sent.
fn run(team: &mut [Endpoint], from_us: u64, to_us: u64) -> Run {
    let mut out = Run {
        sent: Vec::new(),
        received: vec![Vec::new(); team.len()],
    };
    let mut buf = vec![0u8; 1400];
    let mut t = from_us;
    while t < to_us {
        let now = Instant::from_micros(t);
        let mark = out.sent.len();
        for (i, ep) in team.iter_mut().enumerate() {
            if (t + i as u64 * 7_000) % PERIOD_US < STEP_US {
                let capture = ep.network_time(now);
                ep.publish(now, covis_embedding_at(t / PERIOD_US, capture))
                    .expect("a finite, current embedding is published");
            }
            if ep.poll_timeout().is_some_and(|d| d <= now) {
                ep.handle_timeout(now);
            }
            while let Some(n) = ep.poll_transmit(now, &mut buf) {
                out.sent.push((i, buf[..n].to_vec()));
            }
        }
        for (i, d) in &out.sent[mark..] {
            for (j, ep) in team.iter_mut().enumerate() {
                if j != *i {
                    ep.handle_datagram(now, d);
                }
            }
        }
        for (j, ep) in team.iter_mut().enumerate() {
            out.received[j].extend(received(ep));
        }
        t += STEP_US;
    }
    out
}

/// The datagrams node index `i` sent in `run`.
fn sent_by(run: &Run, i: usize) -> Vec<Vec<u8>> {
    run.sent
        .iter()
        .filter(|(s, _)| *s == i)
        .map(|(_, d)| d.clone())
        .collect()
}

const A: u32 = 1;
const R: u32 = 2;

#[test]
fn a_replayed_old_epoch_never_retires_the_live_one_at_a_restarted_receiver() {
    // Record A's first life; then A and the receiver both restart (the receiver forgets
    // A's old epoch). Before the fix one replayed datagram of A's old epoch retired its
    // live epoch at the receiver, which then dropped all of A's traffic as stale_epoch.
    let config = EndpointConfig::default();
    let mut team = [
        node_at(A, 11, config.clone(), 0),
        node_at(R, 21, config.clone(), 0),
    ];
    let recorded = sent_by(&run(&mut team, 0, 2_000_000), 0);
    assert!(recorded.len() > 100);
    team = [
        node_at(A, 12, config.clone(), 2_000_000),
        node_at(R, 22, config.clone(), 2_000_000),
    ];
    let before = run(&mut team, 2_000_000, 4_000_000);
    assert!(before.from(1, A) > 15, "A's new life is heard");
    // Every recorded datagram, replayed at once, then live traffic again.
    deliver(&mut team[1], Instant::from_micros(4_000_000), &recorded);
    assert_eq!(
        drops(&team[1], DropReason::UnprovenEpoch),
        recorded.len() as u64,
        "{:?}",
        team[1].stats()
    );
    let after = run(&mut team, 4_000_000, 6_000_000);
    assert!(
        after.from(1, A) >= 28,
        "A at full rate: {}",
        after.from(1, A)
    );
    assert_eq!(drops(&team[1], DropReason::StaleEpoch), 0);
    assert_eq!(team[1].peers(Instant::ZERO)[0].boot_epoch, 12);
}

#[test]
fn a_fresh_receiver_that_adopted_a_replayed_epoch_moves_to_the_live_one() {
    let config = EndpointConfig::default();
    let mut team = [
        node_at(A, 11, config.clone(), 0),
        node_at(R, 21, config.clone(), 0),
    ];
    let recorded = sent_by(&run(&mut team, 0, 2_000_000), 0);
    // A restarted; a new receiver hears the recording of A's old life first.
    team = [
        node_at(A, 12, config.clone(), 4_000_000),
        node_at(R, 22, config.clone(), 4_000_000),
    ];
    deliver(&mut team[1], Instant::from_micros(4_000_000), &recorded);
    assert_eq!(
        team[1].peers(Instant::ZERO)[0].boot_epoch,
        11,
        "first contact is taken"
    );
    assert!(received(&mut team[1]).is_empty(), "but no old embedding");
    assert!(drops(&team[1], DropReason::CaptureTooOld) >= 25);
    let live = run(&mut team, 4_000_000, 7_000_000);
    assert_eq!(team[1].peers(Instant::ZERO)[0].boot_epoch, 12);
    assert!(live.from(1, A) >= 30, "{}", live.from(1, A));
    // The old life is retired now: its replay is refused before any cryptography.
    deliver(&mut team[1], Instant::from_micros(7_000_000), &recorded);
    assert_eq!(
        drops(&team[1], DropReason::StaleEpoch),
        recorded.len() as u64
    );
}

#[test]
fn recorded_embeddings_20_s_old_are_not_delivered_to_a_fresh_receiver() {
    let config = EndpointConfig::default();
    let mut team = [
        node_at(A, 11, config.clone(), 0),
        node_at(R, 21, config.clone(), 0),
    ];
    let first = run(&mut team, 0, 2_000_000);
    assert!(first.from(1, A) > 15, "delivered when live");
    let recorded = sent_by(&first, 0);
    let mut fresh = node_at(R, 22, config, 22_000_000);
    deliver(&mut fresh, Instant::from_micros(22_000_000), &recorded);
    assert!(received(&mut fresh).is_empty());
    assert_eq!(
        drops(&fresh, DropReason::CaptureTooOld),
        first.from(1, A) as u64,
        "every recorded message counted once: {:?}",
        fresh.stats()
    );
}

/// A naive node (sends at once) and the embedding it publishes at step `k`.
fn naive_node(node: u32, epoch: u64, start_us: u64) -> Endpoint {
    node_at(node, epoch, naive(), start_us)
}

fn publish_at(ep: &mut Endpoint, t: u64, k: u64) -> Vec<Vec<u8>> {
    let now = Instant::from_micros(t);
    let capture = ep.network_time(now);
    datagrams_of(ep, now, covis_embedding_at(k, capture))
}

#[test]
fn a_counter_jump_of_2_pow_62_is_refused_and_the_real_node_keeps_its_rate() {
    let mut a = naive_node(A, 11, 0);
    let mut r = naive_node(R, 21, 0);
    let frames = 45;
    for k in 0..frames {
        let t = k * PERIOD_US;
        let d = publish_at(&mut a, t, k);
        if k == 15 {
            // A key holder sends a datagram of A's epoch with its counter 2^62 ahead.
            let jump = forged(&d[0], 7, |h| h.counter += 1 << 62, |_| {});
            r.handle_datagram(Instant::from_micros(t), &jump);
        }
        deliver(&mut r, Instant::from_micros(t), &d);
    }
    assert_eq!(drops(&r, DropReason::CounterJump), 1);
    assert_eq!(drops(&r, DropReason::Replayed), 0);
    assert_eq!(received(&mut r).len() as u64, frames, "A at full rate");
    // A restarts (naive has no network-time stamp: the new epoch is taken once the old
    // one has been silent for the peer timeout).
    let restart = frames * PERIOD_US + 1_000_000;
    let mut a = naive_node(A, 12, restart);
    let d = publish_at(&mut a, restart, 0);
    deliver(&mut r, Instant::from_micros(restart), &d);
    let evs = events(&mut r);
    assert!(
        evs.contains(&Event::PeerRestarted { peer: NodeId(A) }),
        "{evs:?}"
    );
    assert!(evs.iter().any(|e| matches!(e, Event::EmbeddingReceived(_))));
}

#[test]
fn a_flood_of_fake_node_ids_neither_evicts_nor_silences_real_peers() {
    // Two receivers, a large table (1024) and a small one (16). The admission burst is the
    // table's size; the fakes take new ids every camera period, so once the burst is
    // spent and the first fakes are lost, their places go at the admission rate.
    let (large, small) = (1024u64, 16u64);
    let table = |max_peers: u64| EndpointConfig {
        max_peers: max_peers as usize,
        ..naive()
    };
    let mut receivers = [
        node_at(R, 21, table(large), 0),
        node_at(3, 31, table(small), 0),
    ];
    let mut senders = [naive_node(A, 11, 0), naive_node(4, 41, 0)];
    let frames = 45u64;
    let template = publish_at(&mut senders[0], 0, 0);
    let mut joined = 0u64;
    for k in 0..frames {
        let t = k * PERIOD_US;
        let now = Instant::from_micros(t);
        for (s, sender) in senders.iter_mut().enumerate() {
            let d = publish_at(sender, t + s as u64, k + 1);
            for r in receivers.iter_mut() {
                deliver(r, now, &d);
            }
        }
        // A Sybil burst every camera period: 600 new node ids.
        for fake in 0..600u32 {
            let d = forged(
                &template[0],
                7,
                |h| {
                    h.node_id = 1000 + k as u32 * 600 + fake;
                    h.counter = k + 1;
                },
                |_| {},
            );
            for r in receivers.iter_mut() {
                r.handle_datagram(now, &d);
            }
        }
        for (i, r) in receivers.iter_mut().enumerate() {
            r.handle_timeout(now);
            let evs = events(r);
            if i == 0 {
                joined += evs
                    .iter()
                    .filter(|e| matches!(e, Event::PeerJoined { .. }))
                    .count() as u64;
            }
            assert!(
                !evs.iter().any(|e| matches!(
                    e,
                    Event::PeerLost { peer } if peer.0 == A || peer.0 == 4
                )),
                "{evs:?}"
            );
            let got = evs
                .iter()
                .filter(|e| matches!(e, Event::EmbeddingReceived(_)))
                .count();
            assert_eq!(got, 2, "both real peers delivered at {t} us");
        }
    }
    let elapsed_s = (frames - 1) * PERIOD_US / 1_000_000 + 1;
    let admitted = large + u64::from(ADMISSIONS_PER_SECOND) * elapsed_s;
    assert!(receivers[0].peer_count() as u64 <= admitted + 2);
    assert!(
        joined <= admitted + 2,
        "{joined} admitted, at most {admitted} + 2 real"
    );
    assert!(drops(&receivers[0], DropReason::AdmissionLimited) > 0);
    assert_eq!(receivers[1].peer_count(), 16);
    assert!(drops(&receivers[1], DropReason::PeerTableFull) > 0);
}

#[test]
fn a_robot_that_lost_its_place_is_refused_while_fake_ids_hold_the_table_and_returns_after() {
    // docs/protocol.md, "Admission": a key holder's fake ids that keep sending hold every
    // place a lost peer leaves. Robot A falls silent at 1 s (lost at 2 s), returns at 3 s
    // and is refused (`peer_table_full`) until the flood ends at 4 s and the fakes are lost,
    // a peer timeout later; robot B, which never fell silent, keeps its place throughout.
    let (a, b) = (A, 4u32);
    let mut receiver = node_at(
        R,
        21,
        EndpointConfig {
            max_peers: 16,
            ..naive()
        },
        0,
    );
    let mut senders = [naive_node(a, 11, 0), naive_node(b, 41, 0)];
    let template = publish_at(&mut senders[1], 0, 0);
    let (silent, back, flood_ends, end) = (1_000_000u64, 3_000_000u64, 4_000_000, 6_000_000);
    let (mut from_a, mut lost_a_at, mut a_refused) = (Vec::new(), None, 0);
    for k in 0..end / PERIOD_US {
        let t = k * PERIOD_US;
        let now = Instant::from_micros(t);
        if !(silent..back).contains(&t) {
            let full = drops(&receiver, DropReason::PeerTableFull);
            deliver(&mut receiver, now, &publish_at(&mut senders[0], t, k + 1));
            if (back..flood_ends).contains(&t) {
                a_refused += drops(&receiver, DropReason::PeerTableFull) - full;
            }
        }
        deliver(
            &mut receiver,
            now,
            &publish_at(&mut senders[1], t + 1, k + 1),
        );
        // The flood: 40 fixed fake ids, each sending every camera period.
        for fake in (0..40u32).filter(|_| t < flood_ends) {
            let d = forged(
                &template[0],
                7,
                |h| {
                    h.node_id = 1000 + fake;
                    h.counter = k + 1;
                },
                |_| {},
            );
            receiver.handle_datagram(now, &d);
        }
        receiver.handle_timeout(now);
        for e in events(&mut receiver) {
            match e {
                Event::EmbeddingReceived(r) if r.peer == NodeId(a) => from_a.push(t),
                Event::PeerLost { peer } if peer == NodeId(a) => lost_a_at = Some(t),
                Event::PeerLost { peer } => assert_ne!(peer, NodeId(b), "at {t} us"),
                _ => {}
            }
        }
    }
    let lost = lost_a_at.expect("A is lost a peer timeout after falling silent");
    assert!((1_900_000..2_100_000).contains(&lost), "{lost}");
    let before = from_a.iter().filter(|&&t| t < silent).count();
    assert!(
        before >= 14,
        "A was delivered before it fell silent: {before}"
    );
    let refused = from_a
        .iter()
        .filter(|&&t| (back..flood_ends).contains(&t))
        .count();
    assert_eq!(refused, 0, "A's place is held by live fakes: {from_a:?}");
    // Every datagram of A's 15 embeddings in that second (five each, no parity).
    assert_eq!(
        a_refused,
        5 * 15,
        "A's datagrams are refused for the full table"
    );
    let first_back = from_a.iter().copied().find(|&t| t >= back);
    let first_back = first_back.expect("A is let in again once the fakes are lost");
    assert!(
        first_back <= flood_ends + 1_000_000 + 3 * PERIOD_US,
        "{first_back}"
    );
    assert!(from_a.iter().filter(|&&t| t >= first_back).count() >= 10);
}

#[test]
fn non_finite_tensors_and_absurd_capture_times_are_dropped_on_receipt() {
    let mut a = naive_node(A, 11, 0);
    let mut r = naive_node(R, 21, 0);
    let d = publish_at(&mut a, 0, 1);
    // A faulty sender: fragment 1 all 0xff bytes, NaN f16 values whatever the alignment.
    let mut nan = d.clone();
    nan[1] = resealed(&d[1], 7, |body| body.fill(0xff));
    deliver(&mut r, Instant::ZERO, &nan);
    assert_eq!(drops(&r, DropReason::NonFiniteTensor), 1);
    assert!(received(&mut r).is_empty());
    // Capture time 2^64 - 1 (message offset 6, in fragment 0): with a synced clock it is
    // refused as from the future; naive has no team clock to judge it by.
    let config = EndpointConfig::default();
    let mut team = [node_at(A, 12, config.clone(), 0), node_at(R, 22, config, 0)];
    let live = run(&mut team, 0, 1_000_000);
    let fragments: Vec<(Header, Vec<u8>)> = sent_by(&live, 0)
        .into_iter()
        .filter_map(|d| Some((Header::parse(&d).ok()?, d)))
        .filter(|(h, _)| h.kind == Kind::EmbeddingFragment)
        .collect();
    let start = fragments
        .iter()
        .position(|(h, _)| h.fragment_index == 0)
        .expect("A sent an embedding");
    let n = usize::from(fragments[start].0.total_fragments);
    let mut future: Vec<Vec<u8>> = fragments[start..start + n]
        .iter()
        .map(|(_, d)| d.clone())
        .collect();
    future[0] = resealed(&future[0], 7, |body| {
        // After the schedule block (its length is byte 1), the message: capture time at 6.
        let at = usize::from(body[1]) + 6;
        body[at..at + 8].fill(0xff);
    });
    let mut fresh = node_at(R, 23, EndpointConfig::default(), 1_000_000);
    deliver(&mut fresh, Instant::from_micros(1_000_000), &future);
    assert_eq!(
        drops(&fresh, DropReason::CaptureInFuture),
        1,
        "{:?}",
        fresh.stats()
    );
}

#[test]
fn publish_refuses_non_finite_tensors_and_absurd_capture_times() {
    let mut ep = naive_node(A, 11, 0);
    let now = Instant::from_micros(10_000_000);
    let f16 = |capture: u64, fill: u8| {
        Embedding::new(
            0,
            capture,
            ModelId::new("m").unwrap(),
            Dtype::F16,
            2,
            2,
            Vec::new(),
            vec![fill; 8],
        )
        .unwrap()
    };
    let f32_inf = Embedding::new(
        0,
        10_000_000,
        ModelId::new("m").unwrap(),
        Dtype::F32,
        1,
        2,
        Vec::new(),
        [1.0f32, f32::INFINITY]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect(),
    )
    .unwrap();
    assert_eq!(
        ep.publish(now, f16(10_000_000, 0x7e)),
        Err(PublishError::NonFiniteTensor { element: 0 })
    );
    assert_eq!(
        ep.publish(now, f32_inf),
        Err(PublishError::NonFiniteTensor { element: 1 })
    );
    let (max_age, max_lead) = (ep.config().max_embedding_age, ep.config().max_capture_lead);
    let network_time_us = 10_000_000;
    for capture_time_us in [u64::MAX, 11_000_001, 8_999_999, 0] {
        let (expected, text) = if capture_time_us > network_time_us {
            let e = PublishError::CaptureInFuture {
                capture_time_us,
                network_time_us,
                max_lead,
            };
            (e, "more than 1000 ms ahead")
        } else {
            let e = PublishError::CaptureTooOld {
                capture_time_us,
                network_time_us,
                max_age,
            };
            (e, "more than 1000 ms older")
        };
        let refused = ep.publish(now, f16(capture_time_us, 0x3c)).unwrap_err();
        assert_eq!(refused, expected);
        assert!(refused.to_string().contains(text), "{refused}");
    }
    assert!(
        transmit_all(&mut ep, now).is_empty(),
        "nothing refused is sent"
    );
    for capture in [9_000_000, 10_000_000, 11_000_000] {
        assert_eq!(ep.publish(now, f16(capture, 0x3c)), Ok(()));
    }
    assert_eq!(transmit_all(&mut ep, now).len(), 1);
    assert_eq!(ep.config().scheduler, SchedulerKind::Naive);
}
