//! Logging through tracing: to the journal when running under systemd (`$JOURNAL_STREAM`
//! is set), human-readable on stderr otherwise; never both. `RUST_LOG` overrides the
//! default level (`info`). Colour only where stderr is a terminal and `NO_COLOR` is unset.

use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;
use tracing_subscriber::EnvFilter;

/// Where log records go.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LogTarget {
    /// The systemd journal (native protocol).
    Journal,
    /// Human-readable lines on stderr.
    Stderr,
}

/// Installs the global subscriber; returns where it logs.
pub fn init() -> LogTarget {
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    if std::env::var_os("JOURNAL_STREAM").is_some() {
        if let Ok(journal) = tracing_journald::layer() {
            let journal = journal.with_syslog_identifier("covisd".into());
            if tracing_subscriber::registry()
                .with(filter)
                .with(journal)
                .try_init()
                .is_ok()
            {
                return LogTarget::Journal;
            }
            return LogTarget::Stderr;
        }
    }
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(covis_cli::colour(&std::io::stderr()))
        .with_target(false)
        .try_init();
    LogTarget::Stderr
}
