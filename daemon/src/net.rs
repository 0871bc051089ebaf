//! The network thread: one [`Endpoint`], one transport socket, and the precise transmit
//! timing path.
//!
//! The thread owns the endpoint (no lock). It waits with `ppoll` on the socket and an
//! eventfd (commands from the local API), with a nanosecond timeout and a 1 ns timer slack,
//! until `spin_us` before the endpoint's next deadline, then spins to the deadline, runs
//! `handle_timeout` and sends what `poll_transmit` gives at once. The time from a deadline
//! to the moment the datagram it released is handed to `send` is the slot start error,
//! kept in a histogram (`status`: `slot_timing`), beside the duration of the send calls.
//!
//! Receiving: after reads that returned datagrams and emptied the socket it is left out of
//! the wait for `receive_coalesce_us`, so the datagrams that arrive meanwhile (on a radio
//! one every few hundred microseconds, each otherwise a wake-up of its own) are read
//! together by the next read (never while more is waiting than one pass reads). Every
//! iteration still reads the socket before it runs a deadline or sends, so the
//! schedule decides on everything that has arrived. Each datagram is handed to the
//! endpoint at the kernel's reception time (`SO_TIMESTAMPNS`), never earlier than a time
//! already handed to it (the endpoint's times never go back), so the wait moves no time
//! that time sync or link quality counts.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, Sender};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use covis_contract::api::{
    self, EmbeddingEvent, EndpointCounters, EventKind, KeyStatus, Peer, Publish, ReceivePath,
    SchedulerState, SlotTiming, Status, TransportErrors,
};
use covis_protocol::link;
use covis_protocol::wire::NO_SLOT;
use covis_protocol::{
    DropReason, Dtype, Embedding, Endpoint, Event, Instant, MicrosHistogram, ModelId, Quantization,
    ReceivedEmbedding,
};
use tokio::sync::{broadcast, oneshot};
use tracing::{info, warn};

use crate::events::ApiEvent;
use crate::infer::Inference;
use crate::keys::{self, KeyOp};
use crate::sys;
use crate::transport::{describe, Received, Transport};

/// A request to the network thread.
#[derive(Debug)]
pub enum Command {
    /// Publish an embedding (its fields and tensor); the reply is the capture time used, or
    /// why it was refused.
    Publish(Publish, Vec<u8>, oneshot::Sender<Result<u64, String>>),
    /// The status (without the local API's counters, which the API adds).
    Status(oneshot::Sender<Status>),
    /// The peer table.
    Peers(oneshot::Sender<Vec<Peer>>),
    /// Show or change the swarm keys; the reply is the keys afterwards, or why the change
    /// was refused.
    Keys(KeyOp, oneshot::Sender<Result<KeyStatus, String>>),
    /// Stop the thread.
    Stop,
}

/// State the network thread shares with the watchdog.
#[derive(Debug, Default)]
pub struct Health {
    /// Monotonic microseconds of the network loop's latest iteration.
    pub heartbeat_us: AtomicU64,
    /// A one-line summary for systemd's STATUS=.
    pub summary: Mutex<String>,
    /// Set when the thread has ended.
    pub stopped: AtomicBool,
    /// Set while an active TDMA schedule has sent nothing for a whole second and two of its
    /// cycles (every cycle carries a message or a beacon, so this is a stall, however long a
    /// legitimate cycle is): the watchdog is then not pinged.
    pub transmit_stalled: AtomicBool,
}

/// The sending side of the network thread.
#[derive(Clone)]
pub struct NetHandle {
    commands: Sender<Command>,
    waker: Arc<sys::EventFd>,
}

impl NetHandle {
    /// Sends a command and wakes the thread; false if the thread has ended.
    pub fn send(&self, command: Command) -> bool {
        let ok = self.commands.send(command).is_ok();
        self.waker.wake();
        ok
    }
}

/// Latency histograms keep 1 us bins up to 100 ms.
pub const HISTOGRAM_CEILING_US: usize = 100_000;

