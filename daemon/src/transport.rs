//! Transports: UDP broadcast or multicast on a named interface, or the `covis-air` hub.
//!
//! Sockets are made with socket2: address reuse, SO_BROADCAST, SO_BINDTODEVICE where
//! permitted (kernels before 5.7 require CAP_NET_RAW for it; where it fails the socket stays
//! unbound and a warning says why: the interface missing, or the capability), buffer sizes,
//! optional IP TOS and SO_PRIORITY, non-blocking. Own looped-back datagrams arrive like any
//! other and are dropped by the endpoint (`own_datagram`). On the air transport only DELIVERs from the hub's address (`air_hub`) are datagrams.
//!
//! Broadcast and multicast datagrams are never fragmented (IP_PMTUDISC_DO): a
//! `protocol.max_datagram_payload` the interface's MTU cannot carry whole refuses the start,
//! and a datagram that meets a smaller MTU later (the MTU lowered while running) fails to
//! send, counted in `transport_errors.send`, with a warning naming the MTU.

use std::io;
use std::net::{IpAddr, Ipv4Addr, SocketAddr, SocketAddrV4, UdpSocket};
use std::os::fd::{AsRawFd, RawFd};

use std::ops::Range;

use covis_contract::air::{Deliver, Envelope, DELIVER_HEADER_LEN};
use covis_protocol::airtime::IPV4_UDP_HEADER_BYTES;
use socket2::{Domain, Protocol, Socket, Type};

use crate::config::range::MAX_DATAGRAM_PAYLOAD;
use crate::config::{Config, TransportKind};
use crate::sys;

/// What one datagram read by [`Transport::recv_batch`] is.
#[derive(Clone, Debug, PartialEq, Eq)]
#[must_use]
pub enum Received {
    /// A covis datagram, at this range of what was read.
    Datagram(Range<usize>),
    /// On the air transport, anything but a DELIVER from the hub's address: another
    /// envelope, or any bytes from another socket (counted by the caller as
    /// `bad_envelopes`).
    BadEnvelope,
}

/// Why an interface with this `mtu` cannot carry datagrams of `max_payload` bytes whole, if
/// it cannot: what to raise it to, or to set the payload to on every robot instead.
pub fn mtu_refusal(interface: &str, max_payload: usize, mtu: usize) -> Option<String> {
    let needed = max_payload + IPV4_UDP_HEADER_BYTES;
    let instead = match mtu.checked_sub(IPV4_UDP_HEADER_BYTES) {
        Some(fits) if fits as u64 >= MAX_DATAGRAM_PAYLOAD.min => {
            format!(" or set max_datagram_payload to at most {fits} on every robot")
        }
        _ => String::new(),
    };
    (needed > mtu).then(|| {
        format!(
            "protocol.max_datagram_payload = {max_payload} needs an MTU of at least {needed} \
             on {interface:?}, which has {mtu}: raise it (`ip link set dev {interface} mtu \
             {needed}`, or MTU in the cell's conf; docs/deployment.md){instead}"
        )
    })
}

/// Refuses a `max_payload` the interface's MTU cannot carry whole; fails if the MTU cannot
/// be read.
fn check_mtu(interface: &str, max_payload: usize) -> io::Result<()> {
    let unknown = || io::Error::other(format!("interface {interface:?}: the kernel shows no MTU"));
    let mtu = sys::interface_mtu(interface)?.ok_or_else(unknown)?;
    match mtu_refusal(interface, max_payload, mtu) {
        Some(why) => Err(io::Error::new(io::ErrorKind::InvalidInput, why)),
        None => Ok(()),
    }
}

/// The socket and where datagrams go.
pub struct Transport {
    kind: TransportKind,
    socket: UdpSocket,
    dest: SocketAddr,
    interface: Option<String>,
    max_payload: usize,
    node_id: u32,
    /// The interface's address as last seen (broadcast and multicast).
    pub interface_addr: Option<sys::InterfaceAddr>,
    /// Why SO_BINDTODEVICE was not applied, if it was not.
    pub bind_warning: Option<String>,
    out: Vec<u8>,
}

