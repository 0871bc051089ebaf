//! `covis-air`: the real-time hub. Daemons on 127.0.0.1 send their datagrams to the hub in a
//! small envelope naming the node; the hub runs the same [`Medium`] on the wall clock and
//! delivers each surviving datagram to every receiver, stamped with its arrival time.
//!
//! The envelope (`covis_contract::air`) is the contract's; this module is the hub behind
//! it. A node's receive address is the source address that registered it (its first DATA or
//! HELLO): a daemon sends from the socket it receives on. While that address is live (heard
//! within [`BINDING_TTL`]) DATA or HELLO naming the node from any other address is refused
//! and counted in `address_refused`, so that another local process cannot take over its
//! deliveries; once it has been silent that long (its daemon exited), the next address to
//! speak for the node takes it over (a restarted daemon). A node first named by POSITION
//! exists (and can be moved) before its daemon starts, with no address yet. The hub is an
//! emulator, not a security boundary: any local process can still send POSITION or claim a
//! node id nobody holds. Envelopes naming a new node past the hub's maximum (default
//! [`DEFAULT_MAX_NODES`]) are counted in `too_many_nodes` and dropped. Anything else that is
//! not a valid envelope is counted in `bad_envelopes` and dropped.
//!
//! # Invariants
//! [`Hub`] is pure (time passed in, no IO), so it is tested like the medium; [`serve`] is the
//! only code here that reads a clock or touches a socket. An envelope is handed to the model
//! at the time the hub received it (never earlier than the model's clock). Lateness is the wall-clock time at
//! which a DELIVER leaves the hub minus the arrival time the model gave it.

use std::collections::HashMap;
use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering as AtomicOrdering};
use std::sync::{mpsc, Arc};
use std::time::Duration;

use covis_protocol::{Instant, MicrosHistogram};

use crate::channel::Position;
use covis_contract::air::{encode_stats_reply, Deliver, Envelope, DELIVER_HEADER_LEN};
use covis_protocol::airtime::MAX_MSDU_UDP_PAYLOAD;

use crate::medium::{Medium, MediumConfig, StationId};

/// Hub lateness is kept in 1 us bins up to 1 s.
const LATENESS_CEILING_US: usize = 1_000_000;

/// The hub's counters.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct HubStats {
    /// Envelopes received, valid or not.
    pub envelopes: u64,
    /// Envelopes counted and dropped as invalid.
    pub bad_envelopes: u64,
    /// DATA envelopes handed to the medium.
    pub datagrams_in: u64,
    /// DELIVER envelopes produced.
    pub deliveries: u64,
    /// Deliveries dropped because the receiver's address is not known yet.
    pub no_address: u64,
    /// DELIVER envelopes whose send failed.
    pub send_errors: u64,
    /// Envelopes naming a new node when the hub already has its maximum.
    pub too_many_nodes: u64,
    /// DATA and HELLO refused: they name a node bound to another, live address.
    pub address_refused: u64,
}

/// A node's address binding lasts while the address is heard at least this often: a live
/// daemon sends HELLO every second and DATA at its rate, so twice the HELLO period.
pub const BINDING_TTL: Duration = Duration::from_secs(2);

/// Default most nodes a hub accepts: the medium's link table grows with the square.
pub const DEFAULT_MAX_NODES: usize = 256;

struct HubNode {
    station: StationId,
    /// The address bound to the node, and when it was last heard.
    addr: Option<(SocketAddr, Instant)>,
}

/// The hub's state: the medium, the node registry and the counters. Pure; see [`serve`].
pub struct Hub {
    medium: Medium,
    nodes: HashMap<u32, HubNode>,
    /// Node id of each station, by station index.
    node_of: Vec<u32>,
    stats: HubStats,
    lateness: MicrosHistogram,
    max_nodes: usize,
}

/// One DELIVER to send: where to, the envelope, and when the model says it arrived.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Outgoing {
    /// The receiver's address.
    pub to: SocketAddr,
    /// The model's arrival time (hub clock).
    pub due: Instant,
    /// The sending node.
    pub from: u32,
    /// The datagram.
    pub datagram: Arc<[u8]>,
}