/// Fixed facts about this daemon for status.
#[derive(Clone, Debug)]
pub struct Facts {
    /// `broadcast`, `multicast` or `air`.
    pub transport: String,
    /// The interface, if any.
    pub interface: Option<String>,
    /// Spin margin of the transmit path.
    pub spin_us: u64,
    /// How long the socket is left unpolled after a read (`timing.receive_coalesce_us`).
    pub receive_coalesce_us: u64,
    /// Warnings to repeat in status (insecure mode, SO_BINDTODEVICE refused).
    pub warnings: Vec<String>,
    /// `[protocol] wire_dtype`: the element type embeddings are sent in (None: as published).
    pub wire_dtype: Option<Dtype>,
}

#[derive(Default)]
struct Counters {
    send_errors: u64,
    recv_errors: u64,
    bad_envelopes: u64,
    publish_refused: u64,
    /// The last send error, and the length of the datagram it failed on: only a datagram
    /// at least as long sent since clears it (a beacon slipping under a lowered MTU does not).
    last_send_error: Option<(String, usize)>,
}

/// Starts the network thread around `endpoint` on `transport`.
pub fn spawn(
    endpoint: Endpoint,
    transport: Transport,
    facts: Facts,
    events: broadcast::Sender<Arc<ApiEvent>>,
    inference: Option<Arc<Inference>>,
    health: Arc<Health>,
    realtime_priority: Option<u8>,
) -> std::io::Result<(NetHandle, std::thread::JoinHandle<()>)> {
    let waker = Arc::new(sys::EventFd::new()?);
    let (tx, rx) = std::sync::mpsc::channel();
    let handle = NetHandle {
        commands: tx,
        waker: Arc::clone(&waker),
    };
    let coalesce_us = facts.receive_coalesce_us;
    let mut net = Net {
        started_us: sys::monotonic_us(),
        ep: endpoint,
        transport,
        facts,
        events,
        inference,
        health,
        waker,
        commands: rx,
        slot_error: MicrosHistogram::new(HISTOGRAM_CEILING_US),
        send_time: MicrosHistogram::new(HISTOGRAM_CEILING_US),
        counters: Counters::default(),
        receive_path: ReceivePath {
            coalesce_us,
            ..ReceivePath::default()
        },
        handed: Instant::from_micros(0),
        quiet_until_ns: 0,
        interface_state: String::new(),
        rate: RateMeter::default(),
    };
    net.interface_state = describe(net.transport.interface_addr);
    let join = std::thread::Builder::new()
        .name("covisd-net".into())
        .spawn(move || {
            sys::set_precise_timer_slack();
            if let Some(p) = realtime_priority {
                match sys::set_realtime(p) {
                    Ok(()) => info!("network thread runs SCHED_FIFO {p}"),
                    Err(e) => warn!("cannot make the network thread SCHED_FIFO {p}: {e}"),
                }
            }
            net.run();
            net.health.stopped.store(true, Ordering::SeqCst);
        })?;
    Ok((handle, join))
}

#[derive(Default)]
struct RateMeter {
    last_sent: u64,
    last_received: u64,
    last_datagrams: u64,
    /// Monotonic microseconds when the datagram count was last seen to grow.
    last_datagram_at_us: u64,
    /// Whether the scheduler reported network time drifting at the last periodic check.
    drifting: bool,
    /// `bad_schedule` drops counted at the last periodic check.
    bad_schedule: u64,
    /// `receive_path.buffer_overflows` at the last periodic check.
    buffer_overflows: u64,
    send_hz: f64,
    receive_hz: f64,
}

struct Net {
    started_us: u64,
    ep: Endpoint,
    transport: Transport,
    facts: Facts,
    events: broadcast::Sender<Arc<ApiEvent>>,
    inference: Option<Arc<Inference>>,
    health: Arc<Health>,
    waker: Arc<sys::EventFd>,
    commands: Receiver<Command>,
    slot_error: MicrosHistogram,
    send_time: MicrosHistogram,
    counters: Counters,
    receive_path: ReceivePath,
    /// The latest time handed to the endpoint: datagrams are never handed an earlier one.
    handed: Instant,
    /// Monotonic ns until which the socket is left out of the wait.
    quiet_until_ns: u64,
    interface_state: String,
    rate: RateMeter,
}

