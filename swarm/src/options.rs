//! covis-swarm's command line.

use std::path::PathBuf;

use covis_protocol::SchedulerKind;
use covis_sim_net::cli::Args;

use crate::camera::ErrorModel;
use crate::kinematics::{Formation, Trajectory};

/// The usage text (the scheduler names from the registry).
pub fn usage() -> String {
    format!(
        "\
usage: covis-swarm [options]
       covis-swarm inject --hub ADDR [--insider --key-file PATH] [--node ID] [--rate HZ]
                          [--duration S] [--seed N] [--x M --y M]

Starts covis-air and one covisd per robot on localhost (keys, configs and logs in a
temporary folder), drives a leader along a reference trajectory and lets the followers hold
their formation places from their daemons' visual pose estimates; prints a live table and a
final report.

options:
  --robots N            robots, the leader included (default 8; 2..=64)
  --duration S          seconds to run (default 60)
  --rate-mbps R         802.11 rate of the simulated channel (default 6)
  --scheduler S         {} (default {})
  --trajectory T        figure8 | rectangle | static (default figure8)
  --formation F         wedge | line | column | grid | x,z;x,z;... in the leader's
                        frame, x right, z behind, metres (default: wedge up to 5 robots,
                        grid beyond); the trajectory is scaled up for formations wider than
                        the paper's (1.56 m) so no place has to move faster than there
  --seed N              seed for start poses, camera errors and the channel (default 1)
  --noise K             scale of the injected estimate error (default 1; 0: exact)
  --settle S            seconds before errors are counted (default 10)
  --json FILE           write the report as JSON
  --plot FILE.svg       draw trajectories and tracking error
  --kill-at ROBOT:T[:DOWN]  SIGKILL robot ROBOT's daemon at T s, restart it DOWN s later
                        (default 2)
  --kill-every S[:DOWN] SIGKILL a daemon every S s, robots 1, 2, ..., N, 1, ... in turn,
                        each restarted DOWN s later (default 2; DOWN < S)
  --hostile             run an injector without the key, sending forged and replayed
                        datagrams (replays of restarted robots' old epochs included)
  --insider             run an injector holding the swarm key, sending time pushes, cycle
                        stretches, counter jumps and Sybil bursts
  --insider-attacks L   only these of the insider's attacks (comma-separated: time_push_hour,
                        time_push_far, cycle_stretch, counter_jump, sybil)
  --baseline FILE       a clean run's --json report: with --hostile or --insider, each
                        robot's received rate is judged against its rate there (default:
                        against its share of the bound B(N), which no clean run exceeds)
  --bev                 obstacles in the world, the oracle BEV pair in every daemon: reports
                        each robot's BEV IoU with its own view only and with its neighbours'
                        (checks the pipeline, frames and timing, not a learned model)
  --table-every S       live table period, seconds (default 5; 0: none)
  --keep                keep the temporary folder (its path is printed)

Binaries (covisd, covis-air) are looked for in $COVIS_BIN_DIR, then next to covis-swarm.
The oracle model and ONNX Runtime come from `bash tools/setup-inference.sh`.",
        SchedulerKind::names(" | "),
        SchedulerKind::default()
    )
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
    /// The leader's reference.
    pub trajectory: Trajectory,
    /// The followers' places.
    pub formation: Formation,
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
}

impl Default for Options {
    fn default() -> Options {
        Options {
            robots: 8,
            duration_s: 60.0,
            rate_mbps: 6,
            scheduler: SchedulerKind::default(),
            trajectory: Trajectory::Figure8,
            formation: Formation::default_for(8),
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
        }
    }
}

