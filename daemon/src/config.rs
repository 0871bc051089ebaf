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
//!
//! Invariants: every numeric option has an inclusive range ([`NumericRange`], all listed in
//! [`NUMERIC_RANGES`] and documented in deploy/covisd.toml and docs/deployment.md) that
//! [`Config::resolve`] checks before anything is allocated from it; a key file that group or
//! others may access is refused unless `allow_insecure_key_permissions` says otherwise; a
//! configured model or runtime file must exist.

use std::fmt;
use std::net::{Ipv4Addr, SocketAddr};
use std::path::{Path, PathBuf};
use std::time::Duration;

use covis_contract::keyfile::{self, KeyAccess, KeyFileIoError};
use covis_inference::{ExecutionProvider, ProviderOptions};
use covis_protocol::airtime::{Band, Phy, Rate, MAX_MSDU_UDP_PAYLOAD};
use covis_protocol::{
    nominal_message_len, Dtype, ParitySetting, DEFAULT_MAX_ADAPTIVE_PARITY, MAX_PARITY,
};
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
    /// Through a `covis-air` hub (emulation), on this machine or another host (`air_hub`).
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
    /// The next swarm key during a key rotation (same forms as `key_file`): accepted on
    /// receipt beside the current one, used for sending once promoted (`docs/security.md`,
    /// "Key rotation").
    pub next_key_file: Option<String>,
    /// Run without authentication or encryption; needs no key file. Loudly warned.
    #[serde(default)]
    pub insecure: bool,
    /// Accept a key file that group or others may access (warned); refused by default.
    #[serde(default)]
    pub allow_insecure_key_permissions: bool,
    /// How long `run` waits for a missing interface to appear (boot ordering), seconds;
    /// 0: a missing interface is an error at once.
    #[serde(default)]
    pub wait_for_interface: u64,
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
    /// IP TOS byte (e.g. 0xb8, DSCP EF). It sets the socket's priority, and thereby the
    /// WMM queue of unicast QoS frames; a Linux mac80211 radio in an IBSS sends covis's
    /// broadcast on best effort with the legacy DCF parameters whatever it is
    /// (docs/simulator.md, "Which access category the daemon's frames get").
    pub tos: Option<u8>,
    /// SO_PRIORITY (0..=6 without CAP_NET_ADMIN; 6 would be WMM voice for unicast QoS
    /// frames; as for `tos`, broadcast in an IBSS stays on best effort with DCF parameters).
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
    /// Reed-Solomon parity fragments per embedding: a count, or `"adaptive"` (chosen per
    /// message from the reception reports, at most `max_parity`).
    #[serde(deserialize_with = "parity_setting")]
    pub parity: ParitySetting,
    /// The most parity fragments adaptive parity may choose.
    pub max_parity: u8,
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
    /// The element type embeddings are sent in, whatever they are published in (`u8` halves
    /// an f16 embedding's airtime); absent: as published. Receivers need no setting.
    pub wire_dtype: Option<Dtype>,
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
            parity: ParitySetting::Fixed(e.parity_fragments),
            max_parity: DEFAULT_MAX_ADAPTIVE_PARITY,
            guard_us: e.tdma.guard.as_micros() as u64,
            listen_ms: e.tdma.listen.as_millis() as u64,
            radio_link: e.tdma.radio_link,
            peer_timeout_ms: e.peer_timeout.as_millis() as u64,
            max_peers: e.max_peers,
            wire_dtype: None,
        }
    }
}

/// `protocol.parity`: an integer (a fixed count, whose range [`range::PARITY`] checks) or the
/// string `"adaptive"`; anything else is refused with its line.
fn parity_setting<'de, D: serde::Deserializer<'de>>(d: D) -> Result<ParitySetting, D::Error> {
    struct Parity;
    impl serde::de::Visitor<'_> for Parity {
        type Value = ParitySetting;
        fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            write!(f, "a parity count 0..={MAX_PARITY} or \"adaptive\"")
        }
        fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<ParitySetting, E> {
            u8::try_from(v)
                .map(ParitySetting::Fixed)
                .map_err(|_| E::invalid_value(serde::de::Unexpected::Signed(v), &self))
        }
        fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<ParitySetting, E> {
            u8::try_from(v)
                .map(ParitySetting::Fixed)
                .map_err(|_| E::invalid_value(serde::de::Unexpected::Unsigned(v), &self))
        }
        fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<ParitySetting, E> {
            v.parse().map_err(|e| E::custom(format!("protocol.{e}")))
        }
    }
    d.deserialize_any(Parity)
}

impl ProtocolOptions {
    /// The band and multicast rate, or why they are refused (one line).
    pub fn phy(&self) -> Result<Phy, String> {
        let band = match self.band.as_str() {
            "5" => Band::Ghz5,
            "2.4" => Band::Ghz2_4,
            other => {
                return Err(format!(
                    "protocol.band {other:?}: expected \"5\" or \"2.4\""
                ))
            }
        };
        let rate = Rate::from_mbps_checked(self.phy_rate_mbps)
            .map_err(|e| format!("protocol.phy_rate_mbps: {e}"))?;
        if band == Band::Ghz5 && !rate.is_ofdm() {
            return Err("protocol.phy_rate_mbps 1 (DSSS) exists only at 2.4 GHz".into());
        }
        Ok(Phy::new(band, rate))
    }
}

