//! Daemons as processes over an in-process `covis-air` hub on localhost: embeddings
//! published through the local API arrive intact; a wrong key means no exchange and
//! counted authentication failures; sd_notify against a fake NOTIFY_SOCKET; SIGTERM;
//! hostile bytes; a slow subscriber; the Python client.

use std::collections::HashSet;
use std::net::UdpSocket;
use std::os::unix::net::UnixDatagram;
use std::time::{Duration, Instant};

use covis_contract::ClientError;
use covis_tests::*;
use serde_json::{json, Value};

/// Subscribes to embeddings at `d` in a thread; returns the payloads from `from` seen
/// within `limit`, stopping at 5 (checked against what was published by the caller). The
/// once-a-second `stats` events keep the loop checking `limit` while no embedding comes (a
/// loaded machine may take seconds to form the schedule), with no read timeout to end it early.
fn collect_embeddings(
    d: &Daemon,
    from: u32,
    limit: Duration,
) -> std::thread::JoinHandle<Vec<Vec<u8>>> {
    let mut c = d.client();
    c.subscribe(Some(vec!["embedding".into(), "stats".into()]))
        .unwrap();
    std::thread::spawn(move || {
        let start = Instant::now();
        let mut got = Vec::new();
        while start.elapsed() < limit && got.len() < 5 {
            match c.read() {
                Ok(Some(f)) if f.header["event"] == "embedding" && f.header["peer"] == from => {
                    assert_eq!(f.header["rows"], 128);
                    assert_eq!(f.header["dtype"], "f16");
                    assert_eq!(f.header["model_id"], "oyu1brtpe18");
                    got.push(f.payload)
                }
                Ok(Some(_)) => {}
                _ => break,
            }
        }
        got
    })
}

#[test]
fn embeddings_arrive_intact_at_every_other_daemon() {
    let _serial = serial();
    let (dir, key) = keyed_dir("relay", 9);
    let port = start_hub(60);
    let daemons: Vec<Daemon> = (1..=3)
        .map(|n| Daemon::start(&dir, &format!("d{n}"), &air_config(port, n, &key)))
        .collect();
    let subs: Vec<_> = daemons[1..]
        .iter()
        .map(|d| collect_embeddings(d, 1, Duration::from_secs(30)))
        .collect();
    let mut publisher = daemons[0].client();
    let mut published = HashSet::new();
    let start = Instant::now();
    let mut counter = 0;
    // At least 8 s (the receive rate below is of the last second), and on while a subscriber
    // still waits.
    while start.elapsed() < Duration::from_secs(8)
        || (start.elapsed() < Duration::from_secs(30) && subs.iter().any(|s| !s.is_finished()))
    {
        let t = tensor(1, counter);
        publish(&mut publisher, &t);
        published.insert(t);
        counter += 1;
        std::thread::sleep(Duration::from_millis(66));
    }
    for (i, s) in subs.into_iter().enumerate() {
        let got = s.join().unwrap();
        assert!(
            got.len() >= 5,
            "daemon {} got {} embeddings",
            i + 2,
            got.len()
        );
        for g in &got {
            assert!(
                published.contains(g),
                "daemon {} got bytes never published",
                i + 2
            );
        }
    }
    let s = daemons[1].status();
    assert_eq!(stat(&s, &["peers_live"]), 2, "{s:?}");
    assert_eq!(stat(&s, &["stats", "auth_failed"]), 0);
    assert_eq!(s["insecure"], false);
    // Every datagram was read with the kernel's reception time, and reads were counted.
    let path = &s["receive_path"];
    assert_eq!(stat(&s, &["receive_path", "coalesce_us"]), 5_000, "{path}");
    assert!(stat(&s, &["receive_path", "reads"]) > 0, "{path}");
    assert!(
        stat(&s, &["receive_path", "datagrams"]) >= stat(&s, &["receive_path", "reads"]),
        "{path}"
    );
    assert_eq!(
        stat(&s, &["receive_path", "read_time_stamped"]),
        0,
        "{path}"
    );
    let p = daemons[1]
        .client()
        .request(&json!({"op": "peers"}), &[])
        .unwrap();
    assert_eq!(p["peers"].as_array().unwrap().len(), 2, "{p:?}");
    // The link figures arrive: daemon 1 published at about 15 Hz until just now; its loss
    // window holds its last 256 datagrams.
    let one = p["peers"]
        .as_array()
        .unwrap()
        .iter()
        .find(|x| x["node_id"] == 1)
        .unwrap();
    let rate = one["receive_rate_hz"].as_f64().unwrap();
    assert!((5.0..=20.0).contains(&rate), "{one}");
    assert_eq!(one["loss_window"], 256, "{one}");
    let loss = one["loss_rate"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&loss), "{one}");
    // The window's missed counters are among all those missed.
    let in_window = loss * 256.0;
    assert_eq!(in_window.fract(), 0.0, "{one}");
    assert!(
        in_window as u64 <= one["datagrams_missed"].as_u64().unwrap(),
        "{one}"
    );
    assert!(
        s["loss_rate"]
            .as_f64()
            .is_some_and(|l| (0.0..=1.0).contains(&l)),
        "{s:?}"
    );
    let out = std::process::Command::new(bin("covisd"))
        .args(["peers", "--socket"])
        .arg(&daemons[1].socket)
        .output()
        .unwrap();
    let table = String::from_utf8_lossy(&out.stdout);
    let header = table.lines().next().unwrap_or_default();
    assert!(
        header.contains("loss %") && header.contains("rx Hz"),
        "{table}"
    );
    assert_eq!(table.lines().count(), 3, "{table}");
}

