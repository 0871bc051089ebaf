//! The configuration file: TOML through serde, unknown keys refused, defaults that work.
//!
//! A minimal file is the interface and the key file:
//!
//! ```toml
//! interface = "wlan0"
//! key_file = "/etc/covisd/swarm.key"
//! ```
//!
//! `deploy/covisd.toml` documents every option. Every error is one line naming the file.

use std::fmt;
use std::net::{Ipv4Addr, SocketAddr};
use std::path::{Path, PathBuf};
use std::time::Duration;

use covis_contract::keyfile::{self, KeyFileIoError};
use covis_protocol::airtime::{Band, Phy, Rate};
use covis_protocol::{Auth, EndpointConfig, SchedulerKind, SwarmKey, TdmaConfig};
use serde::Deserialize;

/// The default UDP port of the broadcast and multicast transports.
pub const DEFAULT_PORT: u16 = 7401;
/// The default local API socket.
pub const DEFAULT_SOCKET: &str = "/run/covisd/covisd.sock";
/// The default multicast group (organisation-local scope).
pub const DEFAULT_GROUP: Ipv4Addr = Ipv4Addr::new(239, 255, 76, 67);
/// The default `covis-air` hub address.
pub const DEFAULT_AIR_HUB: &str = "127.0.0.1:7400";
/// A `key_file` of this form names a systemd credential (`LoadCredential=`).
pub const CREDENTIAL_PREFIX: &str = "credential:";

/// How datagrams reach the other robots.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TransportKind {
    /// UDP to the interface's IPv4 broadcast address (the default).
    #[default]
    Broadcast,
    /// UDP to an IPv4 multicast group, TTL 1.
    Multicast,
    /// Through a `covis-air` hub on localhost (emulation).
    Air,
}

/// The whole file.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// The network interface (required for `broadcast` and `multicast`).
    pub interface: Option<String>,
    /// The swarm key file (64 hex digits), or `credential:NAME`.
    pub key_file: Option<String>,
    /// Run without authentication or encryption; needs no key file. Loudly warned.
    #[serde(default)]
    pub insecure: bool,
    /// This robot's node id; default: the last four bytes of the interface's MAC address.
    pub node_id: Option<u32>,
    /// `broadcast`, `multicast` or `air`.
    #[serde(default)]
    pub transport: TransportKind,
    /// UDP port of the team (broadcast and multicast).
    #[serde(default = "default_port")]
    pub port: u16,
    /// Multicast group (multicast transport).
    #[serde(default = "default_group")]
    pub multicast_group: Ipv4Addr,
    /// The `covis-air` hub (air transport).
    #[serde(default = "default_air_hub")]
    pub air_hub: SocketAddr,
    /// Socket options.
    #[serde(default)]
    pub socket: SocketOptions,
    /// Protocol settings.
    #[serde(default)]
    pub protocol: ProtocolOptions,
    /// Transmit timing.
    #[serde(default)]
    pub timing: TimingOptions,
    /// The local API.
    #[serde(default)]
    pub api: ApiOptions,
    /// Inference (optional: without it covisd is a pure relay).
    pub inference: Option<InferenceOptions>,
}

/// UDP socket options.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SocketOptions {
    /// Receive buffer in bytes.
    pub recv_buffer: usize,
    /// Send buffer in bytes.
    pub send_buffer: usize,
    /// IP TOS byte (e.g. 0xb8, DSCP EF, for the WMM voice queue).
    pub tos: Option<u8>,
    /// SO_PRIORITY (0..=6 without CAP_NET_ADMIN; 6 maps to WMM voice).
    pub priority: Option<u32>,
    /// Bind the socket to the interface (SO_BINDTODEVICE) where permitted.
    pub bind_to_device: bool,
}

impl Default for SocketOptions {
    fn default() -> Self {
        SocketOptions {
            recv_buffer: 1 << 20,
            send_buffer: 1 << 20,
            tos: None,
            priority: None,
            bind_to_device: true,
        }
    }
}

