//! `covis-swarm`: see the library's docs and `covis-swarm --help`.

use std::process::ExitCode;

use covis_cli::Error;
use covis_swarm::options::{Cli, Command, Options, RunArgs};
use covis_swarm::{inject, plot, report, run, signal};

fn main() -> ExitCode {
    covis_cli::run(|cli: Cli| match cli.command {
        None => swarm(&cli.run),
        Some(Command::Inject(args)) => inject::main(&args),
        Some(Command::Meta(meta)) => meta.print::<Cli>(),
    })
}

fn swarm(args: &RunArgs) -> Result<(), Error> {
    let options = Options::from_args(args).map_err(Error::Usage)?;
    signal::install()?;
    let outcome = run::run(&options)?;
    covis_cli::out(report::text(&outcome.report))?;
    if let Some(path) = &options.json {
        let text = serde_json::to_string_pretty(&outcome.report).map_err(|e| e.to_string())?;
        std::fs::write(path, text + "\n").map_err(|e| format!("{}: {e}", path.display()))?;
        covis_cli::line(format_args!("report written to {}", path.display()))?;
    }
    if let Some(path) = &options.plot {
        std::fs::write(path, plot::render(&outcome.plot))
            .map_err(|e| format!("{}: {e}", path.display()))?;
        covis_cli::line(format_args!("plot written to {}", path.display()))?;
    }
    if outcome.report["interrupted"] == true {
        return Err("interrupted".into());
    }
    Ok(())
}
