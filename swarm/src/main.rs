//! `covis-swarm`: see the library's docs and `covis-swarm --help`.

use std::process::ExitCode;

use covis_swarm::options::{usage, Options};
use covis_swarm::{inject, plot, report, run, signal};

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let result = match args.first().map(String::as_str) {
        Some("--help" | "-h" | "help") => {
            println!("{}", usage());
            Ok(())
        }
        Some("inject") => inject::main(&args[1..]),
        _ => swarm(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("covis-swarm: {e}");
            ExitCode::FAILURE
        }
    }
}

fn swarm(args: &[String]) -> Result<(), String> {
    let options = Options::parse(args).map_err(|e| format!("{e}\n\n{}", usage()))?;
    signal::install()?;
    let outcome = run::run(&options)?;
    print!("{}", report::text(&outcome.report));
    if let Some(path) = &options.json {
        let text = serde_json::to_string_pretty(&outcome.report).map_err(|e| e.to_string())?;
        std::fs::write(path, text + "\n").map_err(|e| format!("{}: {e}", path.display()))?;
        println!("report written to {}", path.display());
    }
    if let Some(path) = &options.plot {
        std::fs::write(path, plot::render(&outcome.plot))
            .map_err(|e| format!("{}: {e}", path.display()))?;
        println!("plot written to {}", path.display());
    }
    if outcome.report["interrupted"] == true {
        return Err("interrupted".into());
    }
    Ok(())
}
