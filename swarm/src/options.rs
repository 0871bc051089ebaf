//! covis-swarm's command line.

use std::net::{Ipv4Addr, SocketAddrV4};
use std::path::PathBuf;

use clap::{Parser, Subcommand};
use covis_protocol::airtime::{Rate, MAX_MSDU_UDP_PAYLOAD};
use covis_protocol::MIN_DATAGRAM_PAYLOAD;
use covis_protocol::{Dtype, EndpointConfig, SchedulerKind};
use covis_sim_net::cli::LossArgs;

use crate::camera::ErrorModel;
use crate::kinematics::{Crossing, Formation, Trajectory};
use crate::remote::{RemoteSpec, SshSetup};

/// A team of covisd daemons on localhost holding a formation over a simulated 802.11
/// channel, from visual pose estimates alone.
#[derive(Debug, Parser)]
#[command(
    name = "covis-swarm",
    version,
    args_conflicts_with_subcommands = true,
    long_about = "Starts covis-air and one covisd per robot on localhost (keys, configs and logs \
in a temporary folder), drives a leader along a reference trajectory and lets the followers \
hold their formation places from their daemons' visual pose estimates; prints a live table \
and a final report.",
    after_help = "Binaries (covisd, covis-air) are looked for in $COVIS_BIN_DIR, then next to \
covis-swarm. The oracle model and ONNX Runtime come from `bash tools/setup-inference.sh`."
)]
pub struct Cli {
    /// A subcommand instead of a run.
    #[command(subcommand)]
    pub command: Option<Command>,
    /// The run's options.
    #[command(flatten)]
    pub run: RunArgs,
}

/// covis-swarm's subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run a hostile (or, with --insider, key-holding) injector against a hub
    Inject(crate::inject::InjectArgs),
    /// `completions SHELL` and `man`.
    #[command(flatten)]
    Meta(covis_cli::Meta),
}

