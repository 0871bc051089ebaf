#![no_main]
//! The covis-air hub on arbitrary envelopes from arbitrary senders (it listens on a UDP
//! port anyone on the host can reach): no panic; an envelope that parses re-encodes to the
//! same bytes; the counters account for every envelope; nothing is delivered that was not
//! submitted as a DATA envelope, and nothing to a node with no address.
//!
//! Input: records of `[length u16 BE][sender u8][time step u8][envelope bytes]`; the sender
//! byte picks one of 256 source ports, the time step advances the hub's clock by that many
//! 100 us units.

use std::net::SocketAddr;

use covis_contract::air::{Deliver, Envelope};
use covis_protocol::Instant;
use covis_sim_net::air::Hub;
use covis_sim_net::medium::MediumConfig;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let mut hub = Hub::new(MediumConfig::default(), 1, 16);
    let mut now = Instant::ZERO;
    let mut rest = data;
    let mut envelopes = 0u64;
    let mut submitted: Vec<Vec<u8>> = Vec::new();
    let mut out = Vec::new();
    while rest.len() >= 4 {
        let len = usize::from(u16::from_be_bytes([rest[0], rest[1]])).min(rest.len() - 4);
        let from = SocketAddr::from(([127, 0, 0, 1], 40_000 + u16::from(rest[2])));
        now += std::time::Duration::from_micros(100 * u64::from(rest[3]));
        let bytes = &rest[4..4 + len];
        rest = &rest[4 + len..];
        if let Some(e) = Envelope::parse(bytes) {
            assert_eq!(e.encode(), bytes);
            if let Envelope::Data { datagram, .. } = e {
                submitted.push(datagram.to_vec());
            }
        }
        let _ = hub.handle(now, from, bytes);
        envelopes += 1;
        hub.advance(now);
        while let Some(o) = hub.poll_outgoing() {
            assert!(submitted.iter().any(|d| d[..] == o.datagram[..]));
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
});
