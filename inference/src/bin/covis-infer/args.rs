//! A small command-line parser: `--name value` options, `--name` switches, positionals.

use std::str::FromStr;

/// A command-line failure: a usage error (exit 2, usage printed) or a run error (exit 1).
pub struct Error {
    pub message: String,
    pub usage: bool,
}

impl From<String> for Error {
    fn from(message: String) -> Error {
        Error {
            message,
            usage: false,
        }
    }
}

impl From<serde_json::Error> for Error {
    fn from(e: serde_json::Error) -> Error {
        Error::from(format!("cannot write JSON: {e}"))
    }
}

impl From<covis_inference::Error> for Error {
    fn from(e: covis_inference::Error) -> Error {
        Error::from(e.to_string())
    }
}

/// A usage error.
pub fn usage(message: String) -> Error {
    Error {
        message,
        usage: true,
    }
}

/// Options that every subcommand takes.
const COMMON: &[&str] = &["runtime", "threads", "provider", "device", "engine-cache"];

/// Switches that every subcommand takes.
const COMMON_SWITCHES: &[&str] = &["fp16", "fallback-cpu"];

pub struct Args {
    positional: Vec<String>,
    options: Vec<(String, String)>,
    switches: Vec<String>,
}

impl Args {
    /// Parses `argv` given the subcommand's options (which take a value) and switches.
    pub fn parse(
        argv: impl Iterator<Item = String>,
        options: &[&str],
        switches: &[&str],
    ) -> Result<Args, Error> {
        let mut args = Args {
            positional: Vec::new(),
            options: Vec::new(),
            switches: Vec::new(),
        };
        let mut argv = argv.peekable();
        while let Some(arg) = argv.next() {
            let Some(name) = arg.strip_prefix("--") else {
                args.positional.push(arg);
                continue;
            };
            if switches.contains(&name) || COMMON_SWITCHES.contains(&name) {
                args.switches.push(name.to_owned());
            } else if options.contains(&name) || COMMON.contains(&name) {
                let value = argv
                    .next()
                    .ok_or_else(|| usage(format!("--{name} needs a value")))?;
                args.options.push((name.to_owned(), value));
            } else {
                return Err(usage(format!("unknown option --{name}")));
            }
        }
        Ok(args)
    }

    /// Exactly `N` positional arguments.
    pub fn positional<const N: usize>(&self) -> Result<[&str; N], Error> {
        let refs: Vec<&str> = self.positional.iter().map(String::as_str).collect();
        refs.try_into().map_err(|_| {
            usage(format!(
                "expected {N} argument(s), got {}",
                self.positional.len()
            ))
        })
    }

    /// The last value given for `--name`.
    pub fn opt(&self, name: &str) -> Option<&str> {
        self.options
            .iter()
            .rev()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v.as_str())
    }

    /// `--name` parsed, or `default` when absent.
    pub fn parse_or<T: FromStr>(&self, name: &str, default: T) -> Result<T, Error> {
        match self.opt(name) {
            None => Ok(default),
            Some(v) => v
                .parse()
                .map_err(|_| usage(format!("--{name}: cannot parse `{v}`"))),
        }
    }

    /// `--name` as comma-separated positive integers, or `default` (the same form) when absent.
    pub fn positive_list(&self, name: &str, default: &str) -> Result<Vec<usize>, Error> {
        self.opt(name)
            .unwrap_or(default)
            .split(',')
            .map(|b| b.trim().parse().ok().filter(|&b| b > 0))
            .collect::<Option<_>>()
            .ok_or_else(|| usage(format!("--{name}: comma-separated positive integers")))
    }

    /// Whether the switch `--name` was given.
    pub fn switch(&self, name: &str) -> bool {
        self.switches.iter().any(|s| s == name)
    }
}
