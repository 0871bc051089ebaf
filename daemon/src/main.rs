//! `covisd`: see `covisd --help` and the library documentation.

use std::process::ExitCode;

use covisd::args::{Cli, Command};
use covisd::cli;

fn main() -> ExitCode {
    covis_cli::run(|args: Cli| match args.command {
        Command::Run { config } => Ok(covisd::run::run(&config)?),
        Command::CheckConfig { file } => covis_cli::line(cli::check_config(&file)?),
        Command::Keygen { file } => cli::keygen(&file),
        Command::Doctor { config, ibss } => Ok(covisd::doctor::command(&config, ibss)?),
        Command::Status(client) => cli::query(&client, false),
        Command::Peers(client) => cli::query(&client, true),
        Command::Watch(watch) => cli::watch(&watch),
        Command::Key(action) => cli::key(&action),
        Command::Meta(meta) => meta.print::<Cli>(),
    })
}
