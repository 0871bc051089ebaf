//! Property tests: round trips under reordering, duplication and loss; arbitrary input
//! never panics and stays within bounds; reassembly agrees with a simple reference model.

mod common;

use std::collections::{BTreeMap, BTreeSet};
use std::time::Duration;

use common::*;
use covis_protocol::wire::{ReceptionReport, ScheduleBlock, MAX_RECEPTION_REPORTS};
use covis_protocol::{
    DropReason, Dtype, Embedding, Endpoint, EndpointConfig, Event, Instant, ModelId, NodeId,
    Quantization, ReassemblyLimits,
};
use proptest::prelude::*;

/// Deterministic filler bytes.
fn bytes(seed: u64, n: usize) -> Vec<u8> {
    let mut x = seed | 1;
    (0..n)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x as u8
        })
        .collect()
}

/// `tensor` with the top exponent bit of every f16 or f32 value cleared: all finite, as
/// `publish` requires.
fn finite(dtype: Dtype, mut tensor: Vec<u8>) -> Vec<u8> {
    let size = dtype.size();
    if size > 1 {
        for value in tensor.chunks_exact_mut(size) {
            value[size - 1] &= 0xbf;
        }
    }
    tensor
}

fn embedding_strategy() -> impl Strategy<Value = Embedding> {
    (
        prop_oneof![Just(Dtype::F16), Just(Dtype::F32), Just(Dtype::U8)],
        1u16..=256,
        1u16..=96,
        "[!-~]{1,32}",
        any::<u16>(),
        any::<u64>(),
        any::<u64>(),
    )
        .prop_map(|(dtype, rows, features, id, stream, time, seed)| {
            let n = usize::from(rows) * usize::from(features) * dtype.size();
            let q = if dtype == Dtype::U8 {
                (0..features)
                    .map(|f| Quantization {
                        scale: f32::from(f) * 0.25 + 0.5,
                        offset: -f32::from(f),
                    })
                    .collect()
            } else {
                Vec::new()
            };
            Embedding::new(
                stream,
                time,
                ModelId::new(&id).unwrap(),
                dtype,
                rows,
                features,
                q,
                finite(dtype, bytes(seed, n)),
            )
            .unwrap()
        })
}

