//! Daemon CPU time per received embedding (inference off) and resident memory with many
//! peers.
//!
//! `cargo bench -p covisd --bench receive_cpu [-- --peers 32 --rate 960 --secs 10]`
//! starts `covisd` (UDP "broadcast" on the loopback interface, swarm key, TDMA, no
//! models, no subscribers) and feeds it sealed 128 x 24 f16 embeddings from `--peers`
//! in-process sender endpoints (naive scheduler, one embedding at a time, round robin) at
//! `--rate` embeddings a second in all. Prints the daemon's CPU time (user + system)
//! divided by the embeddings it received, and by the datagrams, its peers and its VmRSS.
//!
//! Key rotation (`docs/security.md`, "Key rotation"): `--next-key 1` gives the daemon a
//! next key beside its current one (receiving with both); `--sender-key current|next|other`
//! seals the senders' datagrams with the daemon's current key (the default), its next key,
//! or a key it does not hold (every datagram then fails authentication: the cost of
//! forgeries, one trial per datagram with one key, two during a rotation).
//!
//! Parity: `--parity M` has the senders add M parity datagrams to each embedding (default:
//! the endpoint's, 1); `--parity 0` is what a team on adaptive parity sends over a clean
//! channel.
//!
//! Arrivals: by default each embedding's datagrams are sent back to back (a burst, as
//! loopback delivers them); `--paced 1` spaces every datagram evenly over the feed, as a
//! radio does (one frame at a time, every peer in turn). `--coalesce-us N` and
//! `--spin-us N` set the daemon's `timing.receive_coalesce_us` and `timing.spin_us` (their
//! defaults otherwise).

mod common;
use common::arg;

use std::net::UdpSocket;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant as WallInstant};

use covis_contract::Client;
use covis_protocol::{
    Auth, Dtype, Embedding, Endpoint, EndpointConfig, Identity, Instant, ModelId, NodeId,
    SchedulerKind, SwarmKey,
};
use covisd::sys;
use serde_json::{json, Value};

/// The CPU time of every thread of process `pid` so far, seconds: the sum of each task's
/// time on a CPU from `/proc/PID/task/TID/schedstat` (nanoseconds), not the clock ticks of
/// `/proc/PID/stat`, whose 10 ms resolution is a few per cent of the bench's figure.
fn cpu_seconds(pid: u32) -> f64 {
    let tasks = std::fs::read_dir(format!("/proc/{pid}/task")).expect("/proc tasks");
    let ns: u64 = tasks
        .flatten()
        .filter_map(|task| std::fs::read_to_string(task.path().join("schedstat")).ok())
        .filter_map(|line| line.split_whitespace().next()?.parse::<u64>().ok())
        .sum();
    ns as f64 / 1e9
}

fn rss_kib(pid: u32) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .unwrap_or_default()
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap_or(0)
}

fn status(socket: &std::path::Path) -> Value {
    let mut c = Client::connect(socket).expect("daemon socket");
    Value::Object(c.request(&json!({"op": "status"}), &[]).expect("status"))
}

/// What the command line asks for.
struct Options {
    peers: u32,
    rate: u64,
    secs: u64,
    next_key: bool,
    sender_key: SwarmKey,
    paced: bool,
    parity: u8,
    /// `[timing]` lines for the daemon's configuration.
    timing: String,
}

impl Options {
    fn parse(args: &[String]) -> Options {
        let sender_key = match args
            .iter()
            .position(|a| a == "--sender-key")
            .and_then(|i| args.get(i + 1))
            .map_or("current", String::as_str)
        {
            "current" => SwarmKey::from_bytes([0x5a; 32]),
            "next" => SwarmKey::from_bytes([0x5b; 32]),
            "other" => SwarmKey::from_bytes([0x77; 32]),
            other => panic!("--sender-key {other:?}: expected current, next or other"),
        };
        let default_parity = u64::from(EndpointConfig::default().parity_fragments);
        Options {
            peers: arg(args, "--peers", 32) as u32,
            rate: arg(args, "--rate", 960),
            secs: arg(args, "--secs", 10),
            next_key: arg(args, "--next-key", 0) == 1,
            sender_key,
            paced: arg(args, "--paced", 0) == 1,
            parity: u8::try_from(arg(args, "--parity", default_parity)).expect("--parity: 0..=255"),
            timing: [
                ("--coalesce-us", "receive_coalesce_us"),
                ("--spin-us", "spin_us"),
            ]
            .iter()
            .filter(|(flag, _)| args.iter().any(|a| a == flag))
            .map(|(flag, option)| format!("{option} = {}\n", arg(args, flag, 0)))
            .collect(),
        }
    }
}