/// Protocol settings (`[protocol]`); every node of a team should agree on them.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProtocolOptions {
    /// The transmit scheduler, by its registered name ([`SchedulerKind::ALL`], listed in
    /// docs/scheduling.md; default `tdma`).
    pub scheduler: String,
    /// `5` or `2.4` (GHz).
    pub band: String,
    /// The fixed multicast PHY rate in Mbit/s (1 = DSSS; 6, 9, ..., 54 = OFDM).
    pub phy_rate_mbps: u32,
    /// Camera (embedding) rate in hertz.
    pub camera_rate_hz: u32,
    /// Largest UDP payload.
    pub max_datagram_payload: usize,
    /// Reed-Solomon parity fragments per embedding.
    pub parity: u8,
    /// TDMA slot guard in microseconds.
    pub guard_us: u64,
    /// TDMA listen time before picking a slot, milliseconds.
    pub listen_ms: u64,
    /// Whether the interface is a radio (time sync assumes frames take their airtime);
    /// false on wired links (Ethernet, veth) used for testing.
    pub radio_link: bool,
    /// A peer silent this long is reported lost, milliseconds.
    pub peer_timeout_ms: u64,
    /// Most peers remembered.
    pub max_peers: usize,
}

impl Default for ProtocolOptions {
    fn default() -> Self {
        let e = EndpointConfig::default();
        ProtocolOptions {
            scheduler: e.scheduler.as_str().into(),
            band: "5".into(),
            phy_rate_mbps: e.phy.rate.mbps(),
            camera_rate_hz: e.camera_rate_hz,
            max_datagram_payload: e.max_datagram_payload,
            parity: e.parity_fragments,
            guard_us: e.tdma.guard.as_micros() as u64,
            listen_ms: e.tdma.listen.as_millis() as u64,
            radio_link: e.tdma.radio_link,
            peer_timeout_ms: e.peer_timeout.as_millis() as u64,
            max_peers: e.max_peers,
        }
    }
}

/// Transmit timing (`[timing]`).
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TimingOptions {
    /// The transmit thread sleeps until this long before a deadline, then spins.
    pub spin_us: u64,
    /// SCHED_FIFO priority for the network thread (1..=99; needs CAP_SYS_NICE).
    pub realtime_priority: Option<u8>,
}

impl Default for TimingOptions {
    fn default() -> Self {
        TimingOptions {
            spin_us: 150,
            realtime_priority: None,
        }
    }
}

/// The local API (`[api]`).
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ApiOptions {
    /// Path of the Unix socket.
    pub socket: PathBuf,
    /// Permission bits of the socket, as an octal string.
    pub socket_mode: String,
    /// Most clients connected at once.
    pub max_clients: usize,
    /// Events buffered per subscriber; a slower client loses its oldest (counted).
    pub client_queue: usize,
    /// The group the socket is given at bind (its members may connect, with `socket_mode`
    /// 0660); none: the daemon's own group.
    pub group: Option<String>,
}

impl ApiOptions {
    /// The id of [`ApiOptions::group`], if one is set; an error if no such group exists.
    pub fn socket_group(&self) -> Result<Option<u32>, String> {
        let Some(name) = &self.group else {
            return Ok(None);
        };
        match crate::sys::group_id(name) {
            Ok(Some(gid)) => Ok(Some(gid)),
            Ok(None) => Err(format!(
                "api.group {name:?}: no such group (create it with `groupadd --system {name}`)"
            )),
            Err(e) => Err(format!("api.group {name:?}: cannot look it up: {e}")),
        }
    }
}

impl Default for ApiOptions {
    fn default() -> Self {
        ApiOptions {
            socket: PathBuf::from(DEFAULT_SOCKET),
            socket_mode: "0660".into(),
            max_clients: 64,
            client_queue: 256,
            group: None,
        }
    }
}

