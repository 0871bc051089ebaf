//! What a run launches from: the programs (found next to covis-swarm), its private
//! temporary folder, each daemon's configuration file, and the covis-air hub.
//!
//! Invariant: the folder is new and private (mode 0700: it holds the swarm key) and is
//! removed when dropped, unless kept.

use std::net::SocketAddr;
use std::os::unix::fs::DirBuilderExt;
use std::path::{Path, PathBuf};
use std::time::Duration;

use covis_contract::clock::monotonic_us;

use crate::children::{tail, Child};
use crate::daemon_config::DaemonConfig;
use crate::options::Options;

/// The binaries a run starts.
#[derive(Clone, Debug)]
pub(crate) struct Binaries {
    /// `covisd`.
    pub covisd: PathBuf,
    /// `covis-air`.
    pub covis_air: PathBuf,
    /// `covis-swarm` itself (for the injector).
    pub swarm: PathBuf,
}

impl Binaries {
    /// Looks in `$COVIS_BIN_DIR`, then next to this executable (and one folder up, for
    /// test executables in `target/*/deps`).
    pub(crate) fn find() -> Result<Binaries, String> {
        let swarm = std::env::current_exe().map_err(|e| format!("current_exe: {e}"))?;
        let mut dirs = Vec::new();
        if let Some(d) = std::env::var_os("COVIS_BIN_DIR") {
            dirs.push(PathBuf::from(d));
        }
        if let Some(d) = swarm.parent() {
            dirs.push(d.to_path_buf());
            if let Some(up) = d.parent() {
                dirs.push(up.to_path_buf());
            }
        }
        let find = |name: &str| {
            dirs.iter()
                .map(|d| d.join(name))
                .find(|p| p.is_file())
                .ok_or_else(|| {
                    format!(
                        "{name} not found in {}: build it with `cargo build --release -p covisd -p covis-sim-net` \
                         (or set COVIS_BIN_DIR)",
                        dirs.iter().map(|d| d.display().to_string()).collect::<Vec<_>>().join(", ")
                    )
                })
        };
        Ok(Binaries {
            covisd: find("covisd")?,
            covis_air: find("covis-air")?,
            swarm,
        })
    }
}

/// The run's temporary folder, removed on drop unless kept.
pub(crate) struct Folder {
    path: PathBuf,
    keep: bool,
}

impl Folder {
    /// A fresh, private folder (kept at the end if `keep`).
    pub(crate) fn new(keep: bool) -> Result<Folder, String> {
        let n = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.subsec_nanos())
            .unwrap_or(0);
        let path = std::env::temp_dir().join(format!("covis-swarm-{}-{n:08x}", std::process::id()));
        // Fresh and private (it holds the swarm key): never an existing folder.
        std::fs::DirBuilder::new()
            .mode(0o700)
            .create(&path)
            .map_err(|e| format!("{}: {e}", path.display()))?;
        Ok(Folder { path, keep })
    }

    /// The path of file `name` in it.
    pub(crate) fn file(&self, name: &str) -> PathBuf {
        self.path.join(name)
    }
}

impl Drop for Folder {
    fn drop(&mut self) {
        if self.keep {
            eprintln!("covis-swarm: kept {}", self.path.display());
        } else {
            let _ = std::fs::remove_dir_all(&self.path);
        }
    }
}

/// Starts covis-air and waits for its address.
pub(crate) fn start_hub(
    options: &Options,
    binaries: &Binaries,
    folder: &Folder,
) -> Result<(Child, SocketAddr), String> {
    let hub_log = folder.file("covis-air.log");
    let mut hub = Child::spawn(
        "covis-air",
        &binaries.covis_air,
        &hub_args(options),
        &hub_log,
    )?;
    let hub_addr = wait_for_hub(&mut hub, &hub_log)?;
    Ok((hub, hub_addr))
}

/// covis-air's arguments for the run: its rate, indoor propagation, seed, and the loss
/// options as given.
fn hub_args(options: &Options) -> Vec<String> {
    let mut args: Vec<String> = vec![
        "--listen".into(),
        options.hub_listen.to_string(),
        "--rate-mbps".into(),
        options.rate_mbps.to_string(),
        "--propagation".into(),
        "indoor".into(),
        "--seed".into(),
        options.seed.to_string(),
        "--max-nodes".into(),
        "300".into(),
    ];
    args.extend(options.loss.to_args());
    args
}

/// Writes one robot's covisd configuration file.
pub(crate) fn write_daemon_config(
    path: &Path,
    config: DaemonConfig,
    robot: usize,
) -> Result<(), String> {
    let text = config
        .to_toml(robot)
        .map_err(|e| format!("{}: {e}", path.display()))?;
    std::fs::write(path, text).map_err(|e| format!("{}: {e}", path.display()))
}

