//! Cost of one 6 KiB embedding (128 x 24 f16) through the endpoint, each way.
//!
//! `send`: publish, fragment (and parity), seal every datagram. `receive`: open, check and
//! reassemble every datagram, decode the message, deliver the event.
//! Run: `cargo bench -p covis-protocol --bench endpoint`.
#![allow(missing_docs)] // criterion's macros generate undocumented items

use criterion::{criterion_group, criterion_main, BatchSize, Criterion, Throughput};

#[path = "../tests/common/mod.rs"]
mod common;

use common::{covis_embedding as embedding, endpoint_with, key, naive};
use covis_protocol::{Endpoint, EndpointConfig, Instant};

fn endpoint(node: u32, parity: u8) -> Endpoint {
    let config = EndpointConfig {
        parity_fragments: parity,
        ..naive()
    };
    endpoint_with(node, u64::from(node), key(9), config)
}

fn send_all(ep: &mut Endpoint, now: Instant, buf: &mut [u8], out: &mut Vec<Vec<u8>>) {
    out.clear();
    while let Some(n) = ep.poll_transmit(now, buf) {
        out.push(buf[..n].to_vec());
    }
}

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("embedding_6KiB");
    group.throughput(Throughput::Elements(1));
    for parity in [0u8, 1] {
        let mut tx = endpoint(1, parity);
        let mut buf = vec![0u8; 1400];
        let e = embedding(1);
        group.bench_function(format!("send_m{parity}"), |b| {
            b.iter_batched(
                || e.clone(),
                |e| {
                    tx.publish(Instant::ZERO, e).expect("publish");
                    let mut n = 0;
                    while let Some(len) = tx.poll_transmit(Instant::ZERO, &mut buf) {
                        n += len;
                    }
                    n
                },
                BatchSize::SmallInput,
            )
        });

        // Pre-sealed traffic: a long run of embeddings with increasing counters.
        let mut sender = endpoint(2, parity);
        let mut datagrams = Vec::new();
        let mut one = Vec::new();
        for i in 0..2_000u64 {
            // Capture times are i x 66 666 us: publish when they are taken.
            let at = Instant::from_micros(i * 66_666);
            sender.publish(at, embedding(i)).expect("publish");
            send_all(&mut sender, at, &mut buf, &mut one);
            datagrams.push(one.clone());
        }
        let mut rx = endpoint(3, parity);
        let mut next = 0usize;
        group.bench_function(format!("receive_m{parity}"), |b| {
            b.iter(|| {
                let now = Instant::from_micros(next as u64 * 66_000);
                for d in &datagrams[next % datagrams.len()] {
                    rx.handle_datagram(now, d);
                }
                next += 1;
                if next.is_multiple_of(datagrams.len()) {
                    rx = endpoint(3, parity); // counters start over: a fresh receiver
                }
                rx.poll_event()
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
