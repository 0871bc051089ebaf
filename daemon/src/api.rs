//! The local API server on a Unix socket (`docs/local-api.md`).
//!
//! Each client gets a reader task (frames in) and a writer task (replies and events out).
//! Events reach a subscriber through a bounded broadcast queue: a client that reads too
//! slowly loses its oldest events, is told how many (`lagged`), and they are counted in
//! `status` (`api.events_lost`); a client whose socket accepts nothing for
//! [`WRITE_TIMEOUT`] is disconnected. Neither ever blocks the network thread.
//!
//! # Memory and connection bounds (each counted in `status` `api`)
//! - A client's frames are read one at a time, at most one more waiting for its reply: at
//!   most two frames (each at most [`frame::MAX_HEADER`] + [`frame::MAX_PAYLOAD`] bytes)
//!   per client, and all clients together hold at most [`REQUEST_BUDGET`] bytes of request
//!   frames (a frame waits for room; `request_budget_waits`).
//! - Outgoing, a client has one frame in flight: its reply, or an event shared with every
//!   other subscriber (events are framed once; the broadcast queue holds `client_queue`).
//! - A connection that completes no request within [`IDLE_TIMEOUT`] is closed
//!   (`idle_timeouts`); a frame must be complete [`REQUEST_DEADLINE`] after its first byte
//!   (`request_timeouts`); a frame over the limits closes the connection (`bad_frames`).
//! - At `max_clients`, a new connection closes the connection that has been idle longest
//!   among those not subscribed (`evicted`); only when every one is subscribed is the new
//!   one refused (`refused`). A subscriber that reads its events is never closed.

use std::collections::HashMap;
use std::io;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use covis_contract::api::{
    ApiStatus, ErrorReply, Event, EventKind, PeerList, Published, Reply, Request, Status,
    Subscribed,
};
use covis_contract::frame::{self, Frame, FrameError, PREFIX_LEN};
use serde::Serialize;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::unix::{OwnedReadHalf, OwnedWriteHalf};
use tokio::net::{UnixListener, UnixStream};
use tokio::sync::{broadcast, mpsc, oneshot, Notify, OwnedSemaphorePermit, Semaphore};
use tokio::time::Instant;
use tracing::{debug, info, warn};

use crate::events::ApiEvent;
use crate::keys::KeyOp;
use crate::net::{Command, NetHandle};

/// A client whose socket takes nothing for this long is disconnected.
pub const WRITE_TIMEOUT: Duration = Duration::from_secs(5);
/// A connection that completes no request for this long after connecting is closed.
pub const IDLE_TIMEOUT: Duration = Duration::from_secs(10);
/// A request frame must be complete this long after its first byte arrived (slowloris).
pub const REQUEST_DEADLINE: Duration = Duration::from_secs(5);
/// Bytes of request frames all clients together may hold (being read or awaiting a reply).
pub const REQUEST_BUDGET: usize = 8 << 20;
/// When the last client leaves after request frames held more than this at once, the
/// freed heap is handed back to the system (`malloc_trim`): the allocator keeps freed
/// memory otherwise, and resident memory would stay at the burst's level.
const TRIM_AFTER: u64 = 1 << 20;

/// What every client task shares.
pub struct ApiContext {
    /// The network thread.
    pub net: NetHandle,
    /// Where events are published.
    pub events: broadcast::Sender<Arc<ApiEvent>>,
    /// Most clients at once.
    pub max_clients: usize,
    connections: Mutex<Connections>,
    budget: Arc<Semaphore>,
    /// Most request bytes held at once since the heap was last trimmed.
    request_bytes_peak: AtomicU64,
    counters: Counters,
}

/// The API's monotonic counters.
#[derive(Default)]
struct Counters {
    events_lost: AtomicU64,
    slow_disconnected: AtomicU64,
    refused: AtomicU64,
    evicted: AtomicU64,
    idle_timeouts: AtomicU64,
    request_timeouts: AtomicU64,
    bad_frames: AtomicU64,
    request_budget_waits: AtomicU64,
}