/// A run's options as given (checked into [`Options`] by [`Options::from_args`]).
#[derive(Clone, Debug, Default, PartialEq, clap::Args)]
pub struct RunArgs {
    /// Robots, the leader included (2..=64) [default: 8]
    #[arg(long, value_name = "N", allow_negative_numbers = true)]
    pub robots: Option<usize>,
    /// Seconds to run [default: 60]
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    pub duration: Option<f64>,
    /// 802.11a rate of the simulated channel, Mbit/s (the daemons run at 5 GHz: 6, 9, 12,
    /// 18, 24, 36, 48, 54) [default: 6]
    #[arg(long, value_name = "MBPS")]
    pub rate_mbps: Option<Rate>,
    /// Scheduler of every daemon (naive, limeric, tdma, fixed) [default: tdma]
    #[arg(long, value_name = "S")]
    pub scheduler: Option<SchedulerKind>,
    /// Element type the daemons send embeddings in (f16, u8, f32; their `wire_dtype`): the
    /// cameras publish f16 [default: f16]
    #[arg(long, value_name = "DTYPE")]
    pub dtype: Option<Dtype>,
    /// Largest UDP payload of a datagram, bytes (the daemons' `protocol.max_datagram_payload`;
    /// 1800 cuts an f16 embedding into four datagrams instead of five) [default: 1400]
    #[arg(long, value_name = "BYTES",
          value_parser = clap::value_parser!(u64).range(MIN_DATAGRAM_PAYLOAD as u64..=MAX_MSDU_UDP_PAYLOAD as u64))]
    pub max_payload: Option<u64>,
    /// The leader's reference: figure8, rectangle or static [default: figure8]
    #[arg(long, value_name = "T", value_parser = parse_trajectory)]
    pub trajectory: Option<Trajectory>,
    /// Formation: wedge, line, column, grid, or x,z;x,z;... in the leader's frame (x right,
    /// z behind, metres) [default: wedge up to 5 robots, grid beyond]; the trajectory is
    /// scaled up for formations wider than the paper's (1.56 m)
    #[arg(long, value_name = "F", allow_hyphen_values = true)]
    pub formation: Option<String>,
    /// Two formations of ROBOTS / 2, each following its own leader, on parallel lanes: they
    /// start GAP_M metres apart (beyond carrier-sense range from about 60 m), drive through
    /// each other's radio neighbourhood and apart again (docs/swarm.md, "Two formations
    /// crossing"); instead of --trajectory
    #[arg(long, value_name = "GAP_M", allow_negative_numbers = true)]
    pub crossing: Option<f64>,
    /// Seed for start poses, camera errors and the channel [default: 1]
    #[arg(long, value_name = "N")]
    pub seed: Option<u64>,
    /// Scale of the injected estimate error (0: exact) [default: 1]
    #[arg(long, value_name = "K", allow_negative_numbers = true)]
    pub noise: Option<f64>,
    /// Seconds before errors are counted [default: 10, or a sixth of --duration if shorter]
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    pub settle: Option<f64>,
    /// Write the report as JSON
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Draw trajectories and tracking error (SVG)
    #[arg(long, value_name = "FILE.svg")]
    pub plot: Option<PathBuf>,
    /// SIGKILL robot ROBOT's daemon at T s, restart it DOWN s later [DOWN default: 2]
    #[arg(long, value_name = "ROBOT:T[:DOWN]")]
    pub kill_at: Option<String>,
    /// SIGKILL a daemon every S s, robots 1, 2, ..., N, 1, ... in turn, each restarted DOWN s
    /// later (DOWN < S) [DOWN default: 2]
    #[arg(long, value_name = "S[:DOWN]")]
    pub kill_every: Option<String>,
    /// Run an injector without the key, sending forged and replayed datagrams (replays of
    /// restarted robots' old epochs included)
    #[arg(long)]
    pub hostile: bool,
    /// Run an injector holding the swarm key, sending time pushes, cycle stretches, counter
    /// jumps and Sybil bursts
    #[arg(long)]
    pub insider: bool,
    /// Only these of the insider's attacks (comma-separated: time_push_hour, time_push_far,
    /// cycle_stretch, counter_jump, sybil)
    #[arg(long, value_name = "LIST")]
    pub insider_attacks: Option<String>,
    /// A clean run's --json report: with --hostile or --insider, each robot's received rate is
    /// judged against its rate there [default: against its share of the bound B(N), which no
    /// clean run exceeds]
    #[arg(long, value_name = "FILE")]
    pub baseline: Option<PathBuf>,
    /// Obstacles in the world, the oracle BEV pair in every daemon: reports each robot's BEV
    /// IoU with its own view only and with its neighbours' (checks the pipeline, frames and
    /// timing, not a learned model)
    #[arg(long)]
    pub bev: bool,
    /// Live table period, seconds (0: none) [default: 5]
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    pub table_every: Option<f64>,
    /// Keep the temporary folder (its path is printed)
    #[arg(long)]
    pub keep: bool,
    /// Random loss on the channel (passed on to covis-air).
    #[command(flatten)]
    pub loss: LossArgs,
    /// Address covis-air listens on: one every daemon's host reaches, with --remote
    /// [default: 127.0.0.1:0, any free port]
    #[arg(long, value_name = "IP:PORT")]
    pub hub_listen: Option<SocketAddrV4>,
    /// Run these robots' daemons on the ssh destination DEST (ROBOTS: N or A-B; repeatable;
    /// docs/swarm.md, "Daemons on other hosts")
    #[arg(long, value_name = "ROBOTS=DEST")]
    pub remote: Vec<RemoteSpec>,
    /// The ssh client for --remote [default: ssh]
    #[arg(long, value_name = "PROGRAM")]
    pub ssh: Option<PathBuf>,
    /// An ssh option for --remote, `Name=value` (passed as -o; repeatable)
    #[arg(long, value_name = "OPTION")]
    pub ssh_option: Vec<String>,
    /// covisd on the remote hosts [default: covisd, from the remote PATH]
    #[arg(long, value_name = "PATH")]
    pub remote_covisd: Option<String>,
    /// ONNX Runtime on the remote hosts [default: the same path as here]
    #[arg(long, value_name = "PATH")]
    pub remote_runtime: Option<PathBuf>,
}

