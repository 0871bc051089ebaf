//! `covis-sim`: validation of the medium model and swarm sweeps in virtual time.
//!
//! - `covis-sim validate [--seed S]` prints every check (model figure, reference,
//!   tolerance) and exits with status 1 if any is out of tolerance.
//! - `covis-sim sweep --schedulers LIST --nodes LIST --duration SECONDS --seeds K
//!   --rate-mbps R [--warmup SECONDS] [--layout clique|line:M|grid:M] [--parity M (default 1)]
//!   [--loss P] [--burst-loss P:BURST] [--band 5|2.4] [--access dcf|vo|vi|be|bk] [--queue N]
//!   [--join K:S,...] [--leave K:S,...] [--json FILE] [--plot FILE.svg]` runs every
//!   (scheduler, N, seed), prints a table and the speed-up over real time, and writes the JSON
//!   and the plot. `--join K:S` starts node K (an index, or `last`) S seconds into the run
//!   instead of at 0; `--leave K:S` stops it at S. `--access` is the channel access (legacy
//!   DCF, the default, or an EDCA access category; docs/simulator.md).

use std::process::ExitCode;

use covis_protocol::{EndpointConfig, SchedulerKind};
use covis_sim_net::cli::Args;
use covis_sim_net::swarm::{run, Layout, Presence, SwarmConfig};
use covis_sim_net::sweep;
use covis_sim_net::validate::{checks, Scale};

const USAGE: &str = "usage: covis-sim validate [--seed S]\n       \
    covis-sim sweep --schedulers naive --nodes 2,4,8 --duration 60 --seeds 3 --rate-mbps 6 \
    [--warmup 2] [--layout clique|line:M|grid:M] [--parity M] [--loss P] [--burst-loss P:BURST] \
    [--band 5|2.4] [--access dcf|vo|vi|be|bk] [--queue N] [--join K:S,...] [--leave K:S,...] [--json FILE] [--plot FILE.svg]";

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let result = match args.first().map(String::as_str) {
        Some("validate") => validate(&args[1..]),
        Some("sweep") => sweep_cmd(&args[1..]),
        _ => Err(String::new()),
    };
    match result {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::FAILURE,
        Err(e) => {
            if !e.is_empty() {
                eprintln!("covis-sim: {e}");
            }
            eprintln!("{USAGE}\nschedulers: {}", SchedulerKind::names(", "));
            ExitCode::from(2)
        }
    }
}

fn validate(args: &[String]) -> Result<bool, String> {
    let mut a = Args::parse(args)?;
    let seed = a.get("seed", 1u64)?;
    a.finish()?;
    let scale = Scale::full();
    println!(
        "covis-sim validate: seed {seed}, saturated runs {} s, periodic runs {} seeds x {} s",
        scale.saturated_s, scale.periodic_runs, scale.periodic_s
    );
    println!(
        "{:<66} {:>10} {:>10}  {:<28} result",
        "check", "model", "reference", "tolerance"
    );
    let all = checks(scale, seed);
    let mut failed = 0;
    for c in &all {
        let verdict = if c.passed() { "ok" } else { "FAIL" };
        failed += usize::from(!c.passed());
        println!(
            "{:<66} {:>10.3} {:>10.3}  {:<28} {verdict}",
            c.name,
            c.model,
            c.reference,
            c.tolerance_text()
        );
    }
    println!("{} checks, {failed} failed", all.len());
    Ok(failed == 0)
}

fn sweep_cmd(args: &[String]) -> Result<bool, String> {
    let mut a = Args::parse(args)?;
    let kinds: Vec<SchedulerKind> = a.list("schedulers", vec![SchedulerKind::Naive])?;
    let nodes: Vec<usize> = a.list("nodes", vec![2, 4, 6, 7, 8, 12, 16, 24, 32, 48, 64])?;
    let duration: f64 = a.get("duration", 60.0)?;
    let warmup: f64 = a.get("warmup", 2.0)?;
    let seeds: u64 = a.get("seeds", 3)?;
    let parity: u8 = a.get("parity", EndpointConfig::default().parity_fragments)?;
    let layout_text = a.take("layout").unwrap_or_else(|| "clique".into());
    let layout = Layout::parse(&layout_text)
        .ok_or_else(|| format!("--layout {layout_text}: want clique, line:M or grid:M"))?;
    let joins: Vec<String> = a.list("join", Vec::new())?;
    let leaves: Vec<String> = a.list("leave", Vec::new())?;
    let json_path = a.take("json");
    let plot_path = a.take("plot");
    let base = SwarmConfig::new(2, 0);
    let medium = a.medium(base.medium)?;
    a.finish()?;
    let mut reports = Vec::new();
    let (mut simulated, mut wall) = (0.0, 0.0);
    for kind in &kinds {
        for &n in &nodes {
            for seed in 1..=seeds {
                let mut config = SwarmConfig::new(n, seed);
                config.medium = medium;
                config.layout = layout;
                config.warmup_s = warmup;
                config.duration_s = duration;
                config.endpoint.scheduler = *kind;
                config.endpoint.parity_fragments = parity;
                config.presence = presence(n, &joins, &leaves)?;
                let r = run(&config).map_err(|e| e.to_string())?;
                simulated += warmup + duration;
                wall += r.wall_s;
                eprintln!(
                    "{} N={n} seed={seed}: E={:.3} E_phys={:.3} AoI={:.1} ms ({:.1} s wall, {:.0}x real time)",
                    r.scheduler,
                    r.efficiency,
                    r.efficiency_phys,
                    r.aoi_mean_ms,
                    r.wall_s,
                    (warmup + duration) / r.wall_s.max(1e-9)
                );
                reports.push(r);
            }
        }
    }
    print!("{}", sweep::table(&reports));
    println!(
        "{} runs, {simulated:.0} simulated s in {wall:.1} wall s: {:.0}x real time",
        reports.len(),
        simulated / wall.max(1e-9)
    );
    let write = |path: &Option<String>, text: String| -> Result<(), String> {
        match path {
            Some(p) => std::fs::write(p, text).map_err(|e| format!("write {p}: {e}")),
            None => Ok(()),
        }
    };
    write(
        &json_path,
        sweep::json(&reports).map_err(|e| e.to_string())?,
    )?;
    write(&plot_path, sweep::svg(&reports))?;
    Ok(true)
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
