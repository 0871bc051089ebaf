//! Shared harness code for the fuzz targets: how fuzz input becomes datagrams, and the
//! invariants every target checks after each step.

use covis_protocol::auth::write_datagram;
use covis_protocol::wire::{Header, Kind};
use covis_protocol::{
    Auth, Endpoint, EndpointConfig, Event, Identity, Instant, NodeId, ReassemblyLimits,
    SchedulerKind, SwarmKey,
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
    let identity = Identity {
        node_id: NodeId(1000),
        boot_epoch: 1,
        auth,
    };
    Endpoint::new(fuzz_config(), identity, 0, Instant::ZERO).expect("valid fuzz config")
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

/// Fragments built from fuzz input, with valid framing and CRC (insecure mode), so that
/// the input reaches the reassembler instead of stopping at the checksum. Each record is
/// 8 bytes (node, sequence, index, k, n, shard length / 2, time step, fill) and the
/// counters increase per node.
pub fn crafted_fragments(data: &[u8]) -> Vec<(Instant, Vec<u8>)> {
    let mut counters = [0u64; 4];
    let mut now = 0u64;
    let mut out = Vec::new();
    for r in data.chunks_exact(8) {
        let node = usize::from(r[0] % 4);
        now += u64::from(r[6]) * 1000;
        let header = Header {
            kind: Kind::EmbeddingFragment,
            sealed: false,
            has_schedule: false,
            fragment_index: r[2] % 8,
            data_fragments: r[3] % 8,
            total_fragments: r[4] % 10,
            node_id: node as u32,
            boot_epoch: u64::from(r[0] / 64),
            counter: counters[node],
            sequence: u32::from(r[1] % 16),
        };
        counters[node] += 1;
        let shard: Vec<u8> = (0..usize::from(r[5]) * 2).map(|i| r[7] ^ i as u8).collect();
        let mut d = vec![0u8; 32 + shard.len() + 4];
        if let Some(n) = write_datagram(&Auth::Insecure, &header, &shard, &mut d) {
            d.truncate(n);
            out.push((Instant::from_micros(now), d));
        }
    }
    out
}

/// Feeds one datagram, runs due timeouts, drains events and checks the bounds.
pub fn step(ep: &mut Endpoint, now: Instant, datagram: &[u8]) -> Vec<Event> {
    ep.handle_datagram(now, datagram);
    if ep.poll_timeout().is_some_and(|t| t <= now) {
        ep.handle_timeout(now);
    }
    let config = ep.config().clone();
    assert!(ep.reassembly_bytes() <= config.reassembly.max_bytes);
    assert!(ep.reassembly_reserved_bytes() <= 2 * config.reassembly.max_bytes);
    assert!(ep.reassembly_partials() <= config.reassembly.max_partials);
    assert!(ep.peer_count() <= config.max_peers);
    assert!(ep.queued_events() <= config.max_events);
    let s = ep.stats();
    // Accepted datagrams may still be dropped later (redundant, stale): hence >=.
    assert!(s.datagrams_accepted + s.drops.total() >= s.datagrams_received);
    std::iter::from_fn(|| ep.poll_event()).collect()
}