/// Transmit timing (`[timing]`).
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TimingOptions {
    /// The transmit thread sleeps until this long before a deadline, then spins.
    pub spin_us: u64,
    /// After reading the socket, the network thread leaves it unpolled this long, so that
    /// datagrams arriving meanwhile are read together with one wake-up (their reception
    /// times are the kernel's, so time sync loses nothing; deliveries wait at most this).
    pub receive_coalesce_us: u64,
    /// SCHED_FIFO priority for the network thread (1..=99; needs CAP_SYS_NICE).
    pub realtime_priority: Option<u8>,
}

impl Default for TimingOptions {
    fn default() -> Self {
        TimingOptions {
            spin_us: 150,
            receive_coalesce_us: 5_000,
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
    /// The per-neighbour `bev` model; with `bevdec_model`, each own embedding also yields a
    /// `bev` event.
    pub bev_model: Option<PathBuf>,
    /// The `bevdec` model (with `bev_model`).
    pub bevdec_model: Option<PathBuf>,
    /// A peer's embedding older than this (relative to the own one) is left out of the BEV
    /// grid, ms; at most `max_peer_age_ms` acts (an older peer has no pose).
    #[serde(default = "default_peer_age")]
    pub bev_max_peer_age_ms: u64,
    /// Where the models run: `cpu`, `cuda` or `tensorrt` (a GPU build of ONNX Runtime).
    #[serde(default)]
    pub execution_provider: ExecutionProvider,
    /// The GPU (CUDA device ordinal) of `cuda` and `tensorrt`.
    #[serde(default)]
    pub device_id: u32,
    /// `tensorrt` only: fp16 engines.
    #[serde(default)]
    pub fp16: bool,
    /// `tensorrt` only: a writable folder where built engines are kept across restarts.
    pub engine_cache: Option<PathBuf>,
    /// What an unusable provider does: `fail` the start (default) or run on the `cpu`.
    #[serde(default)]
    pub provider_fallback: ProviderFallback,
}

/// `inference.provider_fallback`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ProviderFallback {
    /// The daemon does not start; the error says why.
    #[default]
    Fail,
    /// The models run on the CPU; the log and `covisd status` warn why.
    Cpu,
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
    /// The next key (`next_key_file`), if one is configured.
    pub next_key: Option<SwarmKey>,
    /// Permission bits of the API socket.
    pub socket_mode: u32,
    /// Warnings for the log and `status` (a key file open to group or others, allowed).
    pub warnings: Vec<String>,
    /// The API socket's group id (`api.group`), if one is set.
    pub socket_group: Option<u32>,
}

/// The inclusive range of values a numeric option accepts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NumericRange {
    /// The option as written in the file (`section.key`).
    pub option: &'static str,
    /// The least value accepted.
    pub min: u64,
    /// The greatest value accepted.
    pub max: u64,
}

impl NumericRange {
    const fn new(option: &'static str, min: u64, max: u64) -> NumericRange {
        NumericRange { option, min, max }
    }

    /// `value`, or why it is refused: one line naming the option and the range.
    pub fn check(&self, value: u64) -> Result<(), String> {
        if (self.min..=self.max).contains(&value) {
            return Ok(());
        }
        Err(format!(
            "{} = {value} is out of range: expected {}..={}",
            self.option, self.min, self.max
        ))
    }
}

/// The ranges of the numeric options (a few values too large to make sense, or so large they
/// would exhaust memory, lie far below their types' limits).
pub mod range {
    use super::NumericRange;
    use covis_protocol::{MAX_IPV4_UDP_PAYLOAD, MIN_DATAGRAM_PAYLOAD};

