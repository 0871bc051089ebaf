//! The local API server on a Unix socket (`docs/local-api.md`).
//!
//! Each client gets a reader task (frames in) and a writer task (replies and events out).
//! Events reach a subscriber through a bounded broadcast queue: a client that reads too
//! slowly loses its oldest events, is told how many (`lagged`), and they are counted in
//! `status` (`api.events_lost`); a client whose socket accepts nothing for
//! [`WRITE_TIMEOUT`] is disconnected. Neither ever blocks the network thread.

use std::io;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Duration;

use serde_json::{json, Map, Value};
use tokio::io::AsyncWriteExt;
use tokio::net::{UnixListener, UnixStream};
use tokio::sync::{broadcast, mpsc, oneshot};
use tracing::{debug, info, warn};

use crate::frame::{self, Frame};
use crate::net::{parse_dtype, ApiEvent, Command, EventKind, NetHandle, Publish};

/// A client whose socket takes nothing for this long is disconnected.
pub const WRITE_TIMEOUT: Duration = Duration::from_secs(5);

/// What every client task shares.
pub struct ApiContext {
    /// The network thread.
    pub net: NetHandle,
    /// Where events are published.
    pub events: broadcast::Sender<Arc<ApiEvent>>,
    /// Most clients at once.
    pub max_clients: usize,
    clients: AtomicUsize,
    events_lost: AtomicU64,
    slow_disconnected: AtomicU64,
    refused: AtomicU64,
}

impl ApiContext {
    /// A context around the network thread and the event queue.
    pub fn new(
        net: NetHandle,
        events: broadcast::Sender<Arc<ApiEvent>>,
        max_clients: usize,
    ) -> ApiContext {
        ApiContext {
            net,
            events,
            max_clients,
            clients: AtomicUsize::new(0),
            events_lost: AtomicU64::new(0),
            slow_disconnected: AtomicU64::new(0),
            refused: AtomicU64::new(0),
        }
    }

    /// The API's own counters.
    pub fn status(&self) -> Value {
        json!({
            "clients": self.clients.load(Ordering::Relaxed),
            "events_lost": self.events_lost.load(Ordering::Relaxed),
            "slow_disconnected": self.slow_disconnected.load(Ordering::Relaxed),
            "refused": self.refused.load(Ordering::Relaxed),
        })
    }

    /// Asks the network thread; `None` if it has stopped.
    pub async fn ask(&self, make: impl FnOnce(oneshot::Sender<Value>) -> Command) -> Option<Value> {
        let (tx, rx) = oneshot::channel();
        if !self.net.send(make(tx)) {
            return None;
        }
        rx.await.ok()
    }

    /// The full status: the network thread's plus the API's.
    pub async fn full_status(&self) -> Option<Value> {
        let mut s = self.ask(Command::Status).await?;
        if let Value::Object(m) = &mut s {
            m.insert("api".into(), self.status());
        }
        Some(s)
    }
}

/// Binds the socket at `path` with `mode`, replacing a stale socket file (one nobody
/// listens on) but never a live one or anything else.
pub fn bind(path: &Path, mode: u32) -> io::Result<UnixListener> {
    if let Some(dir) = path.parent() {
        if !dir.as_os_str().is_empty() {
            std::fs::create_dir_all(dir)?;
        }
    }
    if let Ok(meta) = std::fs::symlink_metadata(path) {
        use std::os::unix::fs::FileTypeExt;
        if !meta.file_type().is_socket() {
            return Err(io::Error::new(
                io::ErrorKind::AlreadyExists,
                format!("{} exists and is not a socket", path.display()),
            ));
        }
        if std::os::unix::net::UnixStream::connect(path).is_ok() {
            return Err(io::Error::new(
                io::ErrorKind::AddrInUse,
                format!("{} is in use by a running daemon", path.display()),
            ));
        }
        std::fs::remove_file(path)?;
    }
    let listener = UnixListener::bind(path)?;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode))?;
    Ok(listener)
}

/// Removes the socket file on drop.
pub struct SocketFile(pub PathBuf);

