//! Cost of one 6 KiB embedding (128 x 24 f16) through the endpoint, each way.
//!
//! `send`: publish, fragment (and parity), seal every datagram. `receive`: open, check and
//! reassemble every datagram, decode the message, deliver the event. `aead_alone`: ring's
//! ChaCha20-Poly1305 as the endpoint calls it (a 32-byte header as associated data) over the
//! bytes one embedding's m = 0 datagrams encrypt, five shards of 1236: the floor under
//! `send_m0` and `receive_m0` on the machine (the endpoint's subkeys are cached).
//! Run: `cargo bench -p covis-protocol --bench endpoint`.
#![allow(missing_docs)] // criterion's macros generate undocumented items

use criterion::{criterion_group, criterion_main, BatchSize, Criterion, Throughput};

#[path = "../tests/common/mod.rs"]
mod common;

use common::{covis_embedding as embedding, endpoint_with, key, naive};
use covis_protocol::{Endpoint, EndpointConfig, Instant};
use ring::aead::{Aad, LessSafeKey, Nonce, UnboundKey, CHACHA20_POLY1305};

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

/// The AEAD alone over one embedding's worth of datagram bodies, seal and open.
fn aead_alone(c: &mut Criterion) {
    const BODIES: usize = 5;
    const BODY_LEN: usize = 1236;
    let key = LessSafeKey::new(UnboundKey::new(&CHACHA20_POLY1305, &[7; 32]).expect("key"));
    let nonce = |i: usize| Nonce::assume_unique_for_key([i as u8; 12]);
    let mut group = c.benchmark_group("aead_alone");
    group.throughput(Throughput::Bytes((BODIES * BODY_LEN) as u64));
    let mut bodies = vec![vec![0x3cu8; BODY_LEN]; BODIES];
    group.bench_function("seal_5x1236", |b| {
        b.iter(|| {
            let mut tags = 0u8;
            for (i, body) in bodies.iter_mut().enumerate() {
                let tag = key
                    .seal_in_place_separate_tag(nonce(i), Aad::from([0u8; 32]), body)
                    .expect("seal");
                tags ^= tag.as_ref()[0];
            }
            tags
        })
    });
    let sealed: Vec<Vec<u8>> = (0..BODIES)
        .map(|i| {
            let mut body = vec![0x3cu8; BODY_LEN];
            key.seal_in_place_append_tag(nonce(i), Aad::from([0u8; 32]), &mut body)
                .expect("seal");
            body
        })
        .collect();
    // In place, as ring opens: the copies are made outside the timing.
    group.bench_function("open_5x1236_in_place", |b| {
        b.iter_batched(
            || sealed.clone(),
            |mut bodies| {
                let mut opened = 0;
                for (i, body) in bodies.iter_mut().enumerate() {
                    let plain = key
                        .open_in_place(nonce(i), Aad::from([0u8; 32]), body)
                        .expect("open");
                    opened += plain.len();
                }
                opened
            },
            BatchSize::SmallInput,
        )
    });
    // Copied into a scratch buffer first, as the endpoint does (its datagrams are borrowed).
    let mut scratch = sealed.clone();
    group.bench_function("open_5x1236", |b| {
        b.iter(|| {
            let mut opened = 0;
            for (i, (from, to)) in sealed.iter().zip(scratch.iter_mut()).enumerate() {
                to.copy_from_slice(from);
                let plain = key
                    .open_in_place(nonce(i), Aad::from([0u8; 32]), to)
                    .expect("open");
                opened += plain.len();
            }
            opened
        })
    });
    group.finish();
}

criterion_group!(benches, bench, aead_alone);
criterion_main!(benches);
