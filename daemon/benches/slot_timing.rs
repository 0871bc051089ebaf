//! Slot start error of the transmit path's timer, against plain sleeps.
//!
//! `cargo bench -p covisd --bench slot_timing [-- --samples N --spin-us US]`: waits for
//! N deadlines spaced like TDMA slots (random 2-12 ms apart) with each method and prints
//! the lateness p50, p99 and max in microseconds. `precise` is what the network thread
//! uses (`covisd::sys::sleep_until_precise`: a 1 ns timer slack, `clock_nanosleep` to
//! `spin_us` before the deadline, then a spin).

mod common;
use common::arg;

use std::time::Duration;

use covis_protocol::MicrosHistogram;
use covisd::net::HISTOGRAM_CEILING_US;
use covisd::sys;

/// Deadlines 2-12 ms apart from a fixed-seed xorshift, so every method sees the same gaps.
fn gaps(n: u64) -> Vec<u64> {
    let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
    (0..n)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            2_000_000 + x % 10_000_000
        })
        .collect()
}

fn measure(name: &str, gaps: &[u64], mut wait: impl FnMut(u64)) {
    let mut h = MicrosHistogram::new(HISTOGRAM_CEILING_US);
    for &gap in gaps {
        let deadline = sys::monotonic_ns() + gap;
        wait(deadline);
        let late = sys::monotonic_ns().saturating_sub(deadline);
        h.record(late / 1000);
    }
    println!(
        "{name:<28} samples {:>5}  p50 {:>5} us  p99 {:>5} us  max {:>6} us",
        h.count(),
        h.quantile(0.5),
        h.quantile(0.99),
        h.max()
    );
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let n = arg(&args, "--samples", 2000);
    let spin_us = arg(&args, "--spin-us", 150);
    let g = gaps(n);
    sys::set_precise_timer_slack();
    measure(&format!("precise (spin {spin_us} us)"), &g, |d| {
        sys::sleep_until_precise(d, spin_us * 1000);
    });
    measure("clock_nanosleep, no spin", &g, |d| {
        sys::sleep_until_precise(d, 0);
    });
    measure("std::thread::sleep", &g, |d| {
        let now = sys::monotonic_ns();
        std::thread::sleep(Duration::from_nanos(d.saturating_sub(now)));
    });
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_time()
        .build()
        .expect("tokio runtime");
    measure("tokio::time::sleep", &g, |d| {
        let now = sys::monotonic_ns();
        let wait = Duration::from_nanos(d.saturating_sub(now));
        rt.block_on(async { tokio::time::sleep(wait).await });
    });
}
