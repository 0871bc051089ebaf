#![no_main]
//! A keyed endpoint fed arbitrary datagram sequences (the seed corpus holds real sealed
//! traffic to mutate): no panic, bounds hold, and nothing is delivered twice or out of
//! order per sender.

use std::collections::BTreeMap;

use covis_fuzz::{datagrams, fuzz_key, receiver, step};
use covis_protocol::{Event, Instant};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let mut ep = receiver(fuzz_key());
    let mut newest = BTreeMap::new();
    for (i, d) in datagrams(data).enumerate() {
        let now = Instant::from_micros(i as u64 * 7_000);
        for event in step(&mut ep, now, d) {
            match event {
                Event::EmbeddingReceived(r) => {
                    if let Some(&prev) = newest.get(&r.peer) {
                        assert!(r.sequence > prev, "delivered out of order or twice");
                    }
                    newest.insert(r.peer, r.sequence);
                }
                Event::PeerRestarted { peer } => {
                    newest.remove(&peer);
                }
                _ => {}
            }
        }
    }
});
