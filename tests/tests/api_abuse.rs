//! Hostile local API clients against a live daemon (`docs/local-api.md`, "Limits"): a
//! flood of large frames from clients that never read keeps the daemon's resident memory
//! bounded, and it comes back once they go; idle connections cannot lock a new client out;
//! connections that complete no request, or trickle one, are closed. Each prints what it
//! measured (`cargo test -p covis-tests --test api_abuse -- --nocapture`).

use std::io::{Read, Write};
use std::os::unix::net::UnixStream;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use covis_contract::frame::{self, MAX_PAYLOAD};
use covis_tests::*;
use serde_json::json;

/// A daemon on the loopback interface (it hears only itself): no hub needed.
fn daemon(dir: &TempDir) -> Daemon {
    let key = dir.path("swarm.key");
    write_key(&key, 5);
    Daemon::start(
        dir,
        "abuse",
        &format!(
            "interface = \"lo\"\nnode_id = 9\nport = {}\nkey_file = \"{}\"\n",
            free_udp_port(),
            key.display()
        ),
    )
}

/// The resident memory of process `pid`, MiB (VmRSS in /proc/PID/status).
fn rss_mib(pid: u32) -> f64 {
    let text = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    let kb: f64 = text
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .expect("VmRSS in /proc/PID/status");
    kb / 1024.0
}

/// One flooding client until `stop`: connects, subscribes, then sends `status` requests
/// with a 60 KiB header (an unknown field: each gets an error reply) carrying `payload`
/// bytes, and never reads; reconnects when the daemon closes it.
fn flood(socket: std::path::PathBuf, payload: usize, stop: Arc<AtomicBool>) {
    let subscribe = frame::encode(&json!({"op": "subscribe"}), &[]);
    let padding = "x".repeat(60 << 10);
    let mut request = frame::encode(&json!({"op": "status", "padding": padding}), &[]);
    // The prefix claims `payload` bytes; they follow as zeros.
    request[4..8].copy_from_slice(&(payload as u32).to_be_bytes());
    request.resize(request.len() + payload, 0);
    while !stop.load(Ordering::Relaxed) {
        let Ok(mut s) = UnixStream::connect(&socket) else {
            std::thread::sleep(Duration::from_millis(20));
            continue;
        };
        s.set_write_timeout(Some(Duration::from_millis(200)))
            .unwrap();
        if s.write_all(&subscribe).is_err() {
            continue;
        }
        while !stop.load(Ordering::Relaxed) {
            match s.write_all(&request) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
                Err(_) => break,
            }
        }
    }
}

#[test]
fn sixty_flooding_clients_keep_resident_memory_bounded() {
    let _serial = serial();
    let dir = TempDir::new("api-flood");
    let d = daemon(&dir);
    let pid = d.child.id();
    std::thread::sleep(Duration::from_millis(500));
    let baseline = rss_mib(pid);
    let stop = Arc::new(AtomicBool::new(false));
    // Half send frames near the largest allowed (60 KiB header, 96 KiB payload: together
    // more than the 8 MiB budget), half 1 MiB payloads (refused; they reconnect).
    let clients: Vec<_> = (0..60)
        .map(|i| {
            let (socket, stop) = (d.socket.clone(), Arc::clone(&stop));
            let payload = if i % 2 == 0 { MAX_PAYLOAD } else { 1 << 20 };
            std::thread::spawn(move || flood(socket, payload, stop))
        })
        .collect();
    let start = Instant::now();
    let mut peak = baseline;
    while start.elapsed() < Duration::from_secs(6) {
        peak = peak.max(rss_mib(pid));
        std::thread::sleep(Duration::from_millis(50));
    }
    // Under the flood the daemon still answers (its status client waits its turn).
    let during = d.status();
    stop.store(true, Ordering::Relaxed);
    for c in clients {
        c.join().unwrap();
    }
    let after = eventually(Duration::from_secs(10), || {
        let st = d.status();
        // Only the asking client itself is left.
        (stat(&st, &["api", "clients"]) == 1).then_some(st)
    })
    .expect("the flooding clients' connections are all closed");
    std::thread::sleep(Duration::from_secs(1));
    let settled = rss_mib(pid);
    println!(
        "api flood, 60 clients x {{156 KiB, 1 MiB}} frames for 6 s, never reading: VmRSS \
         baseline {baseline:.1} MiB, peak {peak:.1} MiB, 1 s after they left {settled:.1} MiB; \
         api {}",
        serde_json::Value::Object(after["api"].as_object().unwrap().clone())
    );
    assert!(peak < 64.0, "peak resident memory {peak:.1} MiB");
    assert!(
        settled < baseline + 4.0,
        "resident memory {settled:.1} MiB after the clients left, baseline {baseline:.1} MiB"
    );
    assert!(stat(&after, &["api", "bad_frames"]) > 0, "{after:?}");
    assert!(
        stat(&after, &["api", "request_budget_waits"]) > 0,
        "{after:?}"
    );
    // Only the asking client's own `status` request (15 bytes) is held.
    assert!(stat(&after, &["api", "request_bytes"]) < 64, "{after:?}");
    assert!(stat(&during, &["api", "clients"]) > 30, "{during:?}");
}

