//! `covisd`'s command line, parsed by clap: one subcommand per job. Adding one is a variant
//! here and an arm in `main.rs`'s dispatch.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};

/// The covis daemon and its local API clients.
#[derive(Debug, Parser)]
#[command(
    name = "covisd",
    version,
    arg_required_else_help = true,
    about = "The covis daemon: broadcasts this robot's embeddings, receives its teammates', turns them into relative poses",
    after_help = "The clients' socket defaults to $COVISD_SOCKET or /run/covisd/covisd.sock."
)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// `covisd`'s subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the daemon
    Run {
        /// The configuration file (TOML; see deploy/covisd.toml)
        #[arg(short, long, value_name = "FILE")]
        config: PathBuf,
    },
    /// Check a configuration file (and its key file)
    CheckConfig {
        /// The configuration file
        #[arg(value_name = "FILE")]
        file: PathBuf,
    },
    /// Check the radio's bring-up (the interface through nl80211, address, port) against the
    /// configuration: one line per check, a non-zero exit if one fails
    Doctor {
        /// The configuration file
        #[arg(short, long, value_name = "FILE")]
        config: PathBuf,
        /// The IBSS join's conf [default: /etc/covisd/ibss-IFACE.conf]
        #[arg(long, value_name = "FILE")]
        ibss: Option<PathBuf>,
    },
    /// Write a new swarm key (mode 0600; refuses to overwrite); `-` writes it to standard output
    Keygen {
        /// The key file, or `-` for standard output
        #[arg(value_name = "FILE")]
        file: PathBuf,
    },
    /// The running daemon's status
    Status(Client),
    /// The running daemon's peers
    Peers(Client),
    /// Follow the running daemon's events until it goes away
    Watch(Watch),
    /// The running daemon's swarm keys during a rotation: show them (by id), promote the next
    /// key to sending, retire the current one (docs/security.md, "Key rotation")
    #[command(subcommand)]
    Key(KeyAction),
    /// `completions SHELL` and `man`.
    #[command(flatten)]
    Meta(covis_cli::Meta),
}

/// How a local API client reaches the daemon and prints what it gets.
#[derive(Debug, Args)]
pub struct Client {
    /// Print the daemon's JSON replies, one a line
    #[arg(long)]
    pub json: bool,
    /// The daemon's local API socket [default: $COVISD_SOCKET or /run/covisd/covisd.sock]
    #[arg(long, value_name = "PATH")]
    pub socket: Option<String>,
}

/// `covisd key`'s actions.
#[derive(Debug, Subcommand)]
pub enum KeyAction {
    /// The keys by id, the rotation's phase, and which live peers seal with which key
    Show(Client),
    /// Seal with the next key from now on (once every robot has it as its next key)
    Promote(Client),
    /// Retire the current key: the next one becomes current, the old one is refused
    Retire {
        /// Retire even while live peers still seal with the current key (locks them out)
        #[arg(long)]
        force: bool,
        /// The connection and output
        #[command(flatten)]
        client: Client,
    },
}

/// `covisd watch`'s options.
#[derive(Debug, Args)]
pub struct Watch {
    /// The connection and output
    #[command(flatten)]
    pub client: Client,
    /// Only these events (comma-separated: embedding, peer, pose, bev, stats) [default: all]
    #[arg(long, value_name = "LIST", value_delimiter = ',')]
    pub events: Option<Vec<String>>,
}