fn setup_socket(config: &Config) -> io::Result<(Socket, Option<String>)> {
    let s = Socket::new(Domain::IPV4, Type::DGRAM, Some(Protocol::UDP))?;
    // Broadcast and multicast share the team's port with whatever else listens on it. The
    // air transport binds port 0, and must not: with SO_REUSEADDR Linux may hand two
    // sockets the same ephemeral port, and the hub's DELIVERs for one daemon then reach
    // the other (which sees its own datagrams come back) while the first hears nothing.
    s.set_reuse_address(config.transport != TransportKind::Air)?;
    s.set_nonblocking(true)?;
    let o = &config.socket;
    // The kernel may clamp the sizes to net.core.{r,w}mem_max: not an error.
    let _ = s.set_recv_buffer_size(o.recv_buffer);
    let _ = s.set_send_buffer_size(o.send_buffer);
    if let Some(tos) = o.tos {
        s.set_tos_v4(u32::from(tos))?;
    }
    if let Some(prio) = o.priority {
        s.set_priority(prio)?;
    }
    let mut warning = None;
    if config.transport != TransportKind::Air && o.bind_to_device {
        if let Some(name) = &config.interface {
            if let Err(e) = s.bind_device(Some(name.as_bytes())) {
                warning = Some(bind_device_warning(name, &e, sys::interface_exists(name)));
            }
        }
    }
    Ok((s, warning))
}

/// The local address the kernel routes from towards `hub`: the air transport binds only
/// there (loopback for a hub on this machine, the facing interface for one on another host),
/// so the socket is reachable from no other network than the hub's.
fn source_ip_towards(hub: SocketAddr) -> io::Result<IpAddr> {
    if hub.ip().is_loopback() {
        return Ok(hub.ip());
    }
    // connect(2) on UDP sends nothing; it only picks the route and source address.
    let probe = std::net::UdpSocket::bind((Ipv4Addr::UNSPECIFIED, 0))?;
    probe
        .connect(hub)
        .map_err(|e| io::Error::new(e.kind(), format!("no route to the air hub {hub}: {e}")))?;
    Ok(probe.local_addr()?.ip())
}

/// Why SO_BINDTODEVICE on `name` failed, from the error and whether the interface exists
/// (the kernel says ENODEV for a missing one, EPERM without CAP_NET_RAW where it requires it).
pub fn bind_device_warning(name: &str, e: &io::Error, exists: bool) -> String {
    let why = if !exists {
        format!("interface {name} does not exist")
    } else if e.kind() == io::ErrorKind::PermissionDenied {
        "the capability CAP_NET_RAW is missing (the unit grants it: AmbientCapabilities=)".into()
    } else {
        e.to_string()
    };
    format!("SO_BINDTODEVICE {name}: {why}; receiving on all interfaces")
}

impl Transport {
    /// Opens the transport the configuration names; `node_id` tags air envelopes.
    pub fn open(config: &Config, node_id: u32) -> io::Result<Transport> {
        let (s, bind_warning) = setup_socket(config)?;
        sys::enable_reception_times(s.as_raw_fd())?;
        let max_payload = config.protocol.max_datagram_payload;
        let name = config.interface.as_deref().unwrap_or_default();
        if config.transport != TransportKind::Air {
            sys::set_dont_fragment(s.as_raw_fd())?;
            check_mtu(name, max_payload)?;
        }
        let mut interface_addr = None;
        let dest = match config.transport {
            TransportKind::Broadcast => {
                s.set_broadcast(true)?;
                s.bind(&SocketAddr::from((Ipv4Addr::UNSPECIFIED, config.port)).into())?;
                interface_addr = sys::interface_addr(name)?;
                let bcast = interface_addr.map_or(Ipv4Addr::BROADCAST, |a| a.broadcast);
                SocketAddr::from((bcast, config.port))
            }
            TransportKind::Multicast => {
                s.set_multicast_ttl_v4(1)?;
                s.set_multicast_loop_v4(true)?;
                s.bind(&SocketAddr::from((Ipv4Addr::UNSPECIFIED, config.port)).into())?;
                interface_addr = sys::interface_addr(name)?;
                let local = interface_addr.map_or(Ipv4Addr::UNSPECIFIED, |a| a.addr);
                s.set_multicast_if_v4(&local)?;
                s.join_multicast_v4(&config.multicast_group, &local)?;
                SocketAddr::from((config.multicast_group, config.port))
            }
            TransportKind::Air => {
                s.bind(&SocketAddr::new(source_ip_towards(config.air_hub)?, 0).into())?;
                config.air_hub
            }
        };
        let t = Transport {
            kind: config.transport,
            socket: s.into(),
            dest,
            interface: config.interface.clone(),
            max_payload,
            node_id,
            interface_addr,
            bind_warning,
            out: Vec::with_capacity(70_000),
        };
        if t.kind == TransportKind::Air {
            t.hello();
        }
        Ok(t)
    }

