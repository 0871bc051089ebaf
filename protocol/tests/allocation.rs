//! Once warm, the receive path allocates nothing per datagram: counted with a global
//! allocator that counts, so the result is exact and independent of machine load.

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};

use common::*;
use covis_protocol::{EndpointConfig, Event};

struct Counting;
static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn receive_path_allocates_only_the_delivered_tensor() {
    for parity in [0u8, 1] {
        let config = EndpointConfig {
            parity_fragments: parity,
            ..naive()
        };
        let mut tx = endpoint_with(1, 1, key(1), config.clone());
        let mut rx = endpoint_with(2, 2, key(1), config);
        let traffic: Vec<Vec<Vec<u8>>> = (0..20)
            .map(|i| datagrams_of(&mut tx, at(i * 66), covis_embedding(i)))
            .collect();
        // Warm up: the peer entry, the spare buffer, the event queue, the decoder.
        for (i, d) in traffic[..10].iter().enumerate() {
            let mut d = d.clone();
            if parity > 0 {
                d.remove(1); // exercise recovery too
            }
            deliver(&mut rx, at(i as u64 * 66), &d);
            while rx.poll_event().is_some() {}
        }
        let mut events = Vec::with_capacity(16);
        for (i, d) in traffic[10..].iter().enumerate() {
            let mut d = d.clone();
            if parity > 0 && i % 2 == 0 {
                d.remove(1);
            }
            let before = ALLOCATIONS.load(Ordering::Relaxed);
            deliver(&mut rx, at(660 + i as u64 * 66), &d);
            let after = ALLOCATIONS.load(Ordering::Relaxed);
            // One allocation per embedding (its tensor, handed to the caller), none per
            // datagram.
            assert_eq!(after - before, 1, "parity {parity}, embedding {i}");
            events.extend(std::iter::from_fn(|| rx.poll_event()));
        }
        assert_eq!(events.len(), 10);
        assert!(events
            .iter()
            .all(|e| matches!(e, Event::EmbeddingReceived(_))));
    }
}