fn parse_trajectory(text: &str) -> Result<Trajectory, String> {
    Trajectory::parse(text).ok_or_else(|| "want figure8, rectangle or static".into())
}

/// A daemon to kill and restart.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KillAt {
    /// The robot (1 = the leader).
    pub robot: usize,
    /// When, seconds since the start.
    pub at_s: f64,
    /// How long it stays down, seconds.
    pub down_s: f64,
}

/// Daemons killed and restarted in turn, all run long.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KillEvery {
    /// Seconds between kills (the first at this time).
    pub every_s: f64,
    /// How long each stays down, seconds.
    pub down_s: f64,
}

impl KillEvery {
    /// The kills of a run of `duration_s` with `robots` robots: the k-th (k = 0, 1, ...) at
    /// (k + 1) x every, of robot k mod N + 1, all whose restart falls inside the run.
    pub fn plan(&self, robots: usize, duration_s: f64) -> Vec<KillAt> {
        (1..)
            .map(|k| (k, k as f64 * self.every_s))
            .take_while(|&(_, at_s)| at_s + self.down_s < duration_s)
            .map(|(k, at_s)| KillAt {
                robot: (k - 1) % robots + 1,
                at_s,
                down_s: self.down_s,
            })
            .collect()
    }
}

/// Everything the run is told.
#[derive(Clone, Debug, PartialEq)]
pub struct Options {
    /// Robots, the leader included.
    pub robots: usize,
    /// Run length, seconds.
    pub duration_s: f64,
    /// Channel rate, Mbit/s.
    pub rate_mbps: u32,
    /// Scheduler of every daemon.
    pub scheduler: SchedulerKind,
    /// What the daemons send embeddings in.
    pub dtype: Dtype,
    /// The daemons' `protocol.max_datagram_payload`, bytes.
    pub max_datagram_payload: usize,
    /// The leader's reference.
    pub trajectory: Trajectory,
    /// The followers' places (in each formation, with `crossing`).
    pub formation: Formation,
    /// `--crossing`: two formations instead of one.
    pub crossing: Option<Crossing>,
    /// Seed.
    pub seed: u64,
    /// The injected estimate error.
    pub error_model: ErrorModel,
    /// Errors are counted from this time on, seconds.
    pub settle_s: f64,
    /// Report file.
    pub json: Option<PathBuf>,
    /// Plot file.
    pub plot: Option<PathBuf>,
    /// Daemon to kill and restart.
    pub kill_at: Option<KillAt>,
    /// Daemons to kill and restart in turn.
    pub kill_every: Option<KillEvery>,
    /// Run the keyless injector.
    pub hostile: bool,
    /// Run the key-holding injector.
    pub insider: bool,
    /// `--insider-attacks`: the insider's attacks, as given (checked); None: all.
    pub insider_attacks: Option<String>,
    /// A clean run's report to judge received rates against.
    pub baseline: Option<PathBuf>,
    /// `--bev`: obstacles, the oracle BEV pair, BEV scored.
    pub bev: bool,
    /// Live table period, seconds (0: none).
    pub table_every_s: f64,
    /// Keep the temporary folder.
    pub keep: bool,
    /// `--loss`, `--burst-loss`: the channel's random loss, passed on to covis-air.
    pub loss: LossArgs,
    /// `--hub-listen`: covis-air's address.
    pub hub_listen: SocketAddrV4,
    /// `--remote`: robots whose daemons run on other hosts.
    pub remote: Vec<RemoteSpec>,
    /// `--ssh`, `--ssh-option`, `--remote-covisd`, `--remote-runtime`.
    pub ssh: SshSetup,
}