    /// The socket's fd, for polling.
    pub fn raw_fd(&self) -> RawFd {
        self.socket.as_raw_fd()
    }

    /// The local address.
    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    /// Where datagrams go.
    pub fn destination(&self) -> SocketAddr {
        self.dest
    }

    /// Registers our address with the air hub (sent at start and periodically).
    pub fn hello(&self) {
        if self.kind == TransportKind::Air {
            let hello = Envelope::Hello { node: self.node_id }.encode();
            let _ = self.socket.send_to(&hello, self.dest);
        }
    }

    /// Sends one datagram.
    pub fn send(&mut self, datagram: &[u8]) -> io::Result<()> {
        match self.kind {
            TransportKind::Air => {
                Envelope::Data {
                    node: self.node_id,
                    datagram,
                }
                .encode_into(&mut self.out);
                self.socket.send_to(&self.out, self.dest).map(drop)
            }
            _ => self
                .socket
                .send_to(datagram, self.dest)
                .map(drop)
                .map_err(|e| self.explain_send_error(e)),
        }
    }

    /// EMSGSIZE says what the interface's MTU is now (it was checked at the start), or that
    /// a route's is smaller. The text does not depend on the datagram, so that the caller
    /// warns once while it lasts.
    fn explain_send_error(&self, e: io::Error) -> io::Error {
        if e.raw_os_error() != Some(libc::EMSGSIZE) {
            return e;
        }
        let name = self.interface.as_deref().unwrap_or_default();
        let why = match sys::interface_mtu(name) {
            Ok(Some(mtu)) => mtu_refusal(name, self.max_payload, mtu).map_or_else(
                || format!("{name:?}'s MTU {mtu} is enough, so a route's is smaller (`ip route get {}`)", self.dest.ip()),
                |refusal| format!("{name:?}'s MTU is now {mtu}; {refusal}"),
            ),
            _ => format!("{name:?}'s MTU cannot be read"),
        };
        io::Error::other(format!("{e}: {why}"))
    }

    /// The most bytes one read must hold for a covis datagram of the configured
    /// `protocol.max_datagram_payload` on this transport (the air envelope's header included).
    pub fn read_capacity(&self) -> usize {
        match self.kind {
            TransportKind::Air => DELIVER_HEADER_LEN + self.max_payload,
            _ => self.max_payload,
        }
    }

    /// Reads what is waiting into `batch` (see [`sys::RecvBatch::recv`]): how many
    /// datagrams, 0 if none; or the socket's error. [`Transport::classify`] says what
    /// each is.
    pub fn recv_batch(&self, batch: &mut sys::RecvBatch) -> io::Result<usize> {
        batch.recv(self.socket.as_raw_fd())
    }

    /// What a datagram read from `from` is.
    pub fn classify(&self, read: &[u8], from: Option<SocketAddr>) -> Received {
        if self.kind != TransportKind::Air {
            return Received::Datagram(0..read.len());
        }
        // Only the hub delivers: any other local socket is a stranger.
        if from != Some(self.dest) {
            return Received::BadEnvelope;
        }
        match Deliver::parse(read) {
            Some(_) => Received::Datagram(DELIVER_HEADER_LEN..read.len()),
            None => Received::BadEnvelope,
        }
    }

