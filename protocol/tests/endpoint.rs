//! The endpoint's behaviour: delivery, restarts, loss of peers, limits, and every drop
//! reason made to happen.

mod common;

use common::*;
use covis_protocol::auth::write_datagram;
use covis_protocol::wire::{Header, Kind, ScheduleBlock, HEADER_LEN};
use covis_protocol::{
    message, Auth, ConfigError, DropReason, Embedding, EndpointConfig, Event, Instant, NodeId,
    ReassemblyLimits, SchedulerKind, MAX_PARITY, MIN_DATAGRAM_PAYLOAD,
};

fn drops(ep: &covis_protocol::Endpoint, reason: DropReason) -> u64 {
    ep.stats().drops.get(reason)
}

/// Asserts that handing `datagram` to a fresh receiver drops it for `reason` and nothing else.
fn assert_dropped_as(rx: &mut covis_protocol::Endpoint, datagram: &[u8], reason: DropReason) {
    let before = rx.stats().drops.clone();
    rx.handle_datagram(at(0), datagram);
    let after = &rx.stats().drops;
    assert_eq!(
        after.get(reason),
        before.get(reason) + 1,
        "expected a {reason} drop"
    );
    assert_eq!(after.total(), before.total() + 1, "exactly one drop");
}

#[test]
fn an_embedding_crosses_intact_in_five_datagrams() {
    let mut tx = endpoint(1, 11);
    let mut rx = endpoint(2, 22);
    let e = covis_embedding(1);
    let datagrams = datagrams_of(&mut tx, at(0), e.clone());
    assert_eq!(datagrams.len(), 5);
    assert!(datagrams.iter().all(|d| d.len() <= 1400));
    deliver(&mut rx, at(3), &datagrams);
    let evs = events(&mut rx);
    assert_eq!(evs[0], Event::PeerJoined { peer: NodeId(1) });
    let Event::EmbeddingReceived(r) = &evs[1] else {
        panic!("{evs:?}")
    };
    assert_eq!(r.peer, NodeId(1));
    assert_eq!(r.sequence, 0);
    assert_eq!(r.received_at, at(3));
    assert_eq!(r.embedding, e);
    assert_eq!(rx.stats().embeddings_received, 1);
    assert_eq!(rx.stats().drops.total(), 0);
    assert_eq!(tx.stats().embeddings_sent, 1);
    assert_eq!(tx.stats().datagrams_sent, 5);
}

#[test]
fn payload_is_encrypted() {
    let mut tx = endpoint(1, 11);
    let e = covis_embedding(2);
    let datagrams = datagrams_of(&mut tx, at(0), e.clone());
    // No 16-byte run of the tensor appears in clear on the air.
    let probe = &e.tensor()[100..116];
    for d in &datagrams {
        assert!(!d.windows(16).any(|w| w == probe));
    }
}

#[test]
fn u8_and_f32_embeddings_and_parity_round_trip() {
    for parity in [0u8, 1, 3] {
        let config = EndpointConfig {
            parity_fragments: parity,
            ..naive()
        };
        let mut tx = endpoint_with(1, 1, key(1), config.clone());
        let mut rx = endpoint_with(2, 2, key(1), config);
        let f32_embedding = Embedding::new(
            0,
            5,
            covis_protocol::ModelId::new("f32").unwrap(),
            covis_protocol::Dtype::F32,
            256,
            96,
            Vec::new(),
            vec![0xab; 256 * 96 * 4],
        )
        .unwrap();
        for (i, e) in [u8_embedding(7, 5), f32_embedding].into_iter().enumerate() {
            let mut d = datagrams_of(&mut tx, at(i as u64), e.clone());
            // Lose the first `parity` data fragments: parity must make up for them.
            d.drain(..usize::from(parity).min(d.len() - 1));
            deliver(&mut rx, at(i as u64), &d);
            let got = received(&mut rx);
            assert_eq!(got.len(), 1, "parity {parity}, embedding {i}");
            assert_eq!(got[0].embedding, e);
        }
        assert_eq!(
            rx.stats().embeddings_recovered,
            if parity > 0 { 2 } else { 0 }
        );
    }
}