fn now() -> Instant {
    Instant::from_micros(sys::monotonic_us())
}

/// Most `recvmmsg` batches read per loop iteration before timers get a look in
/// (64 datagrams).
const RECV_ROUNDS: usize = 4;
/// Before a deadline, a quiet socket is read at least this long before the spin starts:
/// handling what piled up (at most a pass, 64 datagrams, tens of microseconds each on a
/// slow core) then ends before the deadline.
const QUIET_READ_LEAD_NS: u64 = 500_000;
/// The loop wakes at least this often (heartbeat, periodic work).
const MAX_WAIT_NS: u64 = 100_000_000;

impl Net {
    /// The time now, for a call that changes the endpoint: recorded as handed to it.
    fn clock(&mut self) -> Instant {
        self.handed = now();
        self.handed
    }

    fn run(&mut self) {
        let max_payload = self.ep.config().max_datagram_payload;
        let mut batch = sys::RecvBatch::new(self.transport.read_capacity());
        let mut tbuf = vec![0u8; max_payload];
        let mut next_periodic = sys::monotonic_us() + 1_000_000;
        let spin_ns = self.facts.spin_us * 1000;
        let mut released_by: Option<u64> = None;
        loop {
            // The socket first: a command's time (a publish's) must not become the floor
            // of datagrams that arrived before it and waited in a quiet socket.
            self.receive(&mut batch);
            while let Ok(cmd) = self.commands.try_recv() {
                if !self.command(cmd) {
                    return;
                }
            }
            let t = self.clock();
            self.health
                .heartbeat_us
                .store(t.as_micros(), Ordering::Relaxed);
            if let Some(due) = self.ep.poll_timeout().filter(|&d| d <= t) {
                self.ep.handle_timeout(t);
                // A deadline met late (handling datagrams ran past it) still counts.
                released_by.get_or_insert(due.as_micros() * 1000);
            }
            if let Some(inf) = &self.inference {
                inf.set_network_time(self.ep.network_time(t), t.as_micros());
            }
            self.transmit(&mut tbuf, released_by.take());
            self.drain_events();
            // The periodic work does not need a fresher clock than this iteration's.
            let t_us = t.as_micros();
            if t_us >= next_periodic {
                next_periodic = t_us + 1_000_000;
                self.periodic();
            }
            // Wait for the socket (unless it is left quiet), a command, or the next deadline.
            let deadline = self.ep.poll_timeout().map(|d| d.as_micros());
            let wake_us = deadline.map_or(next_periodic, |d| d.min(next_periodic));
            let wake_ns = wake_us.saturating_mul(1000);
            if !self.wait(wake_ns, spin_ns) {
                continue;
            }
            if deadline == Some(wake_us) {
                sys::spin_until(wake_ns);
                released_by = Some(wake_ns);
            }
        }
    }

    /// Waits until `spin_ns` before `wake_ns` for the socket or a command. While the
    /// socket is left quiet it is not waited on, and the wait ends when the quiet does, or
    /// [`QUIET_READ_LEAD_NS`] (or a spin's length if longer) before the spin, for a read.
    /// True when the wait has reached `wake_ns` less `spin_ns` with the socket just read
    /// (the caller spins to a deadline); false when it ended otherwise: something to read,
    /// a command, the quiet over, or the spin reached while quiet (the caller reads first,
    /// so that what arrived meanwhile is not handled between the spin and the send).
    fn wait(&mut self, wake_ns: u64, spin_ns: u64) -> bool {
        let now_ns = sys::monotonic_ns();
        let quiet = now_ns < self.quiet_until_ns;
        let socket = if quiet { -1 } else { self.transport.raw_fd() };
        let spin_from = wake_ns.saturating_sub(spin_ns);
        // A quiet socket is read well before the spin too, so that handling what piled up
        // ends before the deadline rather than in its place.
        let read_by = spin_from.saturating_sub(spin_ns.max(QUIET_READ_LEAD_NS));
        let until = if !quiet {
            spin_from
        } else if now_ns < read_by {
            read_by.min(self.quiet_until_ns)
        } else {
            spin_from.min(self.quiet_until_ns)
        };
        if until <= now_ns {
            return true;
        }
        // poll ignores a negative fd: the quiet socket.
        let mask = sys::wait_readable(
            [socket, self.waker.raw()],
            (until - now_ns).min(MAX_WAIT_NS),
        );
        if mask & 2 != 0 {
            self.waker.drain();
        }
        mask == 0 && !quiet && sys::monotonic_ns() >= spin_from
    }