/// Inference (`[inference]`).
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InferenceOptions {
    /// The f_pose ONNX model.
    pub pose_model: PathBuf,
    /// libonnxruntime.so; default `$ORT_DYLIB_PATH` or the project cache.
    pub runtime: Option<PathBuf>,
    /// Embedding rows (S).
    #[serde(default = "default_rows")]
    pub rows: usize,
    /// Embedding features (F).
    #[serde(default = "default_features")]
    pub features: usize,
    /// Intra-op threads (0: ONNX Runtime's choice).
    #[serde(default = "default_threads")]
    pub threads: usize,
    /// Most pairs per model run.
    #[serde(default = "default_batch")]
    pub max_batch: usize,
    /// A peer's embedding older than this (relative to the own one) is not paired, ms.
    #[serde(default = "default_peer_age")]
    pub max_peer_age_ms: u64,
}

fn default_port() -> u16 {
    DEFAULT_PORT
}
fn default_group() -> Ipv4Addr {
    DEFAULT_GROUP
}
fn default_air_hub() -> SocketAddr {
    DEFAULT_AIR_HUB.parse().expect("constant address")
}
fn default_rows() -> usize {
    128
}
fn default_features() -> usize {
    24
}
fn default_threads() -> usize {
    1
}
fn default_batch() -> usize {
    16
}
fn default_peer_age() -> u64 {
    1000
}

/// A configuration problem: one line, naming the file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConfigError {
    /// The file concerned (config or key file).
    pub file: PathBuf,
    /// What is wrong.
    pub problem: String,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.file.display(), self.problem)
    }
}

impl std::error::Error for ConfigError {}

/// A configuration checked and resolved into what the daemon runs with.
#[derive(Clone, Debug)]
pub struct Resolved {
    /// The file as read.
    pub config: Config,
    /// The endpoint configuration.
    pub endpoint: EndpointConfig,
    /// The authentication mode (the key read from its file).
    pub auth: Auth,
    /// The key file actually read, if any.
    pub key_path: Option<PathBuf>,
    /// Permission bits of the API socket.
    pub socket_mode: u32,
    /// The API socket's group id (`api.group`), if one is set.
    pub socket_group: Option<u32>,
}