#[test]
fn publish_keeps_only_the_latest() {
    let mut tx = endpoint(1, 1);
    let mut rx = endpoint(2, 2);
    tx.publish(at(0), covis_embedding(1)).expect("publish");
    tx.publish(at(1), covis_embedding(2)).expect("publish");
    let d = transmit_all(&mut tx, at(1));
    assert_eq!(tx.stats().embeddings_superseded, 1);
    deliver(&mut rx, at(2), &d);
    let got = received(&mut rx);
    assert_eq!(got.len(), 1);
    assert_eq!(got[0].embedding, covis_embedding(2));

    // A message half sent is abandoned when a newer one is published.
    let mut buf = vec![0u8; 1400];
    tx.publish(at(3), covis_embedding(3)).expect("publish");
    let first = tx.poll_transmit(at(3), &mut buf).unwrap();
    let half = buf[..first].to_vec();
    tx.publish(at(4), covis_embedding(4)).expect("publish");
    let rest = transmit_all(&mut tx, at(4));
    assert_eq!(rest.len(), 5);
    assert_eq!(tx.stats().embeddings_superseded, 2);
    rx.handle_datagram(at(5), &half);
    deliver(&mut rx, at(5), &rest);
    let got = received(&mut rx);
    assert_eq!(got.len(), 1);
    assert_eq!(got[0].embedding, covis_embedding(4));
    assert_eq!(rx.stats().reassembly_superseded, 1);
}

#[test]
fn short_transmit_buffer_gets_nothing() {
    let mut tx = endpoint(1, 1);
    tx.publish(at(0), covis_embedding(1)).expect("publish");
    let mut small = vec![0u8; 1399];
    assert_eq!(tx.poll_transmit(at(0), &mut small), None);
    assert_eq!(transmit_all(&mut tx, at(0)).len(), 5);
}

#[test]
fn restart_with_new_epoch_is_accepted_and_old_epoch_refused() {
    let mut rx = endpoint(2, 2);
    let mut old = endpoint(1, 100);
    let old_datagrams = datagrams_of(&mut old, at(0), covis_embedding(1));
    deliver(&mut rx, at(0), &old_datagrams);
    assert_eq!(received(&mut rx).len(), 1);

    // Without a synced clock (naive) a new epoch is taken once the old one has been
    // silent for the peer timeout (1 s); before that it is unproven.
    let mut new = endpoint(1, 200);
    let new_datagrams = datagrams_of(&mut new, at(999), covis_embedding(2));
    deliver(&mut rx, at(999), &new_datagrams);
    assert_eq!(drops(&rx, DropReason::UnprovenEpoch), 5);
    deliver(&mut rx, at(1000), &new_datagrams);
    let evs = events(&mut rx);
    assert_eq!(evs[0], Event::PeerRestarted { peer: NodeId(1) });
    assert!(matches!(&evs[1], Event::EmbeddingReceived(r) if r.embedding == covis_embedding(2)));

    // The old life's datagrams (even ones never seen) are refused now.
    let later_old = datagrams_of(&mut old, at(1020), covis_embedding(3));
    deliver(&mut rx, at(1020), &later_old);
    deliver(&mut rx, at(1020), &old_datagrams);
    assert_eq!(drops(&rx, DropReason::StaleEpoch), 10);
    assert!(received(&mut rx).is_empty());
}

#[test]
fn peers_are_lost_after_the_timeout_and_rejoin() {
    let mut tx = endpoint(1, 1);
    let mut rx = endpoint(2, 2);
    deliver(
        &mut rx,
        at(0),
        &datagrams_of(&mut tx, at(0), covis_embedding(1)),
    );
    events(&mut rx);
    assert_eq!(rx.poll_timeout(), Some(at(1000)), "the peer timeout is 1 s");
    rx.handle_timeout(at(999));
    assert!(events(&mut rx).is_empty());
    rx.handle_timeout(at(1000));
    assert_eq!(events(&mut rx), vec![Event::PeerLost { peer: NodeId(1) }]);
    assert_eq!(rx.poll_timeout(), None);
    assert!(rx.peers(Instant::ZERO)[0].lost);
    deliver(
        &mut rx,
        at(1500),
        &datagrams_of(&mut tx, at(1500), covis_embedding(22)),
    );
    let evs = events(&mut rx);
    assert_eq!(evs[0], Event::PeerJoined { peer: NodeId(1) });
    assert!(matches!(evs[1], Event::EmbeddingReceived(_)));
}

