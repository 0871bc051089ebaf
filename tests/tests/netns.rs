//! Three network namespaces on a bridge, a covisd in each over real UDP broadcast:
//! embeddings published through the local API arrive intact at the other two; a link
//! taken down and up again recovers; a daemon told to (`wait_for_interface`) waits for an
//! interface that appears late. Needs root (CAP_NET_ADMIN) and iproute2; without root the
//! tests say so and do nothing.

use std::collections::HashSet;
use std::time::{Duration, Instant};

use covis_contract::Client;
use covis_tests::*;
use serde_json::json;

/// Builds `ns0` (a bridge) and `ns1..=n`, each with `eth0` on the bridge at 10.77.0.i/24.
fn build(n: usize, test: &str) -> Netns {
    let tag = format!("cvd{}{test}", std::process::id() % 100_000);
    let names: Vec<String> = (0..=n).map(|i| format!("{tag}n{i}")).collect();
    let guard = Netns(Vec::new());
    let mut guard = guard;
    for ns in &names {
        ip(&["netns", "add", ns]);
        guard.0.push(ns.clone());
    }
    let hub = &names[0];
    ip(&["-n", hub, "link", "add", "br0", "type", "bridge"]);
    ip(&["-n", hub, "link", "set", "br0", "up"]);
    for (i, ns) in names.iter().enumerate().skip(1) {
        let port = format!("p{i}");
        ip(&[
            "-n", ns, "link", "add", "eth0", "type", "veth", "peer", "name", &port, "netns", hub,
        ]);
        ip(&["-n", hub, "link", "set", &port, "master", "br0", "up"]);
        ip(&[
            "-n",
            ns,
            "addr",
            "add",
            &format!("10.77.0.{i}/24"),
            "brd",
            "+",
            "dev",
            "eth0",
        ]);
        ip(&["-n", ns, "link", "set", "eth0", "up"]);
        ip(&["-n", ns, "link", "set", "lo", "up"]);
    }
    guard
}

fn is_root() -> bool {
    // SAFETY: geteuid has no preconditions.
    unsafe { libc::geteuid() == 0 }
}

#[test]
fn three_namespaces_exchange_over_real_broadcast_and_recover_a_link() {
    let _serial = serial();
    if !is_root() {
        eprintln!("SKIPPED: network namespaces need root (CAP_NET_ADMIN)");
        return;
    }
    let (dir, key) = keyed_dir("netns", 0x42);
    let netns = build(3, "b");
    // Node ids come from the veths' MAC addresses (the default).
    // veth is a wire: frames take microseconds, not 6 Mbit/s airtime.
    let config = format!(
        "interface = \"eth0\"\nkey_file = \"{}\"\n[protocol]\nradio_link = false\n",
        key.display()
    );
    let daemons: Vec<Daemon> = (1..=3)
        .map(|i| Daemon::start_in(&dir, &format!("d{i}"), &config, &[], Some(&netns.0[i])))
        .collect();
    let ids: Vec<u64> = daemons
        .iter()
        .map(|d| stat(&d.status(), &["node_id"]))
        .collect();
    // Every daemon subscribes, then every daemon publishes for a while.
    let subs: Vec<_> = daemons
        .iter()
        .map(|d| {
            let mut c = d.client();
            c.request(&json!({"op": "subscribe", "events": ["embedding"]}), &[])
                .unwrap();
            std::thread::spawn(move || {
                let mut got: Vec<(u64, Vec<u8>)> = Vec::new();
                let start = Instant::now();
                while start.elapsed() < Duration::from_secs(20) {
                    let Ok(Some(f)) = c.read() else { break };
                    if f.header["event"] == "embedding" {
                        got.push((f.header["peer"].as_u64().unwrap(), f.payload));
                        let from: HashSet<u64> = got.iter().map(|g| g.0).collect();
                        if from.len() == 2 && got.len() >= 10 {
                            break;
                        }
                    }
                }
                got
            })
        })
        .collect();
    let mut clients: Vec<_> = daemons.iter().map(|d| d.client()).collect();
    let mut published: HashSet<(u64, Vec<u8>)> = HashSet::new();
    let start = Instant::now();
    let mut counter = 0;
    while start.elapsed() < Duration::from_secs(6) {
        for (i, c) in clients.iter_mut().enumerate() {
            let t = tensor(i as u32 + 1, counter);
            publish(c, &t);
            published.insert((ids[i], t));
        }
        counter += 1;
        std::thread::sleep(Duration::from_millis(66));
    }
    for (i, s) in subs.into_iter().enumerate() {
        let got = s.join().unwrap();
        let from: HashSet<u64> = got.iter().map(|g| g.0).collect();
        let others: HashSet<u64> = ids.iter().copied().filter(|&id| id != ids[i]).collect();
        assert_eq!(from, others, "daemon {} heard {from:?}", i + 1);
        for g in &got {
            assert!(
                published.contains(g),
                "daemon {} got bytes never published",
                i + 1
            );
        }
    }
    let s = daemons[0].status();
    assert_eq!(stat(&s, &["peers_live"]), 2, "{s:?}");
    for d in &daemons {
        let s = d.status();
        eprintln!(
            "slot timing over real broadcast: {}; scheduler {}",
            s["slot_timing"], s["scheduler"]
        );
    }
    assert!(
        stat(&s, &["stats", "drops", "own_datagram"]) > 0,
        "own broadcasts looped back"
    );

    // Link down for 2 s, then up: daemon 3 keeps running and hears node 1 again.
    ip(&["-n", &netns.0[3], "link", "set", "eth0", "down"]);
    let down = Instant::now();
    let before = stat(&daemons[2].status(), &["stats", "embeddings_received"]);
    while down.elapsed() < Duration::from_secs(2) {
        publish(&mut clients[0], &tensor(1, counter));
        counter += 1;
        std::thread::sleep(Duration::from_millis(66));
    }
    let s3 = daemons[2].status();
    assert!(stat(&s3, &["stats", "embeddings_received"]) <= before + 2);
    let state = s3["interface_state"].as_str().unwrap().to_owned();
    assert!(state.contains("down"), "status while down: {state}");
    ip(&["-n", &netns.0[3], "link", "set", "eth0", "up"]);
    let up = Instant::now();
    let mut recovered = None;
    while up.elapsed() < Duration::from_secs(10) {
        publish(&mut clients[0], &tensor(1, counter));
        counter += 1;
        let s3 = daemons[2].status();
        if stat(&s3, &["stats", "embeddings_received"]) > before + 5 {
            recovered = Some(up.elapsed());
            break;
        }
        std::thread::sleep(Duration::from_millis(66));
    }
    let recovered = recovered.expect("no recovery within 10 s of the link coming back");
    eprintln!("link recovery: {recovered:?} after the link came back up");
    assert!(
        recovered < Duration::from_secs(4),
        "recovery took {recovered:?}"
    );
    drop(clients);
    drop(daemons);
}