impl Hub {
    /// A hub over a medium with `config` and `seed`, with no nodes yet, accepting at most
    /// `max_nodes` nodes.
    pub fn new(config: MediumConfig, seed: u64, max_nodes: usize) -> Hub {
        Hub {
            medium: Medium::new(config, seed),
            nodes: HashMap::new(),
            node_of: Vec::new(),
            stats: HubStats::default(),
            lateness: MicrosHistogram::new(LATENESS_CEILING_US),
            max_nodes,
        }
    }

    /// The node's entry, created if there is room; None (counted) if the hub is full.
    fn node(&mut self, node: u32) -> Option<&mut HubNode> {
        if !self.nodes.contains_key(&node) {
            if self.nodes.len() >= self.max_nodes {
                self.stats.too_many_nodes += 1;
                return None;
            }
            self.node_of.push(node);
            let station = self.medium.add_station(Position::default());
            self.nodes.insert(
                node,
                HubNode {
                    station,
                    addr: None,
                },
            );
        }
        self.nodes.get_mut(&node)
    }

    /// The node's station, with `from` bound as its address (or the binding refreshed);
    /// `None` (counted) if the hub is full or the node is bound to another live address.
    fn bind(&mut self, now: Instant, node: u32, from: SocketAddr) -> Option<StationId> {
        let n = self.node(node)?;
        match n.addr {
            Some((bound, heard))
                if bound != from && now.saturating_duration_since(heard) < BINDING_TTL =>
            {
                self.stats.address_refused += 1;
                None
            }
            _ => {
                n.addr = Some((from, now));
                Some(n.station)
            }
        }
    }

    /// Handles one envelope received at `now` from `from`. Returns a reply to send back, if
    /// any (only for STATS).
    pub fn handle(&mut self, now: Instant, from: SocketAddr, bytes: &[u8]) -> Option<Vec<u8>> {
        self.medium.advance(now);
        self.stats.envelopes += 1;
        match Envelope::parse(bytes) {
            None => self.stats.bad_envelopes += 1,
            Some(Envelope::Data { node, datagram }) => {
                if let Some(station) = self.bind(now, node, from) {
                    self.stats.datagrams_in += 1;
                    self.medium.submit(now, station, datagram);
                }
            }
            Some(Envelope::Hello { node }) => {
                let _ = self.bind(now, node, from);
            }
            Some(Envelope::Position { node, x, y }) => {
                if let Some(station) = self.node(node).map(|n| n.station) {
                    self.medium.set_position(station, Position::new(x, y));
                }
            }
            Some(Envelope::Stats) => {
                return Some(encode_stats_reply(&self.report()));
            }
        }
        None
    }

    /// Runs the medium up to `now`.
    pub fn advance(&mut self, now: Instant) {
        self.medium.advance(now);
    }

    /// When the medium next needs [`Hub::advance`].
    pub fn poll_timeout(&self) -> Option<Instant> {
        self.medium.poll_timeout()
    }

    /// When the next DELIVER can become due (see [`Medium::next_frame_end`]).
    pub fn next_frame_end(&self) -> Option<Instant> {
        self.medium.next_frame_end()
    }

    /// The next DELIVER to send, one per (datagram, receiver) that survived the medium.
    pub fn poll_outgoing(&mut self) -> Option<Outgoing> {
        loop {
            let d = self.medium.poll_delivery()?;
            let receiver = self.node_of.get(d.to.0 as usize).copied();
            let Some(to) = receiver
                .and_then(|r| self.nodes.get(&r))
                .and_then(|n| n.addr.map(|(addr, _)| addr))
            else {
                self.stats.no_address += 1;
                continue;
            };
            self.stats.deliveries += 1;
            return Some(Outgoing {
                to,
                due: d.at,
                from: self
                    .node_of
                    .get(d.from.0 as usize)
                    .copied()
                    .unwrap_or(u32::MAX),
                datagram: d.payload,
            });
        }
    }

    /// Records that a DELIVER due at `due` left the hub at `sent`.
    pub fn record_sent(&mut self, due: Instant, sent: Instant, ok: bool) {
        self.lateness.record(duration_us(sent - due));
        self.stats.send_errors += u64::from(!ok);
    }

    /// The counters.
    pub fn stats(&self) -> &HubStats {
        &self.stats
    }

    /// The lateness histogram.
    pub fn lateness(&self) -> &MicrosHistogram {
        &self.lateness
    }