    /// `wait_for_interface`, seconds (at most ten minutes).
    pub const WAIT_FOR_INTERFACE: NumericRange = NumericRange::new("wait_for_interface", 0, 600);
    /// `node_id` (0 is never a node).
    pub const NODE_ID: NumericRange = NumericRange::new("node_id", 1, u32::MAX as u64);
    /// `port`.
    pub const PORT: NumericRange = NumericRange::new("port", 1, 65_535);
    /// `socket.recv_buffer`, bytes.
    pub const RECV_BUFFER: NumericRange = NumericRange::new("socket.recv_buffer", 4096, 64 << 20);
    /// `socket.send_buffer`, bytes.
    pub const SEND_BUFFER: NumericRange = NumericRange::new("socket.send_buffer", 4096, 64 << 20);
    /// `socket.tos` (the whole byte).
    pub const TOS: NumericRange = NumericRange::new("socket.tos", 0, 255);
    /// `socket.priority` (the eight 802.1d priorities WMM maps).
    pub const PRIORITY: NumericRange = NumericRange::new("socket.priority", 0, 7);
    /// `protocol.phy_rate_mbps` (and then one of the rates listed).
    pub const PHY_RATE_MBPS: NumericRange = NumericRange::new("protocol.phy_rate_mbps", 1, 54);
    /// `protocol.camera_rate_hz`.
    pub const CAMERA_RATE_HZ: NumericRange = NumericRange::new("protocol.camera_rate_hz", 1, 120);
    /// `protocol.max_datagram_payload`, bytes (the largest IPv4 UDP payload at most).
    pub const MAX_DATAGRAM_PAYLOAD: NumericRange = NumericRange::new(
        "protocol.max_datagram_payload",
        MIN_DATAGRAM_PAYLOAD as u64,
        MAX_IPV4_UDP_PAYLOAD as u64,
    );
    /// `protocol.parity`, datagrams (when a count, not `"adaptive"`).
    pub const PARITY: NumericRange = NumericRange::new("protocol.parity", 0, 8);
    /// `protocol.max_parity`, datagrams.
    pub const MAX_PARITY: NumericRange = NumericRange::new("protocol.max_parity", 0, 8);
    /// `protocol.guard_us`.
    pub const GUARD_US: NumericRange = NumericRange::new("protocol.guard_us", 0, 10_000);
    /// `protocol.listen_ms`.
    pub const LISTEN_MS: NumericRange = NumericRange::new("protocol.listen_ms", 0, 10_000);
    /// `protocol.peer_timeout_ms`.
    pub const PEER_TIMEOUT_MS: NumericRange =
        NumericRange::new("protocol.peer_timeout_ms", 100, 60_000);
    /// `protocol.max_peers`.
    pub const MAX_PEERS: NumericRange = NumericRange::new("protocol.max_peers", 1, 1024);
    /// `timing.spin_us`.
    pub const SPIN_US: NumericRange = NumericRange::new("timing.spin_us", 0, 5_000);
    /// `timing.receive_coalesce_us`: at most a fifth of a 15 Hz camera period.
    pub const RECEIVE_COALESCE_US: NumericRange =
        NumericRange::new("timing.receive_coalesce_us", 0, 13_000);
    /// `timing.realtime_priority` (SCHED_FIFO's priorities).
    pub const REALTIME_PRIORITY: NumericRange =
        NumericRange::new("timing.realtime_priority", 1, 99);
    /// `api.max_clients`.
    pub const MAX_CLIENTS: NumericRange = NumericRange::new("api.max_clients", 1, 1024);
    /// `api.client_queue`, events (the queue is shared: each slot may hold an embedding).
    pub const CLIENT_QUEUE: NumericRange = NumericRange::new("api.client_queue", 1, 4096);
    /// `inference.rows` (the protocol's largest S).
    pub const ROWS: NumericRange = NumericRange::new("inference.rows", 1, 256);
    /// `inference.features` (the protocol's largest F).
    pub const FEATURES: NumericRange = NumericRange::new("inference.features", 1, 96);
    /// `inference.threads` (0: ONNX Runtime's choice).
    pub const THREADS: NumericRange = NumericRange::new("inference.threads", 0, 64);
    /// `inference.max_batch`, pairs.
    pub const MAX_BATCH: NumericRange = NumericRange::new("inference.max_batch", 1, 256);
    /// `inference.max_peer_age_ms`.
    pub const MAX_PEER_AGE_MS: NumericRange =
        NumericRange::new("inference.max_peer_age_ms", 1, 60_000);
    /// `inference.bev_max_peer_age_ms`.
    pub const BEV_MAX_PEER_AGE_MS: NumericRange =
        NumericRange::new("inference.bev_max_peer_age_ms", 1, 60_000);
    /// `inference.device_id` (a CUDA device ordinal).
    pub const DEVICE_ID: NumericRange = NumericRange::new("inference.device_id", 0, 63);
}

/// Every numeric option's range.
pub const NUMERIC_RANGES: [NumericRange; 28] = [
    range::WAIT_FOR_INTERFACE,
    range::NODE_ID,
    range::PORT,
    range::RECV_BUFFER,
    range::SEND_BUFFER,
    range::TOS,
    range::PRIORITY,
    range::PHY_RATE_MBPS,
    range::CAMERA_RATE_HZ,
    range::MAX_DATAGRAM_PAYLOAD,
    range::PARITY,
    range::MAX_PARITY,
    range::GUARD_US,
    range::LISTEN_MS,
    range::PEER_TIMEOUT_MS,
    range::MAX_PEERS,
    range::SPIN_US,
    range::RECEIVE_COALESCE_US,
    range::REALTIME_PRIORITY,
    range::MAX_CLIENTS,
    range::CLIENT_QUEUE,
    range::ROWS,
    range::FEATURES,
    range::THREADS,
    range::MAX_BATCH,
    range::MAX_PEER_AGE_MS,
    range::BEV_MAX_PEER_AGE_MS,
    range::DEVICE_ID,
];

