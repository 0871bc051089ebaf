//! covis-air is an emulator, but one local process must not take a daemon's place: a node
//! id stays bound to the daemon's socket while it is live (another socket's HELLO and DATA
//! for it are refused, counted, and it gets no DELIVER), and a daemon takes DELIVERs only
//! from the hub's address (others counted as `bad_envelopes`, never handed to the endpoint).

use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

use covis_contract::air::{parse_stats_reply, Deliver, Envelope};
use covis_tests::*;

/// The hub's STATS reply as text.
fn hub_stats(port: u16) -> String {
    let s = UdpSocket::bind("127.0.0.1:0").unwrap();
    s.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    s.send_to(&Envelope::Stats.encode(), ("127.0.0.1", port))
        .unwrap();
    let mut buf = [0u8; 4096];
    let (len, _) = s.recv_from(&mut buf).unwrap();
    String::from_utf8_lossy(parse_stats_reply(&buf[..len]).unwrap()).into_owned()
}

fn hub_counter(text: &str, key: &str) -> u64 {
    text.lines()
        .find_map(|l| l.strip_prefix(&format!("{key}=")))
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("{key} in {text}"))
}

#[test]
fn another_socket_can_neither_take_a_node_over_nor_deliver_to_it() {
    let _serial = serial();
    let (dir, key) = keyed_dir("air-binding", 4);
    let port = start_hub(40);
    let d1 = Daemon::start(&dir, "d1", &air_config(port, 1, &key));
    let d2 = Daemon::start(&dir, "d2", &air_config(port, 2, &key));
    eventually(Duration::from_secs(10), || {
        (stat(&d2.status(), &["peers_live"]) >= 1).then_some(())
    })
    .expect("d2 hears d1");

    // A thief claims node 2 for two seconds, by HELLO and by DATA.
    let thief = UdpSocket::bind("127.0.0.1:0").unwrap();
    thief
        .set_read_timeout(Some(Duration::from_millis(20)))
        .unwrap();
    let hub: SocketAddr = ([127, 0, 0, 1], port).into();
    let received_before = stat(&d2.status(), &["stats", "datagrams_received"]);
    let (mut claims, mut stolen) = (0, 0);
    let start = Instant::now();
    let mut buf = [0u8; 2048];
    while start.elapsed() < Duration::from_secs(2) {
        thief
            .send_to(&Envelope::Hello { node: 2 }.encode(), hub)
            .unwrap();
        let data = Envelope::Data {
            node: 2,
            datagram: b"not a datagram",
        };
        thief.send_to(&data.encode(), hub).unwrap();
        claims += 2;
        if thief.recv_from(&mut buf).is_ok() {
            stolen += 1;
        }
    }
    let text = hub_stats(port);
    println!("thief: {claims} claims, {stolen} deliveries; hub: {text}");
    assert_eq!(stolen, 0, "the thief got node 2's deliveries");
    assert_eq!(hub_counter(&text, "address_refused"), claims);
    // d2 kept receiving d1's traffic meanwhile (15 Hz and beacons: well over 20 in 2 s).
    let received = stat(&d2.status(), &["stats", "datagrams_received"]) - received_before;
    assert!(received > 20, "d2 received {received} datagrams");

    // A forger sends well-formed DELIVERs straight to d2's socket.
    let st = d2.status();
    let d2_addr: SocketAddr = st["local_addr"].as_str().unwrap().parse().unwrap();
    let bad_before = stat(&st, &["transport_errors", "bad_envelopes"]);
    let drops_before = stat(&st, &["stats", "drops_total"]);
    let mut forged = Vec::new();
    Deliver {
        from: 1,
        arrival_us: 0,
        datagram: &[0x43, 0x56, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0],
    }
    .encode_into(&mut forged);
    let sent = 200;
    for _ in 0..sent {
        thief.send_to(&forged, d2_addr).unwrap();
    }
    let st = eventually(Duration::from_secs(5), || {
        let st = d2.status();
        (stat(&st, &["transport_errors", "bad_envelopes"]) >= bad_before + sent).then_some(st)
    })
    .expect("the forged DELIVERs are counted as bad envelopes");
    // None reached the endpoint, which would have dropped each (a truncated header).
    assert_eq!(stat(&st, &["stats", "drops_total"]), drops_before, "{st:?}");
    drop(d1);
}