fn count(c: &AtomicU64) {
    c.fetch_add(1, Ordering::Relaxed);
}

/// The admitted connections, by id.
#[derive(Default)]
struct Connections {
    next_id: u64,
    live: HashMap<u64, Connection>,
}

struct Connection {
    subscribed: bool,
    /// Connected, or a request frame started or was answered.
    last_active: Instant,
    /// Notified to close this connection (evicted).
    close: Arc<Notify>,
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
            connections: Mutex::default(),
            budget: Arc::new(Semaphore::new(REQUEST_BUDGET)),
            request_bytes_peak: AtomicU64::new(0),
            counters: Counters::default(),
        }
    }

    fn connections(&self) -> MutexGuard<'_, Connections> {
        self.connections.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The API's own counters.
    pub fn status(&self) -> ApiStatus {
        let c = &self.counters;
        let load = |a: &AtomicU64| a.load(Ordering::Relaxed);
        ApiStatus {
            clients: self.connections().live.len() as u64,
            events_lost: load(&c.events_lost),
            slow_disconnected: load(&c.slow_disconnected),
            refused: load(&c.refused),
            evicted: load(&c.evicted),
            idle_timeouts: load(&c.idle_timeouts),
            request_timeouts: load(&c.request_timeouts),
            bad_frames: load(&c.bad_frames),
            request_bytes: self.request_bytes(),
            request_budget_waits: load(&c.request_budget_waits),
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

    /// Admits a new connection: its id and close signal, or `None` (counted) when
    /// `max_clients` are connected and all are subscribed. Otherwise at the limit the
    /// unsubscribed connection idle longest is told to close (counted) to make room.
    fn admit(&self) -> Option<(u64, Arc<Notify>)> {
        let mut c = self.connections();
        if c.live.len() >= self.max_clients {
            let victim = c
                .live
                .iter()
                .filter(|(_, conn)| !conn.subscribed)
                .min_by_key(|(id, conn)| (conn.last_active, **id))
                .map(|(id, _)| *id);
            let Some(conn) = victim.and_then(|id| c.live.remove(&id)) else {
                count(&self.counters.refused);
                return None;
            };
            conn.close.notify_one();
            count(&self.counters.evicted);
        }
        let id = c.next_id;
        c.next_id += 1;
        let close = Arc::new(Notify::new());
        c.live.insert(
            id,
            Connection {
                subscribed: false,
                last_active: Instant::now(),
                close: Arc::clone(&close),
            },
        );
        Some((id, close))
    }

    /// Updates connection `id`'s activity (and subscription, if given).
    fn touch(&self, id: u64, subscribed: Option<bool>) {
        if let Some(conn) = self.connections().live.get_mut(&id) {
            conn.last_active = Instant::now();
            if let Some(s) = subscribed {
                conn.subscribed = s;
            }
        }
    }

    fn request_bytes(&self) -> u64 {
        (REQUEST_BUDGET - self.budget.available_permits()) as u64
    }

    fn leave(&self, id: u64) {
        let mut c = self.connections();
        c.live.remove(&id);
        if c.live.is_empty() && self.request_bytes_peak.swap(0, Ordering::Relaxed) > TRIM_AFTER {
            trim_heap();
        }
    }
}

/// Returns the allocator's free memory to the system (glibc; elsewhere nothing).
fn trim_heap() {
    #[cfg(target_env = "gnu")]
    // SAFETY: malloc_trim only releases free memory; it has no preconditions.
    unsafe {
        libc::malloc_trim(0);
    }
}

/// Binds the socket at `path` with `mode` and, if given, group `gid`, replacing a stale
/// socket file (one nobody listens on) but never a live one or anything else.
pub fn bind(path: &Path, mode: u32, gid: Option<u32>) -> io::Result<UnixListener> {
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
    if let Some(gid) = gid {
        std::os::unix::fs::chown(path, None, Some(gid)).map_err(|e| {
            io::Error::new(
                e.kind(),
                format!("cannot give the socket group {gid} (api.group): {e}"),
            )
        })?;
    }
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
                match ctx.admit() {
                    Some((id, close)) => {
                        tokio::spawn(async move { client(stream, id, close, ctx).await });
                    }
                    None => {
                        tokio::spawn(async move { refuse(stream).await });
                    }
                }
            }
            Err(e) => {
                warn!("local API accept: {e}");
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        }
    }
}

