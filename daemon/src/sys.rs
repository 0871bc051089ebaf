//! Thin wrappers over the Linux calls the daemon needs: the monotonic clock, randomness,
//! precise waits (`ppoll` with nanosecond timeouts, a 1 ns timer slack, then a short spin),
//! an eventfd to wake the network thread, batched receives (`recvmmsg`) with the kernel's
//! reception times (`SO_TIMESTAMPNS`), interface addresses and MTUs, and the
//! don't-fragment socket option.

use std::io;
use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4, SocketAddrV6};
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};

/// CLOCK_MONOTONIC: the clock every protocol [`covis_protocol::Instant`] of the daemon, and
/// every `*_at_us` time of the local API, is on (the contract owns it).
pub use covis_contract::clock::{monotonic_ns, monotonic_us};
use covis_contract::clock::{realtime_ns, timespec_ns};
/// The operating system's CSPRNG (boot epochs, seeds, keys).
pub use covis_contract::keyfile::random_u64;

/// Sets the calling thread's timer slack to 1 ns, so that its timed waits end on time
/// (the default slack is 50 us).
pub fn set_precise_timer_slack() {
    // SAFETY: PR_SET_TIMERSLACK takes an unsigned long and affects only this thread.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong) };
}

/// Makes the calling thread SCHED_FIFO with `priority`.
pub fn set_realtime(priority: u8) -> io::Result<()> {
    let param = libc::sched_param {
        sched_priority: i32::from(priority),
    };
    // SAFETY: `param` is valid; thread 0 means the calling thread.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

/// Waits until `fds` are readable or `timeout_ns` have passed; returns the readable mask
/// (bit i for `fds[i]`). Interruptions count as a timeout.
pub fn wait_readable<const N: usize>(fds: [RawFd; N], timeout_ns: u64) -> u32 {
    let mut pfds = fds.map(|fd| libc::pollfd {
        fd,
        events: libc::POLLIN,
        revents: 0,
    });
    let ts = libc::timespec {
        tv_sec: (timeout_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (timeout_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: `pfds` is a valid array of N pollfds; `ts` is valid; no signal mask.
    let n = unsafe { libc::ppoll(pfds.as_mut_ptr(), N as libc::nfds_t, &ts, std::ptr::null()) };
    if n <= 0 {
        return 0;
    }
    pfds.iter()
        .enumerate()
        .filter(|(_, p)| p.revents != 0)
        .fold(0, |m, (i, _)| m | (1 << i))
}

/// Most datagrams one [`RecvBatch::recv`] reads.
pub const RECV_BATCH: usize = 16;

/// A kernel reception time further back than this from the read is not believed (the
/// wall clock was stepped between the two): the datagram gets the read time instead.
const MAX_RECEPTION_AGE_NS: u64 = 1_000_000_000;

/// Room for an `SCM_TIMESTAMPNS` control message (a 16-byte header and a timespec) and an
/// `SO_RXQ_OVFL` one (a header and a u32), in u64s so that the headers are aligned.
const CONTROL_WORDS: usize = 8;

/// Caller-owned buffers for up to [`RECV_BATCH`] datagrams read by one `recvmmsg` call,
/// each up to a fixed capacity, with their sources and reception times. A datagram longer
/// than the capacity is kept as its first capacity + 1 bytes (the extra byte zero): the
/// caller's length check then refuses it as oversized instead of handing on a silently cut
/// datagram.
///
/// Reception times are the kernel's (`SO_TIMESTAMPNS` on the socket, see
/// [`enable_reception_times`]), taken when the datagram reached the socket, so a datagram
/// read late still carries when it arrived. The kernel stamps CLOCK_REALTIME; each is moved
/// onto CLOCK_MONOTONIC by the two clocks' difference at the read, which a wall-clock step
/// between arrival and read would falsify: a time after the read, or more than a second
/// before it, is not believed, and the datagram carries `None` (its reader uses the read
/// time). The kernel turns stamping on in deferred work after the first socket asks for
/// it: a datagram received in the first moments after is stamped when read.
pub struct RecvBatch {
    data: Vec<u8>,
    slot_len: usize,
    lens: [usize; RECV_BATCH],
    sources: [Option<SocketAddr>; RECV_BATCH],
    arrivals_ns: [Option<u64>; RECV_BATCH],
    controls: [[u64; CONTROL_WORDS]; RECV_BATCH],
    read_ns: u64,
    /// The kernel's drop counter as last reported (it wraps at 2^32).
    kernel_drops_reported: u32,
    /// Drops counted from the reports since the batch was made, across wraps.
    kernel_drops: u64,
    count: usize,
}

impl RecvBatch {
    /// Buffers for datagrams of up to `capacity` bytes.
    pub fn new(capacity: usize) -> RecvBatch {
        let slot_len = capacity + 1;
        RecvBatch {
            data: vec![0; slot_len * RECV_BATCH],
            slot_len,
            lens: [0; RECV_BATCH],
            sources: [None; RECV_BATCH],
            arrivals_ns: [None; RECV_BATCH],
            controls: [[0; CONTROL_WORDS]; RECV_BATCH],
            read_ns: 0,
            kernel_drops_reported: 0,
            kernel_drops: 0,
            count: 0,
        }
    }

    /// Reads what `fd` (a non-blocking datagram socket) has waiting, at most
    /// [`RECV_BATCH`] datagrams, replacing what the batch held; returns how many (0: none
    /// waiting). Fewer than [`RECV_BATCH`] means the socket had no more at that moment.
    pub fn recv(&mut self, fd: RawFd) -> io::Result<usize> {
        self.count = 0;
        // SAFETY: all-zero bytes are valid for these plain C structs.
        let mut names: [libc::sockaddr_storage; RECV_BATCH] = unsafe { std::mem::zeroed() };
        let mut iovecs: [libc::iovec; RECV_BATCH] = unsafe { std::mem::zeroed() };
        let mut headers: [libc::mmsghdr; RECV_BATCH] = unsafe { std::mem::zeroed() };
        // Each datagram may fill its slot but one byte, which tells a cut one.
        for (i, chunk) in self.data.chunks_exact_mut(self.slot_len).enumerate() {
            iovecs[i] = libc::iovec {
                iov_base: chunk.as_mut_ptr().cast(),
                iov_len: self.slot_len - 1,
            };
            let h = &mut headers[i].msg_hdr;
            h.msg_name = (&mut names[i] as *mut libc::sockaddr_storage).cast();
            h.msg_namelen = std::mem::size_of::<libc::sockaddr_storage>() as libc::socklen_t;
            h.msg_iov = &mut iovecs[i];
            h.msg_iovlen = 1;
            h.msg_control = self.controls[i].as_mut_ptr().cast();
            h.msg_controllen = std::mem::size_of::<[u64; CONTROL_WORDS]>() as _;
        }
        // SAFETY: `headers` holds RECV_BATCH valid mmsghdrs whose name, iovec and control
        // pointers point into `names`, `iovecs`, `self.data` and `self.controls`, all alive
        // and unaliased for the call.
        let n = unsafe {
            libc::recvmmsg(
                fd,
                headers.as_mut_ptr(),
                RECV_BATCH as libc::c_uint,
                libc::MSG_DONTWAIT,
                std::ptr::null_mut(),
            )
        };
        if n < 0 {
            let e = io::Error::last_os_error();
            return match e.kind() {
                io::ErrorKind::WouldBlock | io::ErrorKind::Interrupted => Ok(0),
                _ => Err(e),
            };
        }
        for (i, h) in headers.iter().enumerate().take(n as usize) {
            let cut = h.msg_hdr.msg_flags & libc::MSG_TRUNC != 0;
            self.lens[i] = if cut {
                self.data[(i + 1) * self.slot_len - 1] = 0;
                self.slot_len
            } else {
                h.msg_len as usize
            };
            self.sources[i] = socket_addr(&names[i]);
        }
        let (read_ns, wall_read_ns) = clock_pair();
        self.read_ns = read_ns;
        for (i, h) in headers.iter().enumerate().take(n as usize) {
            // SAFETY: the kernel wrote `msg_controllen` bytes of control messages into
            // this header's own control buffer, which is still alive and unaliased.
            let (stamped, drops) = unsafe { control_messages(&h.msg_hdr) };
            if let Some(drops) = drops {
                self.note_kernel_drops(drops);
            }
            self.arrivals_ns[i] = stamped.and_then(|wall| arrival_ns(wall, wall_read_ns, read_ns));
        }
        self.count = n as usize;
        Ok(self.count)
    }

    /// CLOCK_MONOTONIC nanoseconds just after the last [`RecvBatch::recv`] returned.
    pub fn read_ns(&self) -> u64 {
        self.read_ns
    }

    /// Datagrams the kernel dropped because the socket's receive buffer was full, as of
    /// the latest datagram read that said (`SO_RXQ_OVFL`), since this batch was made: one
    /// batch reads one socket. Never decreases, also when the kernel's 32-bit counter wraps.
    pub fn kernel_drops(&self) -> u64 {
        self.kernel_drops
    }

    /// Takes in the kernel's drop counter from a datagram's control message. Reports come in
    /// queue order, each at least the one before modulo 2^32, so the difference counts the
    /// drops between them (fewer than 2^32 between two datagrams read).
    fn note_kernel_drops(&mut self, reported: u32) {
        let new = reported.wrapping_sub(self.kernel_drops_reported);
        self.kernel_drops += u64::from(new);
        self.kernel_drops_reported = reported;
    }

    /// The datagrams of the last [`RecvBatch::recv`], in arrival order, with their sources
    /// and, where the kernel gave a believable one, their reception times (CLOCK_MONOTONIC
    /// nanoseconds).
    pub fn datagrams(&self) -> impl Iterator<Item = ReadDatagram<'_>> + '_ {
        (0..self.count).map(|i| {
            let start = i * self.slot_len;
            ReadDatagram {
                bytes: &self.data[start..start + self.lens[i]],
                from: self.sources[i],
                arrived_ns: self.arrivals_ns[i],
            }
        })
    }
}

/// One datagram of a [`RecvBatch`].
#[derive(Clone, Copy, Debug)]
pub struct ReadDatagram<'a> {
    /// What was read (one byte over the capacity if the datagram was longer).
    pub bytes: &'a [u8],
    /// Its source, if IPv4 or IPv6.
    pub from: Option<SocketAddr>,
    /// When it reached the socket (CLOCK_MONOTONIC ns), if the kernel said believably.
    pub arrived_ns: Option<u64>,
}

/// CLOCK_MONOTONIC and CLOCK_REALTIME read together (ns): the monotonic reading between two
/// wall-clock readings no more than [`CLOCK_PAIR_SPREAD_NS`] apart, with their midpoint, so
/// that a preemption between the reads does not shift every reception time of a batch (the
/// tightest of three tries if none is that close).
fn clock_pair() -> (u64, u64) {
    let mut best = (0, 0, u64::MAX);
    for _ in 0..3 {
        let wall_before = realtime_ns();
        let mono = monotonic_ns();
        let wall_after = realtime_ns();
        let spread = wall_after.saturating_sub(wall_before);
        if spread < best.2 {
            best = (mono, wall_before + spread / 2, spread);
        }
        if spread <= CLOCK_PAIR_SPREAD_NS {
            break;
        }
    }
    (best.0, best.1)
}

/// The CLOCK_MONOTONIC time of a datagram the kernel stamped `stamped_wall_ns`
/// (CLOCK_REALTIME), read when the two clocks read `wall_read_ns` and `read_ns`: the read
/// time less the datagram's age on the wall clock. `None` when that age is not believable:
/// a stamp after the read (the wall clock was stepped back in between) or more than
/// [`MAX_RECEPTION_AGE_NS`] before it (stepped forward, or a socket left unread that long);
/// the caller then takes the read time.
fn arrival_ns(stamped_wall_ns: u64, wall_read_ns: u64, read_ns: u64) -> Option<u64> {
    wall_read_ns
        .checked_sub(stamped_wall_ns)
        .filter(|&age| age <= MAX_RECEPTION_AGE_NS)
        .and_then(|age| read_ns.checked_sub(age))
}

/// How far apart the two wall-clock readings around a monotonic one may be.
const CLOCK_PAIR_SPREAD_NS: u64 = 20_000;

/// The `SCM_TIMESTAMPNS` time (CLOCK_REALTIME ns) and the `SO_RXQ_OVFL` drop count among
/// `msg`'s control messages.
///
/// # Safety
/// `msg.msg_control` must point at `msg.msg_controllen` readable bytes written by the
/// kernel (or `msg_controllen` be 0).
unsafe fn control_messages(msg: &libc::msghdr) -> (Option<u64>, Option<u32>) {
    let (mut time, mut drops) = (None, None);
    let timespec_len = std::mem::size_of::<libc::timespec>() as u32;
    let u32_len = std::mem::size_of::<u32>() as u32;
    // SAFETY: the caller's promise: the control messages lie within the buffer, which the
    // CMSG macros walk without leaving it; each message's data is read only when the
    // message is long enough for what its type carries.
    unsafe {
        let mut cmsg = libc::CMSG_FIRSTHDR(msg);
        while !cmsg.is_null() {
            let c = &*cmsg;
            let holds = |len| c.cmsg_len as usize >= libc::CMSG_LEN(len) as usize;
            let data = libc::CMSG_DATA(cmsg);
            match (c.cmsg_level, c.cmsg_type) {
                (libc::SOL_SOCKET, libc::SCM_TIMESTAMPNS) if holds(timespec_len) => {
                    time = Some(timespec_ns(&data.cast::<libc::timespec>().read_unaligned()));
                }
                (libc::SOL_SOCKET, libc::SO_RXQ_OVFL) if holds(u32_len) => {
                    drops = Some(data.cast::<u32>().read_unaligned());
                }
                _ => {}
            }
            cmsg = libc::CMSG_NXTHDR(msg, cmsg);
        }
    }
    (time, drops)
}

/// Asks the kernel to stamp every datagram `fd` receives with its reception time
/// (`SO_TIMESTAMPNS`) and with the count of datagrams it dropped for a full receive buffer
/// (`SO_RXQ_OVFL`), which [`RecvBatch`] reads.
pub fn enable_reception_times(fd: RawFd) -> io::Result<()> {
    let on: libc::c_int = 1;
    for option in [libc::SO_TIMESTAMPNS, libc::SO_RXQ_OVFL] {
        // SAFETY: `on` is a valid c_int for the option's length.
        let rc = unsafe {
            libc::setsockopt(
                fd,
                libc::SOL_SOCKET,
                option,
                (&on as *const libc::c_int).cast(),
                std::mem::size_of::<libc::c_int>() as libc::socklen_t,
            )
        };
        if rc != 0 {
            return Err(io::Error::last_os_error());
        }
    }
    Ok(())
}

/// A socket address the kernel wrote, if it is IPv4 or IPv6.
fn socket_addr(name: &libc::sockaddr_storage) -> Option<SocketAddr> {
    let ptr = name as *const libc::sockaddr_storage;
    match i32::from(name.ss_family) {
        libc::AF_INET => {
            // SAFETY: the family says the storage holds a sockaddr_in, which it can hold.
            let a = unsafe { &*ptr.cast::<libc::sockaddr_in>() };
            let ip = Ipv4Addr::from(u32::from_be(a.sin_addr.s_addr));
            Some(SocketAddrV4::new(ip, u16::from_be(a.sin_port)).into())
        }
        libc::AF_INET6 => {
            // SAFETY: as above, for sockaddr_in6.
            let a = unsafe { &*ptr.cast::<libc::sockaddr_in6>() };
            let ip = a.sin6_addr.s6_addr.into();
            let port = u16::from_be(a.sin6_port);
            Some(SocketAddrV6::new(ip, port, a.sin6_flowinfo, a.sin6_scope_id).into())
        }
        _ => None,
    }
}

/// Sleeps until CLOCK_MONOTONIC reaches `deadline_ns`: a timed wait until `spin_ns` before
/// it, then a busy wait. Returns the lateness in nanoseconds (0 if woken on time).
/// This is the transmit path's timer; `benches/slot_timing.rs` measures it.
pub fn sleep_until_precise(deadline_ns: u64, spin_ns: u64) -> u64 {
    let now = monotonic_ns();
    if deadline_ns > now + spin_ns {
        let target = deadline_ns - spin_ns;
        let ts = libc::timespec {
            tv_sec: (target / 1_000_000_000) as libc::time_t,
            tv_nsec: (target % 1_000_000_000) as libc::c_long,
        };
        // SAFETY: `ts` is valid; TIMER_ABSTIME with CLOCK_MONOTONIC; no remainder needed.
        while unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        } == libc::EINTR
        {}
    }
    spin_until(deadline_ns)
}

/// Busy-waits until `deadline_ns`; returns the lateness in nanoseconds.
pub fn spin_until(deadline_ns: u64) -> u64 {
    loop {
        let now = monotonic_ns();
        if now >= deadline_ns {
            return now - deadline_ns;
        }
        std::hint::spin_loop();
    }
}

/// An eventfd: written by any thread to wake the network thread out of its wait.
#[derive(Debug)]
pub struct EventFd(OwnedFd);

impl EventFd {
    /// A new non-blocking eventfd.
    pub fn new() -> io::Result<EventFd> {
        // SAFETY: plain syscall; a non-negative return is a fresh fd we own.
        let fd = unsafe { libc::eventfd(0, libc::EFD_NONBLOCK | libc::EFD_CLOEXEC) };
        if fd < 0 {
            return Err(io::Error::last_os_error());
        }
        // SAFETY: `fd` was just returned by eventfd and is owned by nobody else.
        Ok(EventFd(unsafe { OwnedFd::from_raw_fd(fd) }))
    }

    /// Wakes the waiter.
    pub fn wake(&self) {
        let one: u64 = 1;
        // SAFETY: writes 8 bytes from a valid u64 to our fd; a full counter is harmless.
        unsafe { libc::write(self.0.as_raw_fd(), (&one as *const u64).cast(), 8) };
    }

    /// Resets the counter after a wake.
    pub fn drain(&self) {
        let mut v: u64 = 0;
        // SAFETY: reads 8 bytes into a valid u64; EAGAIN when not signalled is fine.
        unsafe { libc::read(self.0.as_raw_fd(), (&mut v as *mut u64).cast(), 8) };
    }

    /// The fd, for polling.
    pub fn raw(&self) -> RawFd {
        self.0.as_raw_fd()
    }
}

/// An interface's first IPv4 address and its broadcast address, if it has one and is up.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct InterfaceAddr {
    /// The address.
    pub addr: Ipv4Addr,
    /// The broadcast address (the address itself for point-to-point links).
    pub broadcast: Ipv4Addr,
    /// IFF_UP and IFF_RUNNING.
    pub running: bool,
}

/// Looks up `name`'s IPv4 address with getifaddrs.
pub fn interface_addr(name: &str) -> io::Result<Option<InterfaceAddr>> {
    let mut list: *mut libc::ifaddrs = std::ptr::null_mut();
    // SAFETY: getifaddrs fills `list`, freed below with freeifaddrs.
    if unsafe { libc::getifaddrs(&mut list) } != 0 {
        return Err(io::Error::last_os_error());
    }
    let mut found = None;
    let mut cur = list;
    while !cur.is_null() {
        // SAFETY: `cur` is a node of the list getifaddrs returned, valid until freed.
        let ifa = unsafe { &*cur };
        cur = ifa.ifa_next;
        if ifa.ifa_addr.is_null() || ifa.ifa_name.is_null() {
            continue;
        }
        // SAFETY: ifa_name is a NUL-terminated string owned by the list.
        let ifname = unsafe { std::ffi::CStr::from_ptr(ifa.ifa_name) };
        // SAFETY: ifa_addr is non-null and points to at least a sockaddr.
        let family = unsafe { (*ifa.ifa_addr).sa_family };
        if ifname.to_bytes() != name.as_bytes() || i32::from(family) != libc::AF_INET {
            continue;
        }
        let v4 = |p: *const libc::sockaddr| -> Option<Ipv4Addr> {
            if p.is_null() {
                return None;
            }
            // SAFETY: an AF_INET entry's addresses are sockaddr_in.
            let sin = unsafe { &*(p as *const libc::sockaddr_in) };
            Some(Ipv4Addr::from(u32::from_be(sin.sin_addr.s_addr)))
        };
        let Some(addr) = v4(ifa.ifa_addr) else {
            continue;
        };
        let flags = ifa.ifa_flags;
        let broadcast = if flags & libc::IFF_BROADCAST as u32 != 0 {
            v4(ifa.ifa_ifu).unwrap_or(Ipv4Addr::BROADCAST)
        } else {
            addr
        };
        let running = flags & (libc::IFF_UP | libc::IFF_RUNNING) as u32
            == (libc::IFF_UP | libc::IFF_RUNNING) as u32;
        found = Some(InterfaceAddr {
            addr,
            broadcast,
            running,
        });
        break;
    }
    // SAFETY: `list` came from getifaddrs and is freed once.
    unsafe { libc::freeifaddrs(list) };
    Ok(found)
}

/// The index of the network interface called `name` (up or not), if the kernel knows it.
pub fn interface_index(name: &str) -> Option<u32> {
    let c = std::ffi::CString::new(name).ok()?;
    // SAFETY: `c` is a valid NUL-terminated string for the duration of the call.
    let index = unsafe { libc::if_nametoindex(c.as_ptr()) };
    (index != 0).then_some(index)
}

/// Whether the kernel knows a network interface called `name` (up or not).
pub fn interface_exists(name: &str) -> bool {
    interface_index(name).is_some()
}

/// The MTU of the network interface called `name` in this process's network namespace
/// (SIOCGIFMTU, asked on a throwaway socket); `None` if the kernel knows no such interface.
pub fn interface_mtu(name: &str) -> io::Result<Option<usize>> {
    // SAFETY: ifreq is integers, arrays and unions of them (and pointers, null when zero):
    // all-zero bytes are a valid value.
    let mut req: libc::ifreq = unsafe { std::mem::zeroed() };
    let bytes = name.as_bytes();
    if bytes.is_empty() || bytes.len() >= req.ifr_name.len() || bytes.contains(&0) {
        return Ok(None);
    }
    for (to, &from) in req.ifr_name.iter_mut().zip(bytes) {
        *to = from as libc::c_char;
    }
    // SAFETY: a plain socket(2) call; the fd is owned below.
    let fd = unsafe { libc::socket(libc::AF_INET, libc::SOCK_DGRAM | libc::SOCK_CLOEXEC, 0) };
    if fd < 0 {
        return Err(io::Error::last_os_error());
    }
    // SAFETY: `fd` is a fresh descriptor that nothing else owns.
    let socket = unsafe { OwnedFd::from_raw_fd(fd) };
    // SAFETY: SIOCGIFMTU reads ifr_name and writes ifr_mtu of `req`, which outlives the call.
    if unsafe { libc::ioctl(socket.as_raw_fd(), libc::SIOCGIFMTU, &mut req) } != 0 {
        let e = io::Error::last_os_error();
        return match e.raw_os_error() {
            Some(libc::ENODEV) => Ok(None),
            _ => Err(e),
        };
    }
    // SAFETY: SIOCGIFMTU succeeded, so the union holds the MTU.
    let mtu = unsafe { req.ifr_ifru.ifru_mtu };
    Ok(usize::try_from(mtu).ok())
}

/// Never fragments the socket's datagrams (IP_MTU_DISCOVER = IP_PMTUDISC_DO): one larger
/// than the interface's MTU then fails to send with EMSGSIZE, where it would otherwise leave
/// as IP fragments, each a frame of its own on the radio, the datagram lost with any one.
pub fn set_dont_fragment(fd: RawFd) -> io::Result<()> {
    let value: libc::c_int = libc::IP_PMTUDISC_DO;
    // SAFETY: `value` outlives the call and its size is passed with it.
    let rc = unsafe {
        libc::setsockopt(
            fd,
            libc::IPPROTO_IP,
            libc::IP_MTU_DISCOVER,
            (&value as *const libc::c_int).cast(),
            std::mem::size_of::<libc::c_int>() as libc::socklen_t,
        )
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

/// The last four bytes of the interface's MAC address, as a default node id.
pub fn node_id_from_mac(name: &str) -> Option<u32> {
    if name.contains('/') {
        return None;
    }
    let text = std::fs::read_to_string(format!("/sys/class/net/{name}/address")).ok()?;
    let bytes: Vec<u8> = text
        .trim()
        .split(':')
        .map(|h| u8::from_str_radix(h, 16))
        .collect::<Result<_, _>>()
        .ok()?;
    let tail: [u8; 4] = bytes.get(bytes.len().checked_sub(4)?..)?.try_into().ok()?;
    let id = u32::from_be_bytes(tail);
    (id != 0).then_some(id)
}

/// The id of the group named `name` (`getgrnam_r`: /etc/group or whatever NSS consults);
/// `Ok(None)` if there is no such group.
pub fn group_id(name: &str) -> io::Result<Option<u32>> {
    let Ok(c_name) = std::ffi::CString::new(name) else {
        return Ok(None);
    };
    let mut buf = vec![0u8; 4096];
    loop {
        // SAFETY: all-zero is a valid `group` (null pointers, zero id).
        let mut group: libc::group = unsafe { std::mem::zeroed() };
        let mut found: *mut libc::group = std::ptr::null_mut();
        // SAFETY: `c_name` is NUL-terminated; `group`, `buf` (of `buf.len()` bytes) and
        // `found` are valid for the call; the strings it points into `buf` are not used.
        let rc = unsafe {
            libc::getgrnam_r(
                c_name.as_ptr(),
                &mut group,
                buf.as_mut_ptr().cast(),
                buf.len(),
                &mut found,
            )
        };
        match rc {
            0 if found.is_null() => return Ok(None),
            0 => return Ok(Some(group.gr_gid)),
            libc::ERANGE if buf.len() < 1 << 20 => buf.resize(buf.len() * 4, 0),
            // Some NSS modules report "not found" as ENOENT rather than a null result.
            libc::ENOENT | libc::ESRCH => return Ok(None),
            e => return Err(io::Error::from_raw_os_error(e)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_datagram_read_late_carries_when_it_arrived() {
        let rx = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        rx.set_nonblocking(true).unwrap();
        enable_reception_times(rx.as_raw_fd()).unwrap();
        // The kernel turns stamping on in a deferred work item (until then a datagram is
        // stamped when read): give it time, as a daemon's start does.
        std::thread::sleep(std::time::Duration::from_millis(200));
        let tx = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let before = monotonic_ns();
        tx.send_to(b"first", rx.local_addr().unwrap()).unwrap();
        let after_first = monotonic_ns();
        // The second arrives 30 ms after the first; both are read together 30 ms later.
        std::thread::sleep(std::time::Duration::from_millis(30));
        let before_second = monotonic_ns();
        tx.send_to(b"second", rx.local_addr().unwrap()).unwrap();
        let after_second = monotonic_ns();
        std::thread::sleep(std::time::Duration::from_millis(30));
        let mut batch = RecvBatch::new(64);
        assert_eq!(batch.recv(rx.as_raw_fd()).unwrap(), 2);
        let read: Vec<_> = batch.datagrams().collect();
        assert_eq!(read[0].bytes, b"first");
        assert_eq!(read[1].bytes, b"second");
        // The two clocks' difference is read once per batch (within 20 us, or the closest
        // of three tries under load): allow a millisecond.
        let slack = 1_000_000;
        let first = read[0].arrived_ns.expect("stamped");
        let second = read[1].arrived_ns.expect("stamped");
        assert!(
            first + slack >= before && first <= after_first + slack,
            "{before} {first} {after_first}"
        );
        assert!(second + slack >= before_second && second <= after_second + slack);
        assert!(batch.read_ns() >= after_second + 30_000_000);
        assert!(second - first >= 29_000_000, "{first} {second}");
    }

    #[test]
    fn kernel_drops_never_decrease_across_the_counters_wrap() {
        let mut batch = RecvBatch::new(64);
        for reported in [0, 5, 5, u32::MAX - 1, u32::MAX, 3] {
            batch.note_kernel_drops(reported);
        }
        // 5, then up to 2^32 - 1, then 4 more across the wrap.
        assert_eq!(batch.kernel_drops(), u64::from(u32::MAX) + 4);
    }

    #[test]
    fn a_reception_time_across_a_wall_clock_step_is_not_believed() {
        let (wall, mono) = (1_700_000_000_000_000_000, 5_000_000_000);
        // 3 ms old on the wall clock: 3 ms before the monotonic read.
        assert_eq!(
            arrival_ns(wall - 3_000_000, wall, mono),
            Some(mono - 3_000_000)
        );
        // A second old exactly: still believed; a nanosecond more is not.
        let second = MAX_RECEPTION_AGE_NS;
        assert_eq!(arrival_ns(wall - second, wall, mono), Some(mono - second));
        assert_eq!(arrival_ns(wall - second - 1, wall, mono), None);
        // The wall clock stepped back an hour between arrival and read: a stamp "after"
        // the read. Stepped forward an hour: an arrival an hour old.
        let hour = 3_600_000_000_000;
        assert_eq!(arrival_ns(wall + hour, wall, mono), None);
        assert_eq!(arrival_ns(wall - hour, wall, mono), None);
        // A monotonic clock younger than the age (just booted) gives none, not a wrap.
        assert_eq!(arrival_ns(wall - 3_000_000, wall, 1_000_000), None);
    }

    #[test]
    fn a_batch_reads_every_datagram_once_in_order_and_marks_the_oversized() {
        let rx = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        rx.set_nonblocking(true).unwrap();
        let tx = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let capacity = 100;
        // 20 datagrams: more than a batch; one exactly the capacity, one a byte over.
        let lens: Vec<usize> = (0..20).map(|i| [1 + i * 4, 100, 101][i % 7 % 3]).collect();
        for (i, &len) in lens.iter().enumerate() {
            tx.send_to(&vec![i as u8 + 1; len], rx.local_addr().unwrap())
                .unwrap();
        }
        let mut batch = RecvBatch::new(capacity);
        let mut seen = Vec::new();
        let mut reads = Vec::new();
        loop {
            let n = batch.recv(rx.as_raw_fd()).unwrap();
            reads.push(n);
            for d in batch.datagrams() {
                assert_eq!(d.from, Some(tx.local_addr().unwrap()));
                assert_eq!(d.arrived_ns, None, "reception times were not asked for");
                seen.push(d.bytes.to_vec());
            }
            if n == 0 {
                break;
            }
        }
        assert_eq!(reads, [RECV_BATCH, 20 - RECV_BATCH, 0]);
        assert_eq!(seen.len(), lens.len());
        for (i, (bytes, &len)) in seen.iter().zip(&lens).enumerate() {
            let fill = i as u8 + 1;
            if len <= capacity {
                assert_eq!(bytes, &vec![fill; len], "datagram {i}");
            } else {
                // Cut: its first `capacity` bytes and a zero, one longer than allowed.
                assert_eq!(bytes.len(), capacity + 1, "datagram {i}");
                assert!(bytes[..capacity].iter().all(|&b| b == fill));
                assert_eq!(bytes[capacity], 0);
            }
        }
    }

    #[test]
    fn clock_randomness_and_loopback() {
        let a = monotonic_ns();
        let late = sleep_until_precise(a + 2_000_000, 200_000);
        assert!(monotonic_ns() >= a + 2_000_000);
        assert!(late < 50_000_000, "woke {late} ns late");
        assert_ne!(random_u64().unwrap(), random_u64().unwrap());
        let lo = interface_addr("lo").unwrap().expect("lo has 127.0.0.1");
        assert_eq!(lo.addr, Ipv4Addr::LOCALHOST);
        assert!(interface_addr("no-such-if0").unwrap().is_none());
        assert!(interface_exists("lo"));
        assert!(!interface_exists("no-such-if0"));
        assert!(!interface_exists("l\0o"));
        let e = EventFd::new().unwrap();
        assert_eq!(wait_readable([e.raw()], 1_000_000), 0);
        e.wake();
        assert_eq!(wait_readable([e.raw()], 1_000_000), 1);
        e.drain();
        assert_eq!(wait_readable([e.raw()], 0), 0);
    }
}
