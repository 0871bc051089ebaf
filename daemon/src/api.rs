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

use covis_contract::api::{
    ApiStatus, ErrorReply, Event, EventKind, PeerList, Published, Reply, Request, Status,
    Subscribed,
};
use covis_contract::frame::{self, Frame, FrameError};
use serde::Serialize;
use tokio::io::AsyncWriteExt;
use tokio::net::{UnixListener, UnixStream};
use tokio::sync::{broadcast, mpsc, oneshot};
use tracing::{debug, info, warn};

use crate::events::ApiEvent;
use crate::net::{Command, NetHandle};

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
    pub fn status(&self) -> ApiStatus {
        ApiStatus {
            clients: self.clients.load(Ordering::Relaxed) as u64,
            events_lost: self.events_lost.load(Ordering::Relaxed),
            slow_disconnected: self.slow_disconnected.load(Ordering::Relaxed),
            refused: self.refused.load(Ordering::Relaxed),
        }
    }

    /// Asks the network thread; `None` if it has stopped.
    pub async fn ask<T>(&self, make: impl FnOnce(oneshot::Sender<T>) -> Command) -> Option<T> {
        let (tx, rx) = oneshot::channel();
        if !self.net.send(make(tx)) {
            return None;
        }
        rx.await.ok()
    }

    /// The full status: the network thread's plus the API's.
    pub async fn full_status(&self) -> Option<Status> {
        let mut s = self.ask(Command::Status).await?;
        s.api = Some(self.status());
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

fn error_frame(reply: &str, message: impl std::fmt::Display) -> Vec<u8> {
    frame::encode(&ErrorReply::new(reply, message), &[])
}

fn ok_frame<T: Serialize>(op: &str, body: T) -> Vec<u8> {
    frame::encode(&Reply::new(op, body), &[])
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
    let (requests_tx, mut requests) = mpsc::channel::<Result<Frame, FrameError>>(16);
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
                    let _ = write(&mut writer, &error_frame("error", e)).await;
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
                    frame::encode(&Event::Lagged { lost: n }, &[])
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

async fn request(ctx: &ApiContext, f: Frame) -> (Vec<u8>, Option<Subscription>) {
    let op = Request::op_name(&f.header).to_owned();
    let gone = || error_frame(&op, "the network thread has stopped");
    let request = match Request::decode(&f.header) {
        Ok(r) => r,
        Err(e) => return (error_frame(&op, e), None),
    };
    match request {
        Request::Status => match ctx.full_status().await {
            Some(s) => (ok_frame(&op, s), None),
            None => (gone(), None),
        },
        Request::Peers => match ctx.ask(Command::Peers).await {
            Some(peers) => (ok_frame(&op, PeerList { peers }), None),
            None => (gone(), None),
        },
        Request::Publish(p) => {
            let (tx, rx) = oneshot::channel();
            if !ctx.net.send(Command::Publish(p, f.payload, tx)) {
                return (gone(), None);
            }
            match rx.await {
                Ok(Ok(capture_time_us)) => (ok_frame(&op, Published { capture_time_us }), None),
                Ok(Err(e)) => (error_frame(&op, e), None),
                Err(_) => (gone(), None),
            }
        }
        Request::Subscribe(s) => (
            ok_frame(&op, Subscribed { events: s.names() }),
            Some((ctx.events.subscribe(), s.kinds())),
        ),
    }
}