    /// Reads and handles what the socket has waiting, up to [`RECV_ROUNDS`] batches. Each
    /// datagram is handed over at its kernel reception time (the read time where there is
    /// none), but never before a time already handed to the endpoint; reads that returned
    /// datagrams and emptied the socket leave it quiet for `receive_coalesce_us` (a pass
    /// that found more waiting than it reads does not: the quiet must never be what
    /// overflows the socket's buffer).
    fn receive(&mut self, batch: &mut sys::RecvBatch) {
        let (mut read_any, mut emptied) = (false, false);
        for _ in 0..RECV_ROUNDS {
            let read = match self.transport.recv_batch(batch) {
                Ok(0) => {
                    emptied = true;
                    break;
                }
                Ok(read) => read,
                Err(_) => {
                    self.counters.recv_errors += 1;
                    break;
                }
            };
            read_any = true;
            self.receive_path.reads += 1;
            self.receive_path.datagrams += read as u64;
            for d in batch.datagrams() {
                let arrived_ns = d.arrived_ns.unwrap_or_else(|| {
                    self.receive_path.read_time_stamped += 1;
                    batch.read_ns()
                });
                let at = Instant::from_micros(arrived_ns / 1000).max(self.handed);
                self.handed = at;
                match self.transport.classify(d.bytes, d.from) {
                    Received::Datagram(range) => self.ep.handle_datagram(at, &d.bytes[range]),
                    Received::BadEnvelope => self.counters.bad_envelopes += 1,
                }
            }
            if read < sys::RECV_BATCH {
                emptied = true;
                break;
            }
        }
        // Quiet only once the socket is empty: traffic heavier than one pass reads would
        // overflow the buffer of a quiet socket.
        if read_any {
            self.quiet_until_ns = if emptied {
                batch.read_ns() + self.receive_path.coalesce_us * 1000
            } else {
                0
            };
        }
        self.receive_path.buffer_overflows = batch.kernel_drops();
    }

    /// Sends everything the endpoint has now. `released_by`: the deadline (ns) this
    /// iteration woke for, whose first datagram's lateness is the slot start error.
    ///
    /// One timestamp serves the whole burst: the scheduler permitted the message at `t`,
    /// and its remaining fragments belong to the same slot even if this thread is
    /// preempted between them. (With a fresh time per fragment, a preemption longer than
    /// the rest of the slot made TDMA refuse the remaining fragments and never send
    /// again; see the report to the protocol's maintainers.)
    fn transmit(&mut self, buf: &mut [u8], mut released_by: Option<u64>) {
        let t = self.clock();
        while let Some(len) = self.ep.poll_transmit(t, buf) {
            let before = sys::monotonic_ns();
            if let Some(deadline) = released_by.take() {
                self.slot_error
                    .record(before.saturating_sub(deadline) / 1000);
            }
            let result = self.transport.send(&buf[..len]);
            self.send_time
                .record(sys::monotonic_ns().saturating_sub(before) / 1000);
            let last = &mut self.counters.last_send_error;
            match result {
                Err(e) => {
                    self.counters.send_errors += 1;
                    let text = e.to_string();
                    let failed = match last {
                        Some((same, shortest)) if *same == text => len.min(*shortest),
                        _ => {
                            warn!("send to {}: {text}", self.transport.destination());
                            len
                        }
                    };
                    *last = Some((text, failed));
                }
                Ok(()) if last.as_ref().is_some_and(|&(_, failed)| len >= failed) => {
                    *last = None;
                    info!("sending to {} again", self.transport.destination());
                }
                Ok(()) => {}
            }
        }
    }

