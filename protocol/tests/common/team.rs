//! A team of endpoints on an ideal broadcast channel (every datagram reaches every other
//! linked node after its airtime plus a random host delay, the first of a burst sent at
//! once and the others each after DIFS, received at its arrival time; no collisions), with
//! drifting
//! clocks at arbitrary origins, in virtual time: for tests of time sync and scheduling.

use covis_protocol::airtime::Phy;
use covis_protocol::rng::Rng;
use covis_protocol::wire::{Header, ScheduleBlock};
use covis_protocol::{Endpoint, EndpointConfig, Event, Identity, Instant, NodeId, SchedulerKind};

use super::{covis_embedding_at, endpoint_with, key};

/// The key every team member holds.
pub const TEAM_KEY: u8 = 2;

/// Microseconds of true time per tick.
pub const STEP_US: u64 = 100;

/// The camera period (15 Hz) in microseconds.
pub const PERIOD_US: u64 = 66_667;

/// One endpoint and its clock.
pub struct Node {
    /// The endpoint.
    pub ep: Endpoint,
    /// Local time at true time 0, in microseconds.
    pub origin_us: f64,
    /// Clock rate error (1e-6 is 1 ppm fast).
    pub drift: f64,
    /// `PeerLost` events seen for the team's own members (not for ids a test forged).
    pub peers_lost: u64,
}

impl Node {
    /// The node's local time at true time `t`.
    pub fn local(&self, t: u64) -> Instant {
        Instant::from_micros((self.origin_us + t as f64 * (1.0 + self.drift)) as u64)
    }

    /// The node's network time at true time `t`.
    pub fn network_time(&self, t: u64) -> u64 {
        self.ep.network_time(self.local(t))
    }
}

/// The default configuration with the TDMA scheduler.
pub fn tdma() -> EndpointConfig {
    EndpointConfig {
        scheduler: SchedulerKind::Tdma,
        ..EndpointConfig::default()
    }
}

/// `n` nodes with the configuration `config(i)` each, and the channel between them.
pub struct Team {
    /// The members, node id i + 1 each.
    pub nodes: Vec<Node>,
    /// Whether the link is a wire: no airtime between stamping and reception.
    pub wired: bool,
    rng: Rng,
    in_flight: Vec<(u64, usize, Vec<u8>)>,
    /// True time in microseconds.
    pub t: u64,
    /// The member whose datagrams are kept in [`Team::tapped`], if any.
    pub tap: Option<usize>,
    /// What the tapped member sent, with the true time it went out, in order.
    pub tapped: Vec<(u64, Vec<u8>)>,
}

impl Team {
    /// `n` nodes with random clock origins (up to 1000 s) and drifts (+-20 ppm).
    pub fn new(n: usize, seed: u64, config: impl Fn(usize) -> EndpointConfig) -> Team {
        let mut rng = Rng::new(seed);
        let nodes = (0..n)
            .map(|i| {
                let origin_us = rng.below_u64(1_000_000_000) as f64;
                let drift = (rng.f64() - 0.5) * 40e-6;
                let ep = endpoint_with(i as u32 + 1, rng.next_u64(), key(TEAM_KEY), config(i));
                Node {
                    ep,
                    origin_us,
                    drift,
                    peers_lost: 0,
                }
            })
            .collect();
        Team {
            nodes,
            wired: false,
            rng,
            in_flight: Vec::new(),
            t: 0,
            tap: None,
            tapped: Vec::new(),
        }
    }

    /// Boots every member afresh at the current true time with `config(i)`: its endpoint is
    /// created at its own local time then, so it listens before it picks (the endpoints of
    /// [`Team::new`] are created at local time 0, long before their clocks' origins, and
    /// pick at their first timeout).
    pub fn boot_together(&mut self, config: impl Fn(usize) -> EndpointConfig) {
        for i in 0..self.nodes.len() {
            self.restart(i, config(i));
        }
    }

