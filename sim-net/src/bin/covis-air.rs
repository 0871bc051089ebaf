//! `covis-air`: the real-time 802.11 hub for a swarm of daemons on localhost.
//!
//! `covis-air [--listen ADDR] [--seed S] [--duration SECONDS] [--spin-us US] [--max-nodes N]
//! [medium options]`
//! serves until killed (or for SECONDS), printing `listening on ADDR` first and its counters
//! at the end. `--spin-us` (default 500) trades CPU for punctuality: see `air::serve`.
//! Medium options: see `covis_sim_net::cli::Args::medium`.
//!
//! `covis-air load --hub ADDR [--nodes 16] [--hz 15] [--datagrams 5] [--payload 1253]
//! [--duration 10]` plays that many daemons (one socket each, random phases), then prints the
//! hub's counters, including its lateness p50 and p99.

use std::io::Write;
use std::net::UdpSocket;
use std::process::ExitCode;
use std::time::{Duration, Instant as WallInstant};

use covis_contract::air::{parse_stats_reply, Deliver, Envelope};
use covis_sim_net::air::{serve, Hub, DEFAULT_MAX_NODES, DEFAULT_SPIN_US};
use covis_sim_net::cli::Args;
use covis_sim_net::host::HostConfig;
use covis_sim_net::medium::MediumConfig;
use covis_sim_net::rng::Rng;

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let result = match args.first().map(String::as_str) {
        Some("load") => load(&args[1..]),
        _ => hub(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("covis-air: {e}");
            ExitCode::from(2)
        }
    }
}

fn hub(args: &[String]) -> Result<(), String> {
    let mut a = Args::parse(args)?;
    let listen = a.take("listen").unwrap_or_else(|| "127.0.0.1:7400".into());
    let seed = a.get("seed", 1u64)?;
    let duration: f64 = a.get("duration", 0.0)?;
    let spin_us: u64 = a.get("spin-us", DEFAULT_SPIN_US)?;
    let max_nodes: usize = a.get("max-nodes", DEFAULT_MAX_NODES)?;
    // The daemons bring real jitter and drift: the hub adds none.
    let config = a.medium(MediumConfig {
        host: HostConfig::ideal(),
        ..MediumConfig::default()
    })?;
    a.finish()?;
    let socket = UdpSocket::bind(&listen).map_err(|e| format!("bind {listen}: {e}"))?;
    let local = socket.local_addr().map_err(|e| e.to_string())?;
    println!("listening on {local}");
    std::io::stdout().flush().map_err(|e| e.to_string())?;
    let mut hub = Hub::new(config, seed, max_nodes);
    let until = (duration > 0.0).then(|| Duration::from_secs_f64(duration));
    serve(&socket, &mut hub, until, spin_us).map_err(|e| e.to_string())?;
    print!("{}", hub.report());
    Ok(())
}

fn load(args: &[String]) -> Result<(), String> {
    let mut a = Args::parse(args)?;
    let hub = a.take("hub").ok_or("load needs --hub ADDR")?;
    let nodes: u32 = a.get("nodes", 16)?;
    let hz: f64 = a.get("hz", 15.0)?;
    let datagrams: usize = a.get("datagrams", 5)?;
    let payload: usize = a.get("payload", 1253)?;
    let duration: f64 = a.get("duration", 10.0)?;
    let seed: u64 = a.get("seed", 1)?;
    a.finish()?;
    if !(hz > 0.0 && duration > 0.0) {
        return Err("--hz and --duration must be positive".into());
    }
    let io = |e: std::io::Error| e.to_string();
    let sockets: Vec<UdpSocket> = (0..nodes)
        .map(|_| UdpSocket::bind("127.0.0.1:0"))
        .collect::<Result<_, _>>()
        .map_err(io)?;
    for (node, s) in sockets.iter().enumerate() {
        s.set_nonblocking(true).map_err(io)?;
        s.send_to(&Envelope::Hello { node: node as u32 }.encode(), &hub)
            .map_err(io)?;
    }
    let mut rng = Rng::new(seed);
    let period = Duration::from_secs_f64(1.0 / hz);
    let start = WallInstant::now();
    let mut next: Vec<Duration> = (0..nodes).map(|_| period.mul_f64(rng.f64())).collect();
    let end = Duration::from_secs_f64(duration);
    let (mut sent, mut received, mut malformed) = (0u64, 0u64, 0u64);
    let mut buf = vec![0u8; 65_536];
    let mut body = vec![0u8; payload];
    while start.elapsed() < end {
        for (node, s) in sockets.iter().enumerate() {
            if start.elapsed() >= next[node] {
                for k in 0..datagrams {
                    body[..8.min(payload)]
                        .copy_from_slice(&(k as u64).to_le_bytes()[..8.min(payload)]);
                    let env = Envelope::Data {
                        node: node as u32,
                        datagram: &body,
                    };
                    s.send_to(&env.encode(), &hub).map_err(io)?;
                    sent += 1;
                }
                next[node] += period;
            }
            while let Ok((len, _)) = s.recv_from(&mut buf) {
                match Deliver::parse(&buf[..len]) {
                    Some(_) => received += 1,
                    None => malformed += 1,
                }
            }
        }
        std::thread::sleep(Duration::from_micros(200));
    }
    println!("load: nodes={nodes} sent={sent} received={received} malformed={malformed}");
    let asker = &sockets[0];
    asker.set_nonblocking(false).map_err(io)?;
    asker
        .set_read_timeout(Some(Duration::from_secs(2)))
        .map_err(io)?;
    asker.send_to(&Envelope::Stats.encode(), &hub).map_err(io)?;
    loop {
        let (len, _) = asker
            .recv_from(&mut buf)
            .map_err(|e| format!("no STATS reply: {e}"))?;
        if let Some(text) = parse_stats_reply(&buf[..len]) {
            print!("{}", String::from_utf8_lossy(text));
            return Ok(());
        }
    }
}
