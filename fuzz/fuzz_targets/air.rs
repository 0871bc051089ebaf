#![no_main]
//! The covis-air hub on arbitrary envelopes from arbitrary senders (it listens on a UDP
//! port anyone on the host can reach): no panic; an envelope that parses re-encodes to the
//! same bytes; the counters account for every envelope; nothing is delivered that was not
//! submitted as a DATA envelope, and nothing to a node with no address; a node's address
//! binding follows the rule of `covis_sim_net::air` exactly (a model of it counts the same
//! refusals, and every DELIVER goes to an address the model bound).
//!
//! Input: records of `[length u16 BE][sender u8][time step u8][envelope bytes]`; the sender
//! byte picks one of 256 source ports, the time step advances the hub's clock by that many
//! 100 us units.

use std::collections::HashMap;
use std::net::SocketAddr;

use covis_contract::air::{Deliver, Envelope};
use covis_protocol::Instant;
use covis_sim_net::air::{Hub, BINDING_TTL};
use covis_sim_net::medium::MediumConfig;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let mut hub = Hub::new(MediumConfig::default(), 1, 16);
    let mut now = Instant::ZERO;
    let mut rest = data;
    let mut envelopes = 0u64;
    let mut submitted: Vec<Vec<u8>> = Vec::new();
    let mut out = Vec::new();
    // The model: node -> bound address and when it was last heard (None: no address yet).
    let mut bound: HashMap<u32, Option<(SocketAddr, Instant)>> = HashMap::new();
    let mut refused = 0u64;
    while rest.len() >= 4 {
        let len = usize::from(u16::from_be_bytes([rest[0], rest[1]])).min(rest.len() - 4);
        let from = SocketAddr::from(([127, 0, 0, 1], 40_000 + u16::from(rest[2])));
        now += std::time::Duration::from_micros(100 * u64::from(rest[3]));
        let bytes = &rest[4..4 + len];
        rest = &rest[4 + len..];
        if let Some(e) = Envelope::parse(bytes) {
            assert_eq!(e.encode(), bytes);
            let (node, speaks) = match e {
                Envelope::Data { node, .. } | Envelope::Hello { node } => (Some(node), true),
                Envelope::Position { node, .. } => (Some(node), false),
                Envelope::Stats => (None, false),
            };
            let mut accepted = true;
            if let Some(node) = node.filter(|n| bound.contains_key(n) || bound.len() < 16) {
                let entry = bound.entry(node).or_insert(None);
                match *entry {
                    Some((addr, heard))
                        if speaks
                            && addr != from
                            && now.saturating_duration_since(heard) < BINDING_TTL =>
                    {
                        refused += 1;
                        accepted = false;
                    }
                    _ if speaks => *entry = Some((from, now)),
                    _ => {}
                }
            }
            if let (Envelope::Data { datagram, .. }, true) = (e, accepted) {
                submitted.push(datagram.to_vec());
            }
        }
        let _ = hub.handle(now, from, bytes);
        envelopes += 1;
        hub.advance(now);
        while let Some(o) = hub.poll_outgoing() {
            assert!(submitted.iter().any(|d| d[..] == o.datagram[..]));
            assert!(bound.values().any(|b| b.map(|(a, _)| a) == Some(o.to)));
            Deliver {
                from: o.from,
                arrival_us: o.due.as_micros(),
                datagram: &o.datagram,
            }
            .encode_into(&mut out);
            assert_eq!(
                Deliver::parse(&out).map(|d| d.datagram),
                Some(&o.datagram[..])
            );
        }
    }
    assert_eq!(hub.stats().envelopes, envelopes);
    assert_eq!(hub.stats().address_refused, refused);
});