/// A `usize` option as `u64` (saturating: far beyond every range anyway).
fn wide(v: usize) -> u64 {
    u64::try_from(v).unwrap_or(u64::MAX)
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

    /// The numeric options that are set, each with its range.
    pub fn numeric_values(&self) -> Vec<(NumericRange, u64)> {
        let (s, p, a) = (&self.socket, &self.protocol, &self.api);
        let mut v = vec![
            (range::WAIT_FOR_INTERFACE, self.wait_for_interface),
            (range::PORT, u64::from(self.port)),
            (range::RECV_BUFFER, wide(s.recv_buffer)),
            (range::SEND_BUFFER, wide(s.send_buffer)),
            (range::PHY_RATE_MBPS, u64::from(p.phy_rate_mbps)),
            (range::CAMERA_RATE_HZ, u64::from(p.camera_rate_hz)),
            (range::MAX_DATAGRAM_PAYLOAD, wide(p.max_datagram_payload)),
            (range::MAX_PARITY, u64::from(p.max_parity)),
            (range::GUARD_US, p.guard_us),
            (range::LISTEN_MS, p.listen_ms),
            (range::PEER_TIMEOUT_MS, p.peer_timeout_ms),
            (range::MAX_PEERS, wide(p.max_peers)),
            (range::SPIN_US, self.timing.spin_us),
            (range::RECEIVE_COALESCE_US, self.timing.receive_coalesce_us),
            (range::MAX_CLIENTS, wide(a.max_clients)),
            (range::CLIENT_QUEUE, wide(a.client_queue)),
        ];
        let optional = [
            (range::NODE_ID, self.node_id.map(u64::from)),
            (
                range::PARITY,
                match p.parity {
                    ParitySetting::Fixed(m) => Some(u64::from(m)),
                    ParitySetting::Adaptive => None,
                },
            ),
            (range::TOS, s.tos.map(u64::from)),
            (range::PRIORITY, s.priority.map(u64::from)),
            (
                range::REALTIME_PRIORITY,
                self.timing.realtime_priority.map(u64::from),
            ),
        ];
        v.extend(optional.into_iter().filter_map(|(r, x)| Some((r, x?))));
        if let Some(i) = &self.inference {
            v.extend([
                (range::ROWS, wide(i.rows)),
                (range::FEATURES, wide(i.features)),
                (range::THREADS, wide(i.threads)),
                (range::MAX_BATCH, wide(i.max_batch)),
                (range::MAX_PEER_AGE_MS, i.max_peer_age_ms),
                (range::BEV_MAX_PEER_AGE_MS, i.bev_max_peer_age_ms),
                (range::DEVICE_ID, u64::from(i.device_id)),
            ]);
        }
        v
    }

    /// Checks every numeric option against its range; the error names the first outside.
    pub fn check_ranges(&self) -> Result<(), String> {
        self.numeric_values()
            .into_iter()
            .try_for_each(|(r, value)| r.check(value))
    }

    /// Checks the options against each other, reads the key, builds the endpoint config.
    pub fn resolve(self, file: &Path) -> Result<Resolved, ConfigError> {
        let err = |problem: String| ConfigError {
            file: file.to_path_buf(),
            problem,
        };
        self.check_ranges().map_err(err)?;
        self.check_transport().map_err(err)?;
        let mut warnings = Vec::new();
        let (auth, key_path, next_key) = self.keys(file, &mut warnings)?;
        let endpoint = self.endpoint_config().map_err(err)?;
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
        if let Some(inf) = &self.inference {
            inf.check_files().map_err(err)?;
            inf.check_provider().map_err(err)?;
        }
        Ok(Resolved {
            config: self,
            endpoint,
            auth,
            key_path,
            next_key,
            socket_mode,
            warnings,
            socket_group,
        })
    }

    /// What the transport needs: an interface for broadcast and multicast; for the air
    /// transport a node id, a hub address and datagrams one 802.11 frame holds.
    fn check_transport(&self) -> Result<(), String> {
        if self.transport != TransportKind::Air && self.interface.is_none() {
            return Err(
                "`interface` is required for the broadcast and multicast transports".into(),
            );
        }
        if self.transport != TransportKind::Air {
            return Ok(());
        }
        if self.node_id.is_none() {
            return Err("`node_id` is required for the air transport".into());
        }
        if !self.air_hub.is_ipv4() || self.air_hub.ip().is_unspecified() {
            return Err(format!(
                "`air_hub` {} is not an IPv4 address a hub can listen on (for example \
                 \"10.0.0.1:7400\")",
                self.air_hub
            ));
        }
        let payload = self.protocol.max_datagram_payload;
        if payload > MAX_MSDU_UDP_PAYLOAD {
            return Err(format!(
                "protocol.max_datagram_payload = {payload}: the air hub carries at most \
                 {MAX_MSDU_UDP_PAYLOAD} bytes in a datagram, what one 802.11 frame holds"
            ));
        }
        Ok(())
    }

    /// The authentication the key options ask for, the key file's path, and the next key
    /// (read and checked: not the current one); `warnings` gets what reading them found.
    fn keys(
        &self,
        file: &Path,
        warnings: &mut Vec<String>,
    ) -> Result<(Auth, Option<PathBuf>, Option<SwarmKey>), ConfigError> {
        let err = |problem: &str| ConfigError {
            file: file.to_path_buf(),
            problem: problem.into(),
        };
        let (auth, key_path) = match (&self.key_file, self.insecure) {
            (Some(_), true) => {
                return Err(err(
                    "`key_file` and `insecure = true` exclude each other; choose one",
                ))
            }
            (None, false) => {
                return Err(err(
                    "no `key_file`: set one (make it with `covisd keygen FILE`) or, only for \
                     debugging, `insecure = true`",
                ))
            }
            (None, true) => (Auth::Insecure, None),
            (Some(k), false) => {
                let (key, path) = self.read_swarm_key(file, k, warnings)?;
                (Auth::SwarmKey(key), Some(path))
            }
        };
        let next_key = match (&self.next_key_file, &auth) {
            (None, _) => None,
            (Some(_), Auth::Insecure) => return Err(err("`next_key_file` needs a `key_file`")),
            (Some(n), Auth::SwarmKey(current)) => {
                let (next, path) = self.read_swarm_key(file, n, warnings)?;
                if next == *current {
                    return Err(ConfigError {
                        file: path,
                        problem: format!(
                            "next_key_file holds the same key as key_file (id {}): make a new \
                             one with `covisd keygen FILE`",
                            current.id()
                        ),
                    });
                }
                Some(next)
            }
        };
        Ok((auth, key_path, next_key))
    }

    /// The endpoint configuration the `[protocol]` options give, validated.
    fn endpoint_config(&self) -> Result<EndpointConfig, String> {
        let p = &self.protocol;
        let scheduler: SchedulerKind = p
            .scheduler
            .parse()
            .map_err(|e| format!("protocol.scheduler: {e}"))?;
        let mut endpoint = EndpointConfig {
            camera_rate_hz: p.camera_rate_hz,
            max_datagram_payload: p.max_datagram_payload,
            peer_timeout: Duration::from_millis(p.peer_timeout_ms),
            max_peers: p.max_peers,
            scheduler,
            phy: p.phy()?,
            tdma: TdmaConfig {
                guard: Duration::from_micros(p.guard_us),
                listen: Duration::from_millis(p.listen_ms),
                radio_link: p.radio_link,
            },
            // TDMA slots sized for what is sent (u8 halves them): the whole team sets the same.
            slot_message_len: nominal_message_len(p.wire_dtype.unwrap_or(Dtype::F16)),
            ..EndpointConfig::default()
        };
        p.parity.apply(&mut endpoint, p.max_parity);
        endpoint.validate().map_err(|e| format!("protocol: {e}"))?;
        Ok(endpoint)
    }

    /// Reads the key a `key_file` or `next_key_file` value names; a file open to group or
    /// others, where allowed, adds a warning.
    fn read_swarm_key(
        &self,
        file: &Path,
        value: &str,
        warnings: &mut Vec<String>,
    ) -> Result<(SwarmKey, PathBuf), ConfigError> {
        let path = key_path(value).map_err(|problem| ConfigError {
            file: file.to_path_buf(),
            problem,
        })?;
        let key = read_key(&path, self.key_access(value))?;
        if let Some(mode) = key.exposed_mode {
            warnings.push(format!(
                "the swarm key file {} has mode {mode:04o}: group or others can read it \
                 (allowed by allow_insecure_key_permissions = true); run `chmod 600`",
                path.display()
            ));
        }
        Ok((key.key, path))
    }

    /// Which key file modes are accepted: a systemd credential is exempt (its directory is
    /// private to the service, and systemd may show the group bits of the ACL that lets a
    /// `DynamicUser` read it); a plain file only where the config says so explicitly.
    fn key_access(&self, key_file: &str) -> KeyAccess {
        if key_file.starts_with(CREDENTIAL_PREFIX) || self.allow_insecure_key_permissions {
            KeyAccess::AnyMode
        } else {
            KeyAccess::OwnerOnly
        }
    }
}

