//! The shared 802.11 broadcast medium: per-node transmit queues, DCF channel access, the air,
//! and reception with collisions and capture. Pure: no IO, no threads, no clock reads; the
//! caller passes time in and pulls deliveries out.
//!
//! # Use
//! A driver calls [`Medium::submit`] when a node hands a datagram to its network stack,
//! [`Medium::advance`] up to [`Medium::poll_timeout`] (or any later time), and drains
//! [`Medium::poll_delivery`]. The virtual-time driver jumps from event to event; the real-time
//! hub calls the same methods with the wall clock.
//!
//! # Model (one station per node; see `docs/simulator.md` for every constant)
//! - Queue: drop-tail FIFO of `queue_capacity` datagrams.
//! - Channel access (broadcast, legacy DCF or one EDCA access category: `phy.access`, or per
//!   station with [`Medium::set_access`]): no ACK, no retry, so CW stays at CWmin. A frame reaching an idle station whose medium has been
//!   idle for its IFS is sent at once; otherwise the station draws a backoff in 0..=CWmin.
//!   After every transmission it draws a fresh backoff (post-backoff), whether or not more
//!   frames wait. The counter counts idle slots after AIFS (DIFS under DCF; EIFS if the last
//!   frame it received was undecodable) and freezes while the medium is busy (standard
//!   semantics: a busy period costs waiting stations no slot).
//! - Carrier sense: a station senses a frame whose preamble it detects (power >= -82 dBm and
//!   SNR >= 4 dB while listening) or whose power is >= -62 dBm (energy detect), 4 us after the
//!   frame starts; a station whose own transmission is due within those 4 us transmits anyway,
//!   which is how same-slot collisions arise. Half duplex: a transmitting station hears nothing.
//! - Reception: a listening station locks onto a detected preamble. A frame starting within
//!   16 us of the locked one and >= 5 dB stronger takes the lock (capture); otherwise it is
//!   interference. The locked frame is lost with PER(SINR) at the worst interference during the
//!   frame ([`crate::phy::Phy::per`]); a loss that the same frame without interference would
//!   not have suffered is a collision. Frames the PHY decodes may still be lost to the random
//!   loss processes ([`crate::channel::LossConfig`]).
//!
//! # Invariants
//! - Deterministic: all randomness comes from one seeded [`Rng`] and events at equal times run
//!   in a fixed order (frame ends, then queue arrivals, then channel accesses, each in the order
//!   they were scheduled), so the same seed and inputs give the same outputs, byte for byte.
//! - Time never goes backwards: inputs earlier than the medium's clock are taken as "now".
//! - Bad input (unknown station, oversized datagram) is counted in [`MediumStats`], never a
//!   panic.

use std::cmp::Ordering;
use std::collections::{BinaryHeap, VecDeque};
use std::sync::Arc;

use covis_protocol::airtime::MAX_MSDU_UDP_PAYLOAD;
use covis_protocol::Instant;

use crate::channel::{dbm_to_mw, mw_to_dbm, LossConfig, Position, Propagation};
use crate::host::HostConfig;
use crate::phy::{ChannelAccess, FrameErrors, Phy, NOISE_FLOOR_DBM, UDP_OVERHEAD_BYTES};
use crate::rng::Rng;

/// Receiver thresholds (defaults after ns-3; `docs/simulator.md`, "Propagation and reception").
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Receiver {
    /// Preamble detection: minimum received power, dBm.
    pub detect_dbm: f64,
    /// Preamble detection: minimum SNR over noise and interference, dB.
    pub detect_snr_db: f64,
    /// Energy-detect CCA: any frame at least this strong is sensed busy, dBm.
    pub energy_detect_dbm: f64,
    /// Capture: a new frame this much stronger than the locked one takes the lock, dB.
    pub capture_db: f64,
    /// Capture: only within this long after the locked frame started, microseconds.
    pub capture_window_us: u64,
    /// Time from a frame's start until other stations sense it (aCCATime), microseconds.
    pub cca_delay_us: u64,
    /// Frames weaker than this at a receiver add no interference there, dBm. A diagnostic,
    /// not a radio: it measures what the frames a receiver cannot even detect cost it
    /// (`covis-sim sweep --interference-floor-dbm`). Default: minus infinity, every frame
    /// interferes.
    pub interference_floor_dbm: f64,
}

impl Default for Receiver {
    fn default() -> Self {
        Receiver {
            detect_dbm: -82.0,
            detect_snr_db: 4.0,
            energy_detect_dbm: -62.0,
            capture_db: 5.0,
            capture_window_us: 16,
            cca_delay_us: 4,
            interference_floor_dbm: f64::NEG_INFINITY,
        }
    }
}

/// Everything that shapes the medium.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MediumConfig {
    /// Band and multicast rate.
    pub phy: Phy,
    /// Datagrams each station's transmit queue holds before it drops new ones. The default,
    /// 1000, is the `txqueuelen` of a Linux WiFi interface.
    pub queue_capacity: usize,
    /// How received power follows from positions (default: one collision domain).
    pub propagation: Propagation,
    /// Receiver thresholds.
    pub receiver: Receiver,
    /// Random loss on top of the PHY (default: none).
    pub loss: LossConfig,
    /// Transmit jitter (applied here) and clock drift (applied by drivers to endpoint clocks).
    pub host: HostConfig,
    /// Use EIFS instead of DIFS after a frame that could not be decoded (the standard; on by
    /// default). Off reproduces the semantics of the reference Monte Carlo figures.
    pub eifs: bool,
}