    fn command(&mut self, cmd: Command) -> bool {
        match cmd {
            Command::Stop => return false,
            Command::Status(reply) => {
                let _ = reply.send(self.status());
            }
            Command::Peers(reply) => {
                let _ = reply.send(self.peers());
            }
            Command::Keys(op, reply) => {
                let _ = reply.send(keys::apply(&mut self.ep, op));
            }
            Command::Publish(p, tensor, reply) => {
                let result = self.publish(p, tensor);
                if result.is_err() {
                    self.counters.publish_refused += 1;
                }
                let _ = reply.send(result);
            }
        }
        true
    }

    fn publish(&mut self, p: Publish, tensor: Vec<u8>) -> Result<u64, String> {
        let t = self.clock();
        let network_now = self.ep.network_time(t);
        let capture = p.capture_time_us.unwrap_or(network_now);
        let model_id = ModelId::new(&p.model_id).map_err(|e| format!("model_id: {e}"))?;
        let quantization = p
            .quantization
            .iter()
            .flatten()
            .map(|&[scale, offset]| Quantization { scale, offset })
            .collect();
        let embedding = Embedding::new(
            p.stream.unwrap_or(0),
            capture,
            model_id,
            p.dtype,
            p.rows,
            p.features,
            quantization,
            tensor,
        )
        .map_err(|e| e.to_string())?;
        // The endpoint decides what may be published (PublishError); inference sees only
        // what it took, converted before the embedding moves into it, as published (the
        // own view loses nothing to `wire_dtype`).
        let own = self.inference.as_ref().map(|inf| inf.own_frame(&embedding));
        let sent = match self.facts.wire_dtype {
            Some(wire) if wire != embedding.dtype() => crate::infer::recode(&embedding, wire)?,
            _ => embedding,
        };
        self.ep.publish(t, sent).map_err(|e| e.to_string())?;
        if let (Some(inf), Some(frame)) = (&self.inference, own) {
            inf.submit_own(frame);
        }
        Ok(capture)
    }

    fn drain_events(&mut self) {
        while let Some(ev) = self.ep.poll_event() {
            let (kind, event, payload): (EventKind, api::Event, &[u8]) = match &ev {
                Event::PeerJoined { peer } => {
                    info!("peer {peer} joined");
                    (
                        EventKind::Peer,
                        api::Event::PeerJoined { peer: peer.0 },
                        &[],
                    )
                }
                Event::PeerRestarted { peer } => {
                    info!("peer {peer} restarted");
                    (
                        EventKind::Peer,
                        api::Event::PeerRestarted { peer: peer.0 },
                        &[],
                    )
                }
                Event::PeerLost { peer } => {
                    info!("peer {peer} lost");
                    if let Some(inf) = &self.inference {
                        inf.remove_peer(peer.0);
                    }
                    (EventKind::Peer, api::Event::PeerLost { peer: peer.0 }, &[])
                }
                Event::EmbeddingReceived(r) => {
                    if let Some(inf) = &self.inference {
                        inf.submit_peer(r.peer.0, &r.embedding);
                    }
                    if self.events.receiver_count() == 0 {
                        continue;
                    }
                    let event = embedding_event(r, self.ep.network_time(now()));
                    (EventKind::Embedding, event, r.embedding.tensor())
                }
            };
            if self.events.receiver_count() > 0 {
                let _ = self
                    .events
                    .send(Arc::new(ApiEvent::new(kind, &event, payload)));
            }
        }
    }