impl Config {
    /// Parses TOML text; `file` names it in errors.
    pub fn parse(text: &str, file: &Path) -> Result<Config, ConfigError> {
        toml::from_str(text).map_err(|e| {
            let line = e
                .span()
                .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1);
            let message = e.message().trim().replace('\n', " ");
            ConfigError {
                file: file.to_path_buf(),
                problem: match line {
                    Some(l) => format!("line {l}: {message}"),
                    None => message,
                },
            }
        })
    }

    /// Reads and parses a file.
    pub fn load(file: &Path) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(file).map_err(|e| ConfigError {
            file: file.to_path_buf(),
            problem: format!("cannot read: {e}"),
        })?;
        Config::parse(&text, file)
    }

    /// Checks the options against each other, reads the key, builds the endpoint config.
    pub fn resolve(self, file: &Path) -> Result<Resolved, ConfigError> {
        let err = |problem: String| ConfigError {
            file: file.to_path_buf(),
            problem,
        };
        if self.transport != TransportKind::Air && self.interface.is_none() {
            return Err(err(
                "`interface` is required for the broadcast and multicast transports".into(),
            ));
        }
        if self.transport == TransportKind::Air && self.node_id.is_none() {
            return Err(err("`node_id` is required for the air transport".into()));
        }
        let (auth, key_path) = match (&self.key_file, self.insecure) {
            (Some(_), true) => {
                return Err(err(
                    "`key_file` and `insecure = true` exclude each other; choose one".into(),
                ))
            }
            (None, false) => {
                return Err(err(
                    "no `key_file`: set one (make it with `covisd keygen FILE`) or, only for \
                     debugging, `insecure = true`"
                        .into(),
                ))
            }
            (None, true) => (Auth::Insecure, None),
            (Some(k), false) => {
                let path = key_path(k).map_err(err)?;
                (Auth::SwarmKey(read_key(&path)?), Some(path))
            }
        };
        let p = &self.protocol;
        let scheduler: SchedulerKind = p
            .scheduler
            .parse()
            .map_err(|e| err(format!("protocol.scheduler: {e}")))?;
        let band = match p.band.as_str() {
            "5" => Band::Ghz5,
            "2.4" => Band::Ghz2_4,
            other => {
                return Err(err(format!(
                    "protocol.band {other:?}: expected \"5\" or \"2.4\""
                )))
            }
        };
        let rate = Rate::from_mbps(p.phy_rate_mbps).ok_or_else(|| {
            err(format!(
                "protocol.phy_rate_mbps {}: expected 1, 6, 9, 12, 18, 24, 36, 48 or 54",
                p.phy_rate_mbps
            ))
        })?;
        if band == Band::Ghz5 && !rate.is_ofdm() {
            return Err(err(
                "protocol.phy_rate_mbps 1 (DSSS) exists only at 2.4 GHz".into(),
            ));
        }
        let endpoint = EndpointConfig {
            camera_rate_hz: p.camera_rate_hz,
            max_datagram_payload: p.max_datagram_payload,
            parity_fragments: p.parity,
            peer_timeout: Duration::from_millis(p.peer_timeout_ms),
            max_peers: p.max_peers,
            scheduler,
            phy: Phy { band, rate },
            tdma: TdmaConfig {
                guard: Duration::from_micros(p.guard_us),
                listen: Duration::from_millis(p.listen_ms),
                radio_link: p.radio_link,
            },
            ..EndpointConfig::default()
        };
        endpoint
            .validate()
            .map_err(|e| err(format!("protocol: {e}")))?;
        let socket_mode = u32::from_str_radix(self.api.socket_mode.trim_start_matches("0o"), 8)
            .ok()
            .filter(|m| *m <= 0o777)
            .ok_or_else(|| {
                err(format!(
                    "api.socket_mode {:?}: expected octal permission bits such as \"0660\"",
                    self.api.socket_mode
                ))
            })?;
        let socket_group = self.api.socket_group().map_err(err)?;
        if self.api.max_clients == 0 || self.api.client_queue == 0 {
            return Err(err(
                "api.max_clients and api.client_queue must be at least 1".into(),
            ));
        }
        if let Some(prio) = self.timing.realtime_priority {
            if !(1..=99).contains(&prio) {
                return Err(err(format!(
                    "timing.realtime_priority {prio}: expected 1..=99"
                )));
            }
        }
        if let Some(inf) = &self.inference {
            if inf.rows == 0 || inf.features == 0 || inf.max_batch == 0 {
                return Err(err(
                    "inference.rows, features and max_batch must be at least 1".into(),
                ));
            }
        }
        Ok(Resolved {
            config: self,
            endpoint,
            auth,
            key_path,
            socket_mode,
            socket_group,
        })
    }
}

/// The path a `key_file` value names (`credential:NAME` is under `$CREDENTIALS_DIRECTORY`).
fn key_path(value: &str) -> Result<PathBuf, String> {
    match value.strip_prefix(CREDENTIAL_PREFIX) {
        Some(name) => {
            let dir = std::env::var_os("CREDENTIALS_DIRECTORY").ok_or_else(|| {
                format!(
                    "key_file {value:?} names a systemd credential, but CREDENTIALS_DIRECTORY \
                     is not set (run under systemd with LoadCredential=)"
                )
            })?;
            Ok(Path::new(&dir).join(name))
        }
        None => Ok(PathBuf::from(value)),
    }
}