impl Default for MediumConfig {
    fn default() -> Self {
        MediumConfig {
            phy: Phy::default(),
            queue_capacity: 1000,
            propagation: Propagation::default(),
            receiver: Receiver::default(),
            loss: LossConfig::default(),
            host: HostConfig::default(),
            eifs: true,
        }
    }
}

/// A station on the medium: an index handed out by [`Medium::add_station`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct StationId(pub u32);

impl StationId {
    fn idx(self) -> usize {
        self.0 as usize
    }
}

/// A datagram that reached a station intact.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Delivery {
    /// The receiving station.
    pub to: StationId,
    /// The sending station.
    pub from: StationId,
    /// When the last bit arrived (true time): the receive timestamp.
    pub at: Instant,
    /// The UDP payload, shared between all receivers of the frame.
    pub payload: Arc<[u8]>,
}

/// Why a station did not receive a frame sent by a station in its detection range.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LossCounts {
    /// Another frame overlapped it at this receiver (including a lost capture contest).
    pub collision: u64,
    /// The receiver was transmitting (half duplex).
    pub half_duplex: u64,
    /// Lost to noise: PER at the frame's SNR without interference.
    pub phy_error: u64,
    /// Lost to the configured i.i.d. or burst loss.
    pub random: u64,
}

/// Counters for one station.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StationStats {
    /// Datagrams that reached the queue (after jitter).
    pub enqueued: u64,
    /// Datagrams dropped because the queue was full.
    pub queue_drops: u64,
    /// Frames transmitted.
    pub transmitted: u64,
    /// Transmitted frames that collided at one or more receivers.
    pub collided: u64,
    /// Microseconds spent transmitting.
    pub airtime_us: u64,
    /// Frames received intact.
    pub received: u64,
    /// Frames from stations in detection range that this station lost, by cause.
    pub lost: LossCounts,
}

/// Counters for the whole medium.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct MediumStats {
    /// Frames put on the air.
    pub transmissions: u64,
    /// Frames that collided at one or more receivers.
    pub collided: u64,
    /// Microseconds during which at least one frame was on the air.
    pub busy_us: u64,
    /// Submissions refused: unknown station.
    pub bad_station: u64,
    /// Submissions refused: payload over [`MAX_MSDU_UDP_PAYLOAD`].
    pub oversized: u64,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Access {
    /// No frame in hand and no backoff pending.
    Idle,
    /// Waiting for the medium: IFS then `counter` idle slots. `backoff` is false for the
    /// immediate access of a frame that found the medium idle.
    Deferring { counter: u32, backoff: bool },
    /// On the air.
    Transmitting,
}

#[derive(Clone, Copy, Debug)]
struct Lock {
    tx: u64,
    power_mw: f64,
    start: u64,
    worst_interference_mw: f64,
}

#[derive(Debug)]
struct Station {
    position: Position,
    /// The medium's PHY with this station's channel access (AIFS, EIFS and CWmin come from it).
    phy: Phy,
    queue: VecDeque<Arc<[u8]>>,
    access: Access,
    /// When the pending channel access fires, if one is scheduled.
    access_at: Option<u64>,
    /// Bumped to invalidate a scheduled access.
    access_gen: u64,
    /// Ongoing frames this station senses.
    sensed: u32,
    /// When the current busy period became visible to this station.
    busy_from: u64,
    /// Start of the current idle period plus its IFS: where the backoff slots begin.
    countdown_base: u64,
    eifs_pending: bool,
    lock: Option<Lock>,
    /// Jitter is drawn once per wakeup: datagrams submitted at the same instant share it.
    last_submit: Option<u64>,
    last_arrival: u64,
    stats: StationStats,
}

#[derive(Debug)]
struct ActiveTx {
    id: u64,
    sender: usize,
    end: u64,
    payload: Arc<[u8]>,
    sensed_by: Vec<u32>,
    collided: bool,
    /// Its power at each station as it started, mW (by station index), as interference
    /// counts it there: 0 where it is below the receiver's interference floor.
    rx_mw: Vec<f64>,
}

#[derive(Debug)]
enum EventKind {
    TxEnd(u64),
    Arrival(usize, Arc<[u8]>),
    Access(usize, u64),
}

impl EventKind {
    fn rank(&self) -> u8 {
        match self {
            EventKind::TxEnd(_) => 0,
            EventKind::Arrival(..) => 1,
            EventKind::Access(..) => 2,
        }
    }
}

#[derive(Debug)]
struct Event {
    at: u64,
    seq: u64,
    kind: EventKind,
}

impl Event {
    fn key(&self) -> (u64, u8, u64) {
        (self.at, self.kind.rank(), self.seq)
    }
}