#[test]
fn incomplete_messages_expire_and_their_late_fragments_are_stale() {
    let mut tx = endpoint(1, 1);
    let mut rx = endpoint(2, 2);
    let d = datagrams_of(&mut tx, at(0), covis_embedding(1));
    deliver(&mut rx, at(0), &d[..3]);
    assert_eq!(rx.reassembly_partials(), 1);
    assert_eq!(rx.poll_timeout(), Some(at(200)));
    rx.handle_timeout(at(200));
    assert_eq!(rx.reassembly_partials(), 0);
    assert_eq!(rx.reassembly_bytes(), 0);
    assert_eq!(rx.stats().reassembly_expired, 1);
    deliver(&mut rx, at(201), &d[3..]);
    assert_eq!(drops(&rx, DropReason::Stale), 2);
    assert!(received(&mut rx).is_empty());
}

#[test]
fn older_message_never_delivered_after_a_newer_one() {
    let mut tx = endpoint(1, 1);
    let mut rx = endpoint(2, 2);
    let first = datagrams_of(&mut tx, at(0), covis_embedding(1));
    let second = datagrams_of(&mut tx, at(66), covis_embedding(2));
    deliver(&mut rx, at(70), &first[..4]);
    deliver(&mut rx, at(70), &second);
    deliver(&mut rx, at(71), &first[4..]);
    let got = received(&mut rx);
    assert_eq!(got.len(), 1);
    assert_eq!(got[0].sequence, 1);
    assert_eq!(rx.stats().reassembly_superseded, 1);
    assert_eq!(drops(&rx, DropReason::Stale), 1);
}

#[test]
fn reassembly_stays_within_its_limits() {
    let config = EndpointConfig {
        reassembly: ReassemblyLimits {
            max_partials: 3,
            max_partials_per_peer: 2,
            ..ReassemblyLimits::default()
        },
        ..naive()
    };
    let mut rx = endpoint_with(100, 1, key(7), config);
    let mut senders: Vec<_> = (1..=3).map(|n| endpoint(n, u64::from(n))).collect();
    for round in 0..3u64 {
        for tx in senders.iter_mut() {
            let d = datagrams_of(tx, at(round), covis_embedding(round));
            rx.handle_datagram(at(round), &d[0]);
            assert!(rx.reassembly_partials() <= 3);
        }
    }
    assert_eq!(rx.reassembly_partials(), 3);
    // 9 messages started, 3 held: 6 evicted.
    assert_eq!(rx.stats().reassembly_evicted, 6);
    assert!(rx.reassembly_reserved_bytes() <= 2 * rx.config().reassembly.max_bytes);
}

#[test]
fn event_queue_is_bounded() {
    let config = EndpointConfig {
        max_events: 2,
        ..naive()
    };
    let mut rx = endpoint_with(100, 1, key(7), config);
    let mut tx = endpoint(1, 1);
    for i in 0..5 {
        deliver(
            &mut rx,
            at(i),
            &datagrams_of(&mut tx, at(i), covis_embedding(i)),
        );
    }
    assert_eq!(rx.queued_events(), 2);
    assert_eq!(rx.stats().events_dropped, 4); // 1 join + 5 embeddings - 2 kept
    let got = received(&mut rx);
    assert_eq!(
        got.last().unwrap().sequence,
        4,
        "the newest events are kept"
    );
}

