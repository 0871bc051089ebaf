//! `covis-sim`: validation of the medium model (`covis-sim validate`) and simulator sweeps.
//!
//! `covis-sim validate [--seed S]` prints every check (model figure, reference, tolerance) and
//! exits with status 1 if any is out of tolerance.

use std::process::ExitCode;

use covis_sim_net::validate::{checks, Scale};

const USAGE: &str = "usage: covis-sim validate [--seed S]";

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args.first().map(String::as_str) {
        Some("validate") => validate(&args[1..]),
        _ => {
            eprintln!("{USAGE}");
            ExitCode::from(2)
        }
    }
}

fn validate(args: &[String]) -> ExitCode {
    let seed = match args {
        [] => 1,
        [flag, s] if flag == "--seed" => match s.parse() {
            Ok(s) => s,
            Err(_) => {
                eprintln!("--seed wants an integer\n{USAGE}");
                return ExitCode::from(2);
            }
        },
        _ => {
            eprintln!("{USAGE}");
            return ExitCode::from(2);
        }
    };
    let scale = Scale::full();
    println!(
        "covis-sim validate: seed {seed}, saturated runs {} s, periodic runs {} x {} s",
        scale.saturated_s, scale.periodic_runs, scale.periodic_s
    );
    println!(
        "{:<66} {:>10} {:>10}  {:<26} result",
        "check", "model", "reference", "tolerance"
    );
    let all = checks(scale, seed);
    let mut failed = 0;
    for c in &all {
        let verdict = if c.passed() { "ok" } else { "FAIL" };
        failed += usize::from(!c.passed());
        println!(
            "{:<66} {:>10.3} {:>10.3}  {:<26} {verdict}",
            c.name,
            c.model,
            c.reference,
            c.tolerance_text()
        );
    }
    println!("{} checks, {failed} failed", all.len());
    if failed == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    }
}