impl Default for Options {
    fn default() -> Options {
        Options {
            robots: 8,
            duration_s: 60.0,
            rate_mbps: 6,
            scheduler: SchedulerKind::default(),
            dtype: Dtype::F16,
            max_datagram_payload: EndpointConfig::default().max_datagram_payload,
            trajectory: Trajectory::Figure8,
            formation: Formation::default_for(8),
            crossing: None,
            seed: 1,
            error_model: ErrorModel::default(),
            settle_s: 10.0,
            json: None,
            plot: None,
            kill_at: None,
            kill_every: None,
            hostile: false,
            insider: false,
            insider_attacks: None,
            baseline: None,
            bev: false,
            table_every_s: 5.0,
            keep: false,
            loss: LossArgs::default(),
            hub_listen: SocketAddrV4::new(Ipv4Addr::LOCALHOST, 0),
            remote: Vec::new(),
            ssh: SshSetup::default(),
        }
    }
}

impl Options {
    /// The leaders' path as reports name it: the `--trajectory`, or `crossing`.
    pub fn path_name(&self) -> &'static str {
        match self.crossing {
            Some(_) => "crossing",
            None => self.trajectory.name(),
        }
    }

    /// Parses a run's command line (without the program name); a message on error.
    pub fn parse(args: &[String]) -> Result<Options, String> {
        let cli = Cli::try_parse_from(
            std::iter::once("covis-swarm").chain(args.iter().map(String::as_str)),
        )
        .map_err(|e| e.to_string())?;
        Options::from_args(&cli.run)
    }

    /// Checks a run's options; the message names the option at fault.
    pub fn from_args(a: &RunArgs) -> Result<Options, String> {
        let d = Options::default();
        let robots = a.robots.unwrap_or(d.robots);
        if !(2..=64).contains(&robots) {
            return Err(format!("--robots {robots}: want 2..=64"));
        }
        let duration_s = a.duration.unwrap_or(d.duration_s);
        if !(duration_s.is_finite() && duration_s > 0.0) {
            return Err("--duration must be a positive number of seconds".into());
        }
        let rate = ofdm_rate(a)?;
        let crossing = a
            .crossing
            .map(|gap| check_crossing(gap, robots, a))
            .transpose()?;
        let per_formation = robots / crossing.map_or(1, |_| Crossing::FORMATIONS);
        let formation = match &a.formation {
            None => Formation::default_for(per_formation),
            Some(f) => Formation::parse(f)?,
        };
        formation.offsets(per_formation - 1)?;
        let noise = a.noise.unwrap_or(1.0);
        if !(noise.is_finite() && noise >= 0.0) {
            return Err("--noise must be >= 0".into());
        }
        let settle_s = settle_s(a, d.settle_s, duration_s)?;
        let kill_at = match &a.kill_at {
            None => None,
            Some(k) => Some(parse_kill_at(k, robots, duration_s)?),
        };
        let kill_every = match &a.kill_every {
            None => None,
            Some(k) => Some(parse_kill_every(k, duration_s)?),
        };
        if let Some(list) = &a.insider_attacks {
            crate::insider::InsiderAttack::parse_list(list)
                .map_err(|e| format!("--insider-attacks: {e}"))?;
        }
        let hub_listen = a.hub_listen.unwrap_or(d.hub_listen);
        check_hub_and_remote(a, robots, hub_listen)?;
        if a.bev && a.dtype == Some(Dtype::U8) {
            return Err(
                "--dtype u8 with --bev: the oracle's view rows share the pose's \
                        features, and their u8 step (about 4 m) would ruin the pose; use f16"
                    .into(),
            );
        }
        let table_every_s = a.table_every.unwrap_or(d.table_every_s);
        if !(table_every_s.is_finite() && table_every_s >= 0.0) {
            return Err("--table-every must be >= 0".into());
        }
        Ok(Options {
            robots,
            duration_s,
            rate_mbps: rate.mbps(),
            scheduler: a.scheduler.unwrap_or(d.scheduler),
            dtype: a.dtype.unwrap_or(d.dtype),
            max_datagram_payload: a.max_payload.map_or(d.max_datagram_payload, |b| b as usize),
            trajectory: a.trajectory.unwrap_or(d.trajectory),
            formation,
            crossing,
            seed: a.seed.unwrap_or(d.seed),
            error_model: ErrorModel::default().scaled(noise),
            settle_s,
            json: a.json.clone(),
            plot: a.plot.clone(),
            kill_at,
            kill_every,
            hostile: a.hostile,
            insider: a.insider,
            insider_attacks: a.insider_attacks.clone(),
            baseline: a.baseline.clone(),
            bev: a.bev,
            table_every_s,
            keep: a.keep,
            loss: a.loss.clone(),
            hub_listen,
            remote: a.remote.clone(),
            ssh: SshSetup {
                program: a.ssh.clone().unwrap_or(d.ssh.program),
                options: a.ssh_option.clone(),
                covisd: a.remote_covisd.clone().unwrap_or(d.ssh.covisd),
                runtime: a.remote_runtime.clone(),
            },
        })
    }
}