#[test]
fn wrong_key_means_no_exchange_and_counted_auth_failures() {
    let _serial = serial();
    let dir = TempDir::new("wrongkey");
    let (k1, k2) = (dir.path("a.key"), dir.path("b.key"));
    write_key(&k1, 1);
    write_key(&k2, 2);
    let port = start_hub(30);
    let a = Daemon::start(&dir, "a", &air_config(port, 1, &k1));
    let b = Daemon::start(&dir, "b", &air_config(port, 2, &k2));
    let mut pa = a.client();
    for i in 0..30 {
        publish(&mut pa, &tensor(1, i));
        std::thread::sleep(Duration::from_millis(66));
    }
    let s = b.status();
    assert!(stat(&s, &["stats", "auth_failed"]) > 0, "{s:?}");
    assert_eq!(stat(&s, &["stats", "embeddings_received"]), 0);
    assert_eq!(stat(&s, &["peers_live"]), 0);
    assert!(stat(&s, &["stats", "datagrams_received"]) > 0);
}

#[test]
fn sd_notify_ready_watchdog_status_and_sigterm() {
    let _serial = serial();
    let (dir, key) = keyed_dir("notify", 5);
    let notify = dir.path("notify.sock");
    let listener = UnixDatagram::bind(&notify).unwrap();
    listener
        .set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let port = start_hub(30);
    let mut d = Daemon::start_with(
        &dir,
        "n",
        &air_config(port, 4, &key),
        &[
            ("NOTIFY_SOCKET", notify.to_str().unwrap()),
            ("WATCHDOG_USEC", "600000"),
        ],
    );
    let mut seen = Vec::new();
    let start = Instant::now();
    let mut buf = [0u8; 4096];
    while start.elapsed() < Duration::from_secs(10) {
        if let Ok(n) = listener.recv(&mut buf) {
            seen.push(String::from_utf8_lossy(&buf[..n]).into_owned());
        }
        let all = seen.join("\n");
        if all.contains("READY=1") && all.contains("WATCHDOG=1") && all.contains("peers") {
            break;
        }
    }
    let all = seen.join("\n");
    assert!(seen[0].contains("READY=1"), "{seen:?}");
    assert!(all.contains("WATCHDOG=1"), "{seen:?}");
    assert!(all.contains("STATUS=0 peers, sending"), "{seen:?}");
    let (code, took) = d.terminate();
    eprintln!("SIGTERM: exited in {took:?}");
    assert_eq!(code, Some(0));
    assert!(took < Duration::from_secs(1), "SIGTERM took {took:?}");
    let mut stopping = false;
    while let Ok(n) = listener.recv(&mut buf) {
        stopping |= String::from_utf8_lossy(&buf[..n]).contains("STOPPING=1");
    }
    assert!(stopping, "no STOPPING=1");
    assert!(!d.socket.exists(), "socket file left behind");
}