    fn periodic(&mut self) {
        if let Some(change) = self.transport.refresh_interface() {
            warn!("{change}");
        }
        self.interface_state = describe(self.transport.interface_addr);
        self.transport.hello();
        let s = self.ep.stats();
        let bad_schedule = s.drops.get(DropReason::BadSchedule);
        if let Some(line) = schedule_refusals(bad_schedule - self.rate.bad_schedule) {
            warn!("{line}");
        }
        self.rate.bad_schedule = bad_schedule;
        let overflows = self.receive_path.buffer_overflows;
        if overflows > self.rate.buffer_overflows {
            warn!(
                "the kernel dropped {} datagrams for a full receive buffer (socket.recv_buffer)",
                overflows - self.rate.buffer_overflows
            );
        }
        self.rate.buffer_overflows = overflows;
        self.rate.send_hz = (s.embeddings_sent - self.rate.last_sent) as f64;
        self.rate.receive_hz = (s.embeddings_received - self.rate.last_received) as f64;
        self.rate.last_sent = s.embeddings_sent;
        self.rate.last_received = s.embeddings_received;
        let t = now();
        let sched = self.ep.scheduler_status(t);
        let active = sched.state == SchedulerState::Active;
        let unchanged = s.datagrams_sent == self.rate.last_datagrams;
        if !unchanged || !active {
            self.rate.last_datagram_at_us = t.as_micros();
        }
        let two_cycles_us = 2 * sched.slot_us * u64::from(sched.cycle_slots);
        let silent_us = t.as_micros().saturating_sub(self.rate.last_datagram_at_us);
        let stalled = active && unchanged && silent_us >= two_cycles_us;
        self.rate.last_datagrams = s.datagrams_sent;
        if sched.network_time_drifting != self.rate.drifting {
            self.rate.drifting = sched.network_time_drifting;
            if self.rate.drifting {
                warn!("{NETWORK_TIME_DRIFTING}");
            } else {
                info!("network time no longer drifting");
            }
        }
        if stalled != self.health.transmit_stalled.swap(stalled, Ordering::SeqCst) {
            if stalled {
                warn!("the TDMA schedule is active but nothing was sent for 1 s");
            } else {
                info!("sending again");
            }
        }
        let live = self.ep.peers(now()).iter().filter(|p| !p.lost).count();
        let mut summary = format!(
            "{live} peers, sending {:.0} Hz, receiving {:.0} Hz",
            self.rate.send_hz, self.rate.receive_hz
        );
        if self.ep.is_insecure() {
            summary.push_str(", INSECURE");
        }
        if let Ok(mut s) = self.health.summary.lock() {
            *s = summary;
        }
        if self.events.receiver_count() > 0 {
            let event = api::Event::Stats(Box::new(self.status()));
            let _ = self
                .events
                .send(Arc::new(ApiEvent::new(EventKind::Stats, &event, &[])));
        }
    }

    fn status(&self) -> Status {
        let t = now();
        let peers = self.ep.peers(t);
        let mut warnings = self.facts.warnings.clone();
        if self.health.transmit_stalled.load(Ordering::SeqCst) {
            warnings.push("transmit stalled: nothing sent for 1 s with an active schedule".into());
        }
        if self.ep.scheduler_status(t).network_time_drifting {
            warnings.push(NETWORK_TIME_DRIFTING.into());
        }
        if let Some((e, _)) = &self.counters.last_send_error {
            warnings.push(format!("sending fails: {e}"));
        }
        let inference = self.inference.as_ref().map(|i| i.status());
        if let Some(i) = &inference {
            warnings.extend(i.model_mismatch.iter().map(|m| {
                format!(
                    "peer {} runs model {:?}, this robot {:?}: never paired",
                    m.peer,
                    m.model_id,
                    i.model_id.as_deref().unwrap_or_default()
                )
            }));
        }
        Status {
            node_id: self.ep.node_id().0,
            boot_epoch: format!("{:016x}", self.ep.boot_epoch()),
            insecure: self.ep.is_insecure(),
            warnings,
            uptime_s: (sys::monotonic_us() - self.started_us) as f64 / 1e6,
            transport: self.facts.transport.clone(),
            interface: self.facts.interface.clone(),
            interface_state: self.interface_state.clone(),
            local_addr: self
                .transport
                .local_addr()
                .map(|a| a.to_string())
                .unwrap_or_default(),
            destination: self.transport.destination().to_string(),
            network_time_us: self.ep.network_time(t),
            scheduler: self.ep.scheduler_status(t),
            peers_live: peers.iter().filter(|p| !p.lost).count() as u64,
            peers_known: peers.len() as u64,
            send_rate_hz: self.rate.send_hz,
            receive_rate_hz: self.rate.receive_hz,
            loss_rate: link::pooled_loss_rate(&peers),
            stats: EndpointCounters::from(self.ep.stats()),
            transport_errors: TransportErrors {
                send: self.counters.send_errors,
                recv: self.counters.recv_errors,
                bad_envelopes: self.counters.bad_envelopes,
            },
            publish_refused: self.counters.publish_refused,
            slot_timing: SlotTiming {
                spin_us: self.facts.spin_us,
                samples: self.slot_error.count(),
                p50_us: self.slot_error.quantile(0.5),
                p99_us: self.slot_error.quantile(0.99),
                max_us: self.slot_error.max(),
                send_call_p50_us: self.send_time.quantile(0.5),
                send_call_p99_us: self.send_time.quantile(0.99),
            },
            receive_path: self.receive_path,
            inference,
            keys: keys::status(&self.ep),
            api: None,
        }
    }