#[test]
fn two_namespaces_exchange_over_multicast_with_wmm_options() {
    let _serial = serial();
    if !is_root() {
        eprintln!("SKIPPED: network namespaces need root (CAP_NET_ADMIN)");
        return;
    }
    let (dir, key) = keyed_dir("mcast", 0x43);
    let netns = build(2, "m");
    let config = format!(
        "interface = \"eth0\"\ntransport = \"multicast\"\nkey_file = \"{}\"\n\
         [socket]\ntos = 0xb8\npriority = 6\n[protocol]\nradio_link = false\n",
        key.display()
    );
    let daemons: Vec<Daemon> = (1..=2)
        .map(|i| Daemon::start_in(&dir, &format!("m{i}"), &config, &[], Some(&netns.0[i])))
        .collect();
    let mut c1 = daemons[0].client();
    let got = eventually(Duration::from_secs(10), || {
        publish(&mut c1, &tensor(1, 0));
        let s = daemons[1].status();
        (stat(&s, &["stats", "embeddings_received"]) >= 3).then_some(s)
    })
    .expect("no embeddings over multicast");
    assert_eq!(got["destination"], "239.255.76.67:7401");
    assert_eq!(stat(&got, &["peers_live"]), 1);
    drop(daemons);
}

#[test]
fn run_waits_for_a_late_interface_when_told_to() {
    let _serial = serial();
    if !is_root() {
        eprintln!("SKIPPED: network namespaces need root (CAP_NET_ADMIN)");
        return;
    }
    let ns = format!("cvd{}late", std::process::id() % 100_000);
    ip(&["netns", "add", &ns]);
    let _guard = Netns(vec![ns.clone()]);
    ip(&["-n", &ns, "link", "set", "lo", "up"]);
    let (dir, key) = keyed_dir("late", 0x44);
    let config = format!(
        "interface = \"eth0\"\nnode_id = 9\nwait_for_interface = 10\nkey_file = \"{}\"\n",
        key.display()
    );
    // The interface appears a second after the daemon starts, as a late driver's would.
    let late = ns.clone();
    let appear = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_secs(1));
        ip(&[
            "-n", &late, "link", "add", "eth0", "type", "veth", "peer", "name", "eth1",
        ]);
        ip(&["-n", &late, "link", "set", "eth0", "up"]);
    });
    let start = Instant::now();
    let d = Daemon::start_in(&dir, "late", &config, &[], Some(&ns));
    let ready = start.elapsed();
    appear.join().unwrap();
    assert!(ready >= Duration::from_secs(1), "ready after {ready:?}");
    let log = std::fs::read_to_string(dir.path("late.log")).unwrap();
    assert!(
        log.contains("waiting up to 10 s for interface eth0"),
        "{log}"
    );
    assert!(log.contains("interface eth0 appeared after"), "{log}");
    assert_eq!(d.status()["interface"], "eth0");
}