/// `--rate-mbps`: the daemons run at 5 GHz, so an OFDM rate (default 6 Mbit/s).
fn ofdm_rate(a: &RunArgs) -> Result<Rate, String> {
    let rate = a.rate_mbps.unwrap_or(Rate::OFDM6);
    if rate.is_ofdm() {
        return Ok(rate);
    }
    Err(format!(
        "--rate-mbps {}: the swarm's daemons run at 5 GHz, where the OFDM rates \
         (6, 9, 12, 18, 24, 36, 48, 54) are the ones there are",
        rate.mbps()
    ))
}

/// `--settle`: within the run; by default a sixth of it, as 10 s of the default 60 s, for
/// runs shorter than that (`default_s` otherwise).
fn settle_s(a: &RunArgs, default_s: f64, duration_s: f64) -> Result<f64, String> {
    match a.settle {
        None => Ok(default_s.min(duration_s / 6.0)),
        Some(s) if s.is_finite() && s >= 0.0 && s < duration_s => Ok(s),
        Some(s) => Err(format!(
            "--settle {s}: want 0 <= settle < duration ({duration_s})"
        )),
    }
}

/// `--hub-listen` is an address the daemons can send to, and `--remote`'s hosts fit it.
fn check_hub_and_remote(
    a: &RunArgs,
    robots: usize,
    hub_listen: SocketAddrV4,
) -> Result<(), String> {
    if hub_listen.ip().is_unspecified() {
        return Err(format!(
            "--hub-listen {hub_listen}: give the address the daemons send to, not 0.0.0.0"
        ));
    }
    crate::remote::check(&a.remote, robots, hub_listen)
}

/// `--crossing GAP_M`: an even team of at least two per formation, a sane gap, and none of
/// the options that assume one leader's path.
fn check_crossing(gap_m: f64, robots: usize, a: &RunArgs) -> Result<Crossing, String> {
    if !(gap_m.is_finite() && (2.0..=1000.0).contains(&gap_m)) {
        return Err(format!("--crossing {gap_m}: want a gap of 2..=1000 metres"));
    }
    if !robots.is_multiple_of(Crossing::FORMATIONS) || robots < 2 * Crossing::FORMATIONS {
        return Err(format!(
            "--crossing with --robots {robots}: want an even team of at least 4 (two formations, \
             each a leader and a follower or more)"
        ));
    }
    if a.trajectory.is_some() {
        return Err("--crossing sets both leaders' paths: leave out --trajectory".into());
    }
    if a.bev {
        return Err("--crossing with --bev: the room is built around one leader's path".into());
    }
    Ok(Crossing { gap_m })
}