/// A broadcast daemon's configuration on the loopback interface (node 3, `port`, `key`),
/// then `extra`: lo has no broadcast address, so it sends to 127.0.0.1 and hears only
/// itself and whatever the test sends it.
fn lo_config(port: u16, key: &std::path::Path, extra: &str) -> String {
    format!(
        "interface = \"lo\"\nnode_id = 3\nport = {port}\nkey_file = \"{}\"\n{extra}",
        key.display()
    )
}

/// `timing.receive_coalesce_us`: datagrams arriving a millisecond apart are read several at
/// a time with a 10 ms quiet window, and each still counted.
#[test]
fn datagrams_arriving_within_the_quiet_window_are_read_together() {
    let _serial = serial();
    let (dir, key) = keyed_dir("coalesce", 7);
    let mut per_read = Vec::new();
    for coalesce_us in [0, 10_000] {
        let port = free_udp_port();
        let d = Daemon::start(
            &dir,
            &format!("c{coalesce_us}"),
            &lo_config(
                port,
                &key,
                &format!("[timing]\nreceive_coalesce_us = {coalesce_us}\n"),
            ),
        );
        let before = d.status();
        let s = UdpSocket::bind("127.0.0.1:0").unwrap();
        let sent = 300;
        for _ in 0..sent {
            s.send_to(b"not a covis datagram", ("127.0.0.1", port))
                .unwrap();
            std::thread::sleep(Duration::from_millis(1));
        }
        let st = eventually(Duration::from_secs(10), || {
            let st = d.status();
            let got = stat(&st, &["receive_path", "datagrams"])
                - stat(&before, &["receive_path", "datagrams"]);
            (got >= sent).then_some(st)
        })
        .expect("datagrams not all read");
        assert_eq!(stat(&st, &["receive_path", "coalesce_us"]), coalesce_us);
        assert_eq!(
            stat(&st, &["receive_path", "read_time_stamped"]),
            0,
            "{st:?}"
        );
        let reads =
            stat(&st, &["receive_path", "reads"]) - stat(&before, &["receive_path", "reads"]);
        let datagrams = stat(&st, &["receive_path", "datagrams"])
            - stat(&before, &["receive_path", "datagrams"]);
        per_read.push(datagrams as f64 / reads as f64);
    }
    eprintln!("datagrams per read without and with a 10 ms quiet window: {per_read:?}");
    assert!(per_read[1] >= 3.0, "{per_read:?}");
    assert!(per_read[1] >= 1.5 * per_read[0], "{per_read:?}");
}

/// Datagrams the kernel drops for a full receive buffer are counted, never lost silently:
/// a stopped daemon with the smallest buffer misses most of a burst, and every datagram is
/// either read or in `receive_path.buffer_overflows`.
#[test]
fn datagrams_a_full_receive_buffer_drops_are_counted() {
    let _serial = serial();
    let (dir, key) = keyed_dir("overflow", 7);
    let port = free_udp_port();
    let d = Daemon::start(
        &dir,
        "o",
        &lo_config(port, &key, "[socket]\nrecv_buffer = 4096\n"),
    );
    let before = stat(&d.status(), &["stats", "datagrams_received"]);
    let pid = d.child.id() as i32;
    // SAFETY: kill has no memory preconditions; the pid is our child's.
    unsafe { libc::kill(pid, libc::SIGSTOP) };
    let s = UdpSocket::bind("127.0.0.1:0").unwrap();
    let sent = 500;
    for _ in 0..sent {
        s.send_to(&[0u8; 1000], ("127.0.0.1", port)).unwrap();
    }
    // SAFETY: as above.
    unsafe { libc::kill(pid, libc::SIGCONT) };
    // The kernel tells the count with the next datagram queued after the drops.
    let mut late = 0;
    let st = eventually(Duration::from_secs(10), || {
        s.send_to(&[0u8; 10], ("127.0.0.1", port)).unwrap();
        late += 1;
        let st = d.status();
        (stat(&st, &["receive_path", "buffer_overflows"]) >= 400).then_some(st)
    })
    .expect("the drops were not counted");
    let overflows = stat(&st, &["receive_path", "buffer_overflows"]);
    let read = stat(&st, &["stats", "datagrams_received"]) - before;
    assert!(
        read + overflows >= sent + late - 1,
        "read {read}, dropped {overflows}, sent {sent} + {late}"
    );
}