#[test]
fn insecure_mode_round_trips_and_refuses_sealed_traffic() {
    let mut tx = endpoint_with(1, 1, Auth::Insecure, naive());
    let mut rx = endpoint_with(2, 2, Auth::Insecure, naive());
    assert!(tx.is_insecure());
    let d = datagrams_of(&mut tx, at(0), covis_embedding(5));
    // Unencrypted: the tensor is visible on the air.
    assert!(d[0]
        .windows(8)
        .any(|w| w == &covis_embedding(5).tensor()[..8]));
    deliver(&mut rx, at(0), &d);
    assert_eq!(received(&mut rx)[0].embedding, covis_embedding(5));

    let mut sealed = endpoint(3, 3);
    let sealed_d = datagrams_of(&mut sealed, at(0), covis_embedding(5));
    assert_dropped_as(&mut rx, &sealed_d[0], DropReason::AuthModeMismatch);
    let mut keyed_rx = endpoint(4, 4);
    assert_dropped_as(&mut keyed_rx, &d[0], DropReason::AuthModeMismatch);
}

/// A sealed datagram of `sender` built from parts, for faults the endpoint never writes.
fn crafted(header: Header, body: &[u8]) -> Vec<u8> {
    let mut out = vec![0u8; HEADER_LEN + body.len() + 16];
    let len = write_datagram(&key(7), &header, body, &mut out).unwrap();
    out.truncate(len);
    out
}

fn header(counter: u64) -> Header {
    Header {
        kind: Kind::EmbeddingFragment,
        sealed: true,
        has_schedule: false,
        fragment_index: 0,
        data_fragments: 1,
        total_fragments: 1,
        node_id: 9,
        boot_epoch: 9,
        counter,
        sequence: 0,
    }
}

/// The message bytes of `e`, padded to an even shard.
fn message_bytes(e: &Embedding) -> Vec<u8> {
    let mut b = vec![0u8; e.encoded_len().next_multiple_of(2)];
    message::encode(e, &mut b).unwrap();
    b
}

#[test]
fn every_header_fault_has_its_drop_reason() {
    let mut rx = endpoint(2, 2);
    let mut tx = endpoint(1, 1);
    let good = datagrams_of(&mut tx, at(0), covis_embedding(1))[0].clone();
    let with = |i: usize, v: u8| {
        let mut d = good.clone();
        d[i] = v;
        d
    };
    assert_dropped_as(&mut rx, &good[..20], DropReason::Truncated);
    assert_dropped_as(&mut rx, &good[..HEADER_LEN + 3], DropReason::Truncated);
    assert_dropped_as(&mut rx, &good[..HEADER_LEN + 40], DropReason::AuthFailed);
    assert_dropped_as(&mut rx, &vec![0u8; 1401], DropReason::Oversized);
    assert_dropped_as(&mut rx, &with(0, 0), DropReason::BadMagic);
    assert_dropped_as(&mut rx, &with(2, 9), DropReason::UnsupportedVersion);
    assert_dropped_as(&mut rx, &with(3, 77), DropReason::UnknownKind);
    assert_dropped_as(&mut rx, &with(4, 0x81), DropReason::BadFlags);
    assert_dropped_as(&mut rx, &with(7, 0), DropReason::BadFragmentFields);
    assert_dropped_as(&mut rx, &with(7, 255), DropReason::BadFragmentFields);
    assert_dropped_as(&mut rx, &with(5, 9), DropReason::BadFragmentFields);
    // Any change to header, body or tag fails authentication.
    for i in [8, 13, 25, 30, 40, 700, good.len() - 1] {
        let mut d = good.clone();
        d[i] ^= 0x10;
        assert_dropped_as(&mut rx, &d, DropReason::AuthFailed);
    }
    let mut wrong_key = endpoint_with(3, 3, key(8), naive());
    let forged = datagrams_of(&mut wrong_key, at(0), covis_embedding(1));
    assert_dropped_as(&mut rx, &forged[0], DropReason::AuthFailed);
    assert_eq!(rx.stats().embeddings_received, 0);
    assert!(
        rx.peers(Instant::ZERO).is_empty(),
        "no forged sender enters the peer table"
    );
}

