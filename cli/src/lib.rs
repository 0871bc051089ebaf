//! `covis-cli`: what the command line of every covis program (`covisd`, `covis-swarm`,
//! `covis-air`, `covis-sim`, `covis-infer`) shares, so that they all behave alike:
//!
//! - [`run`] parses with clap: `--help` and `--version` print and exit 0; a usage error is
//!   one line (`PROGRAM: clap's message; try 'PROGRAM --help'`) and exit status 2;
//! - [`Meta`], the `completions SHELL` and `man` subcommands every program has;
//! - [`Error`], how a program ends badly: a usage error (2), a failure (1, one line), or its
//!   standard output closed by the reader ([`Error::Closed`]: `| head` ends it quietly with 0);
//! - [`out`] and [`line()`], writes to standard output that report a closed pipe as
//!   [`Error::Closed`] instead of panicking or printing "Broken pipe";
//! - [`colour`], whether a stream gets ANSI colour: a terminal only, `NO_COLOR` honoured.
//!
//! Invariant: nothing here writes to standard output except [`out`], [`line()`] and clap's own
//! help and version text (which ignores a closed pipe and exits 0).

use std::ffi::OsString;
use std::fmt;
use std::io::{self, IsTerminal, Write};
use std::process::ExitCode;

use clap::error::ErrorKind;
use clap::{CommandFactory, Parser, Subcommand};
use clap_complete::Shell;

/// The subcommands every covis program has, flattened into its own subcommands.
#[derive(Clone, Debug, PartialEq, Eq, Subcommand)]
pub enum Meta {
    /// Print the shell completion script for SHELL (bash, zsh, fish, elvish, powershell)
    Completions {
        /// The shell
        shell: Shell,
    },
    /// Print the man page (roff; `man -l -` reads it)
    Man,
}

impl Meta {
    /// The completion script or man page of the program whose command line is `C`.
    pub fn render<C: CommandFactory>(&self) -> Result<Vec<u8>, Error> {
        let mut cmd = C::command();
        let mut text = Vec::new();
        match self {
            Meta::Completions { shell } => {
                let name = cmd.get_name().to_owned();
                clap_complete::generate(*shell, &mut cmd, name, &mut text);
            }
            Meta::Man => clap_mangen::Man::new(cmd)
                .render(&mut text)
                .map_err(|e| Error::Failed(format!("man page: {e}")))?,
        }
        Ok(text)
    }

    /// Writes [`Meta::render`]'s text to standard output.
    pub fn print<C: CommandFactory>(&self) -> Result<(), Error> {
        let text = self.render::<C>()?;
        let mut stdout = io::stdout().lock();
        stdout
            .write_all(&text)
            .and_then(|()| stdout.flush())
            .map_err(Error::from)
    }
}

/// How a program ends other than successfully.
#[derive(Debug, PartialEq, Eq)]
pub enum Error {
    /// The command line is wrong (exit status 2); the message names the option.
    Usage(String),
    /// The work failed (exit status 1).
    Failed(String),
    /// Whoever read standard output closed it (`| head`): exit status 0, nothing printed.
    Closed,
}

impl From<String> for Error {
    fn from(message: String) -> Error {
        Error::Failed(message)
    }
}

impl From<&str> for Error {
    fn from(message: &str) -> Error {
        Error::Failed(message.to_owned())
    }
}

impl From<io::Error> for Error {
    /// A broken pipe is [`Error::Closed`]; anything else a failure.
    fn from(e: io::Error) -> Error {
        if e.kind() == io::ErrorKind::BrokenPipe {
            Error::Closed
        } else {
            Error::Failed(e.to_string())
        }
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Usage(m) | Error::Failed(m) => f.write_str(m),
            Error::Closed => f.write_str("standard output closed"),
        }
    }
}

/// The longest time an option may give, in seconds (about 31 years): every such value then
/// fits a `Duration`, whose conversion from a larger or non-finite number panics.
pub const MAX_SECONDS: f64 = 1e9;

/// A clap value parser for a time in seconds: a finite number from 0 to [`MAX_SECONDS`].
pub fn seconds(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(s) if (0.0..=MAX_SECONDS).contains(&s) => Ok(s),
        _ => Err(format!("want seconds from 0 to {MAX_SECONDS:e}")),
    }
}

/// A clap value parser for a rate in Hz: a finite number from 0.001 (a period of at most
/// 1000 s) to 1 000 000.
pub fn hertz(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(hz) if (1e-3..=1e6).contains(&hz) => Ok(hz),
        _ => Err("want a rate in Hz from 0.001 to 1000000".into()),
    }
}

/// Writes `text` to standard output as it is and flushes it (so a stream shows at once and
/// a closed pipe is noticed at once).
pub fn out(text: impl fmt::Display) -> Result<(), Error> {
    let mut stdout = io::stdout().lock();
    write!(stdout, "{text}")
        .and_then(|()| stdout.flush())
        .map_err(Error::from)
}

/// Writes `text` and a newline to standard output (see [`out`]).
pub fn line(text: impl fmt::Display) -> Result<(), Error> {
    out(format_args!("{text}\n"))
}