impl Drop for SocketFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// Accepts clients forever.
pub async fn serve(listener: UnixListener, ctx: Arc<ApiContext>) {
    loop {
        match listener.accept().await {
            Ok((stream, _)) => {
                let ctx = Arc::clone(&ctx);
                tokio::spawn(async move { client(stream, ctx).await });
            }
            Err(e) => {
                warn!("local API accept: {e}");
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        }
    }
}

async fn write(stream: &mut tokio::net::unix::OwnedWriteHalf, bytes: &[u8]) -> io::Result<()> {
    match tokio::time::timeout(WRITE_TIMEOUT, stream.write_all(bytes)).await {
        Ok(r) => r,
        Err(_) => Err(io::Error::new(io::ErrorKind::TimedOut, "client too slow")),
    }
}

fn error_frame(reply: &str, message: &str) -> Vec<u8> {
    frame::encode(&json!({"reply": reply, "ok": false, "error": message}), &[])
}

async fn client(stream: UnixStream, ctx: Arc<ApiContext>) {
    let (mut reader, mut writer) = stream.into_split();
    if ctx.clients.fetch_add(1, Ordering::SeqCst) >= ctx.max_clients {
        ctx.clients.fetch_sub(1, Ordering::SeqCst);
        ctx.refused.fetch_add(1, Ordering::Relaxed);
        let _ = write(&mut writer, &error_frame("hello", "too many clients")).await;
        return;
    }
    debug!("local API client connected");
    let (requests_tx, mut requests) = mpsc::channel::<io::Result<Frame>>(16);
    let read_task = tokio::spawn(async move {
        loop {
            let r = frame::read_async(&mut reader).await;
            let end = !matches!(r, Ok(Some(_)));
            let item = match r {
                Ok(Some(f)) => Ok(f),
                Ok(None) => break,
                Err(e) => Err(e),
            };
            if requests_tx.send(item).await.is_err() || end {
                break;
            }
        }
    });
    let mut subscription: Option<(broadcast::Receiver<Arc<ApiEvent>>, Vec<EventKind>)> = None;
    loop {
        let out: Vec<u8> = tokio::select! {
            req = requests.recv() => match req {
                None => break,
                Some(Err(e)) => {
                    let _ = write(&mut writer, &error_frame("error", &e.to_string())).await;
                    break;
                }
                Some(Ok(f)) => {
                    let (reply, sub) = request(&ctx, f).await;
                    if let Some(sub) = sub {
                        subscription = Some(sub);
                    }
                    reply
                }
            },
            ev = async {
                match subscription.as_mut() {
                    Some((rx, _)) => rx.recv().await,
                    None => std::future::pending().await,
                }
            } => match ev {
                Ok(ev) => {
                    let wanted = subscription.as_ref().is_some_and(|(_, k)| k.contains(&ev.kind));
                    if !wanted {
                        continue;
                    }
                    ev.frame.clone()
                }
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    ctx.events_lost.fetch_add(n, Ordering::Relaxed);
                    frame::encode(&json!({"event": "lagged", "lost": n}), &[])
                }
                Err(broadcast::error::RecvError::Closed) => break,
            },
        };
        if let Err(e) = write(&mut writer, &out).await {
            if e.kind() == io::ErrorKind::TimedOut {
                ctx.slow_disconnected.fetch_add(1, Ordering::Relaxed);
                info!("local API client disconnected: it read nothing for {WRITE_TIMEOUT:?}");
            }
            break;
        }
    }
    read_task.abort();
    ctx.clients.fetch_sub(1, Ordering::SeqCst);
    debug!("local API client gone");
}

type Subscription = (broadcast::Receiver<Arc<ApiEvent>>, Vec<EventKind>);

fn field<'a>(h: &'a Map<String, Value>, name: &str) -> Option<&'a Value> {
    h.get(name).filter(|v| !v.is_null())
}

fn uint<T: TryFrom<u64>>(h: &Map<String, Value>, name: &str) -> Result<Option<T>, String> {
    match field(h, name) {
        None => Ok(None),
        Some(v) => v
            .as_u64()
            .and_then(|n| T::try_from(n).ok())
            .map(Some)
            .ok_or_else(|| format!("`{name}` must be an unsigned integer in range")),
    }
}

