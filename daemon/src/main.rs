//! `covisd`: see `covisd --help` and the library documentation.

use std::path::Path;
use std::process::ExitCode;

use covisd::cli;

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let result = match args.first().map(String::as_str) {
        Some("run") => match args.get(1..).unwrap_or_default() {
            [flag, file] if flag == "--config" || flag == "-c" => covisd::run::run(Path::new(file)),
            _ => Err(format!("run needs --config FILE\n{}", cli::USAGE)),
        },
        Some("check-config") => match args.get(1..).unwrap_or_default() {
            [file] => cli::check_config(Path::new(file)).map(|s| println!("{s}")),
            _ => Err(format!("check-config needs FILE\n{}", cli::USAGE)),
        },
        Some("keygen") => match args.get(1..).unwrap_or_default() {
            [file] => {
                cli::keygen(Path::new(file)).map(|()| println!("wrote a new swarm key to {file}"))
            }
            _ => Err(format!("keygen needs FILE\n{}", cli::USAGE)),
        },
        Some("doctor") => covisd::doctor::command(&args[1..]),
        Some(cmd @ ("status" | "peers" | "watch")) => cli::client_command(cmd, &args[1..]),
        Some("--version" | "-V") => {
            println!("covisd {}", env!("CARGO_PKG_VERSION"));
            Ok(())
        }
        Some("--help" | "-h" | "help") => {
            println!("{}", cli::USAGE);
            Ok(())
        }
        _ => Err(cli::USAGE.to_owned()),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("covisd: {e}");
            ExitCode::FAILURE
        }
    }
}
