#![no_main]
//! The reassembler and the schedulers through insecure endpoints, fed well-framed
//! fragments and beacons with arbitrary fields, schedule blocks, shard sizes, senders and
//! timing (announced times, counters and capture times up to `u64::MAX`): no panic, bounds
//! hold, and whatever is delivered is a valid, finite embedding, captured within the
//! freshness bounds where the scheduler keeps a team clock.

use covis_fuzz::{crafted_fragments, receiver_with, step};
use covis_protocol::{Auth, Dtype, Embedding, Event, ModelId, SchedulerKind};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&which, data)) = data.split_first() else {
        return;
    };
    let scheduler = SchedulerKind::ALL[usize::from(which) % SchedulerKind::ALL.len()];
    let mut ep = receiver_with(Auth::Insecure, scheduler);
    let own = Embedding::new(
        0,
        0,
        ModelId::new("fuzz").unwrap(),
        Dtype::F16,
        4,
        4,
        Vec::new(),
        vec![0; 32],
    )
    .unwrap();
    for (i, (now, d)) in crafted_fragments(data).into_iter().enumerate() {
        if i % 4 == 0 {
            // A crafted `now` may put the capture time out of range: refused, never a panic.
            let _ = ep.publish(now, own.clone());
        }
        for event in step(&mut ep, now, &d) {
            if let Event::EmbeddingReceived(r) = event {
                let e = &r.embedding;
                let n = usize::from(e.rows()) * usize::from(e.features()) * e.dtype().size();
                assert_eq!(e.tensor().len(), n);
                assert!(e.is_finite(), "a non-finite tensor delivered");
                if scheduler == SchedulerKind::Tdma {
                    let network = ep.network_time(now);
                    let age = network.abs_diff(e.capture_time_us());
                    assert!(
                        age <= 1_000_000,
                        "capture time outside the bounds delivered"
                    );
                }
            }
        }
    }
});