fn publish_fields(h: &Map<String, Value>, payload: Vec<u8>) -> Result<Publish, String> {
    let need = |name: &str| format!("publish needs `{name}`");
    let dtype_name = field(h, "dtype")
        .and_then(Value::as_str)
        .ok_or_else(|| need("dtype"))?;
    let quantization = match field(h, "quantization") {
        None => Vec::new(),
        Some(Value::Array(pairs)) => pairs
            .iter()
            .map(|p| match p.as_array().map(Vec::as_slice) {
                Some([s, o]) => Some((s.as_f64()? as f32, o.as_f64()? as f32)),
                _ => None,
            })
            .collect::<Option<Vec<_>>>()
            .ok_or("`quantization` must be a list of [scale, offset] pairs")?,
        Some(_) => return Err("`quantization` must be a list of [scale, offset] pairs".into()),
    };
    Ok(Publish {
        stream: uint(h, "stream")?.unwrap_or(0),
        capture_time_us: uint(h, "capture_time_us")?,
        model_id: field(h, "model_id")
            .and_then(Value::as_str)
            .ok_or_else(|| need("model_id"))?
            .to_owned(),
        dtype: parse_dtype(dtype_name)
            .ok_or_else(|| format!("unknown dtype {dtype_name:?}; expected f16, f32 or u8"))?,
        rows: uint(h, "rows")?.ok_or_else(|| need("rows"))?,
        features: uint(h, "features")?.ok_or_else(|| need("features"))?,
        quantization,
        tensor: payload,
    })
}

async fn request(ctx: &ApiContext, f: Frame) -> (Vec<u8>, Option<Subscription>) {
    let op = f
        .header
        .get("op")
        .and_then(Value::as_str)
        .unwrap_or_default()
        .to_owned();
    let gone = || error_frame(&op, "the network thread has stopped");
    let ok = |mut v: Value| {
        if let Value::Object(m) = &mut v {
            m.insert("reply".into(), op.clone().into());
            m.insert("ok".into(), true.into());
        }
        frame::encode(&v, &[])
    };
    match op.as_str() {
        "status" => match ctx.full_status().await {
            Some(s) => (ok(s), None),
            None => (gone(), None),
        },
        "peers" => match ctx.ask(Command::Peers).await {
            Some(p) => (ok(p), None),
            None => (gone(), None),
        },
        "publish" => {
            let p = match publish_fields(&f.header, f.payload) {
                Ok(p) => p,
                Err(e) => return (error_frame(&op, &e), None),
            };
            let (tx, rx) = oneshot::channel();
            if !ctx.net.send(Command::Publish(p, tx)) {
                return (gone(), None);
            }
            match rx.await {
                Ok(Ok(capture)) => (ok(json!({"capture_time_us": capture})), None),
                Ok(Err(e)) => (error_frame(&op, &e), None),
                Err(_) => (gone(), None),
            }
        }
        "subscribe" => {
            let names: Vec<String> = match f.header.get("events") {
                None | Some(Value::Null) => ["embedding", "peer", "pose", "stats"]
                    .map(String::from)
                    .to_vec(),
                Some(Value::Array(a)) => a
                    .iter()
                    .map(|v| v.as_str().unwrap_or("?").to_owned())
                    .collect(),
                Some(_) => return (error_frame(&op, "`events` must be a list"), None),
            };
            let mut kinds = Vec::new();
            for n in &names {
                match EventKind::parse(n) {
                    Some(k) => kinds.push(k),
                    None => {
                        return (
                            error_frame(
                                &op,
                                &format!(
                                "unknown event kind {n:?}; expected embedding, peer, pose, stats"
                            ),
                            ),
                            None,
                        )
                    }
                }
            }
            (
                ok(json!({"events": names})),
                Some((ctx.events.subscribe(), kinds)),
            )
        }
        "" => (error_frame("error", "request without `op`"), None),
        other => (
            error_frame(
                other,
                &format!("unknown op {other:?}; expected status, peers, publish, subscribe"),
            ),
            None,
        ),
    }
}