#[test]
fn own_replayed_and_checksum_faults_have_their_drop_reasons() {
    let mut tx = endpoint(1, 1);
    let d = datagrams_of(&mut tx, at(0), covis_embedding(1));
    assert_dropped_as(&mut tx, &d[0], DropReason::OwnDatagram);
    let mut rx = endpoint(2, 2);
    rx.handle_datagram(at(0), &d[0]);
    assert_dropped_as(&mut rx, &d[0], DropReason::Replayed);

    let mut insecure_tx = endpoint_with(1, 1, Auth::Insecure, naive());
    let mut insecure_rx = endpoint_with(2, 2, Auth::Insecure, naive());
    let mut d = datagrams_of(&mut insecure_tx, at(0), covis_embedding(1))[0].clone();
    d[100] ^= 1;
    assert_dropped_as(&mut insecure_rx, &d, DropReason::BadChecksum);
}

#[test]
fn peer_table_full_refuses_new_senders_only() {
    let config = EndpointConfig {
        max_peers: 2,
        ..naive()
    };
    let mut rx = endpoint_with(100, 1, key(7), config);
    for n in 1..=2 {
        let mut tx = endpoint(n, 1);
        deliver(
            &mut rx,
            at(0),
            &datagrams_of(&mut tx, at(0), covis_embedding(1)),
        );
    }
    let mut third = endpoint(3, 1);
    let d = datagrams_of(&mut third, at(0), covis_embedding(1));
    assert_dropped_as(&mut rx, &d[0], DropReason::PeerTableFull);
    // Once the others are lost, the newcomer takes a place.
    rx.handle_timeout(at(1000));
    deliver(&mut rx, at(1000), &d[1..]);
    assert_eq!(rx.peers(Instant::ZERO).len(), 2);
    assert!(rx
        .peers(Instant::ZERO)
        .iter()
        .any(|p| p.node_id == NodeId(3)));
}

#[test]
fn schedule_blocks_are_parsed_exposed_and_checked() {
    let mut rx = endpoint(2, 2);
    let block = ScheduleBlock {
        network_time_us: 123,
        slot: 4,
        cycle_in_use: 16,
        cycle_slots: 8,
        rate_centihertz: 1500,
        flags: 0,
        reports: vec![],
    };
    let mut body = vec![0u8; block.wire_len()];
    block.emit(&mut body).unwrap();
    let beacon = Header {
        kind: Kind::Beacon,
        has_schedule: true,
        fragment_index: 0,
        data_fragments: 0,
        total_fragments: 0,
        ..header(0)
    };
    rx.handle_datagram(at(0), &crafted(beacon, &body));
    assert_eq!(rx.stats().drops.total(), 0);
    assert_eq!(rx.peers(Instant::ZERO)[0].schedule.as_ref(), Some(&block));

    let mut bad = body.clone();
    bad[1] = 200;
    let bad_beacon = Header {
        counter: 1,
        ..beacon
    };
    assert_dropped_as(&mut rx, &crafted(bad_beacon, &bad), DropReason::BadSchedule);
    // A version 1 block (what a daemon before schedule block version 2 sends: 19 + 6R
    // bytes, here R = 1) is refused whole, never read as version 2.
    let v1 = [
        1u8, 25, 0, 0, 0, 0, 0, 0, 0, 123, 0, 4, 0, 4, 0, 8, 0x05, 0xdc, 1, 0, 0, 0, 7, 0xfa, 0,
    ];
    let v1_beacon = Header {
        counter: 3,
        ..beacon
    };
    assert_dropped_as(&mut rx, &crafted(v1_beacon, &v1), DropReason::BadSchedule);
    let mut trailing = body.clone();
    trailing.extend_from_slice(&[0, 0]);
    let beacon_with_shard = Header {
        counter: 2,
        ..beacon
    };
    assert_dropped_as(
        &mut rx,
        &crafted(beacon_with_shard, &trailing),
        DropReason::BadFragmentFields,
    );
}

