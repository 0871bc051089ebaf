//! `covisd run`: starts everything, tells systemd, reloads the key files on SIGHUP, and stops
//! cleanly on SIGTERM or SIGINT.
//!
//! Order: configuration and key, logging, the interface (waiting up to
//! `wait_for_interface` for it), inference models, transport socket, endpoint, network
//! thread, local API socket; then READY=1. The watchdog is pinged only while the network
//! loop has run within [`crate::net::HEARTBEAT_LIMIT`], its transmissions have not stalled,
//! and the inference worker (if any) is alive. On SIGTERM: STOPPING=1, stop the network
//! thread, remove the socket, give a model run in progress at most
//! `INFERENCE_STOP_WAIT`, exit 0: within a second.

use std::path::Path;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use covis_protocol::{Endpoint, Identity, NodeId};
use tokio::signal::unix::{signal, SignalKind};
use tokio::sync::broadcast;
use tracing::{error, info, warn};

use crate::api::{self, ApiContext, SocketFile};
use crate::config::{Config, Resolved, TransportKind};
use crate::events::ApiEvent;
use crate::infer::Inference;
use crate::keys::Reloader;
use crate::net::{self, Command, Facts, Health, NetHandle, HEARTBEAT_LIMIT};
use crate::notify::{self, Notifier};
use crate::transport::Transport;
use crate::{logging, sys};

/// The loud warning of insecure mode.
pub const INSECURE_WARNING: &str = "INSECURE: running without a swarm key: datagrams are \
    neither authenticated nor encrypted; anyone in radio range can read and forge them";

/// Loads and resolves a config file.
pub fn load(path: &Path) -> Result<Resolved, String> {
    Config::load(path)
        .and_then(|c| c.resolve(path))
        .map_err(|e| e.to_string())
}

/// The node id: configured, or from the interface's MAC address.
pub fn node_id(r: &Resolved, file: &Path) -> Result<u32, String> {
    if let Some(id) = r.config.node_id {
        return Ok(id);
    }
    let iface = r.config.interface.as_deref().unwrap_or_default();
    sys::node_id_from_mac(iface).ok_or_else(|| {
        format!(
            "{}: no `node_id` set and none can be derived from the MAC address of interface \
             {iface:?}; set `node_id`",
            file.display()
        )
    })
}

/// The interface the transport needs, if the kernel does not know it (now).
pub fn missing_interface(cfg: &Config) -> Option<&str> {
    let name = cfg.interface.as_deref()?;
    (cfg.transport != TransportKind::Air && !sys::interface_exists(name)).then_some(name)
}

/// The one-line error for a missing interface.
pub fn missing_interface_error(name: &str, file: &Path, waited_s: u64) -> String {
    let waited = if waited_s == 0 {
        "; if it appears later at boot, set `wait_for_interface`".to_owned()
    } else {
        format!(" after waiting {waited_s} s (wait_for_interface)")
    };
    format!(
        "{}: interface {name:?} does not exist{waited} (`ip link` lists the interfaces)",
        file.display()
    )
}

/// Waits up to `wait_for_interface` seconds for a missing interface (telling systemd, so that
/// its start timeout is extended); an error if it is still missing then.
fn await_interface(cfg: &Config, file: &Path, notifier: &Notifier) -> Result<(), String> {
    let Some(name) = missing_interface(cfg) else {
        return Ok(());
    };
    let limit = Duration::from_secs(cfg.wait_for_interface);
    if limit.is_zero() {
        return Err(missing_interface_error(name, file, 0));
    }
    info!("waiting up to {} s for interface {name}", limit.as_secs());
    let _ = notifier.notify(&format!(
        "STATUS=waiting for interface {name}\nEXTEND_TIMEOUT_USEC={}",
        (limit + Duration::from_secs(5)).as_micros()
    ));
    let start = Instant::now();
    while start.elapsed() < limit {
        std::thread::sleep(INTERFACE_POLL);
        if missing_interface(cfg).is_none() {
            info!(
                "interface {name} appeared after {:.1} s",
                start.elapsed().as_secs_f64()
            );
            return Ok(());
        }
    }
    Err(missing_interface_error(name, file, limit.as_secs()))
}

/// How often a missing interface is looked for.
const INTERFACE_POLL: Duration = Duration::from_millis(100);

/// How long the exit waits for the inference worker to end a model run in progress: the
/// rest of the second that systemd and docs/deployment.md allow for stopping is then left.
const INFERENCE_STOP_WAIT: Duration = Duration::from_millis(200);

