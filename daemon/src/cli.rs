//! The command line: `run`, `keygen`, `check-config`, and the local API clients `status`,
//! `peers` and `watch` (a readable table, or `--json`).

use std::io::{self, Write};
use std::os::unix::fs::OpenOptionsExt;
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::time::Duration;

use covis_protocol::SwarmKey;
use serde_json::{json, Map, Value};

use crate::config::DEFAULT_SOCKET;
use crate::frame;
use crate::sys;

/// The usage text.
pub const USAGE: &str = "usage:
  covisd run --config FILE          run the daemon
  covisd check-config FILE          check a configuration file (and its key file)
  covisd keygen FILE                write a new swarm key (mode 0600; refuses to overwrite)
  covisd status [--json] [--socket PATH]
  covisd peers  [--json] [--socket PATH]
  covisd watch  [--json] [--socket PATH] [--events embedding,peer,pose,stats]
The socket defaults to $COVISD_SOCKET or /run/covisd/covisd.sock.";

/// Writes a fresh swarm key to `path` with mode 0600; never overwrites.
pub fn keygen(path: &Path) -> Result<(), String> {
    let mut key = [0u8; 32];
    for chunk in key.chunks_mut(8) {
        let r = sys::random_u64().map_err(|e| format!("getrandom: {e}"))?;
        chunk.copy_from_slice(&r.to_ne_bytes());
    }
    let text = SwarmKey::from_bytes(key).to_key_file();
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)
        .map_err(|e| format!("{}: {e}", path.display()))?;
    f.write_all(text.as_bytes())
        .and_then(|_| f.sync_all())
        .map_err(|e| format!("{}: {e}", path.display()))
}

/// Checks a configuration file; returns a one-line summary.
pub fn check_config(path: &Path) -> Result<String, String> {
    let r = crate::run::load(path)?;
    let node = crate::run::node_id(&r, path)
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "from the interface MAC (not available here)".into());
    let c = &r.config;
    Ok(format!(
        "{}: ok: transport {}{}, node id {node}, scheduler {}, {} Mbit/s, {}, API {}{}",
        path.display(),
        crate::run::transport_name(c.transport),
        c.interface
            .as_deref()
            .map(|i| format!(" on {i}"))
            .unwrap_or_default(),
        r.endpoint.scheduler,
        r.endpoint.phy.rate.mbps(),
        match &r.key_path {
            Some(k) => format!("key {}", k.display()),
            None => "INSECURE (no key)".into(),
        },
        c.api.socket.display(),
        if c.inference.is_some() {
            ", inference on"
        } else {
            ""
        }
    ))
}

/// A connection to a running daemon's local API.
pub struct Client {
    stream: UnixStream,
}

impl Client {
    /// Connects to `path`.
    pub fn connect(path: &Path) -> Result<Client, String> {
        let stream = UnixStream::connect(path)
            .map_err(|e| format!("{}: {e} (is covisd running? --socket PATH)", path.display()))?;
        Ok(Client { stream })
    }

    /// Sends one request frame.
    pub fn send(&mut self, header: &Value, payload: &[u8]) -> Result<(), String> {
        self.stream
            .write_all(&frame::encode(header, payload))
            .map_err(|e| format!("local API: {e}"))
    }

    /// Reads one frame (`None` at the end of the stream).
    pub fn read(&mut self) -> Result<Option<frame::Frame>, String> {
        frame::read_blocking(&mut self.stream).map_err(|e| format!("local API: {e}"))
    }

    /// Sends a request and returns the successful reply's header.
    pub fn request(
        &mut self,
        header: &Value,
        payload: &[u8],
    ) -> Result<Map<String, Value>, String> {
        self.stream
            .set_read_timeout(Some(Duration::from_secs(10)))
            .map_err(|e| e.to_string())?;
        self.send(header, payload)?;
        let f = self
            .read()?
            .ok_or("local API: the daemon closed the connection")?;
        if f.header.get("ok") != Some(&Value::Bool(true)) {
            return Err(format!(
                "covisd: {}",
                f.header
                    .get("error")
                    .and_then(Value::as_str)
                    .unwrap_or("request failed")
            ));
        }
        Ok(f.header)
    }

    /// Subscribes to `events` (a list of event kinds) and clears the read timeout a request
    /// sets: events may be seconds apart. Read them with [`Client::read`].
    pub fn subscribe(&mut self, events: &Value) -> Result<Map<String, Value>, String> {
        let reply = self.request(&json!({"op": "subscribe", "events": events}), &[])?;
        self.stream
            .set_read_timeout(None)
            .map_err(|e| e.to_string())?;
        Ok(reply)
    }
}

/// The socket path from `--socket`, `$COVISD_SOCKET` or the default.
pub fn socket_path(arg: Option<String>) -> PathBuf {
    arg.or_else(|| std::env::var("COVISD_SOCKET").ok())
        .unwrap_or_else(|| DEFAULT_SOCKET.into())
        .into()
}

fn get<'a>(v: &'a Value, path: &[&str]) -> &'a Value {
    path.iter().fold(v, |v, k| v.get(k).unwrap_or(&Value::Null))
}

fn show(v: &Value) -> String {
    match v {
        Value::Null => "-".into(),
        Value::String(s) => s.clone(),
        Value::Number(n) => match n.as_f64() {
            Some(f) if n.is_f64() => format!("{f:.1}"),
            _ => n.to_string(),
        },
        other => other.to_string(),
    }
}