/// Whether ANSI colour may be written to `stream`: only when it is a terminal and
/// `NO_COLOR` is unset or empty (<https://no-color.org>).
pub fn colour(stream: &impl IsTerminal) -> bool {
    wants_colour(stream.is_terminal(), std::env::var_os("NO_COLOR"))
}

fn wants_colour(terminal: bool, no_color: Option<OsString>) -> bool {
    terminal && no_color.is_none_or(|v| v.is_empty())
}

/// Parses the process's command line into `T`, runs `main` on it, and turns the outcome
/// into the exit status: 0 (success, help, version, a closed standard output), 1 (a
/// failure, its message on one line of standard error, after the program's name), or 2
/// (a usage error, the same way).
pub fn run<T: Parser>(main: impl FnOnce(T) -> Result<(), Error>) -> ExitCode {
    let name = T::command().get_name().to_owned();
    let result = match T::try_parse() {
        Ok(args) => main(args),
        Err(e) => match e.kind() {
            // Printed by clap (help and version to stdout, exit 0; the help for a missing
            // subcommand to stderr, exit 2).
            ErrorKind::DisplayHelp
            | ErrorKind::DisplayVersion
            | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand => e.exit(),
            _ => Err(Error::Usage(one_line(&name, &e))),
        },
    };
    exit_status(&name, result)
}

/// The exit status for `result`, its message written to standard error as `NAME: message`.
pub fn exit_status(name: &str, result: Result<(), Error>) -> ExitCode {
    let (code, message) = match result {
        Ok(()) | Err(Error::Closed) => return ExitCode::SUCCESS,
        Err(Error::Usage(m)) => (2, m),
        Err(Error::Failed(m)) => (1, m),
    };
    // Nothing more can be said if standard error is gone too.
    let _ = writeln!(io::stderr(), "{name}: {}", message.replace('\n', "; "));
    ExitCode::from(code)
}

/// clap's error on one line: its message and tips, then where the help is.
fn one_line(name: &str, e: &clap::Error) -> String {
    let text = e.render().to_string();
    let mut message = String::new();
    for part in text
        .lines()
        .take_while(|l| !l.starts_with("Usage:"))
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with("For more information"))
    {
        let part = part.strip_prefix("error: ").unwrap_or(part);
        let sep = if message.is_empty() {
            ""
        } else if part.starts_with("tip:") {
            "; "
        } else {
            " "
        };
        message.push_str(sep);
        message.push_str(part);
    }
    format!("{message}; try '{name} --help'")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Parser)]
    #[command(name = "demo", version)]
    struct Demo {
        #[arg(long)]
        json: bool,
        #[arg(long, required = true)]
        nodes: Vec<u32>,
        #[command(subcommand)]
        meta: Option<Meta>,
    }

    #[test]
    fn usage_errors_are_one_line_and_name_the_option() {
        let e = Demo::try_parse_from(["demo", "--nodes", "1", "--jsno"]).unwrap_err();
        let text = one_line("demo", &e);
        assert!(!text.contains('\n'), "{text}");
        assert!(
            text.starts_with("unexpected argument '--jsno' found"),
            "{text}"
        );
        assert!(
            text.contains("tip: a similar argument exists: '--json'"),
            "{text}"
        );
        assert!(text.ends_with("try 'demo --help'"), "{text}");
        let e = Demo::try_parse_from(["demo"]).unwrap_err();
        let text = one_line("demo", &e);
        assert!(
            text.starts_with("the following required arguments were not provided: --nodes"),
            "{text}"
        );
        let e = Demo::try_parse_from(["demo", "--nodes", "x"]).unwrap_err();
        let text = one_line("demo", &e);
        assert!(
            text.contains("invalid value 'x' for '--nodes <NODES>'"),
            "{text}"
        );
        assert!(!text.contains("For more information"), "{text}");
    }

    #[test]
    fn completions_and_man_page_name_the_subcommands() {
        let bash = Meta::Completions { shell: Shell::Bash }
            .render::<Demo>()
            .unwrap();
        let bash = String::from_utf8(bash).unwrap();
        assert!(bash.contains("complete -F _demo") && bash.contains("completions"));
        let man = String::from_utf8(Meta::Man.render::<Demo>().unwrap()).unwrap();
        assert!(man.starts_with(".ie"), "{}", &man[..40]);
        assert!(man.contains(".TH demo") && man.contains("completions"));
    }

    #[test]
    fn colour_only_on_a_terminal_without_no_color() {
        assert!(wants_colour(true, None));
        assert!(wants_colour(true, Some(OsString::new())));
        assert!(!wants_colour(true, Some("1".into())));
        assert!(!wants_colour(false, None));
    }

    #[test]
    fn a_broken_pipe_is_a_quiet_end_and_exit_codes_follow_the_kind() {
        let pipe = io::Error::from(io::ErrorKind::BrokenPipe);
        assert_eq!(Error::from(pipe), Error::Closed);
        let other = io::Error::other("disk full");
        assert_eq!(Error::from(other), Error::Failed("disk full".into()));
        assert_eq!(exit_status("t", Err(Error::Closed)), ExitCode::SUCCESS);
        assert_eq!(
            exit_status("t", Err(Error::Usage("u".into()))),
            ExitCode::from(2)
        );
        assert_eq!(exit_status("t", Err("f".into())), ExitCode::FAILURE);
    }
}