/// Runs the daemon until SIGTERM or SIGINT. Errors are one line for the caller to print.
pub fn run(config_path: &Path) -> Result<(), String> {
    let resolved = load(config_path)?;
    let target = logging::init();
    let cfg = &resolved.config;
    let notifier = Notifier::from_env().map_err(|e| format!("NOTIFY_SOCKET: {e}"))?;
    await_interface(cfg, config_path, &notifier)?;
    let node = node_id(&resolved, config_path)?;
    let mut warnings = Vec::new();
    if matches!(resolved.auth, covis_protocol::Auth::Insecure) {
        warn!("{INSECURE_WARNING}");
        warnings.push(INSECURE_WARNING.to_owned());
    }
    for w in &resolved.warnings {
        warn!("{w}");
        warnings.push(w.clone());
    }
    let (events, _) = broadcast::channel(cfg.api.client_queue);
    let inference = start_inference(cfg, &events, config_path, &mut warnings)?;
    let transport = open_transport(cfg, node)?;
    if let Some(w) = &transport.bind_warning {
        warn!("{w}");
        warnings.push(w.clone());
    }
    let endpoint = make_endpoint(&resolved, node, config_path)?;
    let facts = Facts {
        transport: transport_name(cfg.transport).into(),
        interface: cfg.interface.clone(),
        spin_us: cfg.timing.spin_us,
        receive_coalesce_us: cfg.timing.receive_coalesce_us,
        warnings,
        wire_dtype: cfg.protocol.wire_dtype,
    };
    log_start(node, &facts, &transport, &resolved, &endpoint);
    let health = Arc::new(Health::default());
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| format!("tokio: {e}"))?;
    let socket_path = cfg.api.socket.clone();
    let listener = runtime
        .block_on(async { api::bind(&socket_path, resolved.socket_mode, resolved.socket_group) })
        .map_err(|e| format!("local API socket {}: {e}", socket_path.display()))?;
    let _socket_file = SocketFile(socket_path.clone());
    let (net, join) = net::spawn(
        endpoint,
        transport,
        facts,
        events.clone(),
        inference.clone(),
        Arc::clone(&health),
        cfg.timing.realtime_priority,
    )
    .map_err(|e| format!("network thread: {e}"))?;
    info!(
        "local API on {} (logging to {target:?})",
        socket_path.display()
    );
    let ctx = Arc::new(ApiContext::new(net.clone(), events, cfg.api.max_clients));
    let reload = (Reloader::new(config_path)?, net.clone());
    let result = runtime.block_on(async {
        tokio::spawn(api::serve(listener, Arc::clone(&ctx)));
        supervise(&notifier, &health, inference.as_deref(), &reload).await
    });
    let _ = notifier.notify("STOPPING=1");
    net.send(Command::Stop);
    if join.join().is_err() {
        error!("the network thread panicked");
    }
    if let Some(i) = inference {
        stop_inference(i);
    }
    result
}

/// Ends the inference worker, but waits no longer than [`INFERENCE_STOP_WAIT`] for a model
/// run in progress (a slow model takes seconds): the process then exits without it, which
/// is safe because the worker holds nothing that needs writing out.
fn stop_inference(inference: Arc<Inference>) {
    let (done, finished) = std::sync::mpsc::channel();
    let spawned = std::thread::Builder::new()
        .name("covisd-stop".into())
        .spawn(move || {
            drop(inference);
            let _ = done.send(());
        });
    if spawned.is_ok() && finished.recv_timeout(INFERENCE_STOP_WAIT).is_err() {
        warn!("the inference worker is still in a model run: exiting without waiting for it");
    }
}

/// Loads the models, if any are configured, and starts the worker; a fallback to the CPU is
/// a warning (log and status).
fn start_inference(
    cfg: &Config,
    events: &broadcast::Sender<Arc<ApiEvent>>,
    config_path: &Path,
    warnings: &mut Vec<String>,
) -> Result<Option<Arc<Inference>>, String> {
    let Some(options) = &cfg.inference else {
        info!("no models configured: relaying embeddings only");
        return Ok(None);
    };
    let i = Inference::start(options, events.clone())
        .map_err(|e| format!("{}: inference: {e}", config_path.display()))?;
    let placement = i.placement();
    info!(
        "pose model {} loaded, runs on {placement}",
        options.pose_model.display()
    );
    if let Some(why) = &placement.fallback {
        let w = format!("inference runs on the CPU: {why}");
        warn!("{w}");
        warnings.push(w);
    }
    Ok(Some(i))
}

/// Opens the configured transport; the error names it and its interface.
fn open_transport(cfg: &Config, node: u32) -> Result<Transport, String> {
    Transport::open(cfg, node).map_err(|e| {
        format!(
            "{} transport{}: {e}",
            transport_name(cfg.transport),
            cfg.interface
                .as_deref()
                .map(|i| format!(" on {i}"))
                .unwrap_or_default()
        )
    })
}

