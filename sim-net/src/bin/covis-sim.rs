//! `covis-sim`: validation of the medium model and swarm sweeps in virtual time.
//!
//! - `covis-sim validate [--seed S]` prints every check (model figure, reference,
//!   tolerance) and exits with status 1 if any is out of tolerance.
//! - `covis-sim sweep --schedulers LIST --nodes LIST [--duration SECONDS] [--seeds K]
//!   [medium options] ...` runs every (scheduler, N, seed), prints a table and the speed-up
//!   over real time, and writes the JSON and the plot. `covis-sim sweep --help` lists the
//!   options; docs/simulator.md explains them.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::{Args, Parser, Subcommand};
use covis_cli::Error;
use covis_protocol::airtime::MAX_MSDU_UDP_PAYLOAD;
use covis_protocol::MIN_DATAGRAM_PAYLOAD;
use covis_protocol::{
    nominal_message_len, Dtype, ParitySetting, SchedulerKind, DEFAULT_MAX_ADAPTIVE_PARITY,
    MAX_PARITY,
};
use covis_sim_net::background::{self, BackgroundSpec};
use covis_sim_net::cli::MediumArgs;
use covis_sim_net::mobility::Mobility;
use covis_sim_net::swarm::{run, Layout, Presence, SwarmConfig};
use covis_sim_net::sweep;
use covis_sim_net::validate::{checks, Scale};

/// Validation of the medium model and swarm sweeps in virtual time.
#[derive(Debug, Parser)]
#[command(name = "covis-sim", version, arg_required_else_help = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Check the medium model against its reference figures (exit status 1 if any is out)
    Validate {
        /// Seed of the validation runs
        #[arg(long, value_name = "S", default_value_t = 1)]
        seed: u64,
    },
    /// Run every (scheduler, N, seed) in virtual time; print a table, write JSON and a plot
    Sweep(Box<Sweep>),
    #[command(flatten)]
    Meta(covis_cli::Meta),
}