#[test]
fn idle_connections_cannot_lock_out_a_new_client_nor_a_subscriber() {
    let _serial = serial();
    let dir = TempDir::new("api-idle");
    let d = daemon(&dir);
    // A subscriber that reads its events, connected before the idle crowd.
    let mut subscriber = d.client();
    subscriber
        .request(&json!({"op": "subscribe", "events": ["stats"]}), &[])
        .unwrap();
    let idle: Vec<UnixStream> = (0..70)
        .map(|_| UnixStream::connect(&d.socket).unwrap())
        .collect();
    let start = Instant::now();
    let st = d.status();
    let waited = start.elapsed();
    println!("70 idle connections: a new client's status reply took {waited:?}");
    assert!(waited < Duration::from_secs(2), "{waited:?}");
    assert!(stat(&st, &["api", "clients"]) <= 64, "{st:?}");
    // 70 idle + the subscriber + the status client = 72 at a limit of 64.
    assert!(stat(&st, &["api", "evicted"]) >= 8, "{st:?}");
    assert_eq!(stat(&st, &["api", "refused"]), 0, "{st:?}");
    // The subscriber kept its connection: its next stats event arrives.
    let event = subscriber.read().unwrap().expect("a stats event");
    assert_eq!(event.header["event"], "stats");
    drop(idle);
}

/// Reads until the daemon closes `s` (or 20 s pass); returns when, and the last bytes.
fn wait_closed(mut s: UnixStream) -> (Duration, Vec<u8>) {
    let start = Instant::now();
    s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    let mut got = Vec::new();
    let _ = s.read_to_end(&mut got);
    (start.elapsed(), got)
}

#[test]
fn silent_and_trickling_connections_are_closed() {
    let _serial = serial();
    let dir = TempDir::new("api-slow");
    let d = daemon(&dir);
    let silent = UnixStream::connect(&d.socket).unwrap();
    // Slowloris: half a prefix, and a prefix with half a header, then nothing.
    let mut half_prefix = UnixStream::connect(&d.socket).unwrap();
    half_prefix.write_all(&[0, 0]).unwrap();
    let mut half_header = UnixStream::connect(&d.socket).unwrap();
    let status = frame::encode(&json!({"op": "status"}), &[]);
    half_header.write_all(&status[..12]).unwrap();
    let trickling = [half_prefix, half_header].map(|s| std::thread::spawn(|| wait_closed(s)));
    let (silent_after, silent_bytes) = wait_closed(silent);
    for t in trickling {
        let (after, bytes) = t.join().unwrap();
        println!("trickled request closed after {after:?}");
        assert!((4..7).contains(&after.as_secs()), "{after:?}");
        assert!(String::from_utf8_lossy(&bytes).contains("not complete within"));
    }
    println!("silent connection closed after {silent_after:?}");
    assert!(
        (9..12).contains(&silent_after.as_secs()),
        "{silent_after:?}"
    );
    assert!(String::from_utf8_lossy(&silent_bytes).contains("no request within"));
    let st = d.status();
    assert_eq!(stat(&st, &["api", "request_timeouts"]), 2, "{st:?}");
    assert_eq!(stat(&st, &["api", "idle_timeouts"]), 1, "{st:?}");
}