    /// The medium (for its counters).
    pub fn medium(&self) -> &Medium {
        &self.medium
    }

    /// All counters as `key=value` lines: the hub's and the medium's, then per node
    /// `node.ID.transmitted` (frames it put on the air) and `node.ID.collided` (those that
    /// collided at one or more receivers).
    pub fn report(&self) -> String {
        let mut text = self.totals();
        for (station, node) in self.node_of.iter().enumerate() {
            let st = self
                .medium
                .station_stats(StationId(station as u32))
                .copied()
                .unwrap_or_default();
            text.push_str(&format!(
                "node.{node}.transmitted={}\nnode.{node}.collided={}\n",
                st.transmitted, st.collided
            ));
        }
        text
    }

    fn totals(&self) -> String {
        let s = &self.stats;
        let m = self.medium.stats();
        let l = &self.lateness;
        format!(
            "nodes={}\nenvelopes={}\nbad_envelopes={}\ntoo_many_nodes={}\naddress_refused={}\n\
             datagrams_in={}\ndeliveries={}\nno_address={}\nsend_errors={}\ntransmissions={}\n\
             collided={}\n\
             lateness_samples={}\nlateness_p50_us={}\nlateness_p99_us={}\nlateness_max_us={}\n",
            self.nodes.len(),
            s.envelopes,
            s.bad_envelopes,
            s.too_many_nodes,
            s.address_refused,
            s.datagrams_in,
            s.deliveries,
            s.no_address,
            s.send_errors,
            m.transmissions,
            m.collided,
            l.count(),
            l.quantile(0.5),
            l.quantile(0.99),
            l.max(),
        )
    }
}

fn duration_us(d: Duration) -> u64 {
    u64::try_from(d.as_micros()).unwrap_or(u64::MAX)
}

/// Default of [`serve`]'s `spin_us`: the loop sleeps on its inbox until this long before the
/// next frame end, then polls, because waking from a futex wait on a loaded host is late by
/// up to hundreds of microseconds. Events that deliver nothing (channel accesses) are slept
/// to without polling: their lateness does not change the model's schedule.
pub const DEFAULT_SPIN_US: u64 = 500;

/// Envelopes the reader thread may hold for the relay thread.
const INBOX_CAPACITY: usize = 4096;

/// Runs the hub on `socket` on the wall clock until `until` has passed (forever if None).
/// The hub's clock is microseconds since this call.
///
/// A reader thread blocks on the socket and stamps each envelope on arrival (socket timeouts
/// are only jiffy-precise); this thread keeps the model's schedule and sends the DELIVERs.
pub fn serve(
    socket: &UdpSocket,
    hub: &mut Hub,
    until: Option<Duration>,
    spin_us: u64,
) -> io::Result<()> {
    let start = std::time::Instant::now();
    let clock = move || Instant::from_micros(duration_us(start.elapsed()));
    let reader_socket = socket.try_clone()?;
    reader_socket.set_read_timeout(Some(Duration::from_millis(100)))?;
    let stop = Arc::new(AtomicBool::new(false));
    // Bounded: if the relay falls behind, the reader blocks and the kernel's socket buffer
    // drops the excess, so a flood cannot grow the hub's memory.
    let (tx, inbox) = mpsc::sync_channel::<(Instant, SocketAddr, Vec<u8>)>(INBOX_CAPACITY);
    let reader = {
        let stop = Arc::clone(&stop);
        std::thread::spawn(move || -> io::Result<()> {
            let mut buf = vec![0u8; 65_536];
            while !stop.load(AtomicOrdering::Relaxed) {
                match reader_socket.recv_from(&mut buf) {
                    Ok((len, from)) => {
                        if tx.send((clock(), from, buf[..len].to_vec())).is_err() {
                            return Ok(());
                        }
                    }
                    Err(e)
                        if matches!(
                            e.kind(),
                            io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                        ) => {}
                    // ICMP port unreachable from an earlier send to a daemon that exited.
                    Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => {}
                    Err(e) => return Err(e),
                }
            }
            Ok(())
        })
    };
    let result = relay(socket, hub, until, spin_us, clock, &inbox);
    stop.store(true, AtomicOrdering::Relaxed);
    drop(inbox);
    let read = reader
        .join()
        .unwrap_or_else(|_| Err(io::Error::other("hub reader panicked")));
    result.and(read)
}