#[test]
fn message_level_faults_have_their_drop_reasons() {
    let mut rx = endpoint(2, 2);
    let e = u8_embedding(3, 4);

    let mut odd = message_bytes(&e);
    odd.push(0);
    assert_dropped_as(
        &mut rx,
        &crafted(header(0), &odd),
        DropReason::BadFragmentFields,
    );

    let mut bad_dtype = message_bytes(&e);
    bad_dtype[14] = 9;
    assert_dropped_as(
        &mut rx,
        &crafted(header(1), &bad_dtype),
        DropReason::MalformedMessage,
    );

    let mut wrong_count = message_bytes(&u8_embedding(2, 4));
    wrong_count[15..17].copy_from_slice(&3u16.to_be_bytes()); // claims S = 3
    let h = Header {
        counter: 2,
        sequence: 1,
        ..header(2)
    };
    assert_dropped_as(
        &mut rx,
        &crafted(h, &wrong_count),
        DropReason::TensorSizeMismatch,
    );

    // Two fragments of one message with different shard lengths.
    let two = Header {
        data_fragments: 2,
        total_fragments: 2,
        sequence: 5,
        counter: 3,
        ..header(3)
    };
    rx.handle_datagram(at(0), &crafted(two, &[0u8; 100]));
    let conflicting = Header {
        fragment_index: 1,
        counter: 4,
        ..two
    };
    assert_dropped_as(
        &mut rx,
        &crafted(conflicting, &[0u8; 102]),
        DropReason::FragmentConflict,
    );
    let counts_differ = Header {
        fragment_index: 1,
        total_fragments: 3,
        counter: 5,
        ..two
    };
    assert_dropped_as(
        &mut rx,
        &crafted(counts_differ, &[0u8; 100]),
        DropReason::FragmentConflict,
    );
    let duplicate_index = Header { counter: 6, ..two };
    assert_dropped_as(
        &mut rx,
        &crafted(duplicate_index, &[0u8; 100]),
        DropReason::Redundant,
    );
    assert_eq!(rx.stats().embeddings_received, 0);
}

#[test]
fn message_too_large_for_reassembly_memory() {
    let config = EndpointConfig {
        reassembly: ReassemblyLimits {
            max_bytes: 200_000,
            ..ReassemblyLimits::default()
        },
        ..naive()
    };
    let mut rx = endpoint_with(2, 2, key(7), config.clone());
    // Authentic but absurd: 192 shards of 1352 bytes, far beyond any valid embedding.
    let huge = Header {
        data_fragments: 192,
        total_fragments: 192,
        ..header(0)
    };
    assert_dropped_as(
        &mut rx,
        &crafted(huge, &[0u8; 1352]),
        DropReason::MessageTooLarge,
    );
    // The largest valid embedding still fits.
    let mut tx = endpoint_with(1, 1, key(7), config);
    let largest = Embedding::new(
        0,
        0,
        covis_protocol::ModelId::new(&"m".repeat(32)).unwrap(),
        covis_protocol::Dtype::F32,
        256,
        96,
        Vec::new(),
        vec![1; 256 * 96 * 4],
    )
    .unwrap();
    deliver(
        &mut rx,
        at(0),
        &datagrams_of(&mut tx, at(0), largest.clone()),
    );
    assert_eq!(received(&mut rx)[0].embedding, largest);
    let too_small = EndpointConfig {
        reassembly: ReassemblyLimits {
            max_bytes: 90_000,
            ..ReassemblyLimits::default()
        },
        ..naive()
    };
    assert!(matches!(
        too_small.validate(),
        Err(ConfigError::ReassemblyTooSmall {
            max_bytes: 90_000,
            ..
        })
    ));
}

#[test]
fn redundant_parity_after_completion_is_counted_not_delivered_twice() {
    let config = EndpointConfig {
        parity_fragments: 2,
        ..naive()
    };
    let mut tx = endpoint_with(1, 1, key(7), config.clone());
    let mut rx = endpoint_with(2, 2, key(7), config);
    let d = datagrams_of(&mut tx, at(0), covis_embedding(1));
    assert_eq!(d.len(), 7);
    deliver(&mut rx, at(0), &d);
    assert_eq!(received(&mut rx).len(), 1);
    assert_eq!(drops(&rx, DropReason::Redundant), 2);
}