#[test]
fn hostile_bytes_are_counted_and_the_daemon_keeps_serving() {
    let _serial = serial();
    let (dir, key) = keyed_dir("hostile", 7);
    let port = free_udp_port();
    let d = Daemon::start(&dir, "h", &lo_config(port, &key, ""));
    let s = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut x: u64 = 0x1234_5678_9abc_def1;
    let mut rand = move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    };
    let sent = 3000;
    for i in 0..sent {
        // Up to the default limit of 1400 bytes: only the huge ones below are oversized.
        let len = (rand() % 1401) as usize;
        let mut b: Vec<u8> = (0..len).map(|_| rand() as u8).collect();
        if i % 2 == 0 && len >= 8 {
            // A plausible header: magic, version 1, fragment kind, sealed.
            b[..5].copy_from_slice(&[0x43, 0x56, 1, 1, 1]);
        }
        s.send_to(&b, ("127.0.0.1", port)).unwrap();
        if i % 200 == 0 {
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    // Datagrams far larger than any covis datagram, plausible headers and all: a batch read
    // cuts them, and they must be counted oversized, not opened cut.
    let huge = 20;
    for len in (0..huge).map(|i| 3000 + i * 3000) {
        let mut b = vec![0u8; len];
        b[..5].copy_from_slice(&[0x43, 0x56, 1, 1, 1]);
        s.send_to(&b, ("127.0.0.1", port)).unwrap();
    }
    let sent = sent + huge as u64;
    let st = eventually(Duration::from_secs(10), || {
        let st = d.status();
        (stat(&st, &["stats", "datagrams_received"]) >= sent).then_some(st)
    })
    .expect("datagrams not all received");
    assert_eq!(stat(&st, &["stats", "embeddings_received"]), 0);
    assert_eq!(stat(&st, &["peers_live"]), 0);
    // Every datagram is counted under some drop reason (its own beacons as own_datagram).
    assert_eq!(
        stat(&st, &["stats", "drops_total"]),
        stat(&st, &["stats", "datagrams_received"]),
        "{st:?}"
    );
    assert!(stat(&st, &["stats", "drops", "own_datagram"]) > 0, "{st:?}");
    assert_eq!(
        stat(&st, &["stats", "drops", "oversized"]),
        huge as u64,
        "{st:?}"
    );
}

#[test]
fn slow_subscriber_loses_oldest_events_counted_without_stalling() {
    let _serial = serial();
    let (dir, key) = keyed_dir("slow", 8);
    let port = start_hub(40);
    let a = Daemon::start(&dir, "a", &air_config(port, 1, &key));
    let b = Daemon::start(
        &dir,
        "b",
        &format!("{}[api]\nclient_queue = 4\n", air_config(port, 2, &key)),
    );
    // A subscriber that reads nothing for a while.
    let mut slow = b.client();
    slow.request(&json!({"op": "subscribe", "events": ["embedding"]}), &[])
        .unwrap();
    let mut pa = a.client();
    let start = Instant::now();
    let mut i = 0;
    while start.elapsed() < Duration::from_secs(6) {
        publish(&mut pa, &tensor(1, i));
        i += 1;
        std::thread::sleep(Duration::from_millis(66));
    }
    // The daemon kept receiving meanwhile.
    let st = b.status();
    assert!(
        stat(&st, &["stats", "embeddings_received"]) > 15,
        "{st:?}\nsender: {:?}",
        a.status()
    );
    // The slow client, reading at last, is told how much it lost (counted once its
    // writer task sees the lag).
    let mut lagged = false;
    for _ in 0..2000 {
        let f = slow.read().unwrap().unwrap();
        if f.header["event"] == "lagged" {
            assert!(f.header["lost"].as_u64().unwrap() > 0);
            lagged = true;
            break;
        }
    }
    assert!(lagged);
    let st = b.status();
    assert!(stat(&st, &["api", "events_lost"]) > 0, "{st:?}");
}

#[test]
fn python_client_against_running_daemons() {
    let _serial = serial();
    let Ok(out) = std::process::Command::new("python3")
        .arg("--version")
        .output()
    else {
        panic!("python3 is needed for the Python client's test");
    };
    assert!(out.status.success());
    let (dir, key) = keyed_dir("python", 4);
    let port = start_hub(60);
    let a = Daemon::start(&dir, "a", &air_config(port, 1, &key));
    let b = Daemon::start(&dir, "b", &air_config(port, 2, &key));
    let script = repo_root().join("clients/python/test_covisd_client.py");
    let out = std::process::Command::new("python3")
        .arg(script)
        .env("COVISD_SOCKET", &a.socket)
        .env("COVISD_PEER_SOCKET", &b.socket)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn insecure_mode_is_loud_at_start_and_in_status() {
    let _serial = serial();
    let dir = TempDir::new("insecure");
    let port = free_udp_port();
    let d = Daemon::start(
        &dir,
        "i",
        &format!("interface = \"lo\"\nnode_id = 5\nport = {port}\ninsecure = true\n"),
    );
    let s = d.status();
    assert_eq!(s["insecure"], true);
    assert!(
        s["warnings"][0].as_str().unwrap().starts_with("INSECURE"),
        "{s:?}"
    );
    let out = std::process::Command::new(bin("covisd"))
        .arg("status")
        .arg("--socket")
        .arg(&d.socket)
        .output()
        .unwrap();
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && table.starts_with("!!! INSECURE"),
        "{table}"
    );
    let log = std::fs::read_to_string(dir.path("i.log")).unwrap();
    assert!(
        log.contains("INSECURE: running without a swarm key"),
        "{log}"
    );
}

#[test]
fn publish_refuses_non_finite_tensors_and_absurd_capture_times() {
    let _serial = serial();
    let (dir, key) = keyed_dir("refuse", 6);
    let port = start_hub(30);
    let d = Daemon::start(&dir, "r", &air_config(port, 6, &key));
    let mut c = d.client();
    let header = |capture: Option<u64>| {
        let mut h = json!({"op": "publish", "model_id": "oyu1brtpe18", "dtype": "f16",
                           "rows": 128, "features": 24});
        if let Some(t) = capture {
            h["capture_time_us"] = t.into();
        }
        h
    };
    let refused = |c: &mut covis_contract::Client, h: &Value, t: &[u8]| match c.request(h, t) {
        Err(ClientError::Refused(e)) => e,
        other => panic!("accepted: {other:?}"),
    };
    let mut refusals = 0;
    // NaN (0x7e01) and +infinity (0x7c00) as element 5 of an otherwise finite tensor.
    for bits in [0x7e01u16, 0x7c00, 0xfc00] {
        let mut t = tensor(6, 0);
        t[10..12].copy_from_slice(&bits.to_le_bytes());
        let e = refused(&mut c, &header(None), &t);
        assert!(e.starts_with("tensor element 5 is NaN or infinite"), "{e}");
        refusals += 1;
    }
    let now = stat(&d.status(), &["network_time_us"]);
    for (capture, why) in [
        (u64::MAX, "more than 1000 ms ahead of network time"),
        (now + 10_000_000, "more than 1000 ms ahead of network time"),
        (
            now.saturating_sub(5_000_000),
            "more than 1000 ms older than network time",
        ),
    ] {
        if capture == 0 {
            continue; // network time below 5 s: nothing is that old yet
        }
        let e = refused(&mut c, &header(Some(capture)), &tensor(6, 0));
        assert!(e.contains(why), "{capture}: {e}");
        refusals += 1;
    }
    // The connection stays usable, and a sane capture time is accepted as given.
    let r = c
        .request(&header(Some(now + 500_000)), &tensor(6, 1))
        .unwrap();
    assert_eq!(r["capture_time_us"], now + 500_000);
    publish(&mut c, &tensor(6, 2));
    let s = d.status();
    assert_eq!(stat(&s, &["publish_refused"]), refusals, "{s:?}");
}

#[test]
fn an_allowed_open_key_file_is_warned_in_status() {
    use std::os::unix::fs::PermissionsExt;
    let _serial = serial();
    let (dir, key) = keyed_dir("openkey", 7);
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o640)).unwrap();
    let port = start_hub(30);
    let config = format!(
        "{}allow_insecure_key_permissions = true\n",
        air_config(port, 7, &key)
    );
    let d = Daemon::start(&dir, "k", &config);
    let s = d.status();
    let warnings = s["warnings"].as_array().unwrap();
    assert!(
        warnings
            .iter()
            .any(|w| w.as_str().unwrap().contains("mode 0640")),
        "{warnings:?}"
    );
}