/// The endpoint, with a fresh boot epoch and seed.
fn make_endpoint(resolved: &Resolved, node: u32, config_path: &Path) -> Result<Endpoint, String> {
    let random = || sys::random_u64().map_err(|e| format!("getrandom: {e}"));
    let identity = Identity {
        node_id: NodeId(node),
        boot_epoch: random()?,
        auth: resolved.auth.clone(),
    };
    let mut endpoint = Endpoint::new(
        resolved.endpoint.clone(),
        identity,
        random()?,
        covis_protocol::Instant::from_micros(sys::monotonic_us()),
    )
    .map_err(|e| format!("{}: {e}", config_path.display()))?;
    if let Some(next) = &resolved.next_key {
        endpoint
            .set_next_key(Some(next))
            .map_err(|e| format!("{}: next_key_file: {e}", config_path.display()))?;
    }
    Ok(endpoint)
}

fn log_start(
    node: u32,
    facts: &Facts,
    transport: &Transport,
    resolved: &Resolved,
    endpoint: &Endpoint,
) {
    info!(
        "node {node}: {} to {} from {}, scheduler {}, {}",
        facts.transport,
        transport.destination(),
        transport
            .local_addr()
            .map(|a| a.to_string())
            .unwrap_or_default(),
        resolved.endpoint.scheduler,
        match endpoint.keys() {
            None => "INSECURE".to_owned(),
            Some(k) => format!(
                "sealed with the swarm key {}{}",
                k.current,
                k.next
                    .map(|n| format!(", next key {n} accepted"))
                    .unwrap_or_default()
            ),
        }
    );
}

/// Tells systemd READY=1, then its status once a second (and pings its watchdog while
/// healthy) until SIGTERM or SIGINT, reloading the keys on SIGHUP; an error if the network
/// thread stops first.
async fn supervise(
    notifier: &Notifier,
    health: &Health,
    inference: Option<&Inference>,
    reload: &(Reloader, NetHandle),
) -> Result<(), String> {
    let mut term = signal(SignalKind::terminate()).map_err(|e| e.to_string())?;
    let mut int = signal(SignalKind::interrupt()).map_err(|e| e.to_string())?;
    let mut hup = signal(SignalKind::hangup()).map_err(|e| e.to_string())?;
    let _ = notifier.notify("READY=1\nSTATUS=started");
    let watchdog = notify::watchdog_interval();
    let tick = watchdog.map_or(Duration::from_secs(1), |w| {
        (w / 2).min(Duration::from_secs(1))
    });
    let mut ticker = tokio::time::interval(tick);
    loop {
        tokio::select! {
            _ = term.recv() => { info!("SIGTERM: stopping"); return Ok(()); }
            _ = int.recv() => { info!("SIGINT: stopping"); return Ok(()); }
            _ = hup.recv() => reload_keys(notifier, reload).await,
            _ = ticker.tick() => {
                if health.stopped.load(Ordering::SeqCst) {
                    return Err("the network thread stopped".to_owned());
                }
                let _ = notifier.notify(&systemd_status(health, inference, watchdog.is_some()));
            }
        }
    }
}

/// SIGHUP: re-reads the configuration's key files and hands them to the network thread
/// (`RELOADING=1` to systemd meanwhile); a refusal is one log line, and nothing changes.
async fn reload_keys(notifier: &Notifier, (reloader, net): &(Reloader, NetHandle)) {
    info!("SIGHUP: reloading the key files");
    let _ = notifier.notify(&format!(
        "RELOADING=1\nMONOTONIC_USEC={}",
        sys::monotonic_us()
    ));
    let result = match reloader.read() {
        Ok(op) => {
            let (tx, rx) = tokio::sync::oneshot::channel();
            net.send(Command::Keys(op, tx));
            rx.await
                .unwrap_or_else(|_| Err("the network thread has stopped".into()))
        }
        Err(e) => Err(e),
    };
    if let Err(e) = result {
        warn!("reload refused, running on unchanged: {e}");
    }
    let _ = notifier.notify("READY=1");
}

/// The periodic message to systemd: the summary, and WATCHDOG=1 when the network loop ran
/// within [`HEARTBEAT_LIMIT`], transmissions have not stalled and the worker (if any) lives.
fn systemd_status(health: &Health, inference: Option<&Inference>, watchdog: bool) -> String {
    let beat = health.heartbeat_us.load(Ordering::Relaxed);
    let fresh = sys::monotonic_us().saturating_sub(beat) < HEARTBEAT_LIMIT.as_micros() as u64;
    let worker_ok = inference.is_none_or(Inference::healthy);
    let sending = !health.transmit_stalled.load(Ordering::SeqCst);
    let summary = health.summary.lock().map(|s| s.clone()).unwrap_or_default();
    let mut msg = format!("STATUS={summary}");
    if fresh && worker_ok && sending && watchdog {
        msg.push_str("\nWATCHDOG=1");
    }
    msg
}

/// The configuration name of a transport.
pub fn transport_name(t: TransportKind) -> &'static str {
    match t {
        TransportKind::Broadcast => "broadcast",
        TransportKind::Multicast => "multicast",
        TransportKind::Air => "air",
    }
}