#[test]
fn datagrams_larger_than_the_mtu_refuse_the_start_and_a_lowered_mtu_is_counted() {
    let _serial = serial();
    if !is_root() {
        eprintln!("SKIPPED: network namespaces need root (CAP_NET_ADMIN)");
        return;
    }
    let (dir, key) = keyed_dir("mtu", 0x45);
    let netns = build(2, "u");
    let config = format!(
        "interface = \"eth0\"\nkey_file = \"{}\"\n[protocol]\nradio_link = false\n\
         max_datagram_payload = 1800\n",
        key.display()
    );
    // On the veths' 1500 bytes: refused at the start, saying what to set (its API socket
    // in the test's folder, and a deadline, should the refusal ever fail).
    let path = dir.path("refused.toml");
    let socket = dir.path("refused.sock");
    std::fs::write(
        &path,
        format!("{config}[api]\nsocket = \"{}\"\n", socket.display()),
    )
    .unwrap();
    let out = std::process::Command::new("timeout")
        .args(["20", "ip", "netns", "exec", &netns.0[1]])
        .arg(bin("covisd"))
        .args(["run", "--config"])
        .arg(&path)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(
        stderr.contains(
            "max_datagram_payload = 1800 needs an MTU of at least 1828 on \"eth0\", which has 1500"
        ),
        "{stderr}"
    );
    // Raised on every link of the bridge: datagrams of up to 1800 bytes arrive whole.
    for i in 1..=2 {
        ip(&["-n", &netns.0[i], "link", "set", "eth0", "mtu", "1828"]);
        ip(&[
            "-n",
            &netns.0[0],
            "link",
            "set",
            &format!("p{i}"),
            "mtu",
            "1828",
        ]);
    }
    let daemons: Vec<Daemon> = (1..=2)
        .map(|i| Daemon::start_in(&dir, &format!("u{i}"), &config, &[], Some(&netns.0[i])))
        .collect();
    let mut c1 = daemons[0].client();
    let mut counter = 0;
    let mut send = |c: &mut Client| {
        counter += 1;
        publish(c, &tensor(1, counter));
    };
    eventually(Duration::from_secs(10), || {
        send(&mut c1);
        let s = daemons[1].status();
        (stat(&s, &["stats", "embeddings_received"]) >= 3).then_some(())
    })
    .expect("no embedding in 1800-byte datagrams");
    let s = daemons[0].status();
    assert_eq!(stat(&s, &["transport_errors", "send"]), 0, "{s:?}");
    // The MTU lowered under a running daemon: each embedding's data datagrams (about 1600
    // bytes each, over 1500) fail to send, counted and explained.
    ip(&["-n", &netns.0[1], "link", "set", "eth0", "mtu", "1500"]);
    let s = eventually(Duration::from_secs(10), || {
        send(&mut c1);
        let s = daemons[0].status();
        (stat(&s, &["transport_errors", "send"]) >= 4).then_some(s)
    })
    .expect("no send error counted after the MTU fell");
    let warnings = s["warnings"].to_string();
    assert!(
        warnings.contains("\\\"eth0\\\"'s MTU is now 1500") && warnings.contains("at least 1828"),
        "{warnings}"
    );
    // Raised again: sending resumes and the warning goes (no beacon cleared it before).
    ip(&["-n", &netns.0[1], "link", "set", "eth0", "mtu", "1828"]);
    let received = stat(&daemons[1].status(), &["stats", "embeddings_received"]);
    eventually(Duration::from_secs(10), || {
        send(&mut c1);
        let s = daemons[0].status();
        let resumed = stat(&daemons[1].status(), &["stats", "embeddings_received"]) > received;
        (resumed && !s["warnings"].to_string().contains("sending fails")).then_some(())
    })
    .expect("sending did not resume after the MTU was raised again");
    drop(daemons);
}