/// Fixed seeds keep every run identical; `COVIS_PROPTEST_CASES` raises the case count for
/// long local runs (with a random seed when `COVIS_PROPTEST_RANDOM` is set).
fn config(cases: u32, seed: u64) -> ProptestConfig {
    let cases = std::env::var("COVIS_PROPTEST_CASES")
        .ok()
        .and_then(|c| c.parse().ok())
        .unwrap_or(cases);
    let rng_seed = if std::env::var_os("COVIS_PROPTEST_RANDOM").is_some() {
        proptest::test_runner::RngSeed::Random
    } else {
        proptest::test_runner::RngSeed::Fixed(seed)
    };
    ProptestConfig {
        cases,
        rng_seed,
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

fn endpoint_config(payload: usize, parity: u8) -> EndpointConfig {
    EndpointConfig {
        max_datagram_payload: payload,
        parity_fragments: parity,
        ..naive()
    }
}

proptest! {
    #![proptest_config(config(96, 0x000C_0715_0001))]

    /// Any embedding, any order, any duplicates, up to m lost: delivered once, identical.
    /// More than m lost: not delivered at all.
    #[test]
    fn survives_reordering_duplication_and_up_to_m_losses(
        e in embedding_strategy(),
        parity in 0u8..=3,
        payload in 600usize..=1400,
        order_seed in any::<u64>(),
        extra_loss in any::<bool>(),
    ) {
        let cfg = endpoint_config(payload, parity);
        let mut tx = endpoint_with(1, 1, key(3), cfg.clone());
        let mut rx = endpoint_with(2, 2, key(3), cfg);
        // Published when captured (network time starts as the local clock).
        let captured = Instant::from_micros(e.capture_time_us());
        let datagrams = datagrams_of(&mut tx, captured, e.clone());
        let n = datagrams.len();
        prop_assert!(datagrams.iter().all(|d| d.len() <= payload));
        // Derive order, duplicates and losses from one seed.
        let noise = bytes(order_seed, 3 * n + 8);
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by_key(|&i| noise[i]);
        let lost: usize = usize::from(noise[n]) % (usize::from(parity) + 1);
        let lost = if extra_loss { usize::from(parity) + 1 } else { lost }.min(n);
        let kept: Vec<usize> = order[lost..].to_vec();
        let mut arrivals = Vec::new();
        for (j, &i) in kept.iter().enumerate() {
            arrivals.push(i);
            if noise[n + 1 + j].is_multiple_of(3) {
                arrivals.push(i);
            }
        }
        for i in arrivals {
            rx.handle_datagram(captured + Duration::from_millis(1), &datagrams[i]);
        }
        let got = received(&mut rx);
        if lost <= usize::from(parity) {
            prop_assert_eq!(got.len(), 1);
            prop_assert_eq!(&got[0].embedding, &e);
        } else {
            prop_assert!(got.is_empty());
        }
    }

    /// Random bytes and mutated datagrams never panic, never deliver anything, and never
    /// take the endpoint past its memory bounds.
    #[test]
    fn arbitrary_input_is_dropped_within_bounds(
        inputs in proptest::collection::vec(
            (proptest::collection::vec(any::<u8>(), 0..1500), any::<u16>(), any::<u8>()),
            1..64,
        ),
    ) {
        let cfg = EndpointConfig {
            max_peers: 4,
            max_events: 8,
            reassembly: ReassemblyLimits {
                max_partials: 4,
                max_partials_per_peer: 2,
                max_bytes: 200_000,
                ..ReassemblyLimits::default()
            },
            ..naive()
        };
        let mut rx = endpoint_with(2, 2, key(3), cfg.clone());
        let mut tx = endpoint(1, 1);
        let valid = datagrams_of(&mut tx, at(0), covis_embedding(1));
        for (t, (raw, pos, byte)) in inputs.iter().enumerate() {
            let now = at(t as u64 * 10);
            rx.handle_datagram(now, raw);
            // A valid datagram with one byte changed, or a valid prefix.
            let mut d = valid[t % valid.len()].clone();
            let p = usize::from(*pos) % d.len();
            if *byte == 0 {
                d.truncate(p);
            } else {
                d[p] ^= byte;
            }
            rx.handle_datagram(now, &d);
            rx.handle_timeout(now);
            prop_assert!(rx.reassembly_bytes() <= cfg.reassembly.max_bytes);
            prop_assert!(rx.reassembly_reserved_bytes() <= 2 * cfg.reassembly.max_bytes);
            prop_assert!(rx.reassembly_partials() <= cfg.reassembly.max_partials);
            prop_assert!(rx.peer_count() <= cfg.max_peers);
            prop_assert!(rx.queued_events() <= cfg.max_events);
        }
        let s = rx.stats();
        prop_assert_eq!(s.datagrams_received, 2 * inputs.len() as u64);
        prop_assert_eq!(s.embeddings_received, 0);
        prop_assert_eq!(s.datagrams_accepted + s.drops.total(), s.datagrams_received);
        prop_assert!(received(&mut rx).is_empty());
    }
}

fn report_strategy() -> impl Strategy<Value = ReceptionReport> {
    (
        any::<u32>(),
        any::<u8>(),
        any::<u8>(),
        any::<u16>(),
        any::<u16>(),
    )
        .prop_map(
            |(node_id, heard, flags, slot, cycle_slots)| ReceptionReport {
                node_id,
                heard,
                flags,
                slot,
                cycle_slots,
            },
        )
}

proptest! {
    #![proptest_config(config(512, 0x000C_0715_0003))]

    /// The schedule block parser (version 2) on arbitrary bytes: never panics, and what it
    /// accepts re-emits to the same bytes; anything not starting with version 2 is refused.
    #[test]
    fn the_schedule_block_parser_takes_any_bytes(
        bytes in proptest::collection::vec(any::<u8>(), 0..300),
        version in any::<u8>(),
    ) {
        let mut b = bytes.clone();
        if let Some(first) = b.first_mut() {
            *first = version;
        }
        let mut block = ScheduleBlock::default();
        match ScheduleBlock::parse_into(&b, &mut block) {
            Ok(len) => {
                prop_assert_eq!(version, 2);
                let mut out = vec![0u8; len];
                prop_assert_eq!(block.emit(&mut out), Some(len));
                prop_assert_eq!(&out[..], &b[..len]);
            }
            Err(e) => prop_assert_eq!(e, DropReason::BadSchedule),
        }
    }

    /// Every block the codec writes parses back to itself (reports capped, reserved flag
    /// bits cleared), and every cut of it short of its length is refused.
    #[test]
    fn every_written_schedule_block_parses_back(
        fields in (any::<u64>(), any::<u16>(), any::<u16>(), any::<u16>(), any::<u16>(), any::<u8>()),
        reports in proptest::collection::vec(report_strategy(), 0..30),
    ) {
        let (network_time_us, slot, cycle_in_use, cycle_slots, rate_centihertz, flags) = fields;
        let block = ScheduleBlock {
            network_time_us,
            slot,
            cycle_in_use,
            cycle_slots,
            rate_centihertz,
            flags,
            reports,
        };
        let mut out = vec![0u8; 300];
        let len = block.emit(&mut out).expect("300 bytes hold any block");
        let mut parsed = ScheduleBlock::default();
        prop_assert_eq!(ScheduleBlock::parse_into(&out[..len], &mut parsed), Ok(len));
        prop_assert_eq!(parsed.flags, block.flags & 1);
        prop_assert_eq!(parsed.reports.len(), block.reports.len().min(MAX_RECEPTION_REPORTS));
        prop_assert_eq!(&parsed.reports[..], &block.reports[..parsed.reports.len()]);
        for cut in 0..len {
            prop_assert_eq!(
                ScheduleBlock::parse_into(&out[..cut], &mut parsed),
                Err(DropReason::BadSchedule)
            );
        }
    }
}

/// The reference model of reassembly: what must be delivered, from first principles.
#[derive(Default)]
struct Model {
    max_age_us: u64,
    senders: BTreeMap<u32, ModelSender>,
}

#[derive(Default)]
struct ModelSender {
    delivered: Option<u32>,
    /// Messages given up or failed decoding: only the highest few are remembered.
    undelivered: BTreeSet<u32>,
    partial: BTreeMap<u32, (u64, BTreeSet<u8>)>,
}

impl ModelSender {
    fn undelivered(&mut self, seq: u32) {
        self.undelivered.insert(seq);
        while self.undelivered.len() > covis_protocol::REMEMBERED_UNDELIVERED {
            self.undelivered.pop_first();
        }
    }
}

impl Model {
    fn advance(&mut self, now_us: u64) {
        for s in self.senders.values_mut() {
            let expired: Vec<u32> = s
                .partial
                .iter()
                .filter(|(_, (first, _))| first + self.max_age_us <= now_us)
                .map(|(&q, _)| q)
                .collect();
            for q in expired {
                s.partial.remove(&q);
                s.undelivered(q);
            }
        }
    }

    /// Returns true if this fragment completes the message. Only a delivered message orders
    /// the sender's messages; one that fails decoding (`malformed`) holds back nothing.
    fn fragment(
        &mut self,
        now_us: u64,
        sender: u32,
        frag: (u32, u8),
        k: usize,
        malformed: bool,
    ) -> bool {
        let (seq, index) = frag;
        let s = self.senders.entry(sender).or_default();
        if s.delivered.is_some_and(|d| d >= seq) || s.undelivered.contains(&seq) {
            return false;
        }
        let (_, have) = s.partial.entry(seq).or_insert((now_us, BTreeSet::new()));
        have.insert(index);
        if have.len() < k {
            return false;
        }
        if malformed {
            s.partial.remove(&seq);
            s.undelivered(seq);
        } else {
            s.delivered = Some(seq);
            s.partial.retain(|&q, _| q > seq);
        }
        true
    }
}

proptest! {
    #![proptest_config(config(64, 0x000C_0715_0002))]

    /// Interleaved senders, lost, duplicated and late fragments, and now and then a message
    /// that fails decoding: the endpoint delivers exactly what the reference model says, in
    /// the same order (a message that fails decoding is done, like a delivered one).
    #[test]
    fn reassembly_matches_the_reference_model(
        messages in proptest::collection::vec((0u32..3, 1u16..=20, 0u8..4), 1..12),
        arrivals in proptest::collection::vec((any::<u16>(), 0u64..400, any::<bool>()), 1..120),
    ) {
        let payload = 600;
        let mut senders: Vec<Endpoint> = (0..3)
            .map(|n| {
                let cfg = endpoint_config(payload, 0);
                endpoint_with(10 + n, u64::from(n), key(5), cfg)
            })
            .collect();
        // Each message: (sender node id, index, datagrams, k, embedding).
        let mut sent = Vec::new();
        for (i, &(sender, rows, fault)) in messages.iter().enumerate() {
            let s = sender as usize;
            let e = u8_embedding(rows * 10, 48);
            let mut d = datagrams_of(&mut senders[s], at(i as u64), e.clone());
            let k = d.len();
            let malformed = fault == 0;
            if malformed {
                d[0] = resealed(&d[0], 5, |body| body[14] = 9); // an unknown dtype
            }
            sent.push((10 + sender, i, d, k, e, malformed));
        }
        let rx_cfg = EndpointConfig {
            max_datagram_payload: payload,
            reassembly: ReassemblyLimits {
                max_partials: 64,
                max_partials_per_peer: 64,
                ..ReassemblyLimits::default()
            },
            ..naive()
        };
        let mut rx = endpoint_with(99, 99, key(5), rx_cfg.clone());
        let mut model = Model {
            max_age_us: 200_000,
            ..Model::default()
        };
        // Sequence numbers per sender in send order.
        let mut seq_of = vec![0u32; sent.len()];
        let mut next = [0u32; 3];
        for (i, m) in sent.iter().enumerate() {
            let s = (m.0 - 10) as usize;
            seq_of[i] = next[s];
            next[s] += 1;
        }
        let mut schedule: Vec<(u64, usize, usize, bool)> = arrivals
            .iter()
            .map(|&(pick, t, dup)| {
                let m = usize::from(pick) % sent.len();
                let f = usize::from(pick >> 8) % sent[m].2.len();
                (t * 1000, m, f, dup)
            })
            .collect();
        schedule.sort_by_key(|a| a.0);
        let mut expected = Vec::new();
        let mut expected_malformed = 0;
        let mut delivered = Vec::new();
        for (t, m, f, dup) in schedule {
            let now = covis_protocol::Instant::from_micros(t);
            if rx.poll_timeout().is_some_and(|d| d <= now) {
                rx.handle_timeout(now);
            }
            model.advance(t);
            let (sender, _, ref d, k, _, malformed) = sent[m];
            for _ in 0..(1 + usize::from(dup)) {
                rx.handle_datagram(now, &d[f]);
            }
            if model.fragment(t, sender, (seq_of[m], f as u8), k, malformed) {
                if malformed {
                    expected_malformed += 1;
                } else {
                    expected.push((sender, seq_of[m]));
                }
            }
            for ev in events(&mut rx) {
                if let Event::EmbeddingReceived(r) = ev {
                    let NodeId(id) = r.peer;
                    let i = sent
                        .iter()
                        .position(|s| s.0 == id && seq_of[s.1] == r.sequence)
                        .unwrap();
                    prop_assert_eq!(&r.embedding, &sent[i].4);
                    delivered.push((id, r.sequence));
                }
            }
        }
        prop_assert_eq!(delivered, expected);
        prop_assert_eq!(
            rx.stats().drops.get(covis_protocol::DropReason::MalformedMessage),
            expected_malformed
        );
        prop_assert!(rx.reassembly_bytes() <= rx_cfg.reassembly.max_bytes);
    }
}