#[test]
fn the_smallest_datagram_payload_carries_the_largest_embedding_at_every_parity() {
    // MIN_DATAGRAM_PAYLOAD is the floor covisd and the tools accept: at it, the largest
    // embedding must still fit a message's fragments with the most parity and the largest
    // schedule block, whatever the scheduler.
    for scheduler in [
        SchedulerKind::Tdma,
        SchedulerKind::Limeric,
        SchedulerKind::Naive,
    ] {
        for parity_fragments in 0..=MAX_PARITY {
            let config = EndpointConfig {
                max_datagram_payload: MIN_DATAGRAM_PAYLOAD,
                parity_fragments,
                scheduler,
                ..EndpointConfig::default()
            };
            assert_eq!(
                config.validate(),
                Ok(()),
                "{scheduler:?} m = {parity_fragments}"
            );
        }
    }
}

#[test]
fn config_validation_names_the_problem() {
    let tiny = EndpointConfig {
        max_datagram_payload: 200,
        ..naive()
    };
    let err = tiny.validate().unwrap_err();
    assert_eq!(
        err,
        ConfigError::PayloadTooSmall {
            max_datagram_payload: 200,
            parity_fragments: 0
        }
    );
    assert!(
        err.to_string().contains("max_datagram_payload 200"),
        "{err}"
    );
    let huge = EndpointConfig {
        max_datagram_payload: 70_000,
        ..naive()
    };
    assert_eq!(huge.validate(), Err(ConfigError::PayloadAboveUdp(70_000)));
    assert!(huge.validate().unwrap_err().to_string().contains("65507"));
    let no_events = EndpointConfig {
        max_events: 0,
        ..naive()
    };
    assert_eq!(no_events.validate(), Err(ConfigError::ZeroLimit));
    let no_camera = EndpointConfig {
        camera_rate_hz: 0,
        ..naive()
    };
    assert_eq!(no_camera.validate(), Err(ConfigError::CameraRate(0)));
    assert!(naive().validate().is_ok());
}

#[test]
fn a_malformed_message_does_not_hold_back_the_senders_next_ones() {
    let config = EndpointConfig {
        parity_fragments: 1,
        ..naive()
    };
    let mut tx = endpoint_with(9, 9, key(7), config.clone());
    let mut rx = endpoint_with(2, 2, key(7), config);
    for seq in 0..16u64 {
        let mut d = datagrams_of(&mut tx, at(seq * 66), covis_embedding(seq));
        if seq == 1 {
            d[0] = resealed(&d[0], 7, |body| body[14] = 9); // an unknown dtype
        }
        deliver(&mut rx, at(seq * 66 + 1), &d);
        rx.handle_timeout(at(seq * 66 + 1));
    }
    let got: Vec<u32> = received(&mut rx).iter().map(|r| r.sequence).collect();
    let expected: Vec<u32> = (0..16).filter(|&s| s != 1).collect();
    assert_eq!(got, expected, "{:?}", rx.stats().drops);
    assert_eq!(drops(&rx, DropReason::MalformedMessage), 1);
    assert_eq!(drops(&rx, DropReason::Stale), 0);
    assert_eq!(
        drops(&rx, DropReason::Redundant),
        16,
        "each message's trailing parity"
    );
}

/// Sends 16 messages of sender 9 (m = 1) to a fresh receiver, one every 66 ms, message 1's
/// datagrams through `fault`; returns the receiver and the sequence numbers it delivered.
fn sixteen_messages_one_faulty(
    fault: impl Fn(Vec<Vec<u8>>) -> Vec<Vec<u8>>,
) -> (covis_protocol::Endpoint, Vec<u32>) {
    let config = EndpointConfig {
        parity_fragments: 1,
        ..naive()
    };
    let mut tx = endpoint_with(9, 9, key(7), config.clone());
    let mut rx = endpoint_with(2, 2, key(7), config);
    for seq in 0..16u64 {
        let mut d = datagrams_of(&mut tx, at(seq * 66), covis_embedding(seq));
        if seq == 1 {
            d = fault(d);
        }
        deliver(&mut rx, at(seq * 66 + 1), &d);
        rx.handle_timeout(at(seq * 66 + 1));
    }
    let got = received(&mut rx).iter().map(|r| r.sequence).collect();
    (rx, got)
}