/// `covisd status` as a readable table.
pub fn format_status(s: &Map<String, Value>) -> String {
    let v = Value::Object(s.clone());
    let mut out = String::new();
    if v["insecure"] == Value::Bool(true) {
        out.push_str(
            "!!! INSECURE: no swarm key; traffic is neither authenticated nor encrypted !!!\n",
        );
    }
    let rows: &[(&str, &[&str])] = &[
        ("node id", &["node_id"]),
        ("boot epoch", &["boot_epoch"]),
        ("uptime s", &["uptime_s"]),
        ("transport", &["transport"]),
        ("interface", &["interface"]),
        ("interface state", &["interface_state"]),
        ("destination", &["destination"]),
        ("scheduler", &["scheduler", "kind"]),
        ("state", &["scheduler", "state"]),
        ("slot", &["scheduler", "slot"]),
        ("cycle slots", &["scheduler", "cycle_slots"]),
        ("slot us", &["scheduler", "slot_us"]),
        ("rate Hz", &["scheduler", "rate_hz"]),
        ("peers live", &["peers_live"]),
        ("send rate Hz", &["send_rate_hz"]),
        ("receive rate Hz", &["receive_rate_hz"]),
        ("embeddings sent", &["stats", "embeddings_sent"]),
        ("embeddings received", &["stats", "embeddings_received"]),
        ("datagrams sent", &["stats", "datagrams_sent"]),
        ("datagrams received", &["stats", "datagrams_received"]),
        ("auth failures", &["stats", "auth_failed"]),
        ("drops", &["stats", "drops"]),
        ("send errors", &["transport_errors", "send"]),
        ("slot start p50 us", &["slot_timing", "p50_us"]),
        ("slot start p99 us", &["slot_timing", "p99_us"]),
        ("API clients", &["api", "clients"]),
        ("API events lost", &["api", "events_lost"]),
        ("inference", &["inference"]),
    ];
    for (label, path) in rows {
        out.push_str(&format!("{label:<20} {}\n", show(get(&v, path))));
    }
    for w in v["warnings"].as_array().into_iter().flatten() {
        out.push_str(&format!("warning: {}\n", show(w)));
    }
    out
}

/// `covisd peers` as a readable table.
pub fn format_peers(p: &Map<String, Value>) -> String {
    let mut out = format!(
        "{:>10} {:>16} {:>5} {:>10} {:>10} {:>10} {:>5} {:>7}\n",
        "node", "epoch", "lost", "heard ms", "datagrams", "embeddings", "slot", "rate Hz"
    );
    for peer in p
        .get("peers")
        .and_then(Value::as_array)
        .into_iter()
        .flatten()
    {
        out.push_str(&format!(
            "{:>10} {:>16} {:>5} {:>10} {:>10} {:>10} {:>5} {:>7}\n",
            show(&peer["node_id"]),
            show(&peer["boot_epoch"]),
            show(&peer["lost"]),
            show(&peer["last_heard_ms"]),
            show(&peer["datagrams_accepted"]),
            show(&peer["embeddings_received"]),
            show(&peer["slot"]),
            show(&peer["rate_hz"]),
        ));
    }
    out
}

/// One watched event as a readable line.
pub fn format_event(h: &Map<String, Value>, payload_len: usize) -> String {
    let v = Value::Object(h.clone());
    match v["event"].as_str().unwrap_or("?") {
        "embedding" => format!(
            "embedding from {} seq {} stream {} {} {}x{} {} ({} bytes), age {} us",
            show(&v["peer"]),
            show(&v["sequence"]),
            show(&v["stream"]),
            show(&v["model_id"]),
            show(&v["rows"]),
            show(&v["features"]),
            show(&v["dtype"]),
            payload_len,
            show(&v["age_us"])
        ),
        "pose" => format!(
            "pose of {}: position {} var {} rotation {} var {}",
            show(&v["peer"]),
            show(&v["position"]),
            show(&v["position_var"]),
            show(&v["rotation"]),
            show(&v["rotation_var"])
        ),
        "stats" => format!(
            "stats: {} peers, send {} Hz, receive {} Hz, drops {}",
            show(&v["peers_live"]),
            show(&v["send_rate_hz"]),
            show(&v["receive_rate_hz"]),
            show(&v["stats"]["drops_total"])
        ),
        "lagged" => format!(
            "lagged: {} events lost (reading too slowly)",
            show(&v["lost"])
        ),
        other => format!("{other}: {}", v),
    }
}

/// Runs `status`, `peers` or `watch`.
pub fn client_command(cmd: &str, args: &[String]) -> Result<(), String> {
    let mut json_out = false;
    let mut socket = None;
    let mut events: Option<Vec<String>> = None;
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--json" => json_out = true,
            "--socket" => socket = Some(it.next().ok_or("--socket needs a PATH")?.clone()),
            "--events" if cmd == "watch" => {
                events = Some(
                    it.next()
                        .ok_or("--events needs a list")?
                        .split(',')
                        .map(str::to_owned)
                        .collect(),
                )
            }
            other => return Err(format!("unknown argument {other:?}\n{USAGE}")),
        }
    }
    let mut c = Client::connect(&socket_path(socket))?;
    let mut stdout = io::stdout().lock();
    let mut print = |s: String| writeln!(stdout, "{s}").map_err(|e| e.to_string());
    match cmd {
        "status" | "peers" => {
            let reply = c.request(&json!({"op": cmd}), &[])?;
            if json_out {
                print(Value::Object(reply).to_string())
            } else if cmd == "status" {
                print(format_status(&reply).trim_end().to_owned())
            } else {
                print(format_peers(&reply).trim_end().to_owned())
            }
        }
        _ => {
            c.subscribe(&json!(events))?;
            while let Some(f) = c.read()? {
                if json_out {
                    let mut h = f.header;
                    h.insert("payload_len".into(), f.payload.len().into());
                    print(Value::Object(h).to_string())?;
                } else {
                    print(format_event(&f.header, f.payload.len()))?;
                }
            }
            Ok(())
        }
    }
}