fn now() -> Instant {
    Instant::from_micros(sys::monotonic_us())
}

/// The in-process senders and what they send: one embedding at a time, round robin.
struct Feeder {
    senders: Vec<Endpoint>,
    out: UdpSocket,
    port: u16,
    paced: bool,
    period: Duration,
    tensor: Vec<u8>,
    buf: Vec<u8>,
    /// Embeddings published so far.
    published: u64,
}

impl Feeder {
    fn new(options: &Options, port: u16) -> Feeder {
        let senders = (0..options.peers)
            .map(|i| {
                let config = EndpointConfig {
                    scheduler: SchedulerKind::Naive,
                    parity_fragments: options.parity,
                    ..EndpointConfig::default()
                };
                let id = Identity {
                    node_id: NodeId(100 + i),
                    boot_epoch: sys::random_u64().expect("random"),
                    auth: Auth::SwarmKey(options.sender_key.clone()),
                };
                Endpoint::new(config, id, u64::from(i), now()).expect("endpoint")
            })
            .collect();
        Feeder {
            senders,
            out: UdpSocket::bind("127.0.0.1:0").expect("sender socket"),
            port,
            paced: options.paced,
            period: Duration::from_secs_f64(1.0 / options.rate as f64),
            tensor: (0..128 * 24 * 2)
                .map(|i| if i % 2 == 1 { 0x3c } else { i as u8 })
                .collect(),
            buf: vec![0u8; 1400],
            published: 0,
        }
    }

    /// Sends for `until` of wall time at the rate asked: each embedding's datagrams back
    /// to back, or, paced, spread evenly over its share of the time.
    fn feed(&mut self, until: Duration) {
        let model = ModelId::new("oyu1brtpe18").expect("model id");
        let begin = WallInstant::now();
        let mut next = begin;
        while begin.elapsed() < until {
            let peers = self.senders.len() as u64;
            let ep = &mut self.senders[(self.published % peers) as usize];
            let t = now();
            let (rows, cols, tensor) = (128, 24, self.tensor.clone());
            let e = Embedding::new(
                0,
                t.as_micros(),
                model,
                Dtype::F16,
                rows,
                cols,
                vec![],
                tensor,
            )
            .expect("embedding");
            ep.publish(t, e).expect("publish");
            let mut datagrams = Vec::new();
            while let Some(len) = ep.poll_transmit(t, &mut self.buf) {
                datagrams.push(self.buf[..len].to_vec());
            }
            let n = datagrams.len().max(1) as u32;
            for d in &datagrams {
                let _ = self.out.send_to(d, ("127.0.0.1", self.port));
                if self.paced {
                    next += self.period / n;
                    std::thread::sleep(next.saturating_duration_since(WallInstant::now()));
                }
            }
            self.published += 1;
            if !self.paced || datagrams.is_empty() {
                next += self.period;
                std::thread::sleep(next.saturating_duration_since(WallInstant::now()));
            }
        }
    }
}

/// The daemon's counters and CPU time at one moment.
struct Sample {
    cpu_s: f64,
    embeddings: u64,
    datagrams: u64,
    reads: u64,
    status: Value,
}

impl Sample {
    fn take(pid: u32, socket: &std::path::Path) -> Sample {
        let status = status(socket);
        let n = |f: &str| status["stats"][f].as_u64().unwrap_or(0);
        Sample {
            cpu_s: cpu_seconds(pid),
            embeddings: n("embeddings_received"),
            datagrams: n("datagrams_received"),
            reads: status["receive_path"]["reads"].as_u64().unwrap_or(0),
            status,
        }
    }
}

