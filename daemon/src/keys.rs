//! Key rotation in the daemon: the `keys`, `key_promote` and `key_retire` requests and the
//! key files re-read on SIGHUP, applied to the endpoint by the network thread
//! (`docs/security.md`, "Key rotation").
//!
//! A reload changes the keys only: it re-reads the configuration, and if any option other
//! than `key_file` and `next_key_file` differs from the running one, or the file no longer
//! resolves, it refuses with one log line and the daemon runs on as before.

use std::path::{Path, PathBuf};

use covis_contract::api::KeyStatus;
use covis_protocol::{Auth, Endpoint, KeyChange, SwarmKey};
use tracing::info;

use crate::config::Config;

/// A change to the keys the network thread applies.
#[derive(Debug)]
pub enum KeyOp {
    /// Change nothing (the `keys` request).
    Show,
    /// Seal with the next key from now on.
    Promote,
    /// Retire the current key; `force`: even while live peers still seal with it.
    Retire {
        /// Lock out the live peers still on the current key.
        force: bool,
    },
    /// The key files as re-read on SIGHUP: `key_file`'s key and `next_key_file`'s.
    Reload(SwarmKey, Option<SwarmKey>),
}

/// The endpoint's keys as the local API shows them; `None` when insecure.
pub fn status(ep: &Endpoint) -> Option<KeyStatus> {
    let keys = ep.keys()?;
    Some(KeyStatus {
        current: keys.current.to_string(),
        next: keys.next.map(|n| n.to_string()),
        sending: keys.sending().to_string(),
        phase: keys.phase.as_str().to_owned(),
        peers_on_current: ep.live_peers_on(keys.current),
        peers_on_next: keys.next.map(|n| ep.live_peers_on(n)).unwrap_or_default(),
    })
}

/// Applies `op` to the endpoint and logs what changed; the keys afterwards, or the one-line
/// reason it was refused (nothing changed then).
pub fn apply(ep: &mut Endpoint, op: KeyOp) -> Result<KeyStatus, String> {
    let done = match op {
        KeyOp::Show => None,
        KeyOp::Promote => Some(
            ep.promote_next_key()
                .map(|next| format!("sending with the next key {next} from now on")),
        ),
        KeyOp::Retire { force } => Some(ep.retire_current_key(force).map(|old| {
            format!(
                "retired key {old}{}: put the current key's file in key_file (and remove \
                 next_key_file) before the next restart",
                if force { " (forced)" } else { "" }
            )
        })),
        KeyOp::Reload(current, next) => Some(ep.reload_keys(&current, next.as_ref()).map(
            |change| match change {
                KeyChange::Unchanged => "keys unchanged".to_owned(),
                KeyChange::NextSet(id) => {
                    format!("next key {id} accepted on receipt; sending as before")
                }
                KeyChange::NextRemoved(id) => format!("next key {id} removed"),
                KeyChange::Retired(id) => format!("retired key {id}"),
            },
        )),
    };
    if let Some(done) = done {
        info!("{}", done.map_err(|e| e.to_string())?);
    }
    status(ep).ok_or_else(|| covis_protocol::KeyError::Insecure.to_string())
}

/// Re-reads a running daemon's configuration file for its keys.
pub struct Reloader {
    path: PathBuf,
    running: toml::Table,
}

/// The options a reload may change.
const RELOADABLE: [&str; 2] = ["key_file", "next_key_file"];

impl Reloader {
    /// Remembers the configuration file the daemon started with, as it reads now.
    pub fn new(path: &Path) -> Result<Reloader, String> {
        Ok(Reloader {
            running: read_table(path)?,
            path: path.to_path_buf(),
        })
    }

    /// Reads the file again: its keys, or why the reload is refused (one line naming the
    /// file).
    pub fn read(&self) -> Result<KeyOp, String> {
        let table = read_table(&self.path)?;
        let changed = changed_options(&self.running, &table, &RELOADABLE);
        if !changed.is_empty() {
            return Err(format!(
                "{}: {} changed: only key_file and next_key_file take effect on reload, \
                 the rest at a restart",
                self.path.display(),
                changed.join(", ")
            ));
        }
        let resolved = Config::load(&self.path)
            .and_then(|c| c.resolve(&self.path))
            .map_err(|e| e.to_string())?;
        match resolved.auth {
            Auth::SwarmKey(current) => Ok(KeyOp::Reload(current, resolved.next_key)),
            Auth::Insecure => Ok(KeyOp::Show),
        }
    }
}

fn read_table(path: &Path) -> Result<toml::Table, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("{}: cannot read: {e}", path.display()))?;
    text.parse()
        .map_err(|e: toml::de::Error| format!("{}: {}", path.display(), e.message()))
}

/// The options (`section.key`) set differently in `a` and `b`, the top-level options named
/// in `reloadable` aside.
fn changed_options(a: &toml::Table, b: &toml::Table, reloadable: &[&str]) -> Vec<String> {
    let mut names: Vec<&String> = a.keys().chain(b.keys()).collect();
    names.sort();
    names.dedup();
    let mut changed = Vec::new();
    for name in names {
        match (a.get(name), b.get(name)) {
            (Some(toml::Value::Table(x)), Some(toml::Value::Table(y))) => changed.extend(
                changed_options(x, y, &[])
                    .into_iter()
                    .map(|inner| format!("{name}.{inner}")),
            ),
            (x, y) if x != y && !reloadable.contains(&name.as_str()) => changed.push(name.clone()),
            _ => {}
        }
    }
    changed
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table(text: &str) -> toml::Table {
        text.parse().unwrap()
    }

    #[test]
    fn only_the_key_options_may_change_on_reload() {
        let running = table("key_file = \"a\"\nport = 1\n[protocol]\nparity = 1\n");
        let keys =
            table("key_file = \"b\"\nnext_key_file = \"c\"\nport = 1\n[protocol]\nparity = 1\n");
        assert!(changed_options(&running, &keys, &RELOADABLE).is_empty());
        let other =
            table("key_file = \"a\"\nport = 2\n[protocol]\nparity = 2\n[api]\ngroup = \"x\"\n");
        assert_eq!(
            changed_options(&running, &other, &RELOADABLE),
            ["api", "port", "protocol.parity"]
        );
        // An option in a section of the same name as a reloadable one is not reloadable.
        let nested = table("key_file = \"a\"\nport = 1\n[protocol]\nparity = 1\nkey_file = 1\n");
        assert_eq!(
            changed_options(&running, &nested, &RELOADABLE),
            ["protocol.key_file"]
        );
    }
}