#[test]
fn a_malformed_message_numbered_ahead_does_not_make_the_senders_next_ones_stale() {
    // A faulty sender numbers one message far ahead, and the message fails decoding: it was
    // never delivered, so it orders nothing (this made the next 14 messages `stale`).
    let (rx, got) = sixteen_messages_one_faulty(|d| {
        let mut d: Vec<_> = d
            .iter()
            .map(|f| reheadered(f, 7, |h| h.sequence = 1000))
            .collect();
        d[0] = resealed(&d[0], 7, |body| body[14] = 9); // an unknown dtype
        d
    });
    let expected: Vec<u32> = (0..16).filter(|&s| s != 1).collect();
    assert_eq!(got, expected, "{:?}", rx.stats().drops);
    assert_eq!(drops(&rx, DropReason::MalformedMessage), 1);
    assert_eq!(drops(&rx, DropReason::Stale), 0);
}

#[test]
fn a_given_up_fragment_numbered_ahead_does_not_make_the_senders_next_ones_stale() {
    // One fragment of message 1 claims a sequence far ahead: its message never completes
    // and is given up after 200 ms, which must not hold back the messages after message 1.
    let (rx, got) = sixteen_messages_one_faulty(|mut d| {
        d[2] = reheadered(&d[2], 7, |h| h.sequence = 1000);
        d
    });
    assert_eq!(got, (0..16).collect::<Vec<u32>>(), "{:?}", rx.stats().drops);
    assert_eq!(rx.stats().reassembly_expired, 1);
    assert_eq!(drops(&rx, DropReason::Stale), 0);
    assert_eq!(
        rx.stats().embeddings_recovered,
        1,
        "message 1 from its parity"
    );
}

#[test]
fn late_fragments_of_every_recently_given_up_message_are_stale() {
    let mut tx = endpoint(1, 1);
    let mut rx = endpoint(2, 2);
    let first = datagrams_of(&mut tx, at(0), covis_embedding(1));
    let second = datagrams_of(&mut tx, at(66), covis_embedding(2));
    deliver(&mut rx, at(0), &first[..3]);
    deliver(&mut rx, at(66), &second[..3]);
    rx.handle_timeout(at(266));
    assert_eq!(rx.stats().reassembly_expired, 2);
    // The older one's late fragments too, although a newer message was given up since.
    deliver(&mut rx, at(270), &first[3..]);
    deliver(&mut rx, at(270), &second[3..]);
    assert_eq!(drops(&rx, DropReason::Stale), 4);
    assert_eq!(rx.reassembly_partials(), 0);
    assert!(received(&mut rx).is_empty());
}

#[test]
fn an_older_message_still_completes_after_a_newer_one_was_given_up() {
    let mut tx = endpoint(1, 1);
    let mut rx = endpoint(2, 2);
    let first = datagrams_of(&mut tx, at(0), covis_embedding(1));
    let second = datagrams_of(&mut tx, at(66), covis_embedding(2));
    // Reordered on the way: the newer message starts first and is given up first.
    deliver(&mut rx, at(0), &second[..1]);
    deliver(&mut rx, at(150), &first[..3]);
    rx.handle_timeout(at(200));
    assert_eq!(rx.stats().reassembly_expired, 1);
    deliver(&mut rx, at(210), &first[3..]);
    let got = received(&mut rx);
    assert_eq!(got.len(), 1, "{:?}", rx.stats().drops);
    assert_eq!(got[0].sequence, 0);
    assert_eq!(drops(&rx, DropReason::Stale), 0);
}