fn parse_kill_at(text: &str, robots: usize, duration_s: f64) -> Result<KillAt, String> {
    let bad = || format!("--kill-at {text}: want ROBOT:T or ROBOT:T:DOWN (seconds)");
    let parts: Vec<&str> = text.split(':').collect();
    if !(2..=3).contains(&parts.len()) {
        return Err(bad());
    }
    let robot: usize = parts[0].parse().map_err(|_| bad())?;
    let at_s: f64 = parts[1].parse().map_err(|_| bad())?;
    let down_s: f64 = match parts.get(2) {
        Some(d) => d.parse().map_err(|_| bad())?,
        None => 2.0,
    };
    if !(1..=robots).contains(&robot) {
        return Err(format!(
            "--kill-at: robot {robot} is not one of 1..={robots}"
        ));
    }
    if !(at_s.is_finite() && down_s.is_finite() && at_s > 0.0 && down_s > 0.0)
        || at_s + down_s >= duration_s
    {
        return Err(format!(
            "--kill-at {text}: the kill and the restart must both fall inside the run ({duration_s} s)"
        ));
    }
    Ok(KillAt {
        robot,
        at_s,
        down_s,
    })
}

fn parse_kill_every(text: &str, duration_s: f64) -> Result<KillEvery, String> {
    let bad = || format!("--kill-every {text}: want S or S:DOWN (seconds, 0 < DOWN < S)");
    let (every, down) = match text.split_once(':') {
        Some((e, d)) => (e, Some(d)),
        None => (text, None),
    };
    let every_s: f64 = every.parse().map_err(|_| bad())?;
    let down_s: f64 = down.map_or(Ok(2.0), str::parse).map_err(|_| bad())?;
    if !(every_s.is_finite() && down_s.is_finite() && down_s > 0.0 && down_s < every_s) {
        return Err(bad());
    }
    if every_s + down_s >= duration_s {
        return Err(format!(
            "--kill-every {text}: the first kill and its restart must fall inside the run ({duration_s} s)"
        ));
    }
    Ok(KillEvery { every_s, down_s })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Result<Options, String> {
        Options::parse(&s.split_whitespace().map(String::from).collect::<Vec<_>>())
    }

    #[test]
    fn defaults_and_every_option() {
        assert_eq!(parse("").unwrap().formation, Formation::Grid);
        assert_eq!(parse("--robots 3").unwrap().formation, Formation::Wedge);
        // The settling time scales with a short run; one given is kept.
        assert_eq!(parse("").unwrap().settle_s, 10.0);
        assert_eq!(parse("--duration 3").unwrap().settle_s, 0.5);
        assert_eq!(parse("--duration 3 --settle 1").unwrap().settle_s, 1.0);
        let lossy = parse("--loss 0.05 --burst-loss 0.1:4").unwrap().loss;
        assert_eq!(lossy.to_args(), ["--loss", "0.05", "--burst-loss", "0.1:4"]);
        let o = parse(
            "--robots 3 --duration 20 --rate-mbps 24 --scheduler limeric --trajectory static \
             --formation -1,1;1,1 --seed 9 --noise 0 --settle 2 --json r.json --plot p.svg \
             --kill-at 2:5:1.5 --hostile --table-every 0 --keep --insider --kill-every 6:1 \
             --baseline clean.json --bev --dtype f32",
        )
        .unwrap();
        assert_eq!(o.robots, 3);
        assert_eq!(o.scheduler, SchedulerKind::Limeric);
        assert_eq!(o.dtype, Dtype::F32);
        assert_eq!(parse("--dtype u8").unwrap().dtype, Dtype::U8);
        assert_eq!(parse("").unwrap().max_datagram_payload, 1400);
        let big = parse("--max-payload 1800").unwrap();
        assert_eq!(big.max_datagram_payload, 1800);
        assert_eq!(o.error_model.position_sigma_m, 0.0);
        assert_eq!(
            o.kill_at,
            Some(KillAt {
                robot: 2,
                at_s: 5.0,
                down_s: 1.5
            })
        );
        assert!(o.hostile && o.keep && o.insider && o.bev);
        assert_eq!(o.baseline, Some(PathBuf::from("clean.json")));
        let every = o.kill_every.unwrap();
        assert_eq!(
            every,
            KillEvery {
                every_s: 6.0,
                down_s: 1.0
            }
        );
        // 20 s: kills at 6, 12 and 18 s (restarts at 7, 13, 19), robots 1, 2, 3 in turn.
        let plan = every.plan(3, 20.0);
        let kills: Vec<(usize, f64)> = plan.iter().map(|k| (k.robot, k.at_s)).collect();
        assert_eq!(kills, [(1, 6.0), (2, 12.0), (3, 18.0)]);
        assert_eq!(every.plan(2, 20.0)[2].robot, 1, "round again");
        assert!(
            every.plan(3, 18.5).len() == 2,
            "a restart past the end is not planned"
        );
    }

    #[test]
    fn crossing_splits_the_team_into_two_formations() {
        let o = parse("--crossing 80 --robots 16").unwrap();
        assert_eq!(o.crossing, Some(Crossing { gap_m: 80.0 }));
        assert_eq!(o.path_name(), "crossing");
        assert_eq!(parse("--robots 4").unwrap().path_name(), "figure8");
        // Each formation of 8 gets the default formation for 8.
        assert_eq!(o.formation, Formation::default_for(8));
        assert_eq!(parse("--robots 4").unwrap().crossing, None);
    }

    #[test]
    fn bad_options_say_what_is_wrong() {
        for (args, want) in [
            ("--robots 1", "2..=64"),
            (
                "--scheduler csma",
                "unknown scheduler \"csma\"; expected one of naive",
            ),
            ("--rate-mbps 7", "7 Mbit/s is not an 802.11a/b/g rate"),
            ("--rate-mbps 11", "802.11b's 11 Mbit/s is not modelled"),
            (
                "--rate-mbps 1",
                "--rate-mbps 1: the swarm's daemons run at 5 GHz",
            ),
            ("--loss 1.5", "'--loss <P>': want a probability"),
            ("--burst-loss 0.1", "want P:BURST"),
            ("--kill-at 9:5", "not one of"),
            ("--kill-at 2:59", "inside the run"),
            ("--kill-at x", "ROBOT:T"),
            ("--formation 1,1 --robots 4", "1 offsets for 3 followers"),
            ("--frobnicate 1", "unexpected argument '--frobnicate'"),
            (
                "--settle 70",
                "--settle 70: want 0 <= settle < duration (60)",
            ),
            ("--duration 3 --settle 3", "--settle 3: want"),
            ("--kill-every 5:5", "0 < DOWN < S"),
            ("--kill-every x", "want S or S:DOWN"),
            ("--insider-attacks sybil,x", "unknown insider attack \"x\""),
            ("--kill-every 59", "inside the run"),
            ("--hub-listen 0.0.0.0:7400", "not 0.0.0.0"),
            ("--hub-listen x", "invalid value 'x' for '--hub-listen"),
            ("--dtype bf16", "unknown dtype (expected f16, f32 or u8)"),
            ("--dtype u8 --bev", "--dtype u8 with --bev"),
            ("--max-payload 2269", "2269 is not in 1024..=2268"),
            ("--remote 2=hostb", "--remote needs --hub-listen"),
            ("--remote 2-9=hostb --hub-listen 10.0.0.1:0", "robots 1..=8"),
            ("--remote 2:hostb", "want ROBOTS=DEST"),
            ("--crossing 1", "--crossing 1: want a gap of 2..=1000"),
            ("--crossing nan", "want a gap"),
            (
                "--crossing 100 --robots 7",
                "want an even team of at least 4",
            ),
            (
                "--crossing 100 --robots 2",
                "want an even team of at least 4",
            ),
            (
                "--crossing 100 --trajectory static",
                "leave out --trajectory",
            ),
            ("--crossing 100 --bev", "--crossing with --bev"),
            (
                "--crossing 100 --robots 16 --formation 1,1",
                "1 offsets for 7 followers",
            ),
        ] {
            let e = parse(args).unwrap_err();
            assert!(e.contains(want), "{args}: {e}");
        }
    }
}