async fn refuse(stream: UnixStream) {
    let (_, mut writer) = stream.into_split();
    let _ = write(&mut writer, &error_frame("hello", "too many clients")).await;
}

async fn write(stream: &mut OwnedWriteHalf, bytes: &[u8]) -> io::Result<()> {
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

/// Why a client's reader stopped.
#[derive(Debug)]
enum ReadFailure {
    /// The stream failed, or a frame broke the limits or is not a JSON object.
    Frame(FrameError),
    /// No request completed within [`IDLE_TIMEOUT`] of connecting.
    Idle,
    /// A frame was not complete [`REQUEST_DEADLINE`] after its first byte.
    Deadline,
}

/// A request frame and its share of [`REQUEST_BUDGET`], returned when it is dropped.
struct RequestFrame {
    frame: Frame,
    _budget: OwnedSemaphorePermit,
}

/// Reads one request frame: `Ok(None)` at a clean end of stream. Waits for its first byte
/// until `idle_deadline` (if any), then for the rest (and its budget) [`REQUEST_DEADLINE`].
async fn read_request(
    reader: &mut OwnedReadHalf,
    ctx: &ApiContext,
    id: u64,
    idle_deadline: Option<Instant>,
) -> Result<Option<RequestFrame>, ReadFailure> {
    let mut prefix = [0u8; PREFIX_LEN];
    let first = reader.read(&mut prefix);
    let n = match idle_deadline {
        Some(at) => tokio::time::timeout_at(at, first)
            .await
            .map_err(|_| ReadFailure::Idle)?,
        None => first.await,
    }
    .map_err(|e| ReadFailure::Frame(e.into()))?;
    if n == 0 {
        return Ok(None);
    }
    ctx.touch(id, None);
    let rest = async {
        reader.read_exact(&mut prefix[n..]).await?;
        let (h, p) = frame::lengths(prefix)?;
        let want = u32::try_from(h + p).expect("frame limits fit u32");
        let budget = match Arc::clone(&ctx.budget).try_acquire_many_owned(want) {
            Ok(permit) => permit,
            Err(_) => {
                count(&ctx.counters.request_budget_waits);
                Arc::clone(&ctx.budget)
                    .acquire_many_owned(want)
                    .await
                    .expect("the budget is never closed")
            }
        };
        ctx.request_bytes_peak
            .fetch_max(ctx.request_bytes(), Ordering::Relaxed);
        let mut bytes = vec![0u8; h + p];
        reader.read_exact(&mut bytes).await?;
        let payload = bytes.split_off(h);
        Ok(RequestFrame {
            frame: frame::parse(&bytes, payload)?,
            _budget: budget,
        })
    };
    match tokio::time::timeout(REQUEST_DEADLINE, rest).await {
        Ok(r) => r.map(Some).map_err(ReadFailure::Frame),
        Err(_) => Err(ReadFailure::Deadline),
    }
}

/// Reads requests into `requests` until the stream ends or fails; at most one waits there.
async fn read_requests(
    mut reader: OwnedReadHalf,
    ctx: Arc<ApiContext>,
    id: u64,
    requests: mpsc::Sender<Result<RequestFrame, ReadFailure>>,
) {
    let mut idle_deadline = Some(Instant::now() + IDLE_TIMEOUT);
    loop {
        let Ok(slot) = requests.reserve().await else {
            return;
        };
        match read_request(&mut reader, &ctx, id, idle_deadline).await {
            Ok(None) => return,
            Ok(Some(r)) => {
                idle_deadline = None;
                slot.send(Ok(r));
            }
            Err(e) => {
                slot.send(Err(e));
                return;
            }
        }
    }
}

/// What the writer sends next: a reply of this client's, or an event shared by all.
enum Outgoing {
    Reply(Vec<u8>),
    Event(Arc<ApiEvent>),
}

impl Outgoing {
    fn bytes(&self) -> &[u8] {
        match self {
            Outgoing::Reply(b) => b,
            Outgoing::Event(e) => &e.frame,
        }
    }
}

/// The reply that ends a connection whose reader failed, after counting why.
fn failure_frame(ctx: &ApiContext, failure: ReadFailure) -> Vec<u8> {
    let c = &ctx.counters;
    match failure {
        ReadFailure::Frame(FrameError::Io(e)) => error_frame("error", e),
        ReadFailure::Frame(e) => {
            count(&c.bad_frames);
            error_frame("error", e)
        }
        ReadFailure::Idle => {
            count(&c.idle_timeouts);
            error_frame("error", format!("no request within {IDLE_TIMEOUT:?}"))
        }
        ReadFailure::Deadline => {
            count(&c.request_timeouts);
            error_frame(
                "error",
                format!("request frame not complete within {REQUEST_DEADLINE:?}"),
            )
        }
    }
}

async fn client(stream: UnixStream, id: u64, close: Arc<Notify>, ctx: Arc<ApiContext>) {
    let (reader, mut writer) = stream.into_split();
    debug!("local API client connected");
    let (requests_tx, mut requests) = mpsc::channel(1);
    let read_task = tokio::spawn(read_requests(reader, Arc::clone(&ctx), id, requests_tx));
    let mut subscription: Option<Subscription> = None;
    loop {
        let out = tokio::select! {
            () = close.notified() => {
                let _ = write(&mut writer, &error_frame("error", "closed to admit a new client: \
                    this connection was the one idle longest")).await;
                break;
            }
            req = requests.recv() => match req {
                None => break,
                Some(Err(failure)) => {
                    let _ = write(&mut writer, &failure_frame(&ctx, failure)).await;
                    break;
                }
                Some(Ok(r)) => {
                    let (reply, sub) = request(&ctx, r.frame).await;
                    if let Some(sub) = sub {
                        subscription = Some(sub);
                    }
                    ctx.touch(id, Some(subscription.is_some()));
                    Outgoing::Reply(reply)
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
                    Outgoing::Event(ev)
                }
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    ctx.counters.events_lost.fetch_add(n, Ordering::Relaxed);
                    Outgoing::Reply(frame::encode(&Event::Lagged { lost: n }, &[]))
                }
                Err(broadcast::error::RecvError::Closed) => break,
            },
        };
        if let Err(e) = write(&mut writer, out.bytes()).await {
            if e.kind() == io::ErrorKind::TimedOut {
                count(&ctx.counters.slow_disconnected);
                info!("local API client disconnected: it read nothing for {WRITE_TIMEOUT:?}");
            }
            break;
        }
    }
    read_task.abort();
    ctx.leave(id);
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
        Request::Keys => key_request(ctx, &op, KeyOp::Show).await,
        Request::KeyPromote => key_request(ctx, &op, KeyOp::Promote).await,
        Request::KeyRetire(r) => key_request(ctx, &op, KeyOp::Retire { force: r.force }).await,
        Request::Subscribe(s) => (
            ok_frame(&op, Subscribed { events: s.names() }),
            Some((ctx.events.subscribe(), s.kinds())),
        ),
    }
}

/// Shows or changes the keys through the network thread.
async fn key_request(ctx: &ApiContext, op: &str, key_op: KeyOp) -> (Vec<u8>, Option<Subscription>) {
    let frame = match ctx.ask(|tx| Command::Keys(key_op, tx)).await {
        Some(Ok(keys)) => ok_frame(op, keys),
        Some(Err(e)) => error_frame(op, e),
        None => error_frame(op, "the network thread has stopped"),
    };
    (frame, None)
}