#[derive(Debug, Args)]
struct Sweep {
    /// Schedulers to run, comma-separated (naive, limeric, tdma)
    #[arg(long, value_name = "LIST", value_delimiter = ',', required = true)]
    schedulers: Vec<SchedulerKind>,
    /// Swarm sizes to run, comma-separated (e.g. 2,4,8)
    #[arg(long, value_name = "LIST", value_delimiter = ',', required = true)]
    nodes: Vec<usize>,
    /// Measured seconds of each run
    #[arg(long, value_name = "SECONDS", default_value_t = 60.0)]
    duration: f64,
    /// Seconds before the measurement starts
    #[arg(long, value_name = "SECONDS", default_value_t = 2.0)]
    warmup: f64,
    /// Seeds per (scheduler, N): 1..=K
    #[arg(long, value_name = "K", default_value_t = 3)]
    seeds: u64,
    /// Parity fragments per embedding, 0..=8, or `adaptive` (chosen per message from the
    /// reception reports, at most --max-parity) [default: the endpoint's, 1]
    #[arg(long, value_name = "M|adaptive")]
    parity: Option<ParitySetting>,
    /// The most parity fragments adaptive parity may choose
    #[arg(long, value_name = "M", default_value_t = DEFAULT_MAX_ADAPTIVE_PARITY,
          value_parser = clap::value_parser!(u8).range(0..=i64::from(MAX_PARITY)))]
    max_parity: u8,
    /// Element type of the 128 x 24 embeddings sent (f16, u8, f32), the TDMA slot sized
    /// for it, as the daemon's protocol.wire_dtype [default: f16]
    #[arg(long, value_name = "DTYPE", default_value = "f16")]
    dtype: Dtype,
    /// TDMA slot guard, microseconds (the daemon's `protocol.guard_us`) [default: 300]
    #[arg(long, value_name = "US", value_parser = clap::value_parser!(u64).range(0..=10_000))]
    guard_us: Option<u64>,
    /// The largest UDP payload of a datagram, bytes (the daemon's
    /// `protocol.max_datagram_payload`; above 1472 the radio's MTU must be raised; at most
    /// 2268, what one 802.11 frame holds) [default: 1400]
    #[arg(long, value_name = "BYTES",
          value_parser = clap::value_parser!(u64).range(MIN_DATAGRAM_PAYLOAD as u64..=MAX_MSDU_UDP_PAYLOAD as u64))]
    max_payload: Option<u64>,
    /// Where the nodes stand: clique (one collision domain), line:M or grid:M (spacing,
    /// metres), random:SIDE (uniform in a SIDE x SIDE m square), clusters:K:GAP (K groups
    /// GAP m apart)
    #[arg(long, value_name = "LAYOUT", default_value = "clique", value_parser = Layout::parse)]
    layout: Layout,
    /// How the nodes move: static, waypoint:SPEED (random waypoint in the layout's area) or
    /// cross:SPEED (two halves drive through each other and back), SPEED in m/s
    #[arg(long, value_name = "MOBILITY", default_value = "static", value_parser = Mobility::parse)]
    mobility: Mobility,
    /// Node K (an index, or `last`) joins S seconds into the run instead of at 0 (comma-separated K:S)
    #[arg(long, value_name = "K:S,...", value_delimiter = ',')]
    join: Vec<String>,
    /// Node K (an index, or `last`) leaves S seconds into the run (comma-separated K:S)
    #[arg(long, value_name = "K:S,...", value_delimiter = ',')]
    leave: Vec<String>,
    /// Background traffic from stations that are not robots: LOAD (fraction of airtime at the
    /// PHY rate, 0 to 1) or `load:L[,stations:S][,ac:dcf|vo|vi|be|bk][,size:BYTES]`
    /// (defaults: 1 station, be, 1000 bytes)
    #[arg(long, value_name = "SPEC")]
    background: Option<BackgroundSpec>,
    /// Also play the oracle's schedule through the medium (standing layouts; it costs less
    /// than the run itself): `oracle_played_*` and `local_efficiency_played` in the reports
    #[arg(long)]
    play_oracle: bool,
    /// Write the reports as JSON
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
    /// Draw the reports (SVG)
    #[arg(long, value_name = "FILE.svg")]
    plot: Option<PathBuf>,
    #[command(flatten)]
    medium: MediumArgs,
}

fn main() -> ExitCode {
    covis_cli::run(|cli: Cli| match cli.command {
        Command::Validate { seed } => validate(seed),
        Command::Sweep(args) => sweep_cmd(&args),
        Command::Meta(meta) => meta.print::<Cli>(),
    })
}

fn validate(seed: u64) -> Result<(), Error> {
    let scale = Scale::full();
    covis_cli::line(format_args!(
        "covis-sim validate: seed {seed}, saturated runs {} s, periodic runs {} seeds x {} s",
        scale.saturated_s, scale.periodic_runs, scale.periodic_s
    ))?;
    covis_cli::line(format_args!(
        "{:<66} {:>10} {:>10}  {:<28} result",
        "check", "model", "reference", "tolerance"
    ))?;
    let all = checks(scale, seed);
    let mut failed = 0;
    for c in &all {
        let verdict = if c.passed() { "ok" } else { "FAIL" };
        failed += usize::from(!c.passed());
        covis_cli::line(format_args!(
            "{:<66} {:>10.3} {:>10.3}  {:<28} {verdict}",
            c.name,
            c.model,
            c.reference,
            c.tolerance_text()
        ))?;
    }
    covis_cli::line(format_args!("{} checks, {failed} failed", all.len()))?;
    match failed {
        0 => Ok(()),
        _ => Err(format!("{failed} of {} checks out of tolerance", all.len()).into()),
    }
}