/// Reads a swarm key file; errors name the key file.
pub fn read_key(path: &Path) -> Result<SwarmKey, ConfigError> {
    keyfile::read(path).map_err(|e| ConfigError {
        file: path.to_path_buf(),
        problem: match e {
            KeyFileIoError::File { source, .. } => format!("cannot read the key file: {source}"),
            KeyFileIoError::Contents { source, .. } => source.to_string(),
            KeyFileIoError::Random(e) => e.to_string(),
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Config, ConfigError> {
        Config::parse(text, Path::new("test.toml"))
    }

    #[test]
    fn unknown_keys_are_refused_with_name_and_line() {
        let e = parse("interface = \"wlan0\"\ninsecure = true\n\n[protocol]\nparityy = 1\n")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("test.toml: line 5: "), "{e}");
        assert!(e.contains("parityy"), "{e}");
        assert!(!e.contains('\n'), "{e}");
        let e = parse("interfaces = \"wlan0\"\n").unwrap_err().to_string();
        assert!(e.contains("line 1") && e.contains("interfaces"), "{e}");
    }

    #[test]
    fn minimal_config_resolves_with_defaults() {
        let dir = std::env::temp_dir().join(format!("covisd-cfg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let key = dir.join("swarm.key");
        std::fs::write(&key, SwarmKey::from_bytes([7; 32]).to_key_file()).unwrap();
        let text = format!("interface = \"wlan0\"\nkey_file = \"{}\"\n", key.display());
        let r = parse(&text)
            .unwrap()
            .resolve(Path::new("test.toml"))
            .unwrap();
        assert_eq!(r.endpoint, EndpointConfig::default());
        assert!(matches!(r.auth, Auth::SwarmKey(_)));
        assert_eq!(r.socket_mode, 0o660);
        assert_eq!(r.config.port, DEFAULT_PORT);
        std::fs::write(&key, "not a key").unwrap();
        let e = parse(&text)
            .unwrap()
            .resolve(Path::new("test.toml"))
            .unwrap_err();
        assert_eq!(e.file, key);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn example_config_shows_the_defaults() {
        let dir = std::env::temp_dir().join(format!("covisd-example-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let key = dir.join("swarm.key");
        std::fs::write(&key, SwarmKey::from_bytes([1; 32]).to_key_file()).unwrap();
        let example = include_str!("../../deploy/covisd.toml");
        assert!(
            example.contains("\ngroup = \"covis\"\n"),
            "the unit's group"
        );
        // Group covis exists on a robot, not necessarily here; root exists everywhere.
        let text = example
            .replace("credential:swarm.key", key.to_str().unwrap())
            .replace("group = \"covis\"", "group = \"root\"");
        let r = parse(&text).unwrap().resolve(Path::new("t")).unwrap();
        assert_eq!(
            r.endpoint,
            EndpointConfig::default(),
            "deploy/covisd.toml is stale"
        );
        let d = SocketOptions::default();
        assert_eq!(r.config.socket.recv_buffer, d.recv_buffer);
        assert_eq!(r.config.timing.spin_us, TimingOptions::default().spin_us);
        assert_eq!(
            r.config.api.client_queue,
            ApiOptions::default().client_queue
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn no_key_needs_explicit_insecure() {
        let e = parse("interface = \"x\"\n")
            .unwrap()
            .resolve(Path::new("t"))
            .unwrap_err();
        assert!(e.problem.contains("insecure = true"), "{e}");
        let r = parse("interface = \"x\"\ninsecure = true\n")
            .unwrap()
            .resolve(Path::new("t"))
            .unwrap();
        assert_eq!(r.auth, Auth::Insecure);
        for bad in [
            "interface = \"x\"\ninsecure = true\n[protocol]\nphy_rate_mbps = 7\n",
            "interface = \"x\"\ninsecure = true\n[protocol]\nscheduler = \"fast\"\n",
            "interface = \"x\"\ninsecure = true\n[protocol]\nmax_datagram_payload = 100\n",
            "interface = \"x\"\ninsecure = true\n[api]\nsocket_mode = \"999\"\n",
            "transport = \"air\"\ninsecure = true\n",
        ] {
            assert!(
                parse(bad).unwrap().resolve(Path::new("t")).is_err(),
                "{bad}"
            );
        }
    }

    #[test]
    fn api_group_names_an_existing_group() {
        let with = |group: &str| {
            parse(&format!(
                "interface = \"x\"\ninsecure = true\n[api]\ngroup = \"{group}\"\n"
            ))
            .unwrap()
            .resolve(Path::new("t"))
        };
        // Group 0 exists on every Linux system, named root.
        assert_eq!(with("root").unwrap().socket_group, Some(0));
        let e = with("no-such-group-covis").unwrap_err();
        assert!(
            e.problem.contains("api.group") && e.problem.contains("no such group"),
            "{e}"
        );
        let none = parse("interface = \"x\"\ninsecure = true\n").unwrap();
        assert_eq!(none.resolve(Path::new("t")).unwrap().socket_group, None);
    }
}
