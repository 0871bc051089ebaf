//! Eight daemons (four in a debug build) through `covis-air` (in-process hub, simulated 5 GHz channel at
//! 6 Mbit/s), each fed 15 embeddings a second through its local API: goodput and
//! efficiency E = G / B(N) in real time, as docs/simulator.md ("Metrics") defines them. The test asserts a
//! loose bound (wall-clock, shared CPUs); `COVISD_SWARM_SECS` lengthens the measured
//! window (default 10 s) for the figure in docs/benchmarks.md:
//! `COVISD_SWARM_SECS=30 cargo test --release -p covisd --test air_swarm -- --nocapture`.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use covis_protocol::airtime::Phy;
use covis_protocol::{EndpointConfig, NOMINAL_MESSAGE_LEN};
use covis_tests::*;

/// Daemons in the swarm: 8, or 4 in a debug build (eight unoptimised daemons and the
/// unoptimised in-process hub overload two shared cores); `COVISD_SWARM_NODES` overrides.
fn nodes() -> u32 {
    std::env::var("COVISD_SWARM_NODES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(if cfg!(debug_assertions) { 4 } else { 8 })
}

/// UDP payload sizes of one embedding message of `m` bytes as the endpoint cuts it
/// (docs/protocol.md, "Cutting a message into fragments"): sealed, TDMA schedule budget,
/// the first datagram carrying a schedule block with `reports` reception reports.
fn datagram_sizes(c: &EndpointConfig, m: usize, reports: usize) -> Vec<usize> {
    const HEADER: usize = 32;
    const TAG: usize = 16;
    let budget = 19 + 6 * 16;
    let room = (c.max_datagram_payload - HEADER - TAG - budget) & !1;
    let k = m.div_ceil(room);
    let shard = m.div_ceil(k).next_multiple_of(2);
    let n = k + usize::from(c.parity_fragments);
    (0..n)
        .map(|i| HEADER + shard + TAG + if i == 0 { 19 + 6 * reports.min(16) } else { 0 })
        .collect()
}

#[test]
fn daemons_share_the_air_efficiently() {
    let n_nodes = nodes();
    let secs: u64 = std::env::var("COVISD_SWARM_SECS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(10);
    let warmup = Duration::from_secs(5);
    let (dir, key) = keyed_dir("swarm", 0x55);
    let port = start_hub(secs + 40);
    let daemons: Vec<Daemon> = (1..=n_nodes)
        .map(|n| Daemon::start(&dir, &format!("d{n}"), &air_config(port, n, &key)))
        .collect();
    let stop = Arc::new(AtomicBool::new(false));
    let feeders: Vec<_> = daemons
        .iter()
        .enumerate()
        .map(|(i, d)| {
            let mut c = d.client();
            let stop = Arc::clone(&stop);
            std::thread::spawn(move || {
                let period = Duration::from_micros(66_667);
                let mut next = Instant::now() + period.mul_f64(i as f64 / f64::from(n_nodes));
                let mut k = 0;
                while !stop.load(Ordering::Relaxed) {
                    std::thread::sleep(next.saturating_duration_since(Instant::now()));
                    publish(&mut c, &tensor(i as u32 + 1, k));
                    k += 1;
                    next += period;
                }
            })
        })
        .collect();
    std::thread::sleep(warmup);
    let received = |ds: &[Daemon]| -> u64 {
        ds.iter()
            .map(|d| stat(&d.status(), &["stats", "embeddings_received"]))
            .sum()
    };
    let cpu = |ds: &[Daemon]| -> f64 { ds.iter().map(|d| cpu_seconds(d.child.id())).sum() };
    let (r0, c0, t0) = (received(&daemons), cpu(&daemons), Instant::now());
    std::thread::sleep(Duration::from_secs(secs));
    let (r1, c1, t1) = (received(&daemons), cpu(&daemons), Instant::now());
    let rss_kib = daemons
        .iter()
        .map(|d| rss_kib(d.child.id()))
        .max()
        .unwrap_or(0);
    stop.store(true, Ordering::Relaxed);
    for f in feeders {
        f.join().unwrap();
    }
    // T_emb: the datagrams of a 128 x 24 f16 embedding as the endpoint cuts them, each
    // with DIFS and the mean backoff.
    let phy = Phy::default();
    let sizes = datagram_sizes(
        &EndpointConfig::default(),
        NOMINAL_MESSAGE_LEN,
        n_nodes as usize - 1,
    );
    let t_emb_us: f64 = sizes
        .iter()
        .map(|&s| phy.udp_airtime_us(s) as f64 + phy.mean_access_us())
        .sum();
    let capacity = 1e6 / t_emb_us;
    let bound = (15.0 * f64::from(n_nodes)).min(capacity);
    let goodput = (r1 - r0) as f64 / (t1 - t0).as_secs_f64() / f64::from(n_nodes - 1);
    let efficiency = goodput / bound;
    let mut slot_p99 = Vec::new();
    let mut conflicts = 0;
    for d in &daemons {
        let s = d.status();
        slot_p99.push(stat(&s, &["slot_timing", "p99_us"]));
        eprintln!(
            "node {}: send {} Hz, scheduler {}, warnings {}",
            s["node_id"], s["send_rate_hz"], s["scheduler"], s["warnings"]
        );
        conflicts += stat(&s, &["scheduler", "conflicts"]);
    }
    eprintln!(
        "air swarm N={n_nodes}: datagrams {sizes:?}; {secs} s measured after {warmup:?} warm-up; T_emb {:.2} ms, C {capacity:.1}/s, \
         B(N) {bound:.1}/s, G {goodput:.1}/s, E {efficiency:.3}; slot start p99 per daemon {slot_p99:?} us; \
         conflicts {conflicts}; daemon CPU {:.1} us per received embedding (all work included), \
         largest RSS {rss_kib} KiB",
        t_emb_us / 1e3,
        (c1 - c0) * 1e6 / (r1 - r0) as f64,
    );
    // Loose: wall-clock on shared CPUs. A debug build (daemons and the in-process hub
    // unoptimised) nearly fills two cores at N = 8; the release figure is in
    // docs/benchmarks.md.
    let floor = if cfg!(debug_assertions) { 0.3 } else { 0.6 };
    assert!(efficiency > floor, "efficiency {efficiency:.3}");
}

/// User plus system CPU time of a process, seconds (/proc/PID/stat fields 14 and 15).
fn cpu_seconds(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
    // The command name may hold spaces: fields start after the closing parenthesis.
    let rest = &stat[stat.rfind(')').unwrap() + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f[11].parse::<f64>().unwrap() + f[12].parse::<f64>().unwrap();
    // SAFETY: sysconf has no preconditions.
    ticks / unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64
}

/// Resident memory of a process in KiB (VmRSS).
fn rss_kib(pid: u32) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap_or(0)
}