/// Waits for covis-air's `listening on ADDR` line.
fn wait_for_hub(hub: &mut Child, log: &Path) -> Result<SocketAddr, String> {
    let deadline = monotonic_us() + 10_000_000;
    loop {
        if let Some(msg) = hub.exited() {
            return Err(msg);
        }
        let text = std::fs::read_to_string(log).unwrap_or_default();
        if let Some(addr) = text
            .lines()
            .find_map(|l| l.strip_prefix("listening on "))
            .and_then(|a| a.trim().parse().ok())
        {
            return Ok(addr);
        }
        if monotonic_us() > deadline {
            return Err(format!("covis-air did not start: {}", tail(log, 5)));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// One node's frames on covis-air's medium (its `node.ID.*` counters).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct HubFrames {
    /// Frames it put on the air.
    pub transmitted: u64,
    /// Of those, frames that collided at one or more receivers.
    pub collided: u64,
}

impl HubFrames {
    /// The frames counted since `earlier` (a node absent then had none).
    pub(crate) fn since(self, earlier: Option<&HubFrames>) -> HubFrames {
        let e = earlier.copied().unwrap_or_default();
        HubFrames {
            transmitted: self.transmitted.saturating_sub(e.transmitted),
            collided: self.collided.saturating_sub(e.collided),
        }
    }
}

/// The per-node frame counts of covis-air's STATS-REPLY text (`node.ID.transmitted=N`,
/// `node.ID.collided=N`); other lines and malformed ones are skipped.
pub(crate) fn parse_hub_frames(text: &str) -> std::collections::BTreeMap<u32, HubFrames> {
    let mut out = std::collections::BTreeMap::new();
    for line in text.lines() {
        let Some((key, value)) = line.split_once('=') else {
            continue;
        };
        let mut parts = key.split('.');
        let (Some("node"), Some(id), Some(what), None) =
            (parts.next(), parts.next(), parts.next(), parts.next())
        else {
            continue;
        };
        let (Ok(id), Ok(value)) = (id.parse::<u32>(), value.parse::<u64>()) else {
            continue;
        };
        let entry: &mut HubFrames = out.entry(id).or_default();
        match what {
            "transmitted" => entry.transmitted = value,
            "collided" => entry.collided = value,
            _ => {}
        }
    }
    out
}

/// Asks the hub at `hub` for its counters (one STATS, up to 200 ms of wait: it is asked from
/// the real-time loop, and a live hub answers within a millisecond) and returns its per-node
/// frame counts; empty if it does not answer.
pub(crate) fn hub_frames(hub: SocketAddr) -> std::collections::BTreeMap<u32, HubFrames> {
    let ask = || -> std::io::Result<Option<String>> {
        let bind: SocketAddr = if hub.ip().is_loopback() {
            "127.0.0.1:0".parse().expect("a socket address")
        } else {
            "0.0.0.0:0".parse().expect("a socket address")
        };
        let socket = std::net::UdpSocket::bind(bind)?;
        socket.set_read_timeout(Some(Duration::from_millis(50)))?;
        socket.send_to(&covis_contract::air::Envelope::Stats.encode(), hub)?;
        let mut buf = vec![0u8; 65_536];
        let deadline = monotonic_us() + 200_000;
        while monotonic_us() < deadline {
            let Ok((len, _)) = socket.recv_from(&mut buf) else {
                continue;
            };
            if let Some(text) = covis_contract::air::parse_stats_reply(&buf[..len]) {
                return Ok(Some(String::from_utf8_lossy(text).into_owned()));
            }
        }
        Ok(None)
    };
    match ask() {
        Ok(Some(text)) => parse_hub_frames(&text),
        _ => std::collections::BTreeMap::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_hub_gets_the_loss_options_as_given() {
        let args = |s: &str| -> Vec<String> {
            let words: Vec<String> = s.split_whitespace().map(String::from).collect();
            hub_args(&Options::parse(&words).unwrap_or_else(|e| panic!("{e}")))
        };
        let plain = args("--rate-mbps 12");
        assert!(
            plain.windows(2).any(|w| w == ["--rate-mbps", "12"]),
            "{plain:?}"
        );
        assert!(!plain.iter().any(|a| a.contains("loss")), "{plain:?}");
        let lossy = args("--loss 0.05 --burst-loss 0.1:4");
        assert!(lossy.ends_with(&[
            "--loss".into(),
            "0.05".into(),
            "--burst-loss".into(),
            "0.1:4".into()
        ]));
    }

    #[test]
    fn the_hub_frame_counts_are_read_per_node() {
        let text = "nodes=2\ncollided=3\nnode.1.transmitted=40\nnode.1.collided=2\n\
                    node.7.transmitted=9\nnode.x.collided=1\nnode.7.collided=oops\nnode.7.a.b=1\n";
        let frames = parse_hub_frames(text);
        assert_eq!(frames.len(), 2);
        assert_eq!(
            frames[&1],
            HubFrames {
                transmitted: 40,
                collided: 2
            }
        );
        assert_eq!(frames[&7].transmitted, 9);
        assert_eq!(frames[&7].collided, 0);
        let earlier = HubFrames {
            transmitted: 10,
            collided: 1,
        };
        assert_eq!(frames[&1].since(Some(&earlier)).transmitted, 30);
        assert_eq!(frames[&1].since(None), frames[&1]);
    }
}
