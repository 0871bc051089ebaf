//! Shared harness code for the fuzz targets: how fuzz input becomes datagrams, and the
//! invariants every target checks after each step.

use covis_protocol::auth::write_datagram;
use covis_protocol::message;
use covis_protocol::wire::{Header, Kind, ReceptionReport, ScheduleBlock, NO_SLOT};
use covis_protocol::{
    Auth, Dtype, Embedding, Endpoint, EndpointConfig, Event, Identity, Instant, ModelId, NodeId,
    ReassemblyLimits, SchedulerKind, SwarmKey,
};

/// The key every keyed target and the seed corpus use.
pub fn fuzz_key() -> Auth {
    Auth::SwarmKey(SwarmKey::from_bytes([7; 32]))
}

/// Small limits, so fuzzing reaches them quickly.
pub fn fuzz_config() -> EndpointConfig {
    EndpointConfig {
        max_peers: 4,
        max_events: 16,
        parity_fragments: 1,
        reassembly: ReassemblyLimits {
            max_partials: 6,
            max_partials_per_peer: 2,
            max_bytes: 200_000,
            ..ReassemblyLimits::default()
        },
        scheduler: SchedulerKind::Naive,
        ..EndpointConfig::default()
    }
}

/// The receiving endpoint of every target.
pub fn receiver(auth: Auth) -> Endpoint {
    receiver_with(auth, SchedulerKind::Naive)
}

/// A receiving endpoint with the given scheduler.
pub fn receiver_with(auth: Auth, scheduler: SchedulerKind) -> Endpoint {
    let identity = Identity {
        node_id: NodeId(1000),
        boot_epoch: 1,
        auth,
    };
    let config = EndpointConfig {
        scheduler,
        ..fuzz_config()
    };
    Endpoint::new(config, identity, 0, Instant::ZERO).expect("valid fuzz config")
}

/// Splits input into datagrams: each is a little-endian u16 length and that many bytes.
pub fn datagrams(mut data: &[u8]) -> impl Iterator<Item = &[u8]> {
    std::iter::from_fn(move || {
        if data.len() < 2 {
            return None;
        }
        let len = usize::from(u16::from_le_bytes([data[0], data[1]])).min(data.len() - 2);
        let (d, rest) = data[2..].split_at(len);
        data = rest;
        Some(d)
    })
}

/// Encodes datagrams in the format [`datagrams`] reads.
pub fn frame(datagrams: &[Vec<u8>]) -> Vec<u8> {
    let mut out = Vec::new();
    for d in datagrams {
        out.extend_from_slice(&(d.len() as u16).to_le_bytes());
        out.extend_from_slice(d);
    }
    out
}

/// Extreme values for announced times and counters: the bounds' edges.
const EDGES: [u64; 6] = [0, 1, 1 << 62, i64::MAX as u64, u64::MAX - 1, u64::MAX];

/// A one-fragment message that decodes: a 2 x 2 f16 embedding captured at `capture_us`
/// whose values are all `fill` twice (NaN or infinite for some fills).
fn decodable_message(capture_us: u64, fill: u8) -> Vec<u8> {
    let embedding = Embedding::new(
        0,
        capture_us,
        ModelId::new("fuzz").expect("a valid model id"),
        Dtype::F16,
        2,
        2,
        Vec::new(),
        vec![fill; 8],
    )
    .expect("a valid embedding");
    let mut out = vec![0u8; embedding.encoded_len()];
    message::encode(&embedding, &mut out).expect("the buffer is the message's length");
    out
}

/// Announced network times at and around the bounds the schedulers must hold: the end of
/// the clock, the end of signed time, and the largest time TDMA accepts and the next.
pub const EXTREME_TIMES: [u64; 5] = [u64::MAX, i64::MAX as u64, 1 << 62, (1 << 62) + 1, 0];

