#![no_main]
//! The reassembler through an insecure endpoint, fed well-framed fragments with arbitrary
//! fields, shard sizes, senders and timing: no panic, bounds hold, and whatever is
//! delivered is a valid embedding.

use covis_fuzz::{crafted_fragments, receiver, step};
use covis_protocol::{Auth, Event};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let mut ep = receiver(Auth::Insecure);
    for (now, d) in crafted_fragments(data) {
        for event in step(&mut ep, now, &d) {
            if let Event::EmbeddingReceived(r) = event {
                let e = &r.embedding;
                let n = usize::from(e.rows()) * usize::from(e.features()) * e.dtype().size();
                assert_eq!(e.tensor().len(), n);
            }
        }
    }
});