    fn peers(&self) -> Vec<Peer> {
        let t = now();
        self.ep
            .peers(t)
            .into_iter()
            .map(|p| Peer {
                node_id: p.node_id.0,
                boot_epoch: format!("{:016x}", p.boot_epoch),
                lost: p.lost,
                last_heard_ms: t.saturating_duration_since(p.last_heard).as_secs_f64() * 1e3,
                datagrams_accepted: p.datagrams_accepted,
                embeddings_received: p.embeddings_received,
                loss_rate: p.loss_rate(),
                loss_window: p.loss_window,
                datagrams_missed: p.datagrams_missed,
                receive_rate_hz: p.receive_rate_hz,
                slot: p
                    .schedule
                    .as_ref()
                    .map(|s| s.slot)
                    .filter(|&s| s != NO_SLOT),
                cycle_slots: p.schedule.as_ref().map(|s| s.cycle_slots),
                rate_hz: p
                    .schedule
                    .as_ref()
                    .map(|s| f64::from(s.rate_centihertz) / 100.0),
                key_id: p.key.map(|k| k.to_string()),
            })
            .collect()
    }
}

/// The `embedding` event of a received embedding.
fn embedding_event(r: &ReceivedEmbedding, network_now: u64) -> api::Event {
    let e = &r.embedding;
    api::Event::Embedding(EmbeddingEvent {
        peer: r.peer.0,
        sequence: r.sequence,
        stream: e.stream(),
        capture_time_us: e.capture_time_us(),
        age_us: network_now.saturating_sub(e.capture_time_us()),
        model_id: e.model_id().as_str().to_owned(),
        dtype: e.dtype(),
        rows: e.rows(),
        features: e.features(),
        quantization: e
            .quantization()
            .iter()
            .map(|q| [q.scale, q.offset])
            .collect(),
    })
}

/// The warning logged for a second in which `refused` schedule blocks were dropped
/// (`bad_schedule`), if any: most likely a peer speaking another schedule block version.
fn schedule_refusals(refused: u64) -> Option<String> {
    (refused > 0).then(|| {
        format!(
            "{refused} schedule blocks refused (bad_schedule) in the last second: a peer \
             speaking another schedule block version (this daemon speaks version {}), or \
             corrupt ones",
            covis_protocol::wire::SCHEDULE_VERSION
        )
    })
}

/// The warning (log and status) while the scheduler reports network time drifting.
const NETWORK_TIME_DRIFTING: &str = "network time drifting: peers' time offsets keep growing \
    (a peer pushing the team's time, or radio_link set differently across the team)";

/// How long the watchdog tolerates a silent network loop.
pub const HEARTBEAT_LIMIT: Duration = Duration::from_secs(2);

#[cfg(test)]
mod tests {
    use super::schedule_refusals;

    #[test]
    fn refused_schedule_blocks_are_logged_with_the_version_spoken() {
        assert_eq!(schedule_refusals(0), None);
        assert_eq!(
            schedule_refusals(3).as_deref(),
            Some(
                "3 schedule blocks refused (bad_schedule) in the last second: a peer speaking \
                 another schedule block version (this daemon speaks version 2), or corrupt ones"
            )
        );
    }
}