fn relay(
    socket: &UdpSocket,
    hub: &mut Hub,
    until: Option<Duration>,
    spin_us: u64,
    clock: impl Fn() -> Instant,
    inbox: &mpsc::Receiver<(Instant, SocketAddr, Vec<u8>)>,
) -> io::Result<()> {
    let mut out = Vec::with_capacity(MAX_MSDU_UDP_PAYLOAD + DELIVER_HEADER_LEN);
    let end = until.map_or(u64::MAX, duration_us);
    loop {
        let now = clock();
        if now.as_micros() >= end {
            return Ok(());
        }
        hub.advance(now);
        while let Some(o) = hub.poll_outgoing() {
            Deliver {
                from: o.from,
                arrival_us: o.due.as_micros(),
                datagram: &o.datagram,
            }
            .encode_into(&mut out);
            let ok = socket.send_to(&out, o.to).is_ok();
            hub.record_sent(o.due, clock(), ok);
        }
        let next = hub.poll_timeout().map_or(end, Instant::as_micros).min(end);
        let delivers = hub.next_frame_end().map(Instant::as_micros) == Some(next);
        let margin = if delivers { spin_us } else { 0 };
        let wait = next.saturating_sub(clock().as_micros());
        let got = if wait > margin {
            match inbox.recv_timeout(Duration::from_micros((wait - margin).min(100_000))) {
                Ok(m) => Some(m),
                Err(mpsc::RecvTimeoutError::Timeout) => None,
                Err(mpsc::RecvTimeoutError::Disconnected) => return Ok(()),
            }
        } else {
            match inbox.try_recv() {
                Ok(m) => Some(m),
                Err(mpsc::TryRecvError::Empty) => {
                    std::hint::spin_loop();
                    None
                }
                Err(mpsc::TryRecvError::Disconnected) => return Ok(()),
            }
        };
        if let Some((at, from, bytes)) = got {
            if let Some(reply) = hub.handle(at, from, &bytes) {
                // Best effort: a STATS asker that went away is no error of the hub's.
                let _ = socket.send_to(&reply, from);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::host::HostConfig;
    use covis_contract::air::{KIND_DATA, KIND_HELLO, KIND_POSITION, KIND_STATS, MAGIC};

    fn addr(port: u16) -> SocketAddr {
        SocketAddr::from(([127, 0, 0, 1], port))
    }

    #[test]
    fn hub_relays_moves_and_counts() {
        let config = MediumConfig {
            host: HostConfig::ideal(),
            propagation: crate::Propagation::indoor_5ghz(),
            ..MediumConfig::default()
        };
        let mut hub = Hub::new(config, 1, 8);
        let t = Instant::from_micros;
        for node in [1u32, 2, 3] {
            assert!(hub
                .handle(
                    t(0),
                    addr(9000 + node as u16),
                    &Envelope::Hello { node }.encode()
                )
                .is_none());
        }
        let far = Envelope::Position {
            node: 3,
            x: 1000.0,
            y: 0.0,
        };
        hub.handle(t(10), addr(1), &far.encode());
        hub.handle(t(20), addr(1), b"garbage");
        let data = Envelope::Data {
            node: 1,
            datagram: b"embedding",
        };
        hub.handle(t(100), addr(9001), &data.encode());
        hub.advance(t(1_000_000));
        let out: Vec<Outgoing> = std::iter::from_fn(|| hub.poll_outgoing()).collect();
        assert_eq!(out.len(), 1, "node 3 is out of range");
        assert_eq!(
            (out[0].to, out[0].from, &*out[0].datagram),
            (addr(9002), 1, &b"embedding"[..])
        );
        assert!(out[0].due > t(100));
        hub.record_sent(out[0].due, out[0].due + Duration::from_micros(42), true);
        let reply = hub
            .handle(t(2_000_000), addr(5), &Envelope::Stats.encode())
            .unwrap_or_default();
        let text = String::from_utf8_lossy(&reply[5..]).to_string();
        for line in [
            "nodes=3",
            "bad_envelopes=1",
            "deliveries=1",
            "lateness_p99_us=42",
        ] {
            assert!(text.contains(line), "{text}");
        }
    }

    #[test]
    fn a_node_stays_bound_to_its_first_address_while_it_is_heard() {
        let config = MediumConfig {
            host: HostConfig::ideal(),
            ..MediumConfig::default()
        };
        let mut hub = Hub::new(config, 1, 8);
        let t = Instant::from_micros;
        let (owner, thief, other) = (addr(9001), addr(6666), addr(9002));
        hub.handle(t(0), owner, &Envelope::Hello { node: 1 }.encode());
        hub.handle(t(0), other, &Envelope::Hello { node: 2 }.encode());
        // Another socket claims node 1 by HELLO and by DATA: both refused.
        hub.handle(t(1_000), thief, &Envelope::Hello { node: 1 }.encode());
        let forged = Envelope::Data {
            node: 1,
            datagram: b"forged",
        };
        hub.handle(t(2_000), thief, &forged.encode());
        assert_eq!(hub.stats().address_refused, 2);
        assert_eq!(hub.stats().datagrams_in, 0);
        // Node 2's datagram still reaches node 1 at its own address.
        let data = Envelope::Data {
            node: 2,
            datagram: b"real",
        };
        hub.handle(t(3_000), other, &data.encode());
        hub.advance(t(500_000));
        let out: Vec<Outgoing> = std::iter::from_fn(|| hub.poll_outgoing()).collect();
        assert_eq!(out.len(), 1);
        assert_eq!((out[0].to, &*out[0].datagram), (owner, &b"real"[..]));
        // The owner keeps its binding alive by speaking (here, 1.9 s later, within the TTL
        // of its last HELLO): the thief is still refused just under 2 s after that.
        hub.handle(t(1_900_000), owner, &Envelope::Hello { node: 1 }.encode());
        hub.handle(t(3_899_000), thief, &Envelope::Hello { node: 1 }.encode());
        assert_eq!(hub.stats().address_refused, 3);
        // Silent for BINDING_TTL (its daemon exited): a new address (a restart) takes over.
        let restarted = addr(9003);
        hub.handle(
            t(3_900_000),
            restarted,
            &Envelope::Hello { node: 1 }.encode(),
        );
        assert_eq!(hub.stats().address_refused, 3);
        hub.handle(t(3_901_000), other, &data.encode());
        hub.advance(t(4_500_000));
        let out: Vec<Outgoing> = std::iter::from_fn(|| hub.poll_outgoing()).collect();
        assert_eq!(out.iter().map(|o| o.to).collect::<Vec<_>>(), [restarted]);
        // And now the old address is the stranger.
        hub.handle(t(4_600_000), owner, &Envelope::Hello { node: 1 }.encode());
        assert_eq!(hub.stats().address_refused, 4);
        assert!(hub.report().contains("address_refused=4\n"));
        // Node 2 put its two datagrams on the air, node 1 none (its HELLOs are not frames).
        let report = hub.report();
        assert!(
            report.contains("node.2.transmitted=2\nnode.2.collided=0\n"),
            "{report}"
        );
        assert!(report.contains("node.1.transmitted=0\n"), "{report}");
    }

    #[test]
    fn random_bytes_never_panic() {
        let mut rng = crate::rng::Rng::new(11);
        let mut hub = Hub::new(MediumConfig::default(), 1, DEFAULT_MAX_NODES);
        for k in 0..20_000u64 {
            let len = rng.below_u64(40) as usize;
            let mut bytes: Vec<u8> = (0..len).map(|_| rng.next_u64() as u8).collect();
            if k % 2 == 0 && len >= 5 {
                bytes[..4].copy_from_slice(&MAGIC);
                bytes[4] = [KIND_DATA, KIND_HELLO, KIND_POSITION, KIND_STATS][k as usize / 2 % 4];
            }
            let _ = Deliver::parse(&bytes);
            hub.handle(Instant::from_micros(k), addr(1), &bytes);
        }
        hub.advance(Instant::from_micros(10_000_000));
        while hub.poll_outgoing().is_some() {}
        assert!(hub.stats().bad_envelopes > 10_000);
        assert!(hub.stats().too_many_nodes > 0);
        assert_eq!(hub.medium().station_count(), DEFAULT_MAX_NODES);
    }
}
