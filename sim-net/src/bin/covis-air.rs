//! `covis-air`: the real-time 802.11 hub for a swarm of daemons on localhost.
//!
//! `covis-air [--listen ADDR] [--seed S] [--duration SECONDS] [--spin-us US] [--max-nodes N]
//! [medium options]` serves until killed (or for SECONDS), printing `listening on ADDR` first
//! and its counters at the end. `--spin-us` (default 500) trades CPU for punctuality: see
//! `air::serve`. Medium options: see `covis_sim_net::cli::MediumArgs`.
//!
//! `covis-air load --hub ADDR [--nodes 16] [--hz 15] [--datagrams 5] [--payload 1253]
//! [--duration 10]` plays that many daemons (one socket each, random phases), then prints the
//! hub's counters, including its lateness p50 and p99.

use std::net::UdpSocket;
use std::process::ExitCode;
use std::time::{Duration, Instant as WallInstant};

use clap::{Args, Parser, Subcommand};
use covis_cli::Error;
use covis_contract::air::{parse_stats_reply, Deliver, Envelope};
use covis_sim_net::air::{serve, Hub, DEFAULT_MAX_NODES, DEFAULT_SPIN_US};
use covis_sim_net::cli::MediumArgs;
use covis_sim_net::host::HostConfig;
use covis_sim_net::medium::MediumConfig;
use covis_sim_net::rng::Rng;

/// The real-time 802.11 medium hub that daemons on one machine talk through.
#[derive(Debug, Parser)]
#[command(name = "covis-air", version, args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    hub: HubArgs,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Play many daemons against a running hub, then print its counters
    Load(LoadArgs),
    #[command(flatten)]
    Meta(covis_cli::Meta),
}

#[derive(Debug, Args)]
struct HubArgs {
    /// Address to serve on (port 0: any; the line `listening on ADDR` says which)
    #[arg(long, value_name = "ADDR", default_value = "127.0.0.1:7400")]
    listen: String,
    /// Seed of the medium's randomness
    #[arg(long, value_name = "S", default_value_t = 1)]
    seed: u64,
    /// Serve this long, seconds (0: until killed)
    #[arg(long, value_name = "SECONDS", default_value_t = 0.0, value_parser = covis_cli::seconds)]
    duration: f64,
    /// Busy-wait this long before each delivery, microseconds (CPU for punctuality)
    #[arg(long, value_name = "US", default_value_t = DEFAULT_SPIN_US)]
    spin_us: u64,
    /// Most nodes the hub registers
    #[arg(long, value_name = "N", default_value_t = DEFAULT_MAX_NODES)]
    max_nodes: usize,
    #[command(flatten)]
    medium: MediumArgs,
}

#[derive(Debug, Args)]
struct LoadArgs {
    /// The hub's address
    #[arg(long, value_name = "ADDR")]
    hub: String,
    /// Daemons to play
    #[arg(long, value_name = "N", default_value_t = 16, value_parser = clap::value_parser!(u32).range(1..))]
    nodes: u32,
    /// Embeddings per second of each
    #[arg(long, value_name = "HZ", default_value_t = 15.0, value_parser = covis_cli::hertz)]
    hz: f64,
    /// Datagrams per embedding
    #[arg(long, value_name = "N", default_value_t = 5)]
    datagrams: usize,
    /// Bytes per datagram
    #[arg(long, value_name = "BYTES", default_value_t = 1253)]
    payload: usize,
    /// Seconds to play
    #[arg(long, value_name = "SECONDS", default_value_t = 10.0, value_parser = covis_cli::seconds)]
    duration: f64,
    /// Seed of the phases
    #[arg(long, value_name = "S", default_value_t = 1)]
    seed: u64,
}

fn main() -> ExitCode {
    covis_cli::run(|cli: Cli| match cli.command {
        None => hub(&cli.hub),
        Some(Command::Load(args)) => load(&args),
        Some(Command::Meta(meta)) => meta.print::<Cli>(),
    })
}

fn hub(a: &HubArgs) -> Result<(), Error> {
    let (listen, seed, spin_us) = (&a.listen, a.seed, a.spin_us);
    // The daemons bring real jitter and drift: the hub adds none.
    let config = a.medium.config(MediumConfig {
        host: HostConfig::ideal(),
        ..MediumConfig::default()
    });
    let socket = UdpSocket::bind(listen).map_err(|e| format!("bind {listen}: {e}"))?;
    let local = socket.local_addr().map_err(|e| e.to_string())?;
    covis_cli::line(format_args!("listening on {local}"))?;
    let mut hub = Hub::new(config, seed, a.max_nodes);
    let until = (a.duration > 0.0).then(|| Duration::from_secs_f64(a.duration));
    serve(&socket, &mut hub, until, spin_us).map_err(|e| e.to_string())?;
    covis_cli::out(hub.report())
}

fn load(a: &LoadArgs) -> Result<(), Error> {
    let (hub, nodes, hz, datagrams, payload, duration) =
        (&a.hub, a.nodes, a.hz, a.datagrams, a.payload, a.duration);
    if duration == 0.0 {
        return Err(Error::Usage("--duration: want more than 0 seconds".into()));
    }
    let io = |e: std::io::Error| Error::Failed(e.to_string());
    let hub_addr = std::net::ToSocketAddrs::to_socket_addrs(hub.as_str())
        .ok()
        .and_then(|mut a| a.next())
        .ok_or_else(|| Error::Usage(format!("--hub {hub}: want HOST:PORT")))?;
    // Loopback for a hub here; any address for one on another host (the route picks it).
    let local = if hub_addr.ip().is_loopback() {
        "127.0.0.1:0"
    } else {
        "0.0.0.0:0"
    };
    let sockets: Vec<UdpSocket> = (0..nodes)
        .map(|_| UdpSocket::bind(local))
        .collect::<Result<_, _>>()
        .map_err(io)?;
    for (node, s) in sockets.iter().enumerate() {
        s.set_nonblocking(true).map_err(io)?;
        s.send_to(&Envelope::Hello { node: node as u32 }.encode(), hub_addr)
            .map_err(io)?;
    }
    let mut rng = Rng::new(a.seed);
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
                    s.send_to(&env.encode(), hub_addr).map_err(io)?;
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
    covis_cli::line(format_args!(
        "load: nodes={nodes} sent={sent} received={received} malformed={malformed}"
    ))?;
    let asker = &sockets[0];
    asker.set_nonblocking(false).map_err(io)?;
    asker
        .set_read_timeout(Some(Duration::from_secs(2)))
        .map_err(io)?;
    asker
        .send_to(&Envelope::Stats.encode(), hub_addr)
        .map_err(io)?;
    loop {
        let (len, _) = asker
            .recv_from(&mut buf)
            .map_err(|e| Error::Failed(format!("no STATS reply: {e}")))?;
        if let Some(text) = parse_stats_reply(&buf[..len]) {
            return covis_cli::out(String::from_utf8_lossy(text));
        }
    }
}