/// Prints what the daemon did between `before` and `after`, `wall` seconds apart.
fn report(options: &Options, before: &Sample, after: &Sample, wall: f64, pid: u32) {
    let s = &after.status;
    let received = after.embeddings.saturating_sub(before.embeddings);
    let datagrams = after.datagrams.saturating_sub(before.datagrams);
    let socket_reads = after.reads.saturating_sub(before.reads);
    let cpu = after.cpu_s - before.cpu_s;
    println!(
        "arrivals {}, parity {}, receive_coalesce_us {}: {:.2} datagrams per read ({:.0} reads/s), {} read-time stamped",
        if options.paced { "paced" } else { "bursts" },
        options.parity,
        s["receive_path"]["coalesce_us"],
        datagrams as f64 / socket_reads.max(1) as f64,
        socket_reads as f64 / wall,
        s["receive_path"]["read_time_stamped"]
    );
    println!(
        "slot start error p50 {} us, p99 {} us, max {} us ({} slots)",
        s["slot_timing"]["p50_us"],
        s["slot_timing"]["p99_us"],
        s["slot_timing"]["max_us"],
        s["slot_timing"]["samples"]
    );
    println!(
        "peers {} (live {}), fed {}/s, received {received} in {wall:.1} s ({:.0}/s), drops {}",
        options.peers,
        s["peers_live"],
        options.rate,
        received as f64 / wall,
        s["stats"]["drops"]
    );
    println!(
        "daemon CPU {:.1} us per received embedding, {:.2} us per received datagram ({:.1} % of a core), VmRSS {} KiB",
        cpu * 1e6 / received.max(1) as f64,
        cpu * 1e6 / datagrams.max(1) as f64,
        cpu / wall * 100.0,
        rss_kib(pid)
    );
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let options = Options::parse(&args);
    let (mut daemon, dir, socket, port) = start_daemon(options.next_key, &options.timing);
    let mut feeder = Feeder::new(&options, port);
    feeder.feed(Duration::from_secs(2)); // every peer known, buffers warm
    let pid = daemon.id();
    let before = Sample::take(pid, &socket);
    let t0 = WallInstant::now();
    feeder.feed(Duration::from_secs(options.secs));
    let wall = t0.elapsed().as_secs_f64();
    let after = Sample::take(pid, &socket);
    report(&options, &before, &after, wall, pid);
    let _ = daemon.kill();
    let _ = daemon.wait();
    let _ = std::fs::remove_dir_all(&dir);
}

/// Starts covisd on the loopback interface with the bench's key (and a next key if
/// `next_key`, and the `[timing]` lines `timing` if any); returns it, its folder, its API
/// socket and its UDP port once it answers.
fn start_daemon(
    next_key: bool,
    timing: &str,
) -> (
    std::process::Child,
    std::path::PathBuf,
    std::path::PathBuf,
    u16,
) {
    let dir = std::env::temp_dir().join(format!("covisd-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let key = SwarmKey::from_bytes([0x5a; 32]);
    covis_contract::keyfile::write(&dir.join("swarm.key"), &key).expect("key");
    let next_line = if next_key {
        let next = dir.join("next.key");
        covis_contract::keyfile::write(&next, &SwarmKey::from_bytes([0x5b; 32])).expect("key");
        format!("next_key_file = \"{}\"\n", next.display())
    } else {
        String::new()
    };
    let port = UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .expect("free port")
        .port();
    let socket = dir.join("covisd.sock");
    let config = dir.join("covisd.toml");
    let timing = if timing.is_empty() {
        String::new()
    } else {
        format!("[timing]\n{timing}")
    };
    std::fs::write(
        &config,
        format!(
            "interface = \"lo\"\nnode_id = 1\nport = {port}\nkey_file = \"{}\"\n{next_line}{timing}[api]\nsocket = \"{}\"\n",
            dir.join("swarm.key").display(),
            socket.display()
        ),
    )
    .expect("config");
    let daemon = Command::new(env!("CARGO_BIN_EXE_covisd"))
        .args(["run", "--config"])
        .arg(&config)
        .stderr(Stdio::null())
        .spawn()
        .expect("covisd");
    let start = WallInstant::now();
    while Client::connect(&socket).is_err() {
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "covisd did not start"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    (daemon, dir, socket, port)
}
