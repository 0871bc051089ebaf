//! What the subcommands do (`args` parses them): `keygen`, `check-config`, and the local API
//! clients `status`, `peers`, `key` and `watch` (a readable table, or `--json`).

use std::path::{Path, PathBuf};

use covis_contract::api::{Event, KeyRetire, KeyStatus, Peer, Request, Status};
use covis_contract::keyfile;
use covis_protocol::{DropCounts, DropReason};
use serde_json::Value;

use crate::args::{Client, KeyAction, Watch};
use crate::config::DEFAULT_SOCKET;

/// Writes a fresh swarm key to `path` with mode 0600 (never overwriting) and says so on
/// standard output; `-` writes the key itself there instead (the key file's text).
pub fn keygen(path: &Path) -> Result<(), covis_cli::Error> {
    if path == Path::new("-") {
        let key = keyfile::random_key().map_err(|e| e.to_string())?;
        return covis_cli::out(key.to_key_file());
    }
    keyfile::generate(path).map_err(|e| e.to_string())?;
    covis_cli::line(format_args!("wrote a new swarm key to {}", path.display()))
}

/// Checks a configuration file; returns a one-line summary (then a line per warning).
pub fn check_config(path: &Path) -> Result<String, String> {
    let r = crate::run::load(path)?;
    let absent = match crate::run::missing_interface(&r.config) {
        Some(name) if r.config.wait_for_interface == 0 => {
            return Err(crate::run::missing_interface_error(name, path, 0))
        }
        Some(name) => format!(
            ", interface {name} absent now (run waits up to {} s)",
            r.config.wait_for_interface
        ),
        None => String::new(),
    };
    let node = crate::run::node_id(&r, path)
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "from the interface MAC (not available here)".into());
    let c = &r.config;
    let warnings: String = r
        .warnings
        .iter()
        .map(|w| format!("\nwarning: {w}"))
        .collect();
    Ok(format!(
        "{}: ok: transport {}{}{absent}, node id {node}, scheduler {}, {} Mbit/s, sends {}, {}, API {}{}{warnings}",
        path.display(),
        crate::run::transport_name(c.transport),
        c.interface
            .as_deref()
            .map(|i| format!(" on {i}"))
            .unwrap_or_default(),
        r.endpoint.scheduler,
        r.endpoint.phy.rate.mbps(),
        c.protocol
            .wire_dtype
            .map_or("as published", |d| d.name()),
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

/// The socket path from `--socket`, `$COVISD_SOCKET` or the default.
pub fn socket_path(arg: Option<&str>) -> PathBuf {
    arg.map(str::to_owned)
        .or_else(|| std::env::var("COVISD_SOCKET").ok())
        .unwrap_or_else(|| DEFAULT_SOCKET.into())
        .into()
}

/// A value for a table: `-` for none.
fn show<T: std::fmt::Display>(v: Option<T>) -> String {
    v.map_or_else(|| "-".to_owned(), |v| v.to_string())
}

/// A rate or duration for a table, one decimal.
fn decimal(v: f64) -> String {
    format!("{v:.1}")
}

/// A fraction as a percentage, one decimal.
fn percent(v: f64) -> String {
    decimal(v * 100.0)
}

/// The drops by reason (`none` for none) and, apart, the `redundant` count: fragments that
/// arrived once their message was complete, surplus parity, which is no fault.
fn drops_and_surplus(drops: &DropCounts) -> (String, u64) {
    let real: Vec<String> = drops
        .iter()
        .filter(|&(r, n)| n > 0 && r != DropReason::Redundant)
        .map(|(r, n)| format!("{r} {n}"))
        .collect();
    let text = if real.is_empty() {
        "none".to_owned()
    } else {
        real.join(", ")
    };
    (text, drops.get(DropReason::Redundant))
}

/// `covisd status` as a readable table.
pub fn format_status(s: &Status) -> String {
    let mut out = String::new();
    if s.insecure {
        out.push_str(
            "!!! INSECURE: no swarm key; traffic is neither authenticated nor encrypted !!!\n",
        );
    }
    let (drops, surplus) = drops_and_surplus(&s.stats.endpoint.drops);
    let inference = match &s.inference {
        None => "-".to_owned(),
        Some(i) => serde_json::to_string(i).unwrap_or_default(),
    };
    let api = s.api.unwrap_or_default();
    let sched = &s.scheduler;
    let state = serde_json::to_value(sched.state).unwrap_or_default();
    let keys = s.keys.as_ref().map_or("-".to_owned(), |k| {
        format!(
            "current {}, next {}, sending {} ({})",
            k.current,
            show(k.next.as_ref()),
            k.sending,
            k.phase
        )
    });
    let path = &s.receive_path;
    let per_read = match path.reads {
        0 => "-".to_owned(),
        reads => format!(
            "{:.1} (quiet {} us after each)",
            path.datagrams as f64 / reads as f64,
            path.coalesce_us
        ),
    };
    let rows: [(&str, String); 33] = [
        ("node id", s.node_id.to_string()),
        ("boot epoch", s.boot_epoch.clone()),
        ("uptime s", decimal(s.uptime_s)),
        ("transport", s.transport.clone()),
        ("interface", show(s.interface.as_ref())),
        ("interface state", s.interface_state.clone()),
        ("destination", s.destination.clone()),
        ("scheduler", sched.kind.to_string()),
        ("state", state.as_str().unwrap_or_default().to_owned()),
        ("slot", show(sched.slot)),
        ("cycle slots", sched.cycle_slots.to_string()),
        ("slot us", sched.slot_us.to_string()),
        ("rate Hz", decimal(sched.rate_hz)),
        ("peers live", s.peers_live.to_string()),
        ("send rate Hz", decimal(s.send_rate_hz)),
        ("receive rate Hz", decimal(s.receive_rate_hz)),
        ("loss %", percent(s.loss_rate)),
        (
            "embeddings sent",
            s.stats.endpoint.embeddings_sent.to_string(),
        ),
        (
            "embeddings received",
            s.stats.endpoint.embeddings_received.to_string(),
        ),
        (
            "datagrams sent",
            s.stats.endpoint.datagrams_sent.to_string(),
        ),
        (
            "datagrams received",
            s.stats.endpoint.datagrams_received.to_string(),
        ),
        (
            "datagrams missed",
            s.stats.endpoint.datagrams_missed.to_string(),
        ),
        ("keys", keys),
        ("auth failures", s.stats.auth_failed.to_string()),
        ("drops", drops),
        ("surplus parity", surplus.to_string()),
        ("send errors", s.transport_errors.send.to_string()),
        ("slot start p50 us", s.slot_timing.p50_us.to_string()),
        ("slot start p99 us", s.slot_timing.p99_us.to_string()),
        ("datagrams per read", per_read),
        ("API clients", api.clients.to_string()),
        ("API events lost", api.events_lost.to_string()),
        ("inference", inference),
    ];
    for (label, value) in rows {
        out.push_str(&format!("{label:<20} {value}\n"));
    }
    for w in &s.warnings {
        out.push_str(&format!("warning: {w}\n"));
    }
    out
}

/// `covisd peers` as a readable table.
pub fn format_peers(peers: &[Peer]) -> String {
    let mut out = format!(
        "{:>10} {:>16} {:>5} {:>10} {:>10} {:>10} {:>6} {:>7} {:>5} {:>7} {:>5} {:>7} {:>8}\n",
        "node",
        "epoch",
        "lost",
        "heard ms",
        "datagrams",
        "embeddings",
        "loss %",
        "of last",
        "rx Hz",
        "missed",
        "slot",
        "rate Hz",
        "key"
    );
    for p in peers {
        out.push_str(&format!(
            "{:>10} {:>16} {:>5} {:>10} {:>10} {:>10} {:>6} {:>7} {:>5} {:>7} {:>5} {:>7} {:>8}\n",
            p.node_id,
            p.boot_epoch,
            p.lost,
            decimal(p.last_heard_ms),
            p.datagrams_accepted,
            p.embeddings_received,
            percent(p.loss_rate),
            p.loss_window,
            decimal(p.receive_rate_hz),
            p.datagrams_missed,
            show(p.slot),
            show(p.rate_hz.map(decimal)),
            show(p.key_id.as_ref()),
        ));
    }
    out
}

/// `covisd key show` (and the reply of `promote` and `retire`) as a readable table.
pub fn format_keys(k: &KeyStatus) -> String {
    let list = |peers: &[u32]| {
        let ids: Vec<String> = peers.iter().map(u32::to_string).collect();
        if ids.is_empty() {
            "-".to_owned()
        } else {
            ids.join(", ")
        }
    };
    let rows = [
        ("phase", k.phase.clone()),
        ("current key", k.current.clone()),
        ("next key", show(k.next.as_ref())),
        ("sending with", k.sending.clone()),
        ("peers on current", list(&k.peers_on_current)),
        ("peers on next", list(&k.peers_on_next)),
    ];
    rows.iter()
        .map(|(label, value)| format!("{label:<17} {value}\n"))
        .collect()
}

/// Runs `covisd key show|promote|retire`: the keys afterwards, as a table or the JSON reply.
pub fn key(action: &KeyAction) -> Result<(), covis_cli::Error> {
    let (request, args) = match action {
        KeyAction::Show(c) => (Request::Keys, c),
        KeyAction::Promote(c) => (Request::KeyPromote, c),
        KeyAction::Retire { force, client } => {
            (Request::KeyRetire(KeyRetire { force: *force }), client)
        }
    };
    // A refused step is the daemon's one line, as it gave it.
    let reply = connect(args)?.request(&request, &[]).map_err(|e| match e {
        covis_contract::ClientError::Refused(why) => covis_cli::Error::Failed(why),
        other => api_error(other),
    })?;
    if args.json {
        return covis_cli::line(Value::Object(reply));
    }
    let keys: KeyStatus =
        serde_json::from_value(Value::Object(reply)).map_err(|e| format!("local API: {e}"))?;
    let mut text = format_keys(&keys);
    if matches!(action, KeyAction::Retire { .. }) {
        text.push_str(
            "now put the current key's file in key_file and remove next_key_file from the \
             configuration, before the next restart",
        );
    }
    covis_cli::line(text.trim_end())
}

/// One watched event as a readable line.
pub fn format_event(event: &Event, payload_len: usize) -> String {
    match event {
        Event::Embedding(e) => format!(
            "embedding from {} seq {} stream {} {} {}x{} {} ({} bytes), age {} us",
            e.peer,
            e.sequence,
            e.stream,
            e.model_id,
            e.rows,
            e.features,
            serde_json::to_value(e.dtype)
                .ok()
                .as_ref()
                .and_then(Value::as_str)
                .unwrap_or_default(),
            payload_len,
            e.age_us
        ),
        Event::Pose(p) => format!(
            "pose of {}: position {:?} var {:?} rotation {:?} var {}",
            p.peer, p.position, p.position_var, p.rotation, p.rotation_var
        ),
        Event::Stats(s) => format!(
            "stats: {} peers, send {} Hz, receive {} Hz, drops {}",
            s.peers_live,
            decimal(s.send_rate_hz),
            decimal(s.receive_rate_hz),
            s.stats.drops_total
        ),
        Event::Bev(b) => format!(
            "bev at {}: {}x{} cells of {} m, peers {:?} ({} bytes)",
            b.own_capture_time_us,
            b.rows,
            b.columns,
            b.cell_m,
            b.peers.iter().map(|p| p.peer).collect::<Vec<_>>(),
            payload_len
        ),
        Event::Lagged { lost } => format!("lagged: {lost} events lost (reading too slowly)"),
        other => serde_json::to_string(other).unwrap_or_default(),
    }
}

/// Runs `status` or `peers` (`peers` when `peers`): one reply, as a table or its JSON.
pub fn query(args: &Client, peers: bool) -> Result<(), covis_cli::Error> {
    let mut c = connect(args)?;
    let text = match (args.json, peers) {
        (true, _) => {
            let request = if peers {
                Request::Peers
            } else {
                Request::Status
            };
            Value::Object(c.request(&request, &[]).map_err(api_error)?).to_string()
        }
        (false, false) => format_status(&c.status().map_err(api_error)?),
        (false, true) => format_peers(&c.peers().map_err(api_error)?),
    };
    covis_cli::line(text.trim_end())
}

/// Runs `watch`: prints every event (a line each) until the daemon goes away, which is a
/// failure (it stopped or restarted).
pub fn watch(args: &Watch) -> Result<(), covis_cli::Error> {
    let mut c = connect(&args.client)?;
    c.subscribe(args.events.clone()).map_err(api_error)?;
    while let Some(f) = c.read().map_err(api_error)? {
        if args.client.json {
            let mut h = f.header;
            h.insert("payload_len".into(), f.payload.len().into());
            covis_cli::line(Value::Object(h))?;
        } else {
            let event: Event = f.decode().map_err(|e| format!("local API: {e}"))?;
            covis_cli::line(format_event(&event, f.payload.len()))?;
        }
    }
    Err(format!(
        "local API: the daemon at {} closed the connection (it stopped or restarted)",
        socket_path(args.client.socket.as_deref()).display()
    )
    .into())
}

fn connect(args: &Client) -> Result<covis_contract::Client, covis_cli::Error> {
    covis_contract::Client::connect(&socket_path(args.socket.as_deref())).map_err(api_error)
}

fn api_error(e: covis_contract::ClientError) -> covis_cli::Error {
    covis_cli::Error::Failed(e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_peer_table_shows_each_peers_link_quality() {
        let peer = Peer {
            node_id: 3,
            boot_epoch: "00000000000000cd".into(),
            lost: false,
            last_heard_ms: 12.5,
            datagrams_accepted: 900,
            embeddings_received: 150,
            loss_rate: 0.125,
            loss_window: 256,
            datagrams_missed: 41,
            receive_rate_hz: 14.0,
            slot: Some(2),
            cycle_slots: Some(8),
            rate_hz: Some(15.0),
            key_id: Some("6875284c".into()),
        };
        let table = format_peers(&[peer]);
        let want = [
            "      node            epoch  lost   heard ms  datagrams embeddings loss % of last rx Hz  missed  slot rate Hz      key",
            "         3 00000000000000cd false       12.5        900        150   12.5     256  14.0      41     2    15.0 6875284c",
        ];
        assert_eq!(table.lines().collect::<Vec<_>>(), want);
    }

    #[test]
    fn surplus_parity_is_shown_apart_from_the_drops() {
        let mut drops = DropCounts::default();
        (0..7).for_each(|_| drops.add(DropReason::Redundant));
        assert_eq!(drops_and_surplus(&drops), ("none".to_owned(), 7));
        drops.add(DropReason::Stale);
        drops.add(DropReason::AuthFailed);
        assert_eq!(
            drops_and_surplus(&drops),
            ("auth_failed 1, stale 1".to_owned(), 7)
        );
    }
}