    /// Restarts member `i` at the current true time with `config`: a new endpoint (a new
    /// boot epoch) created at its local time now, which listens before it picks.
    pub fn restart(&mut self, i: usize, config: EndpointConfig) {
        let identity = Identity {
            node_id: NodeId(i as u32 + 1),
            boot_epoch: self.rng.next_u64(),
            auth: key(TEAM_KEY),
        };
        let node = &mut self.nodes[i];
        let (now, seed) = (node.local(self.t), self.rng.next_u64());
        node.ep = Endpoint::new(config, identity, seed, now).expect("valid config");
    }

    /// Delivers `datagram` to every active node at true time `at`.
    pub fn broadcast(&mut self, at: u64, datagram: &[u8]) {
        for j in 0..self.nodes.len() {
            self.send(at, j, datagram);
        }
    }

    /// Delivers `datagram` to node `to` alone, if active, at true time `at`.
    pub fn send(&mut self, at: u64, to: usize, datagram: &[u8]) {
        self.in_flight.push((at, to, datagram.to_vec()));
    }

    /// Runs until true time `until`: node i runs once `active(t, i)` and hears node j while
    /// `linked(t, i, j)`; every node publishes at 15 Hz. `each_ms` runs once a millisecond.
    pub fn run(
        &mut self,
        until: u64,
        active: impl Fn(u64, usize) -> bool,
        linked: impl Fn(u64, usize, usize) -> bool,
        mut each_ms: impl FnMut(&mut Team),
    ) {
        let phy = Phy::default();
        let mut buf = vec![0u8; 1400];
        let n = self.nodes.len();
        while self.t < until {
            let t = self.t;
            let (mut due, rest): (Vec<_>, Vec<_>) = std::mem::take(&mut self.in_flight)
                .into_iter()
                .partition(|d| d.0 <= t);
            self.in_flight = rest;
            // Each is received at its arrival time, not at the step's: time sync sees the
            // true delay (in arrival order, so that each node's time only moves forward).
            due.sort_by_key(|d| d.0);
            for (at, to, d) in due.into_iter().filter(|d| active(t, d.1)) {
                let now = self.nodes[to].local(at);
                self.nodes[to].ep.handle_datagram(now, &d);
            }
            for i in (0..n).filter(|&i| active(t, i)) {
                let node = &mut self.nodes[i];
                let now = node.local(t);
                if t % PERIOD_US < STEP_US {
                    let capture = node.ep.network_time(now);
                    node.ep
                        .publish(now, covis_embedding_at(t / PERIOD_US, capture))
                        .expect("publish");
                }
                if node.ep.poll_timeout().is_some_and(|d| d <= now) {
                    node.ep.handle_timeout(now);
                }
                // Frames leave one after another, after up to 300 us host delay: the first at
                // once (the medium is idle: immediate access), each further one after DIFS;
                // each takes its airtime.
                let mut at = t + self.rng.below_u64(300);
                let mut first = true;
                while let Some(len) = node.ep.poll_transmit(now, &mut buf) {
                    if !self.wired {
                        let wait = if first { 0 } else { phy.difs_us() };
                        at += wait + phy.udp_airtime_us(len);
                    }
                    first = false;
                    if self.tap == Some(i) {
                        self.tapped.push((at, buf[..len].to_vec()));
                    }
                    for j in (0..n).filter(|&j| j != i && active(t, j) && linked(t, i, j)) {
                        self.in_flight.push((at, j, buf[..len].to_vec()));
                    }
                }
                while let Some(e) = node.ep.poll_event() {
                    if matches!(e, Event::PeerLost { peer } if peer.0 as usize <= n) {
                        node.peers_lost += 1;
                    }
                }
            }
            if t.is_multiple_of(1000) {
                each_ms(self);
            }
            self.t += STEP_US;
        }
    }
}

/// A beacon from `node_id` (boot epoch 1, datagram `counter`) carrying `block`, sealed under
/// the team's key: what a key holder can send.
pub fn beacon(node_id: u32, counter: u64, block: &ScheduleBlock) -> Vec<u8> {
    let header = Header::sealed_beacon(node_id, 1, counter);
    let mut body = vec![0u8; block.wire_len()];
    block
        .emit(&mut body)
        .expect("the buffer is the block's length");
    let mut out = vec![0u8; 1400];
    let len = covis_protocol::auth::write_datagram(&key(TEAM_KEY), &header, &body, &mut out)
        .expect("room for the beacon");
    out.truncate(len);
    out
}