impl PartialEq for Event {
    fn eq(&self, other: &Self) -> bool {
        self.key() == other.key()
    }
}
impl Eq for Event {}
impl PartialOrd for Event {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Event {
    /// Reversed, so that the max-heap pops the earliest event first.
    fn cmp(&self, other: &Self) -> Ordering {
        other.key().cmp(&self.key())
    }
}

/// The medium. See the module docs for the model and its invariants.
#[derive(Debug)]
pub struct Medium {
    config: MediumConfig,
    seed: u64,
    rng: Rng,
    now: u64,
    seq: u64,
    next_tx: u64,
    stations: Vec<Station>,
    /// Received power, dBm and mW, from station s to station r at `s * n + r`.
    rx_dbm: Vec<f64>,
    rx_mw: Vec<f64>,
    /// Gilbert-Elliott state per directed link, same indexing.
    burst_bad: Vec<bool>,
    active: Vec<ActiveTx>,
    /// Per station: the total power of the frames on the air, mW (exactly 0 whenever the
    /// air is idle), so that interference costs O(1) per receiver instead of O(frames).
    on_air_mw: Vec<f64>,
    busy_since: u64,
    events: BinaryHeap<Event>,
    deliveries: VecDeque<Delivery>,
    stats: MediumStats,
    noise_mw: f64,
}

impl Medium {
    /// An empty medium; time starts at zero. `seed` fixes every random draw.
    pub fn new(config: MediumConfig, seed: u64) -> Medium {
        Medium {
            config,
            seed,
            rng: Rng::new(seed),
            now: 0,
            seq: 0,
            next_tx: 0,
            stations: Vec::new(),
            rx_dbm: Vec::new(),
            rx_mw: Vec::new(),
            burst_bad: Vec::new(),
            active: Vec::new(),
            on_air_mw: Vec::new(),
            busy_since: 0,
            events: BinaryHeap::new(),
            deliveries: VecDeque::new(),
            stats: MediumStats::default(),
            noise_mw: dbm_to_mw(NOISE_FLOOR_DBM),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &MediumConfig {
        &self.config
    }

    /// The medium's clock: the latest time it has been advanced to.
    pub fn now(&self) -> Instant {
        Instant::from_micros(self.now)
    }

    /// Adds a station at `position`; it starts idle, with an empty queue.
    pub fn add_station(&mut self, position: Position) -> StationId {
        let n_old = self.stations.len();
        let n = n_old + 1;
        self.stations.push(Station {
            position,
            phy: self.config.phy,
            queue: VecDeque::new(),
            access: Access::Idle,
            access_at: None,
            access_gen: 0,
            sensed: 0,
            busy_from: 0,
            countdown_base: self.now,
            eifs_pending: false,
            lock: None,
            last_submit: None,
            last_arrival: 0,
            stats: StationStats::default(),
        });
        self.on_air_mw.push(0.0);
        let mut dbm = vec![f64::NEG_INFINITY; n * n];
        let mut bad = vec![false; n * n];
        for s in 0..n_old {
            dbm[s * n..s * n + n_old].copy_from_slice(&self.rx_dbm[s * n_old..(s + 1) * n_old]);
            bad[s * n..s * n + n_old].copy_from_slice(&self.burst_bad[s * n_old..(s + 1) * n_old]);
        }
        self.rx_mw = dbm.iter().map(|&d| dbm_to_mw(d)).collect();
        self.rx_dbm = dbm;
        self.burst_bad = bad;
        self.relink(n_old);
        StationId(n_old as u32)
    }

    /// Number of stations.
    pub fn station_count(&self) -> usize {
        self.stations.len()
    }

    /// Moves a station; its links' powers change from the next frame on (frames already on the
    /// air keep the power they started with). Returns false for an unknown station.
    pub fn set_position(&mut self, station: StationId, position: Position) -> bool {
        let Some(st) = self.stations.get_mut(station.idx()) else {
            return false;
        };
        st.position = position;
        self.relink(station.idx());
        true
    }

    /// Moves every station at once, station i to `positions[i]` (stations beyond the slice
    /// stay; extra entries are ignored): the same as one [`Medium::set_position`] per station,
    /// with each link computed once.
    pub fn set_positions(&mut self, positions: &[Position]) {
        for (st, p) in self.stations.iter_mut().zip(positions) {
            st.position = *p;
        }
        let n = self.stations.len();
        for a in 0..positions.len().min(n) {
            self.relink_from(a, a + 1);
        }
    }

    /// Sets the channel access one station contends with (by default the medium's,
    /// `phy.access`); it applies from the station's next backoff or IFS on. Returns false for
    /// an unknown station.
    pub fn set_access(&mut self, station: StationId, access: ChannelAccess) -> bool {
        let Some(st) = self.stations.get_mut(station.idx()) else {
            return false;
        };
        st.phy.access = access;
        true
    }

    /// A station's position, if it exists.
    pub fn position(&self, station: StationId) -> Option<Position> {
        self.stations.get(station.idx()).map(|s| s.position)
    }

    /// Received power from `from` at `to`, dBm (None for unknown stations).
    pub fn link_dbm(&self, from: StationId, to: StationId) -> Option<f64> {
        let n = self.stations.len();
        (from.idx() < n && to.idx() < n && from != to)
            .then(|| self.rx_dbm[from.idx() * n + to.idx()])
    }

    /// Recomputes the links of station `a` with every other station.
    fn relink(&mut self, a: usize) {
        self.relink_from(a, 0);
    }

    /// Recomputes the links of station `a` with the stations from index `first` on.
    fn relink_from(&mut self, a: usize, first: usize) {
        let n = self.stations.len();
        for b in first..n {
            if b == a {
                continue;
            }
            let pa = self.stations[a].position;
            let pb = self.stations[b].position;
            let dbm = self.config.propagation.rx_dbm(self.seed, a, b, &pa, &pb);
            for (s, r) in [(a, b), (b, a)] {
                self.rx_dbm[s * n + r] = dbm;
                self.rx_mw[s * n + r] = dbm_to_mw(dbm);
            }
        }
    }

    /// A station's counters (None for an unknown station).
    pub fn station_stats(&self, station: StationId) -> Option<&StationStats> {
        self.stations.get(station.idx()).map(|s| &s.stats)
    }

    /// Datagrams waiting in a station's queue (0 for an unknown station).
    pub fn queue_len(&self, station: StationId) -> usize {
        self.stations
            .get(station.idx())
            .map_or(0, |s| s.queue.len())
    }

    /// Counters for the whole medium.
    pub fn stats(&self) -> &MediumStats {
        &self.stats
    }

    /// A node hands a datagram (the UDP payload) to its network stack at `now`; it reaches the
    /// station's queue after the host's transmit jitter (drawn once per distinct `now`, so a
    /// burst sent in one wakeup stays together and in order). Returns false, and counts it, if
    /// the station is unknown or the payload is over [`MAX_MSDU_UDP_PAYLOAD`].
    pub fn submit(&mut self, now: Instant, station: StationId, payload: &[u8]) -> bool {
        let i = station.idx();
        if i >= self.stations.len() {
            self.stats.bad_station += 1;
            return false;
        }
        if payload.len() > MAX_MSDU_UDP_PAYLOAD {
            self.stats.oversized += 1;
            return false;
        }
        let now = now.as_micros().max(self.now);
        let arrival = if self.stations[i].last_submit == Some(now) {
            self.stations[i].last_arrival
        } else {
            let jitter = self.config.host.jitter_us(&mut self.rng);
            (now + jitter).max(self.stations[i].last_arrival)
        };
        let st = &mut self.stations[i];
        st.last_submit = Some(now);
        st.last_arrival = arrival;
        self.schedule(arrival, EventKind::Arrival(i, Arc::from(payload)));
        true
    }

    /// When the next event is due, if any: call [`Medium::advance`] no earlier than this.
    pub fn poll_timeout(&self) -> Option<Instant> {
        self.events.peek().map(|e| Instant::from_micros(e.at))
    }

    /// When the earliest frame now on the air ends: the next time a delivery can appear (a
    /// frame not yet started ends later than the event that starts it).
    pub fn next_frame_end(&self) -> Option<Instant> {
        self.active
            .iter()
            .map(|t| t.end)
            .min()
            .map(Instant::from_micros)
    }

    /// Runs every event due at or before `now`, then sets the clock to `now`.
    pub fn advance(&mut self, now: Instant) {
        let now = now.as_micros();
        while self.events.peek().is_some_and(|e| e.at <= now) {
            let Some(ev) = self.events.pop() else { break };
            self.now = self.now.max(ev.at);
            match ev.kind {
                EventKind::TxEnd(id) => self.end_transmission(id),
                EventKind::Arrival(i, payload) => self.arrive(i, payload),
                EventKind::Access(i, gen) => self.access(i, gen),
            }
        }
        self.now = self.now.max(now);
    }

    /// The next datagram that reached a station intact, in order of arrival.
    pub fn poll_delivery(&mut self) -> Option<Delivery> {
        self.deliveries.pop_front()
    }

    fn schedule(&mut self, at: u64, kind: EventKind) {
        self.seq += 1;
        self.events.push(Event {
            at,
            seq: self.seq,
            kind,
        });
    }

    fn draw_backoff(&mut self, i: usize) -> u32 {
        let cw = self.stations[i].phy.cw_min();
        self.rng.up_to(cw)
    }

    fn schedule_access(&mut self, i: usize, at: u64) {
        let st = &mut self.stations[i];
        st.access_gen += 1;
        st.access_at = Some(at);
        let gen = st.access_gen;
        self.schedule(at, EventKind::Access(i, gen));
    }

    fn arrive(&mut self, i: usize, payload: Arc<[u8]>) {
        let capacity = self.config.queue_capacity;
        let st = &mut self.stations[i];
        if st.queue.len() >= capacity {
            st.stats.queue_drops += 1;
            return;
        }
        st.queue.push_back(payload);
        st.stats.enqueued += 1;
        if st.access != Access::Idle {
            return;
        }
        // Sent at once if the medium is still idle (to this station) when its IFS is over.
        let at = self.now.max(st.countdown_base);
        if st.sensed > 0 && at >= st.busy_from {
            let counter = self.draw_backoff(i);
            self.stations[i].access = Access::Deferring {
                counter,
                backoff: true,
            };
        } else {
            self.stations[i].access = Access::Deferring {
                counter: 0,
                backoff: false,
            };
            self.schedule_access(i, at);
        }
    }

    fn access(&mut self, i: usize, gen: u64) {
        let st = &mut self.stations[i];
        if gen != st.access_gen || st.access_at.is_none() {
            return;
        }
        st.access_at = None;
        match st.queue.pop_front() {
            None => st.access = Access::Idle,
            Some(payload) => self.transmit(i, payload),
        }
    }

    /// The medium became idle for station `i` at the current time.
    fn become_idle(&mut self, i: usize) {
        let now = self.now;
        let st = &mut self.stations[i];
        let phy = st.phy;
        let ifs = if st.eifs_pending && self.config.eifs {
            phy.eifs_us()
        } else {
            phy.aifs_us()
        };
        st.eifs_pending = false;
        st.countdown_base = now + ifs;
        if let (Access::Deferring { counter, .. }, None) = (st.access, st.access_at) {
            let at = st.countdown_base + u64::from(counter) * phy.slot_us();
            self.schedule_access(i, at);
        }
    }

    /// Station `i` senses a frame that started now, while it was idle: freeze its countdown
    /// unless its own access falls before it can sense the frame.
    fn freeze(&mut self, i: usize) {
        let sensed_at = self.now + self.config.receiver.cca_delay_us;
        let slot = self.config.phy.slot_us();
        let Some(at) = self.stations[i].access_at else {
            return;
        };
        if at < sensed_at {
            return;
        }
        let fresh = self.draw_backoff(i);
        let st = &mut self.stations[i];
        st.access_at = None;
        st.access_gen += 1;
        if let Access::Deferring { counter, backoff } = st.access {
            let counter = if backoff {
                let elapsed = sensed_at.saturating_sub(st.countdown_base) / slot;
                counter.saturating_sub(u32::try_from(elapsed).unwrap_or(u32::MAX))
            } else {
                fresh
            };
            st.access = Access::Deferring {
                counter,
                backoff: true,
            };
        }
    }

    fn sense(&mut self, r: usize, tx: usize) {
        self.active[tx].sensed_by.push(r as u32);
        let was_idle = {
            let st = &self.stations[r];
            st.sensed == 0 && st.access != Access::Transmitting
        };
        self.stations[r].sensed += 1;
        if was_idle {
            self.stations[r].busy_from = self.now + self.config.receiver.cca_delay_us;
            self.freeze(r);
        }
    }

    /// Total power at `r` of the frames on the air other than one of power `except_mw` there,
    /// mW.
    fn interference_mw(&self, r: usize, except_mw: f64) -> f64 {
        (self.on_air_mw[r] - except_mw).max(0.0)
    }

    fn mark_collided(&mut self, id: u64) {
        if let Some(t) = self.active.iter_mut().find(|t| t.id == id) {
            t.collided = true;
        }
    }

    /// The power at each station that a frame from `s` counts as interference there, mW:
    /// its received power, or 0 below the receiver's interference floor.
    fn interfering_mw(&self, s: usize) -> Vec<f64> {
        let n = self.stations.len();
        let floor = self.config.receiver.interference_floor_dbm;
        let row = s * n..(s + 1) * n;
        self.rx_dbm[row.clone()]
            .iter()
            .zip(&self.rx_mw[row])
            .map(|(&dbm, &mw)| if dbm >= floor { mw } else { 0.0 })
            .collect()
    }

    fn transmit(&mut self, s: usize, payload: Arc<[u8]>) {
        let now = self.now;
        let airtime = self.config.phy.udp_airtime_us(payload.len());
        let id = self.next_tx;
        self.next_tx += 1;
        {
            let st = &mut self.stations[s];
            st.access = Access::Transmitting;
            st.stats.transmitted += 1;
            st.stats.airtime_us += airtime;
            if let Some(lock) = st.lock.take() {
                st.stats.lost.half_duplex += 1;
                self.mark_collided(lock.tx);
            }
        }
        if self.active.is_empty() {
            self.busy_since = now;
        }
        let n = self.stations.len();
        let rx_mw = self.interfering_mw(s);
        for (total, p) in self.on_air_mw.iter_mut().zip(&rx_mw) {
            *total += p;
        }
        self.active.push(ActiveTx {
            id,
            sender: s,
            end: now + airtime,
            payload,
            sensed_by: Vec::new(),
            collided: false,
            rx_mw,
        });
        let tx = self.active.len() - 1;
        for r in (0..n).filter(|&r| r != s) {
            if self.reach(s, r, tx) {
                self.active[tx].collided = true;
            }
        }
        self.schedule(now + airtime, EventKind::TxEnd(id));
    }

    /// What active frame `tx`, sent by `s` and starting now, does at station `r`: half
    /// duplex while `r` transmits, a capture or interference at a station locked onto
    /// another frame, a lock or a loss at an idle one, and carrier sense wherever it is
    /// strong enough. Whether `r` lost it to an overlap (it was detectable there, and not
    /// received).
    fn reach(&mut self, s: usize, r: usize, tx: usize) -> bool {
        let (now, n, rcv) = (self.now, self.stations.len(), self.config.receiver);
        let id = self.active[tx].id;
        let p_dbm = self.rx_dbm[s * n + r];
        let detectable = p_dbm >= rcv.detect_dbm;
        let energy = p_dbm >= rcv.energy_detect_dbm;
        let transmitting = self.stations[r].access == Access::Transmitting;
        // A frame this station can neither detect nor sense changes nothing here unless
        // it interferes with a frame the station is locked onto: skip the rest.
        if !detectable && !energy && (transmitting || self.stations[r].lock.is_none()) {
            return false;
        }
        let p_mw = self.rx_mw[s * n + r];
        if transmitting {
            if detectable {
                self.stations[r].stats.lost.half_duplex += 1;
            }
            if energy {
                self.sense(r, tx);
            }
            detectable
        } else if let Some(lock) = self.stations[r].lock {
            let captures = now - lock.start <= rcv.capture_window_us
                && p_dbm >= mw_to_dbm(lock.power_mw) + rcv.capture_db;
            if captures {
                let worst = self.interference_mw(r, p_mw);
                self.stations[r].lock = Some(Lock {
                    tx: id,
                    power_mw: p_mw,
                    start: now,
                    worst_interference_mw: worst,
                });
                self.stations[r].stats.lost.collision += 1;
                self.mark_collided(lock.tx);
                self.sense(r, tx);
                false
            } else {
                let interference = self.interference_mw(r, lock.power_mw);
                if let Some(l) = self.stations[r].lock.as_mut() {
                    l.worst_interference_mw = l.worst_interference_mw.max(interference);
                }
                if energy {
                    self.sense(r, tx);
                }
                if detectable {
                    self.stations[r].stats.lost.collision += 1;
                }
                detectable
            }
        } else {
            let interference = self.interference_mw(r, p_mw);
            let snr_db = mw_to_dbm(p_mw / (self.noise_mw + interference));
            if detectable && snr_db >= rcv.detect_snr_db {
                self.stations[r].lock = Some(Lock {
                    tx: id,
                    power_mw: p_mw,
                    start: now,
                    worst_interference_mw: interference,
                });
                self.sense(r, tx);
                false
            } else {
                if energy {
                    self.sense(r, tx);
                }
                if detectable {
                    self.stations[r].stats.lost.collision += 1;
                }
                detectable
            }
        }
    }

    fn end_transmission(&mut self, id: u64) {
        let Some(pos) = self.active.iter().position(|t| t.id == id) else {
            return;
        };
        let tx = self.active.swap_remove(pos);
        let now = self.now;
        if self.active.is_empty() {
            self.stats.busy_us += now - self.busy_since;
            self.on_air_mw.fill(0.0);
        } else {
            for (total, p) in self.on_air_mw.iter_mut().zip(&tx.rx_mw) {
                *total -= p;
            }
        }
        let n = self.stations.len();
        let mac_bytes = tx.payload.len() + UDP_OVERHEAD_BYTES;
        let phy = self.config.phy;
        let loss = self.config.loss;
        let mut collided = tx.collided;
        for &r in &tx.sensed_by {
            let r = r as usize;
            let Some(lock) = self.stations[r].lock.filter(|l| l.tx == id) else {
                continue;
            };
            self.stations[r].lock = None;
            let sinr = mw_to_dbm(lock.power_mw / (self.noise_mw + lock.worst_interference_mw));
            let per = phy.per(sinr, mac_bytes);
            let draw = if per > 0.0 { self.rng.f64() } else { 1.0 };
            let st = &mut self.stations[r];
            if draw < per {
                st.eifs_pending = true;
                let clean_per = phy.per(mw_to_dbm(lock.power_mw / self.noise_mw), mac_bytes);
                if draw >= clean_per {
                    st.stats.lost.collision += 1;
                    collided = true;
                } else {
                    st.stats.lost.phy_error += 1;
                }
            } else if !loss.is_none()
                && loss.lose(&mut self.burst_bad[tx.sender * n + r], &mut self.rng)
            {
                st.eifs_pending = true;
                st.stats.lost.random += 1;
            } else {
                st.eifs_pending = false;
                st.stats.received += 1;
                self.deliveries.push_back(Delivery {
                    to: StationId(r as u32),
                    from: StationId(tx.sender as u32),
                    at: Instant::from_micros(now),
                    payload: tx.payload.clone(),
                });
            }
        }
        self.stats.transmissions += 1;
        if collided {
            self.stats.collided += 1;
            self.stations[tx.sender].stats.collided += 1;
        }
        let s = tx.sender;
        let counter = self.draw_backoff(s);
        self.stations[s].access = Access::Deferring {
            counter,
            backoff: true,
        };
        if self.stations[s].sensed == 0 {
            self.become_idle(s);
        }
        for &r in &tx.sensed_by {
            let r = r as usize;
            let st = &mut self.stations[r];
            st.sensed = st.sensed.saturating_sub(1);
            if st.sensed == 0 && st.access != Access::Transmitting {
                self.become_idle(r);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::channel::GilbertElliott;

    fn flat() -> Propagation {
        Propagation::LogDistance {
            tx_dbm: 16.0,
            pl_1m_db: 46.7,
            exponent: 3.0,
            shadowing_sigma_db: 0.0,
        }
    }

    fn quiet(propagation: Propagation) -> MediumConfig {
        MediumConfig {
            propagation,
            host: HostConfig::ideal(),
            ..MediumConfig::default()
        }
    }

    fn at(us: u64) -> Instant {
        Instant::from_micros(us)
    }

    fn drain(m: &mut Medium) -> Vec<Delivery> {
        m.advance(m.now() + core::time::Duration::from_secs(10));
        std::iter::from_fn(|| m.poll_delivery()).collect()
    }

    #[test]
    fn one_frame_reaches_everyone_after_its_airtime() {
        let mut m = Medium::new(quiet(Propagation::default()), 1);
        let s: Vec<_> = (0..3).map(|_| m.add_station(Position::default())).collect();
        assert!(m.submit(at(100), s[0], &[7u8; 1400]));
        assert_eq!(m.poll_timeout(), Some(at(100)));
        let got = drain(&mut m);
        assert_eq!(got.len(), 2);
        // Medium idle since time 0 for longer than DIFS: sent at once, no backoff.
        assert!(got
            .iter()
            .all(|d| d.at == at(100 + 1976) && d.from == s[0] && d.payload[0] == 7));
        assert_eq!(m.station_stats(s[0]).map(|x| x.transmitted), Some(1));
        assert_eq!(m.stats().busy_us, 1976);
    }

    #[test]
    fn drop_tail_queue_and_bad_input_are_counted() {
        let config = MediumConfig {
            queue_capacity: 3,
            ..quiet(Propagation::default())
        };
        let mut m = Medium::new(config, 1);
        let a = m.add_station(Position::default());
        let b = m.add_station(Position::default());
        for _ in 0..10 {
            m.submit(at(0), a, &[0u8; 100]);
        }
        assert!(!m.submit(at(0), StationId(9), &[0u8; 10]));
        assert!(!m.submit(at(0), a, &vec![0u8; MAX_MSDU_UDP_PAYLOAD + 1]));
        assert!(!m.set_position(StationId(9), Position::default()));
        assert!(m.set_position(b, Position::new(f64::NAN, f64::INFINITY)));
        assert_eq!(drain(&mut m).len(), 3);
        let st = m.station_stats(a).copied().unwrap_or_default();
        assert_eq!((st.enqueued, st.queue_drops, st.transmitted), (3, 7, 3));
        assert_eq!((m.stats().bad_station, m.stats().oversized), (1, 1));
        assert_eq!(m.queue_len(a), 0);
    }

    #[test]
    fn same_slot_transmissions_collide_and_half_duplex_hears_nothing() {
        let mut m = Medium::new(quiet(Propagation::default()), 1);
        let s: Vec<_> = (0..3).map(|_| m.add_station(Position::default())).collect();
        m.submit(at(0), s[0], &[1u8; 500]);
        m.submit(at(3), s[1], &[2u8; 500]); // not yet sensed (4 us CCA delay)
        assert!(drain(&mut m).is_empty());
        assert_eq!((m.stats().transmissions, m.stats().collided), (2, 2));
        let c = m.station_stats(s[2]).copied().unwrap_or_default();
        assert_eq!(c.lost.collision, 2);
        let a = m.station_stats(s[0]).copied().unwrap_or_default();
        assert_eq!(a.lost.half_duplex, 1);
        // 4 us later it is sensed: the second station defers instead.
        m.submit(at(20_000_000), s[0], &[1u8; 500]);
        m.advance(at(20_000_004));
        m.submit(at(20_000_004), s[1], &[2u8; 500]);
        assert_eq!(drain(&mut m).len(), 4);
    }

    #[test]
    fn eifs_follows_an_undecodable_frame() {
        for eifs in [true, false] {
            let config = MediumConfig {
                eifs,
                ..quiet(Propagation::default())
            };
            let mut m = Medium::new(config, 3);
            let s: Vec<_> = (0..3).map(|_| m.add_station(Position::default())).collect();
            m.submit(at(0), s[0], &[0u8; 500]);
            m.submit(at(0), s[1], &[0u8; 500]);
            m.submit(at(100), s[2], &[0u8; 500]);
            let got = drain(&mut m);
            assert_eq!(got.len(), 2, "only the third frame arrives");
            let air = Phy::default().udp_airtime_us(500);
            let start = got[0].at.as_micros() - air;
            let ifs = if eifs { 94 } else { 34 };
            assert!(
                start >= air + ifs && (start - air - ifs).is_multiple_of(9),
                "{eifs} {start}"
            );
        }
    }

    #[test]
    fn hidden_terminals_collide_at_the_middle() {
        for (c_x, expect) in [(80.0, 0), (20.0, 2)] {
            let mut m = Medium::new(quiet(flat()), 1);
            let a = m.add_station(Position::new(0.0, 0.0));
            let b = m.add_station(Position::new(40.0, 0.0));
            let c = m.add_station(Position::new(c_x, 0.0));
            assert!(m.link_dbm(a, b).is_some_and(|p| p > -82.0));
            m.submit(at(0), a, &[0u8; 1253]);
            m.submit(at(1000), c, &[0u8; 1253]);
            let at_b = drain(&mut m).iter().filter(|d| d.to == b).count();
            assert_eq!(at_b, expect, "C at {c_x} m");
        }
    }

    #[test]
    fn frames_too_weak_to_detect_still_interfere_unless_the_floor_leaves_them_out() {
        // R hears A at 45 m (-80 dBm, an in-range link on its own); C, 75 m from R on the
        // other side, arrives there at about -87 dBm, below detection, and is 120 m from A,
        // so A does not defer to it. Its power alone sinks A's frame at R; left out, A's
        // frame arrives.
        for (floor, expect) in [(f64::NEG_INFINITY, 0), (-82.0, 1)] {
            let mut config = quiet(flat());
            config.receiver.interference_floor_dbm = floor;
            let mut m = Medium::new(config, 1);
            let r = m.add_station(Position::new(0.0, 0.0));
            let a = m.add_station(Position::new(-45.0, 0.0));
            let c = m.add_station(Position::new(75.0, 0.0));
            assert!(m.link_dbm(c, r).is_some_and(|p| p < -82.0));
            assert!(m.link_dbm(a, r).is_some_and(|p| p > -82.0));
            m.submit(at(0), a, &[1u8; 1253]);
            m.submit(at(100), c, &[2u8; 1253]);
            let from_a = drain(&mut m)
                .iter()
                .filter(|d| d.to == r && d.payload[0] == 1)
                .count();
            assert_eq!(from_a, expect, "floor {floor} dBm");
        }
    }

    #[test]
    fn capture_needs_5_db_within_16_us() {
        // R at the origin hears A (7 m, strong) and B (45 m, 24 dB weaker); A and B are 52 m
        // apart, out of each other's carrier-sense range, so their frames can overlap.
        let case = |strong_first: bool, gap: u64| {
            let mut m = Medium::new(quiet(flat()), 1);
            let r = m.add_station(Position::new(0.0, 0.0));
            let a = m.add_station(Position::new(7.0, 0.0));
            let b = m.add_station(Position::new(-45.0, 0.0));
            assert!(m.link_dbm(a, b).is_some_and(|p| p < -82.0));
            let (first, second) = if strong_first { (a, b) } else { (b, a) };
            m.submit(at(0), first, &[u8::from(first == a); 1000]);
            m.advance(at(gap));
            m.submit(at(gap), second, &[u8::from(second == a); 1000]);
            let got: Vec<u8> = drain(&mut m)
                .iter()
                .filter(|d| d.to == r)
                .map(|d| d.payload[0])
                .collect();
            got
        };
        assert_eq!(
            case(false, 10),
            vec![1],
            "stronger and within 16 us: captured"
        );
        assert_eq!(
            case(true, 10),
            vec![1],
            "the locked frame survives a weak interferer"
        );
        assert_eq!(
            case(false, 20),
            Vec::<u8>::new(),
            "too late to capture: both lost"
        );
    }

    #[test]
    fn random_loss_and_moving_out_of_range() {
        let config = MediumConfig {
            loss: LossConfig {
                iid: 0.3,
                bursts: Some(GilbertElliott::from_mean(0.0, 1.0)),
            },
            ..quiet(flat())
        };
        let mut m = Medium::new(config, 9);
        let a = m.add_station(Position::new(0.0, 0.0));
        let b = m.add_station(Position::new(5.0, 0.0));
        for k in 0..1000 {
            m.submit(at(k * 5000), a, &[0u8; 200]);
        }
        let n = drain(&mut m).len();
        assert!((650..750).contains(&n), "{n}");
        assert_eq!(
            m.station_stats(b).map(|s| s.lost.random),
            Some(1000 - n as u64)
        );
        m.set_position(b, Position::new(500.0, 0.0));
        m.submit(m.now(), a, &[0u8; 200]);
        assert!(drain(&mut m).is_empty());
    }

    #[test]
    fn random_use_keeps_the_books_balanced() {
        let mut rng = Rng::new(99);
        for round in 0..20u64 {
            let config = MediumConfig {
                queue_capacity: 1 + rng.below_u64(20) as usize,
                propagation: if round % 2 == 0 {
                    Propagation::indoor_5ghz()
                } else {
                    Propagation::default()
                },
                loss: LossConfig {
                    iid: rng.f64() * 0.2,
                    bursts: Some(GilbertElliott::from_mean(
                        rng.f64() * 0.2,
                        1.0 + rng.f64() * 4.0,
                    )),
                },
                eifs: round % 3 != 0,
                ..MediumConfig::default()
            };
            let mut m = Medium::new(config, round);
            let n = 2 + rng.below_u64(10) as u32;
            for _ in 0..n {
                m.add_station(Position::new(rng.f64() * 120.0, rng.f64() * 120.0));
            }
            let mut t = 0u64;
            let mut last_at = Instant::ZERO;
            for _ in 0..2000 {
                t += rng.below_u64(3000);
                match rng.below_u64(10) {
                    0 => {
                        let x = if rng.chance(0.1) {
                            f64::NAN
                        } else {
                            rng.f64() * 200.0
                        };
                        m.set_position(StationId(rng.up_to(n)), Position::new(x, 5.0));
                    }
                    1 => m.advance(at(t.saturating_sub(50_000))),
                    _ => {
                        let len = rng.below_u64(MAX_MSDU_UDP_PAYLOAD as u64 + 50) as usize;
                        m.submit(at(t), StationId(rng.up_to(n)), &vec![0u8; len]);
                    }
                }
                m.advance(at(t));
                while let Some(d) = m.poll_delivery() {
                    assert!(d.at >= last_at && d.from != d.to);
                    last_at = d.at;
                }
            }
            m.advance(at(t + 10_000_000));
            let stations: Vec<StationStats> = (0..n)
                .filter_map(|i| m.station_stats(StationId(i)).copied())
                .collect();
            let sent: u64 = stations.iter().map(|s| s.transmitted).sum();
            assert_eq!(sent, m.stats().transmissions);
            assert!(m.stats().collided <= sent);
            for (i, s) in stations.iter().enumerate() {
                assert_eq!(s.enqueued, s.transmitted, "station {i}: queue drained");
                assert_eq!(m.queue_len(StationId(i as u32)), 0);
            }
            assert!(m.stats().bad_station > 0 && m.stats().oversized > 0);
        }
    }

    #[test]
    fn a_voice_station_wins_the_channel_over_a_best_effort_one() {
        let be = ChannelAccess::Edca(crate::phy::AccessCategory::BestEffort);
        let vo = ChannelAccess::Edca(crate::phy::AccessCategory::Voice);
        // Both saturated for 0.25 s: frames sent by each, and collisions.
        let contest = |first: ChannelAccess, second: ChannelAccess| {
            let mut m = Medium::new(quiet(Propagation::default()), 11);
            let a = m.add_station(Position::default());
            let b = m.add_station(Position::default());
            assert!(m.set_access(a, first) && m.set_access(b, second));
            for _ in 0..900 {
                m.submit(at(0), a, &[0u8; 200]);
                m.submit(at(0), b, &[0u8; 200]);
            }
            m.advance(at(250_000));
            let sent = |s| m.station_stats(s).map_or(0, |x| x.transmitted);
            (sent(a), sent(b), m.stats().collided)
        };
        let (voice, best_effort, collided) = contest(vo, be);
        assert!(voice < 900, "still saturated");
        assert!(
            voice > 5 * best_effort && best_effort > 0,
            "{voice} {best_effort}"
        );
        // Same-slot collisions happen (VO's AIFS + 1 slot is BE's AIFS), but rarely.
        assert!(
            collided < (voice + best_effort) / 5,
            "{voice} {best_effort} {collided}"
        );
        let (one, other, _) = contest(be, be);
        assert!(one.abs_diff(other) < (one + other) / 10, "{one} {other}");
        let mut empty = Medium::new(MediumConfig::default(), 1);
        assert!(!empty.set_access(StationId(0), ChannelAccess::Dcf));
    }

    #[test]
    fn same_seed_same_bytes() {
        let run = |seed| {
            let config = MediumConfig {
                propagation: Propagation::indoor_5ghz(),
                loss: LossConfig {
                    iid: 0.02,
                    bursts: Some(GilbertElliott::from_mean(0.02, 3.0)),
                },
                ..MediumConfig::default()
            };
            let mut m = Medium::new(config, seed);
            let s: Vec<_> = (0..6)
                .map(|i| m.add_station(Position::new(f64::from(i) * 9.0, 0.0)))
                .collect();
            let mut out = Vec::new();
            for k in 0..300u64 {
                let t = k * 13_331;
                m.advance(at(t));
                out.extend(std::iter::from_fn(|| m.poll_delivery()).map(|d| format!("{d:?}")));
                let who = s[(k % 6) as usize];
                for _ in 0..3 {
                    m.submit(at(t), who, &k.to_le_bytes());
                }
            }
            out.extend(drain(&mut m).iter().map(|d| format!("{d:?}")));
            out.push(format!("{:?}", m.stats()));
            out.join("\n")
        };
        assert_eq!(run(5), run(5));
        assert_ne!(run(5), run(6));
    }
}