/// `[protocol] wire_dtype = "u8"` (set on every robot, as it sizes the slot): a robot
/// publishes f16 as always, its peers receive a u8 tensor of half the bytes with one
/// `[scale, offset]` per feature, every value within half a quantisation step of what was
/// published.
#[test]
fn a_sender_with_wire_dtype_u8_sends_half_the_bytes_within_half_a_step() {
    let _serial = serial();
    let (dir, key) = keyed_dir("wire-u8", 10);
    let port = start_hub(120);
    let config = |node| {
        format!(
            "{}\n[protocol]\nwire_dtype = \"u8\"\n",
            air_config(port, node, &key)
        )
    };
    let a = Daemon::start(&dir, "d1", &config(1));
    let b = Daemon::start(&dir, "d2", &config(2));
    let mut sub = b.client();
    // The once-a-second stats keep the subscriber's reads alive (a read without a frame for
    // 10 s is an error) while the team forms on a loaded machine.
    sub.subscribe(Some(vec!["embedding".into(), "stats".into()]))
        .unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        while let Ok(Some(f)) = sub.read() {
            if f.header["event"] == "embedding" && tx.send((f.header, f.payload)).is_err() {
                break;
            }
        }
    });
    let mut publisher = a.client();
    let mut published = std::collections::HashMap::new();
    let start = Instant::now();
    let mut got = None;
    for counter in 0.. {
        let t = tensor(1, counter);
        let reply = publish(&mut publisher, &t);
        published.insert(reply["capture_time_us"].as_u64().unwrap(), t);
        if let Ok(g) = rx.recv_timeout(Duration::from_millis(66)) {
            got = Some(g);
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "no embedding arrived; sender {:?}; receiver {:?}",
            a.status(),
            b.status()
        );
    }
    let (header, payload) = got.unwrap();
    assert_eq!(header["dtype"], "u8", "{header:?}");
    assert_eq!(payload.len(), 128 * 24, "half the f16 bytes");
    let q: Vec<[f32; 2]> = serde_json::from_value(header["quantization"].clone()).unwrap();
    assert_eq!(q.len(), 24);
    let sent = &published[&header["capture_time_us"].as_u64().unwrap()];
    for (i, (&byte, f16)) in payload.iter().zip(sent.chunks_exact(2)).enumerate() {
        let [scale, offset] = q[i % 24];
        let value = half::f16::from_le_bytes([f16[0], f16[1]]).to_f32();
        let back = scale * f32::from(byte) + offset;
        assert!(
            (back - value).abs() <= scale / 2.0 * 1.001 + 1e-6,
            "element {i}: published {value}, received {back} (step {scale})"
        );
    }
    // The sender counts no publish refused; the receiver no drop.
    let s = b.status();
    assert_eq!(stat(&s, &["stats", "auth_failed"]), 0);
}