fn sweep_cmd(a: &Sweep) -> Result<(), Error> {
    let medium = a.medium.config(SwarmConfig::new(2, 0).medium);
    let (kinds, nodes, seeds) = (&a.schedulers, &a.nodes, a.seeds);
    let (warmup, duration) = (a.warmup, a.duration);
    let mut reports = Vec::new();
    let (mut simulated, mut wall) = (0.0, 0.0);
    for kind in kinds {
        for &n in nodes {
            for seed in 1..=seeds {
                let mut config = SwarmConfig::new(n, seed);
                config.medium = medium;
                config.layout = a.layout;
                config.mobility = a.mobility;
                config.warmup_s = warmup;
                config.duration_s = duration;
                config.endpoint.scheduler = *kind;
                if let Some(parity) = a.parity {
                    parity.apply(&mut config.endpoint, a.max_parity);
                }
                config.dtype = a.dtype;
                config.endpoint.slot_message_len = nominal_message_len(a.dtype);
                if let Some(us) = a.guard_us {
                    config.endpoint.tdma.guard = Duration::from_micros(us);
                }
                if let Some(bytes) = a.max_payload {
                    config.endpoint.max_datagram_payload = bytes as usize;
                }
                config.presence = presence(n, &a.join, &a.leave).map_err(Error::Usage)?;
                config.background = a.background;
                config.play_oracle = a.play_oracle;
                let r = run(&config).map_err(|e| e.to_string())?;
                simulated += warmup + duration;
                wall += r.wall_s;
                eprintln!(
                    "{} N={n} seed={seed}: E={:.3} E_phys={:.3} AoI={:.1} ms E_local={:.3} ({:.1} s wall, {:.0}x real time)",
                    r.scheduler,
                    r.efficiency,
                    r.efficiency_phys,
                    r.aoi_mean_ms,
                    r.local_efficiency,
                    r.wall_s,
                    (warmup + duration) / r.wall_s.max(1e-9)
                );
                reports.push(r);
            }
        }
    }
    let write = |path: &Option<PathBuf>, text: String| -> Result<(), String> {
        match path {
            Some(p) => std::fs::write(p, text).map_err(|e| format!("write {}: {e}", p.display())),
            None => Ok(()),
        }
    };
    write(&a.json, sweep::json(&reports).map_err(|e| e.to_string())?)?;
    write(&a.plot, sweep::svg(&reports))?;
    covis_cli::out(sweep::table(&reports))?;
    let background = background::table(&reports);
    if !background.is_empty() {
        covis_cli::out(format_args!("\n{background}"))?;
    }
    covis_cli::line(format_args!(
        "{} runs, {simulated:.0} simulated s in {wall:.1} wall s: {:.0}x real time",
        reports.len(),
        simulated / wall.max(1e-9)
    ))
}

/// Presence of each of `n` nodes from `--join` and `--leave` entries `K:SECONDS`.
fn presence(n: usize, joins: &[String], leaves: &[String]) -> Result<Vec<Presence>, String> {
    let mut out = vec![
        Presence {
            join_s: 0.0,
            leave_s: None,
        };
        n
    ];
    let parse = |entry: &str| -> Result<(usize, f64), String> {
        let (k, secs) = entry
            .split_once(':')
            .ok_or(format!("`{entry}`: want K:SECONDS"))?;
        let k = match k {
            "last" => n - 1,
            k => k
                .parse()
                .map_err(|_| format!("`{entry}`: bad node index"))?,
        };
        let secs: f64 = secs.parse().map_err(|_| format!("`{entry}`: bad time"))?;
        if k >= n || !(secs >= 0.0 && secs.is_finite()) {
            return Err(format!("`{entry}`: no node {k} among {n}, or a bad time"));
        }
        Ok((k, secs))
    };
    for entry in joins {
        let (k, secs) = parse(entry)?;
        out[k].join_s = secs;
    }
    for entry in leaves {
        let (k, secs) = parse(entry)?;
        out[k].leave_s = Some(secs);
    }
    Ok(out)
}