    /// Re-reads the interface's address; returns a description of any change. The
    /// broadcast destination follows the address.
    pub fn refresh_interface(&mut self) -> Option<String> {
        let name = self.interface.as_deref()?;
        if self.kind == TransportKind::Air {
            return None;
        }
        let now = sys::interface_addr(name).ok().flatten();
        if now == self.interface_addr {
            return None;
        }
        let before = self.interface_addr;
        self.interface_addr = now;
        if self.kind == TransportKind::Broadcast {
            if let Some(a) = now {
                self.dest = SocketAddr::V4(SocketAddrV4::new(a.broadcast, self.dest.port()));
            }
        } else if let (TransportKind::Multicast, Some(a), SocketAddr::V4(group)) =
            (self.kind, now, self.dest)
        {
            let s = socket2::SockRef::from(&self.socket);
            let _ = s.set_multicast_if_v4(&a.addr);
            let _ = s.join_multicast_v4(group.ip(), &a.addr);
        }
        Some(format!(
            "interface {name}: {} -> {}",
            describe(before),
            describe(now)
        ))
    }
}

/// A short description of an interface's state for logs and status.
pub fn describe(a: Option<sys::InterfaceAddr>) -> String {
    match a {
        None => "no IPv4 address".into(),
        Some(a) => format!(
            "{} (broadcast {}, {})",
            a.addr,
            a.broadcast,
            if a.running { "up" } else { "down" }
        ),
    }
}

#[cfg(test)]
mod tests {
    use std::collections::HashSet;
    use std::path::Path;

    use super::*;

    /// Many air transports on one machine (a swarm run's daemons, next to everything else
    /// that binds port 0): every one gets a port of its own. With SO_REUSEADDR on them, a
    /// few hundred sockets shared ports (about 5 % of 3000 binds in a measurement here).
    #[test]
    fn every_air_transport_gets_a_port_of_its_own() {
        let config = Config::parse(
            "transport = \"air\"\nnode_id = 1\nair_hub = \"127.0.0.1:9\"\ninsecure = true\n",
            Path::new("t.toml"),
        )
        .unwrap();
        let transports: Vec<Transport> = (0..800)
            .map(|_| Transport::open(&config, 1).unwrap())
            .collect();
        let ports: HashSet<u16> = transports
            .iter()
            .map(|t| t.socket.local_addr().unwrap().port())
            .collect();
        assert_eq!(ports.len(), transports.len());
    }

    /// A broadcast transport on loopback (MTU 65536, which carries the largest payload): the
    /// socket never fragments; and what a refusal says (tests/tests/netns.rs refuses for
    /// real, on a veth).
    #[test]
    fn a_broadcast_socket_never_fragments_and_the_refusal_says_what_to_set() {
        assert_eq!(sys::interface_mtu("lo").unwrap(), Some(65536));
        assert_eq!(sys::interface_mtu("covis-none0").unwrap(), None);
        assert_eq!(sys::interface_mtu("").unwrap(), None);
        let config = Config::parse(
            "interface = \"lo\"\nport = 0\ninsecure = true\n[socket]\nbind_to_device = false\n\
             [protocol]\nmax_datagram_payload = 65507\n",
            Path::new("t.toml"),
        )
        .unwrap();
        let t = Transport::open(&config, 1).unwrap();
        let mut mode: libc::c_int = -1;
        let mut len = std::mem::size_of::<libc::c_int>() as libc::socklen_t;
        // SAFETY: `mode` and `len` outlive the call, which writes at most `len` bytes.
        let rc = unsafe {
            libc::getsockopt(
                t.raw_fd(),
                libc::IPPROTO_IP,
                libc::IP_MTU_DISCOVER,
                (&mut mode as *mut libc::c_int).cast(),
                &mut len,
            )
        };
        assert_eq!((rc, mode), (0, libc::IP_PMTUDISC_DO));
        // The refusal's arithmetic, at a radio's MTU:
        let why = mtu_refusal("wlan0", 1800, 1500).unwrap();
        assert!(why.contains("needs an MTU of at least 1828 on \"wlan0\", which has 1500"));
        assert!(why.contains("at most 1472 on every robot"), "{why}");
        assert!(mtu_refusal("wlan0", 1472, 1500).is_none());
        // An MTU below what covis's smallest payload needs suggests no payload.
        let why = mtu_refusal("wg0", 1400, 1040).unwrap();
        assert!(!why.contains("at most"), "{why}");
    }
}