impl InferenceOptions {
    /// The BEV models, where both are configured.
    pub fn bev_models(&self) -> Option<(&Path, &Path)> {
        Some((self.bev_model.as_deref()?, self.bevdec_model.as_deref()?))
    }

    /// TensorRT's options belong to TensorRT.
    fn check_provider(&self) -> Result<(), String> {
        let tensorrt = self.execution_provider == ExecutionProvider::TensorRt;
        if !tensorrt && (self.fp16 || self.engine_cache.is_some()) {
            return Err(format!(
                "inference.fp16 and inference.engine_cache apply to execution_provider = \
                 \"tensorrt\" only, not {:?}",
                self.execution_provider.as_str()
            ));
        }
        Ok(())
    }

    /// The execution provider's options for `covis-inference`.
    pub fn provider(&self) -> ProviderOptions {
        ProviderOptions {
            provider: self.execution_provider,
            device_id: self.device_id,
            fp16: self.fp16,
            engine_cache: self.engine_cache.clone(),
            fallback_to_cpu: self.provider_fallback == ProviderFallback::Cpu,
        }
    }

    /// The model files, and the runtime library where one is configured, must be files; the
    /// BEV models come both or neither.
    fn check_files(&self) -> Result<(), String> {
        if self.bev_model.is_some() != self.bevdec_model.is_some() {
            return Err(
                "inference.bev_model and inference.bevdec_model: set both (BEV events) or neither"
                    .into(),
            );
        }
        let named = [
            ("inference.pose_model", Some(&self.pose_model)),
            ("inference.bev_model", self.bev_model.as_ref()),
            ("inference.bevdec_model", self.bevdec_model.as_ref()),
        ];
        let runtime = [("inference.runtime", self.runtime.as_ref())];
        for (option, path) in named.into_iter().chain(runtime) {
            let Some(path) = path else { continue };
            match std::fs::metadata(path) {
                Ok(m) if m.is_file() => {}
                Ok(_) => return Err(format!("{option} {}: not a file", path.display())),
                Err(e) => return Err(format!("{option} {}: {e}", path.display())),
            }
        }
        Ok(())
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
pub fn read_key(path: &Path, access: KeyAccess) -> Result<keyfile::ReadKey, ConfigError> {
    keyfile::read(path, access).map_err(|e| ConfigError {
        file: path.to_path_buf(),
        problem: match e {
            KeyFileIoError::File { source, .. } => format!("cannot read the key file: {source}"),
            KeyFileIoError::Permissions { mode, .. } => format!(
                "mode {mode:04o} lets group or others read the swarm key: run `chmod 600 {}` \
                 (or set allow_insecure_key_permissions = true)",
                path.display()
            ),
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
    fn parity_is_a_count_or_adaptive_and_anything_else_is_named_with_its_line() {
        let with = |value: &str| {
            let text = format!("interface = \"x\"\ninsecure = true\n[protocol]\nparity = {value}\nmax_parity = 3\n");
            parse(&text).and_then(|c| c.resolve(Path::new("test.toml")))
        };
        let adaptive = with("\"adaptive\"").unwrap().endpoint;
        assert_eq!(
            (adaptive.parity_fragments, adaptive.adaptive_parity),
            (3, true)
        );
        let fixed = with("2").unwrap().endpoint;
        assert_eq!((fixed.parity_fragments, fixed.adaptive_parity), (2, false));
        let default = parse("interface = \"x\"\ninsecure = true\n")
            .and_then(|c| c.resolve(Path::new("test.toml")))
            .unwrap()
            .endpoint;
        assert_eq!(
            (default.parity_fragments, default.adaptive_parity),
            (1, false)
        );
        let e = with("\"adaptiv\"").unwrap_err().to_string();
        assert!(e.starts_with("test.toml: line 4"), "{e}");
        assert!(
            e.contains("protocol.parity \"adaptiv\": expected a count 0..=8 or \"adaptive\""),
            "{e}"
        );
        assert!(!e.contains('\n'), "{e}");
        for bad in ["-1", "1.5", "true", "300"] {
            let e = with(bad).unwrap_err().to_string();
            assert!(e.starts_with("test.toml: line 4"), "{bad}: {e}");
            assert!(
                e.contains("a parity count 0..=8 or \"adaptive\""),
                "{bad}: {e}"
            );
        }
        assert_eq!(
            with("9").unwrap_err().to_string(),
            "test.toml: protocol.parity = 9 is out of range: expected 0..=8"
        );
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
    fn a_next_key_is_read_and_each_mistake_named() {
        let dir = std::env::temp_dir().join(format!("covisd-next-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (key, next) = (dir.join("swarm.key"), dir.join("next.key"));
        keyfile::write(&key, &SwarmKey::from_bytes([7; 32])).unwrap();
        let with = |next_file: &Path| {
            let text = format!(
                "interface = \"wlan0\"\nkey_file = \"{}\"\nnext_key_file = \"{}\"\n",
                key.display(),
                next_file.display()
            );
            parse(&text).unwrap().resolve(Path::new("t.toml"))
        };
        let e = with(&next).unwrap_err();
        assert_eq!(e.file, next);
        assert!(e.problem.starts_with("cannot read the key file: "), "{e}");
        keyfile::write(&next, &SwarmKey::from_bytes([8; 32])).unwrap();
        let r = with(&next).unwrap();
        assert_eq!(r.next_key, Some(SwarmKey::from_bytes([8; 32])));
        let e = with(&key).unwrap_err();
        assert_eq!(
            e.to_string(),
            format!(
                "{}: next_key_file holds the same key as key_file (id {}): make a new one \
                 with `covisd keygen FILE`",
                key.display(),
                SwarmKey::from_bytes([7; 32]).id()
            )
        );
        let insecure = format!(
            "interface = \"wlan0\"\ninsecure = true\nnext_key_file = \"{}\"\n",
            next.display()
        );
        let e = parse(&insecure)
            .unwrap()
            .resolve(Path::new("t.toml"))
            .unwrap_err();
        assert_eq!(e.to_string(), "t.toml: `next_key_file` needs a `key_file`");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn minimal_config_resolves_with_defaults() {
        let dir = std::env::temp_dir().join(format!("covisd-cfg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let key = dir.join("swarm.key");
        keyfile::write(&key, &SwarmKey::from_bytes([7; 32])).unwrap();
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
        keyfile::write(&key, &SwarmKey::from_bytes([1; 32])).unwrap();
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
    fn wire_dtype_sizes_the_tdma_slot_for_what_is_sent() {
        let with = |extra: &str| {
            parse(&format!(
                "interface = \"x\"\ninsecure = true\n[protocol]\n{extra}"
            ))
            .unwrap()
            .resolve(Path::new("t"))
            .unwrap()
            .endpoint
            .slot_message_len
        };
        assert_eq!(with(""), covis_protocol::NOMINAL_MESSAGE_LEN);
        // 3072 tensor bytes and 24 pairs instead of 6144 bytes.
        assert_eq!(
            with("wire_dtype = \"u8\"\n"),
            covis_protocol::NOMINAL_MESSAGE_LEN - 3072 + 192
        );
        let e = parse("interface = \"x\"\ninsecure = true\n[protocol]\nwire_dtype = \"u4\"\n")
            .unwrap_err();
        let e = e.to_string();
        assert!(
            e.contains("line 4: unknown variant `u4`, expected one of `f16`"),
            "{e}"
        );
    }

    #[test]
    fn an_air_hub_must_be_an_ipv4_address_to_reach() {
        let air = |hub: &str| {
            parse(&format!(
                "transport = \"air\"\nnode_id = 1\ninsecure = true\nair_hub = \"{hub}\"\n"
            ))
            .unwrap()
            .resolve(Path::new("t"))
        };
        assert!(air("10.77.0.1:7400").is_ok());
        for bad in ["[::1]:7400", "0.0.0.0:7400"] {
            let e = air(bad).unwrap_err();
            assert!(e.problem.contains("`air_hub`"), "{bad}: {e}");
        }
    }

    #[test]
    fn the_air_hub_takes_no_datagram_larger_than_one_frame() {
        let air = |payload: usize| {
            parse(&format!(
                "transport = \"air\"\nnode_id = 1\ninsecure = true\n\
                 [protocol]\nmax_datagram_payload = {payload}\n"
            ))
            .unwrap()
            .resolve(Path::new("t"))
        };
        assert!(air(MAX_MSDU_UDP_PAYLOAD).is_ok());
        let e = air(MAX_MSDU_UDP_PAYLOAD + 1).unwrap_err();
        let limit = format!("the air hub carries at most {MAX_MSDU_UDP_PAYLOAD} bytes");
        assert!(e.problem.contains(&limit), "{e}");
    }

    /// A fresh folder for one test, named after it.
    fn temp_dir(tag: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("covisd-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    /// An insecure config with inference on (its model an empty file in `dir`), and `extra`
    /// (`key = value`) in `section` ("" for the top level).
    fn config_with(dir: &Path, section: &str, extra: &str) -> String {
        let model = dir.join("pose.onnx");
        std::fs::write(&model, b"").unwrap();
        let mut top = "interface = \"x\"\ninsecure = true\n".to_owned();
        let mut sections = [
            ("socket", String::new()),
            ("protocol", String::new()),
            ("timing", String::new()),
            ("api", String::new()),
            (
                "inference",
                format!("pose_model = \"{}\"\n", model.display()),
            ),
        ];
        match sections.iter_mut().find(|(s, _)| *s == section) {
            Some((_, body)) => body.push_str(&format!("{extra}\n")),
            None => top.push_str(&format!("{extra}\n")),
        }
        // DSSS (1 Mbit/s) exists only at 2.4 GHz.
        if extra == "phy_rate_mbps = 1" {
            sections[1].1.push_str("band = \"2.4\"\n");
        }
        sections
            .iter()
            .fold(top, |t, (s, body)| format!("{t}[{s}]\n{body}"))
    }

    fn resolve_with(dir: &Path, option: &str, value: u64) -> Result<Resolved, ConfigError> {
        let (section, key) = option.split_once('.').unwrap_or(("", option));
        parse(&config_with(dir, section, &format!("{key} = {value}")))
            .and_then(|c| c.resolve(Path::new("t")))
    }

    #[test]
    fn every_numeric_option_is_checked_at_its_bounds() {
        let dir = temp_dir("ranges");
        let all = parse(&config_with(&dir, "", "node_id = 1"))
            .unwrap()
            .numeric_values();
        let mut listed: Vec<_> = all.iter().map(|(r, _)| r.option).collect();
        listed.extend(["socket.tos", "socket.priority", "timing.realtime_priority"]);
        listed.sort_unstable();
        let mut ranges: Vec<_> = NUMERIC_RANGES.iter().map(|r| r.option).collect();
        ranges.sort_unstable();
        assert_eq!(listed, ranges, "numeric_values and NUMERIC_RANGES disagree");
        for r in NUMERIC_RANGES {
            for inside in [r.min, r.max] {
                if let Err(e) = resolve_with(&dir, r.option, inside) {
                    panic!("{} = {inside} refused: {e}", r.option);
                }
            }
            let type_limits = [u64::from(u8::MAX), u64::from(u16::MAX), u64::from(u32::MAX)];
            let outside = r.min.checked_sub(1).into_iter().chain([r.max + 1]);
            for value in outside {
                match resolve_with(&dir, r.option, value) {
                    Ok(_) => panic!("{} = {value} accepted", r.option),
                    // Beyond the type itself: serde refuses it, naming the line.
                    Err(e) if value > r.max && type_limits.contains(&r.max) => {
                        assert!(e.problem.starts_with("line "), "{e}")
                    }
                    Err(e) => {
                        let range = format!("{}..={}", r.min, r.max);
                        let line =
                            format!("{} = {value} is out of range: expected {range}", r.option);
                        assert_eq!(e.problem, line);
                    }
                }
            }
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_huge_client_queue_is_refused_before_anything_is_allocated() {
        let dir = temp_dir("queue");
        let e = resolve_with(&dir, "api.client_queue", 1_000_000_000).unwrap_err();
        assert_eq!(
            e.to_string(),
            "t: api.client_queue = 1000000000 is out of range: expected 1..=4096"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn every_range_is_documented() {
        let example = include_str!("../../deploy/covisd.toml");
        let guide = include_str!("../../docs/deployment.md");
        let lines: Vec<&str> = example.lines().collect();
        for r in NUMERIC_RANGES {
            let range = format!("{}..={}", r.min, r.max);
            let key = r.option.rsplit('.').next().unwrap();
            let at = lines
                .iter()
                .position(|l| l.trim_start_matches("# ").starts_with(&format!("{key} =")))
                .unwrap_or_else(|| panic!("{} missing in deploy/covisd.toml", r.option));
            // The key's line and the comment block right above it.
            let block = lines[..at]
                .iter()
                .rev()
                .take_while(|l| l.starts_with('#'))
                .count();
            let near = lines[at - block..=at].join(" ");
            assert!(
                near.contains(&range),
                "deploy/covisd.toml: {} lacks {range}",
                r.option
            );
            let row = format!("| `{}` | {range} |", r.option);
            assert!(guide.contains(&row), "docs/deployment.md lacks {row:?}");
        }
    }

    #[test]
    fn execution_providers_parse_and_tensorrt_options_belong_to_tensorrt() {
        let dir = temp_dir("providers");
        let resolve = |extra: &str| {
            parse(&config_with(&dir, "inference", extra)).and_then(|c| c.resolve(Path::new("t")))
        };
        let r = resolve(
            "execution_provider = \"tensorrt\"\ndevice_id = 1\nfp16 = true\n\
             engine_cache = \"/var/cache/covisd/tensorrt\"\nprovider_fallback = \"cpu\"",
        )
        .unwrap();
        let p = r.config.inference.as_ref().unwrap().provider();
        assert_eq!(p.provider, ExecutionProvider::TensorRt);
        assert_eq!((p.device_id, p.fp16, p.fallback_to_cpu), (1, true, true));
        assert_eq!(
            p.engine_cache.as_deref(),
            Some(Path::new("/var/cache/covisd/tensorrt"))
        );
        let cpu = resolve("").unwrap();
        assert_eq!(
            cpu.config.inference.as_ref().unwrap().provider(),
            ProviderOptions::default()
        );
        let e = resolve("execution_provider = \"cuda\"\nfp16 = true").unwrap_err();
        assert!(
            e.to_string().contains("tensorrt\" only, not \"cuda\""),
            "{e}"
        );
        let e = resolve("execution_provider = \"gpu\"").unwrap_err();
        assert!(e.to_string().contains("cpu"), "{e}");
    }

    #[test]
    fn a_key_open_to_group_or_others_is_refused_unless_allowed() {
        use std::os::unix::fs::PermissionsExt;
        let dir = temp_dir("keymode");
        let key = dir.join("swarm.key");
        keyfile::write(&key, &SwarmKey::from_bytes([3; 32])).unwrap();
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o644)).unwrap();
        let text = format!("interface = \"x\"\nkey_file = \"{}\"\n", key.display());
        let e = parse(&text).unwrap().resolve(Path::new("t")).unwrap_err();
        assert_eq!(e.file, key);
        assert!(
            e.problem.starts_with("mode 0644 lets group or others read"),
            "{e}"
        );
        assert!(
            e.problem.contains(&format!("chmod 600 {}", key.display())),
            "{e}"
        );
        let allowed = format!("{text}allow_insecure_key_permissions = true\n");
        let r = parse(&allowed).unwrap().resolve(Path::new("t")).unwrap();
        assert!(matches!(r.auth, Auth::SwarmKey(_)));
        assert_eq!(r.warnings.len(), 1);
        assert!(r.warnings[0].contains("mode 0644"), "{:?}", r.warnings);
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
        let r = parse(&allowed).unwrap().resolve(Path::new("t")).unwrap();
        assert!(
            r.warnings.is_empty(),
            "nothing to warn of: {:?}",
            r.warnings
        );
        // A systemd credential's directory is private to the service: its mode is systemd's.
        let c = parse("interface = \"x\"\ninsecure = true\n").unwrap();
        assert_eq!(c.key_access("credential:swarm.key"), KeyAccess::AnyMode);
        assert_eq!(c.key_access("/etc/covisd/swarm.key"), KeyAccess::OwnerOnly);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_missing_model_or_runtime_is_refused() {
        let dir = temp_dir("model");
        let text = config_with(&dir, "", "");
        assert!(parse(&text).unwrap().resolve(Path::new("t")).is_ok());
        let missing = dir.join("missing.onnx");
        let gone = text.replace("pose.onnx", "missing.onnx");
        let e = parse(&gone).unwrap().resolve(Path::new("t")).unwrap_err();
        assert!(
            e.problem
                .starts_with(&format!("inference.pose_model {}: ", missing.display())),
            "{e}"
        );
        let runtime = text.replace(
            "[inference]\n",
            &format!("[inference]\nruntime = \"{}\"\n", dir.display()),
        );
        let e = parse(&runtime)
            .unwrap()
            .resolve(Path::new("t"))
            .unwrap_err();
        assert_eq!(
            e.problem,
            format!("inference.runtime {}: not a file", dir.display())
        );
        let bev = dir.join("bev.onnx");
        std::fs::write(&bev, b"").unwrap();
        let with_bev = |extra: &str| {
            let t = text.replace("[inference]\n", &format!("[inference]\n{extra}"));
            parse(&t).unwrap().resolve(Path::new("t"))
        };
        let one = format!("bev_model = \"{}\"\n", bev.display());
        let e = with_bev(&one).unwrap_err();
        assert!(e.problem.contains("set both"), "{e}");
        let both = format!("{one}bevdec_model = \"{}\"\n", missing.display());
        let e = with_bev(&both).unwrap_err();
        assert!(
            e.problem
                .starts_with(&format!("inference.bevdec_model {}: ", missing.display())),
            "{e}"
        );
        let r = with_bev(&both.replace("missing.onnx", "bev.onnx")).unwrap();
        let inf = r.config.inference.as_ref().unwrap();
        assert_eq!(inf.bev_models(), Some((bev.as_path(), bev.as_path())));
        assert_eq!(inf.bev_max_peer_age_ms, 1000);
        std::fs::remove_dir_all(&dir).unwrap();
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