/// Fragments built from fuzz input, with valid framing and CRC (insecure mode), so that
/// the input reaches the reassembler and the scheduler instead of stopping at the
/// checksum. Each record is 8 bytes (node, sequence, index, k, n, shard length / 2, time
/// step, fill) and the counters increase per node, by one or (sequence byte's top bits) a
/// jump, up to `u64::MAX`. A fill byte with its top bit set adds a schedule block whose
/// fields come from the record too (kind 2, a beacon, when k is 0), its network time
/// sometimes at an extreme ([`EDGES`], or [`EXTREME_TIMES`] for a sequence byte of 0xe0 or
/// more); a shard length of 0xff announces the largest slot count, and a slot byte of 0xff
/// no slot. A fill byte with bit 6 set (and not a beacon) makes the fragment a whole
/// decodable message whose capture time is near the step's time or at an extreme, and
/// whose values may be non-finite: so announced times, counters and capture times reach
/// the epoch, freshness, counter and schedule bounds.
pub fn crafted_fragments(data: &[u8]) -> Vec<(Instant, Vec<u8>)> {
    let mut counters = [0u64; 4];
    let mut now = 0u64;
    let mut out = Vec::new();
    for r in data.chunks_exact(8) {
        let node = usize::from(r[0] % 4);
        now += u64::from(r[6]) * 1000;
        let has_schedule = r[7] & 0x80 != 0;
        let beacon = has_schedule && r[3] % 8 == 0;
        let whole = !beacon && r[7] & 0x40 != 0;
        let edge = EDGES[usize::from(r[5]) % EDGES.len()];
        let header = Header {
            kind: if beacon {
                Kind::Beacon
            } else {
                Kind::EmbeddingFragment
            },
            sealed: false,
            has_schedule,
            fragment_index: if beacon || whole { 0 } else { r[2] % 8 },
            data_fragments: if beacon {
                0
            } else if whole {
                1
            } else {
                r[3] % 8
            },
            total_fragments: if beacon {
                0
            } else if whole {
                1
            } else {
                r[4] % 10
            },
            node_id: node as u32,
            boot_epoch: u64::from(r[0] / 64),
            counter: counters[node],
            sequence: if beacon { 0 } else { u32::from(r[1] % 16) },
        };
        counters[node] = counters[node].saturating_add(match r[1] >> 6 {
            3 => edge,
            2 => u64::from(r[5]) << 10,
            _ => 1,
        });
        let mut body = Vec::new();
        if has_schedule {
            let block = ScheduleBlock {
                network_time_us: if r[1] >= 0xe0 {
                    EXTREME_TIMES[usize::from(r[1]) % EXTREME_TIMES.len()]
                } else if r[2] & 0x80 != 0 {
                    edge
                } else {
                    now.wrapping_mul(u64::from(r[1]) + 1)
                },
                slot: if r[2] == 0xff {
                    NO_SLOT
                } else {
                    u16::from(r[2]) * 7
                },
                cycle_in_use: u16::from(r[4]) << (r[3] % 11),
                cycle_slots: if r[5] == 0xff {
                    u16::MAX
                } else {
                    u16::from(r[5]) << (r[6] % 9)
                },
                rate_centihertz: u16::from(r[7]),
                flags: r[3] & 1,
                // Reports on the team's ids (two hops away or not), on the receiver (1000)
                // and on ids never heard, with slots and cycles on and off the grid.
                reports: (0..r[4] % 4)
                    .map(|i| ReceptionReport {
                        node_id: u32::from(r[i as usize] % 5) + 998,
                        heard: r[5],
                        flags: r[6] & 3,
                        slot: if r[i as usize + 1] == 0xff {
                            NO_SLOT
                        } else {
                            u16::from(r[i as usize + 1]) % 40
                        },
                        cycle_slots: u16::from(r[i as usize + 2]) << (r[3] % 5),
                    })
                    .collect(),
            };
            let mut b = vec![0u8; block.wire_len()];
            block
                .emit(&mut b)
                .expect("the buffer is the block's length");
            body.extend_from_slice(&b);
        }
        if whole {
            let capture = match r[4] % 3 {
                0 => edge,
                1 => now.saturating_sub(u64::from(r[2]) << 14),
                _ => now.saturating_add(u64::from(r[2]) << 14),
            };
            body.extend(decodable_message(capture, r[3]));
        } else if !beacon {
            body.extend((0..usize::from(r[5]) * 2).map(|i| r[7] ^ i as u8));
        }
        let mut d = vec![0u8; 32 + body.len() + 4];
        if let Some(n) = write_datagram(&Auth::Insecure, &header, &body, &mut d) {
            d.truncate(n);
            out.push((Instant::from_micros(now), d));
        }
    }
    out
}

/// Feeds one datagram, runs due timeouts, lets the endpoint transmit, drains events and
/// checks the bounds.
pub fn step(ep: &mut Endpoint, now: Instant, datagram: &[u8]) -> Vec<Event> {
    ep.handle_datagram(now, datagram);
    if ep.poll_timeout().is_some_and(|t| t <= now) {
        ep.handle_timeout(now);
    }
    let mut buf = vec![0u8; ep.config().max_datagram_payload];
    let mut sent = 0;
    while ep.poll_transmit(now, &mut buf).is_some() {
        sent += 1;
        assert!(sent < 1000, "poll_transmit never returns None");
    }
    let config = ep.config().clone();
    assert!(ep.reassembly_bytes() <= config.reassembly.max_bytes);
    assert!(ep.reassembly_reserved_bytes() <= 2 * config.reassembly.max_bytes);
    assert!(ep.reassembly_partials() <= config.reassembly.max_partials);
    assert!(ep.peer_count() <= config.max_peers);
    assert!(ep.queued_events() <= config.max_events);
    // Announced times and counts are bounded: network time stays within the largest time a
    // scheduler accepts (2^62 us) plus the time since, and no cycle exceeds 1024 slots.
    let limit = (1u64 << 62) + now.as_micros() + 1_000_000;
    assert!(
        ep.network_time(now) <= limit,
        "network time {}",
        ep.network_time(now)
    );
    assert!(ep.scheduler_status(now).cycle_slots <= 1024);
    let s = ep.stats();
    // Accepted datagrams may still be dropped later (redundant, stale): hence >=.
    assert!(s.datagrams_accepted + s.drops.total() >= s.datagrams_received);
    std::iter::from_fn(|| ep.poll_event()).collect()
}
