//! `covis-air` relays between processes on localhost: this test process plays three daemons
//! and a controller against a hub process, then runs the `covis-air load` generator (a third
//! process) against the same hub.

use std::io::{BufRead, BufReader};
use std::net::UdpSocket;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use covis_contract::air::{parse_stats_reply, Deliver, Envelope};

struct Hub(Child);

impl Drop for Hub {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn stats(socket: &UdpSocket, hub: &str) -> String {
    socket
        .send_to(&Envelope::Stats.encode(), hub)
        .expect("send STATS");
    let mut buf = [0u8; 4096];
    loop {
        let (len, _) = socket.recv_from(&mut buf).expect("STATS reply");
        if let Some(text) = parse_stats_reply(&buf[..len]) {
            return String::from_utf8_lossy(text).into_owned();
        }
    }
}

#[test]
fn hub_relays_between_processes() {
    let mut child = Command::new(env!("CARGO_BIN_EXE_covis-air"))
        .args([
            "--listen",
            "127.0.0.1:0",
            "--propagation",
            "indoor",
            "--duration",
            "60",
        ])
        .stdout(Stdio::piped())
        .spawn()
        .expect("start covis-air");
    let stdout = child.stdout.take().expect("hub stdout");
    let hub = Hub(child);
    let mut line = String::new();
    BufReader::new(stdout)
        .read_line(&mut line)
        .expect("hub prints its address");
    let addr = line
        .trim()
        .strip_prefix("listening on ")
        .expect("address line")
        .to_string();

    let daemons: Vec<UdpSocket> = (0..3)
        .map(|_| UdpSocket::bind("127.0.0.1:0").expect("bind"))
        .collect();
    for (node, s) in daemons.iter().enumerate() {
        s.set_read_timeout(Some(Duration::from_secs(2)))
            .expect("timeout");
        // Nodes 10..=12: `covis-air load` below plays nodes 0..4 from its own sockets,
        // and ids stay bound to these sockets while they are live.
        s.send_to(
            &Envelope::Hello {
                node: node as u32 + 10,
            }
            .encode(),
            &addr,
        )
        .expect("hello");
    }
    let controller = UdpSocket::bind("127.0.0.1:0").expect("bind");
    controller
        .set_read_timeout(Some(Duration::from_secs(2)))
        .expect("timeout");
    let far = Envelope::Position {
        node: 12,
        x: 500.0,
        y: 0.0,
    };
    controller.send_to(&far.encode(), &addr).expect("position");
    controller
        .send_to(b"not an envelope", &addr)
        .expect("garbage");
    std::thread::sleep(Duration::from_millis(50));
    let data = Envelope::Data {
        node: 10,
        datagram: b"an embedding fragment",
    };
    daemons[0].send_to(&data.encode(), &addr).expect("data");

    let mut buf = [0u8; 2048];
    let (len, _) = daemons[1].recv_from(&mut buf).expect("node 1 receives");
    let d = Deliver::parse(&buf[..len]).expect("a DELIVER envelope");
    assert_eq!((d.from, d.datagram), (10, &b"an embedding fragment"[..]));
    assert!(d.arrival_us > 0);
    daemons[2]
        .set_read_timeout(Some(Duration::from_millis(300)))
        .expect("timeout");
    assert!(
        daemons[2].recv_from(&mut buf).is_err(),
        "node 12 is 500 m away"
    );
    let text = stats(&controller, &addr);
    for want in [
        "nodes=3",
        "bad_envelopes=1",
        "datagrams_in=1",
        "deliveries=1",
    ] {
        assert!(text.lines().any(|l| l == want), "{want} in\n{text}");
    }

    let load = Command::new(env!("CARGO_BIN_EXE_covis-air"))
        .args(["load", "--hub", &addr, "--nodes", "4", "--duration", "1"])
        .output()
        .expect("run covis-air load");
    assert!(load.status.success());
    let out = String::from_utf8_lossy(&load.stdout);
    let received: u64 = out
        .split_whitespace()
        .find_map(|w| w.strip_prefix("received="))
        .and_then(|v| v.parse().ok())
        .unwrap_or(0);
    assert!(received > 100, "{out}");
    drop(hub);
}