impl Options {
    /// Parses the command line (without the program name).
    pub fn parse(args: &[String]) -> Result<Options, String> {
        let d = Options::default();
        let mut a = Args::parse_with_switches(args, &["hostile", "insider", "keep", "bev"])?;
        let robots: usize = a.get("robots", d.robots)?;
        if !(2..=64).contains(&robots) {
            return Err(format!("--robots {robots}: want 2..=64"));
        }
        let duration_s: f64 = a.get("duration", d.duration_s)?;
        if !(duration_s.is_finite() && duration_s > 0.0) {
            return Err("--duration must be a positive number of seconds".into());
        }
        let rate_mbps: u32 = a.get("rate-mbps", d.rate_mbps)?;
        // The daemons run at 5 GHz: OFDM rates only.
        if !covis_protocol::airtime::Rate::from_mbps(rate_mbps).is_some_and(|r| r.is_ofdm()) {
            return Err(format!(
                "--rate-mbps {rate_mbps}: not an 802.11a rate (6, 9, 12, 18, 24, 36, 48, 54)"
            ));
        }
        let scheduler = match a.take("scheduler") {
            None => d.scheduler,
            Some(s) => s
                .parse::<SchedulerKind>()
                .map_err(|e| format!("--scheduler: {e}"))?,
        };
        let trajectory = match a.take("trajectory") {
            None => d.trajectory,
            Some(t) => Trajectory::parse(&t)
                .ok_or_else(|| format!("--trajectory {t}: want figure8, rectangle or static"))?,
        };
        let formation = match a.take("formation") {
            None => Formation::default_for(robots),
            Some(f) => Formation::parse(&f)?,
        };
        formation.offsets(robots - 1)?;
        let noise: f64 = a.get("noise", 1.0)?;
        if !(noise.is_finite() && noise >= 0.0) {
            return Err("--noise must be >= 0".into());
        }
        let settle_s: f64 = a.get("settle", d.settle_s)?;
        if !(settle_s.is_finite() && settle_s >= 0.0 && settle_s < duration_s) {
            return Err(format!(
                "--settle {settle_s}: want 0 <= settle < duration ({duration_s})"
            ));
        }
        let kill_at = match a.take("kill-at") {
            None => None,
            Some(k) => Some(parse_kill_at(&k, robots, duration_s)?),
        };
        let kill_every = match a.take("kill-every") {
            None => None,
            Some(k) => Some(parse_kill_every(&k, duration_s)?),
        };
        let insider_attacks = a.take("insider-attacks");
        if let Some(list) = &insider_attacks {
            crate::insider::InsiderAttack::parse_list(list)
                .map_err(|e| format!("--insider-attacks: {e}"))?;
        }
        let table_every_s: f64 = a.get("table-every", d.table_every_s)?;
        if !(table_every_s.is_finite() && table_every_s >= 0.0) {
            return Err("--table-every must be >= 0".into());
        }
        let options = Options {
            robots,
            duration_s,
            rate_mbps,
            scheduler,
            trajectory,
            formation,
            seed: a.get("seed", d.seed)?,
            error_model: ErrorModel::default().scaled(noise),
            settle_s,
            json: a.take("json").map(PathBuf::from),
            plot: a.take("plot").map(PathBuf::from),
            kill_at,
            kill_every,
            hostile: a.switch("hostile"),
            insider: a.switch("insider"),
            insider_attacks,
            baseline: a.take("baseline").map(PathBuf::from),
            bev: a.switch("bev"),
            table_every_s,
            keep: a.switch("keep"),
        };
        a.finish()?;
        Ok(options)
    }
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
        let o = parse(
            "--robots 3 --duration 20 --rate-mbps 24 --scheduler limeric --trajectory static \
             --formation -1,1;1,1 --seed 9 --noise 0 --settle 2 --json r.json --plot p.svg \
             --kill-at 2:5:1.5 --hostile --table-every 0 --keep --insider --kill-every 6:1 \
             --baseline clean.json --bev",
        )
        .unwrap();
        assert_eq!(o.robots, 3);
        assert_eq!(o.scheduler, SchedulerKind::Limeric);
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
    fn bad_options_say_what_is_wrong() {
        for (args, want) in [
            ("--robots 1", "2..=64"),
            (
                "--scheduler csma",
                "unknown scheduler \"csma\"; expected one of naive",
            ),
            ("--rate-mbps 7", "not an 802.11a rate"),
            ("--rate-mbps 1", "not an 802.11a rate"),
            ("--kill-at 9:5", "not one of"),
            ("--kill-at 2:59", "inside the run"),
            ("--kill-at x", "ROBOT:T"),
            ("--formation 1,1 --robots 4", "1 offsets for 3 followers"),
            ("--frobnicate 1", "unknown flag"),
            ("--settle 70", "settle"),
            ("--kill-every 5:5", "0 < DOWN < S"),
            ("--kill-every x", "want S or S:DOWN"),
            ("--insider-attacks sybil,x", "unknown insider attack \"x\""),
            ("--kill-every 59", "inside the run"),
        ] {
            let e = parse(args).unwrap_err();
            assert!(e.contains(want), "{args}: {e}");
        }
    }
}
