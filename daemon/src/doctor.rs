//! `covisd doctor --config FILE [--ibss FILE]`: checks that the radio is set up the way the
//! configuration assumes, one line per check, and fails (non-zero exit) if any check fails.
//!
//! The checks read the interface's state from the kernel through nl80211 (generic netlink,
//! `NL80211_CMD_GET_INTERFACE`, with the rust-netlink crates), its IPv4 address, whether the
//! team's UDP port is free, the IBSS conf file that `covis-ibss@IFACE.service` joins with
//! (`/etc/covisd/ibss-IFACE.conf`, deploy/ibss-wlan0.conf) and what that unit recorded when it
//! joined (`/run/covis-ibss/IFACE/applied.conf`): the kernel never reports an IBSS's multicast
//! rate back (nl80211 only sets it), so that record is the only witness of it.
//!
//! Layout: [`parse_interface_reply`] turns reply bytes into an [`InterfaceState`] (pure; the
//! tests feed it replies in the kernel's layout), [`fetch_interface`] only sends the request
//! and returns the bytes, and [`checks`] is a pure function of what was observed.

use std::fmt;
use std::net::{Ipv4Addr, UdpSocket};
use std::path::{Path, PathBuf};

use covis_protocol::airtime::{Band, Phy};
use netlink_packet_core::{NetlinkMessage, NetlinkPayload, NLM_F_REQUEST};
use netlink_packet_generic::ctrl::nlas::GenlCtrlAttrs;
use netlink_packet_generic::ctrl::{GenlCtrl, GenlCtrlCmd};
use netlink_packet_generic::GenlMessage;
use netlink_sys::protocols::NETLINK_GENERIC;
use netlink_sys::{Socket, SocketAddr};
use wl_nl80211::{
    Nl80211Attr, Nl80211ChannelWidth, Nl80211Command, Nl80211InterfaceType, Nl80211Message,
};

use crate::config::{Config, TransportKind};
use crate::sys::{self, InterfaceAddr};
use crate::transport;

/// The mode of a wireless interface (`NL80211_ATTR_IFTYPE`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// IBSS (ad-hoc), what covis needs.
    Ibss,
    /// Managed (a client of an access point).
    Managed,
    /// An access point.
    Ap,
    /// Monitor.
    Monitor,
    /// An 802.11s mesh point.
    MeshPoint,
    /// Any other type, by its nl80211 number.
    Other(u32),
}

impl fmt::Display for Mode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Mode::Ibss => f.write_str("IBSS"),
            Mode::Managed => f.write_str("managed"),
            Mode::Ap => f.write_str("AP"),
            Mode::Monitor => f.write_str("monitor"),
            Mode::MeshPoint => f.write_str("mesh point"),
            Mode::Other(n) => write!(f, "type {n}"),
        }
    }
}

/// A channel width (`NL80211_ATTR_CHANNEL_WIDTH`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Width {
    /// 20 MHz without HT.
    NoHt20,
    /// A width in MHz (20 with HT, 40, 80, 160, 5, 10, ...).
    Mhz(u32),
    /// 80+80 MHz.
    Mhz80Plus80,
}

impl fmt::Display for Width {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Width::NoHt20 => f.write_str("20 MHz (no HT)"),
            Width::Mhz(m) => write!(f, "{m} MHz"),
            Width::Mhz80Plus80 => f.write_str("80+80 MHz"),
        }
    }
}

/// The channel an interface is on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Channel {
    /// The control channel's centre frequency, MHz (`NL80211_ATTR_WIPHY_FREQ`).
    pub freq_mhz: u32,
    /// Its width.
    pub width: Width,
    /// The centre of the whole channel, MHz (`NL80211_ATTR_CENTER_FREQ1`).
    pub center_mhz: u32,
}

/// What nl80211 says of one interface.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct InterfaceState {
    /// The interface index.
    pub ifindex: u32,
    /// The interface name.
    pub name: String,
    /// The wiphy (radio) index.
    pub wiphy: u32,
    /// The mode.
    pub mode: Mode,
    /// The channel: none while an IBSS interface has joined no cell (or a managed one is not
    /// associated).
    pub channel: Option<Channel>,
    /// The SSID (the cell's name), where the kernel reports one.
    pub ssid: Option<String>,
}

/// Why there is no [`InterfaceState`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum NotWireless {
    /// nl80211 does not know the interface (ENODEV): an Ethernet, veth, bridge, ...
    NoWirelessDevice,
    /// The kernel has no nl80211 family (cfg80211 is not loaded): no interface is wireless.
    NoNl80211,
    /// Any other failure (one line).
    Failed(String),
}

impl fmt::Display for NotWireless {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            NotWireless::NoWirelessDevice => f.write_str("nl80211 knows no wireless device for it"),
            NotWireless::NoNl80211 => {
                f.write_str("this kernel has no nl80211 (cfg80211 is not loaded): no radio at all")
            }
            NotWireless::Failed(e) => write!(f, "cannot ask nl80211: {e}"),
        }
    }
}

fn mode(t: &Nl80211InterfaceType) -> Mode {
    match t {
        Nl80211InterfaceType::Adhoc => Mode::Ibss,
        Nl80211InterfaceType::Station => Mode::Managed,
        Nl80211InterfaceType::Ap => Mode::Ap,
        Nl80211InterfaceType::Monitor => Mode::Monitor,
        Nl80211InterfaceType::MeshPoint => Mode::MeshPoint,
        other => Mode::Other(u32::from(*other)),
    }
}

fn width(w: &Nl80211ChannelWidth) -> Result<Width, String> {
    match w {
        Nl80211ChannelWidth::NoHt20 => Ok(Width::NoHt20),
        Nl80211ChannelWidth::Mhz(m) => Ok(Width::Mhz(*m)),
        Nl80211ChannelWidth::Mhz80Plus80 => Ok(Width::Mhz80Plus80),
        Nl80211ChannelWidth::Other(n) => Err(format!("unknown channel width {n}")),
    }
}

/// Parses the kernel's reply to `NL80211_CMD_GET_INTERFACE` (one netlink message).
pub fn parse_interface_reply(bytes: &[u8]) -> Result<InterfaceState, NotWireless> {
    let malformed = |e: String| NotWireless::Failed(format!("malformed nl80211 reply: {e}"));
    let message = NetlinkMessage::<GenlMessage<Nl80211Message>>::deserialize(bytes)
        .map_err(|e| malformed(e.to_string()))?;
    let attributes = match message.payload {
        NetlinkPayload::InnerMessage(m) if m.payload.cmd == Nl80211Command::NewInterface => {
            m.payload.attributes
        }
        NetlinkPayload::Error(e) if e.raw_code() == -libc::ENODEV => {
            return Err(NotWireless::NoWirelessDevice)
        }
        NetlinkPayload::Error(e) => return Err(NotWireless::Failed(e.to_io().to_string())),
        other => return Err(malformed(format!("unexpected message {other:?}"))),
    };
    let (mut ifindex, mut name, mut wiphy, mut iftype) = (None, None, None, None);
    let (mut freq, mut chan_width, mut center, mut ssid) = (None, None, None, None);
    for a in attributes {
        match a {
            Nl80211Attr::IfIndex(i) => ifindex = Some(i),
            Nl80211Attr::IfName(n) => name = Some(n),
            Nl80211Attr::Wiphy(w) => wiphy = Some(w),
            Nl80211Attr::IfType(t) => iftype = Some(mode(&t)),
            Nl80211Attr::WiphyFreq(f) => freq = Some(f),
            Nl80211Attr::ChannelWidth(w) => chan_width = Some(width(&w).map_err(malformed)?),
            Nl80211Attr::CenterFreq1(c) => center = Some(c),
            Nl80211Attr::Ssid(s) => ssid = Some(s),
            _ => {}
        }
    }
    let missing = |what: &str| malformed(format!("no {what} attribute"));
    let channel = match (freq, chan_width) {
        (Some(freq_mhz), Some(width)) => Some(Channel {
            freq_mhz,
            width,
            center_mhz: center.unwrap_or(freq_mhz),
        }),
        (None, _) => None,
        (Some(_), None) => return Err(missing("CHANNEL_WIDTH")),
    };
    Ok(InterfaceState {
        ifindex: ifindex.ok_or_else(|| missing("IFINDEX"))?,
        name: name.ok_or_else(|| missing("IFNAME"))?,
        wiphy: wiphy.ok_or_else(|| missing("WIPHY"))?,
        mode: iftype.ok_or_else(|| missing("IFTYPE"))?,
        channel,
        ssid,
    })
}

/// Sends one generic netlink request and returns the reply's bytes.
fn genl_request<F>(socket: &Socket, family: u16, payload: F) -> std::io::Result<Vec<u8>>
where
    F: netlink_packet_generic::GenlFamily + netlink_packet_core::Emitable + fmt::Debug,
{
    let mut genl = GenlMessage::from_payload(payload);
    genl.set_resolved_family_id(family);
    let mut message = NetlinkMessage::from(genl);
    message.header.flags = NLM_F_REQUEST;
    message.finalize();
    let mut buf = vec![0; message.buffer_len()];
    message.serialize(&mut buf);
    socket.send(&buf, 0)?;
    socket.recv_from_full().map(|(bytes, _)| bytes)
}

/// nl80211's generic netlink family id.
fn nl80211_family(socket: &Socket) -> Result<u16, NotWireless> {
    const GENL_ID_CTRL: u16 = 0x10;
    let request = GenlCtrl {
        cmd: GenlCtrlCmd::GetFamily,
        nlas: vec![GenlCtrlAttrs::FamilyName("nl80211".into())],
    };
    let bytes = genl_request(socket, GENL_ID_CTRL, request)
        .map_err(|e| NotWireless::Failed(e.to_string()))?;
    match NetlinkMessage::<GenlMessage<GenlCtrl>>::deserialize(&bytes)
        .map_err(|e| NotWireless::Failed(e.to_string()))?
        .payload
    {
        NetlinkPayload::InnerMessage(m) => m
            .payload
            .nlas
            .iter()
            .find_map(|a| match a {
                GenlCtrlAttrs::FamilyId(id) => Some(*id),
                _ => None,
            })
            .ok_or_else(|| NotWireless::Failed("no family id in the reply".into())),
        NetlinkPayload::Error(e) if e.raw_code() == -libc::ENOENT => Err(NotWireless::NoNl80211),
        NetlinkPayload::Error(e) => Err(NotWireless::Failed(e.to_io().to_string())),
        other => Err(NotWireless::Failed(format!("unexpected reply {other:?}"))),
    }
}

/// Asks nl80211 about interface `ifindex`; returns the reply's bytes (for
/// [`parse_interface_reply`]).
pub fn fetch_interface(ifindex: u32) -> Result<Vec<u8>, NotWireless> {
    let failed = |e: std::io::Error| NotWireless::Failed(e.to_string());
    let mut socket = Socket::new(NETLINK_GENERIC).map_err(failed)?;
    socket.bind_auto().map_err(failed)?;
    socket.connect(&SocketAddr::new(0, 0)).map_err(failed)?;
    let family = nl80211_family(&socket)?;
    let request = Nl80211Message {
        cmd: Nl80211Command::GetInterface,
        attributes: vec![Nl80211Attr::IfIndex(ifindex)],
    };
    genl_request(&socket, family, request).map_err(failed)
}

/// The channel widths of `iw ... ibss join` (the conf file's `WIDTH`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum IbssWidth {
    /// `NOHT`.
    NoHt,
    /// `HT20`.
    Ht20,
    /// `HT40+`: the secondary channel above.
    Ht40Plus,
    /// `HT40-`: the secondary channel below.
    Ht40Minus,
    /// `5MHz`, `10MHz`, `80MHz`, `160MHz`.
    Mhz(u32),
}

impl IbssWidth {
    const NAMES: [(&'static str, IbssWidth); 8] = [
        ("NOHT", IbssWidth::NoHt),
        ("HT20", IbssWidth::Ht20),
        ("HT40+", IbssWidth::Ht40Plus),
        ("HT40-", IbssWidth::Ht40Minus),
        ("5MHz", IbssWidth::Mhz(5)),
        ("10MHz", IbssWidth::Mhz(10)),
        ("80MHz", IbssWidth::Mhz(80)),
        ("160MHz", IbssWidth::Mhz(160)),
    ];

    /// Its name in the conf file (and for `iw`).
    pub fn name(self) -> &'static str {
        Self::NAMES
            .iter()
            .find(|(_, w)| *w == self)
            .map_or("?", |(n, _)| n)
    }

    /// Whether `channel` is what joining at `freq_mhz` with this width gives.
    pub fn matches(self, freq_mhz: u32, channel: &Channel) -> bool {
        let center = |offset: i64| i64::from(channel.center_mhz) == i64::from(freq_mhz) + offset;
        match self {
            IbssWidth::NoHt => channel.width == Width::NoHt20,
            IbssWidth::Ht20 => channel.width == Width::Mhz(20),
            IbssWidth::Ht40Plus => channel.width == Width::Mhz(40) && center(10),
            IbssWidth::Ht40Minus => channel.width == Width::Mhz(40) && center(-10),
            IbssWidth::Mhz(m) => channel.width == Width::Mhz(m),
        }
    }
}

/// An IBSS conf file (`/etc/covisd/ibss-IFACE.conf`, or the applied record): KEY=VALUE lines,
/// `#` comment lines, as `deploy/covis-ibss` reads them.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct IbssConf {
    /// `CELL`: the cell's name.
    pub cell: String,
    /// `FREQ`, MHz.
    pub freq_mhz: u32,
    /// `WIDTH`.
    pub width: IbssWidth,
    /// `MCAST_RATE`, Mbit/s; none: the join fixes no multicast rate.
    pub mcast_rate_mbps: Option<u32>,
    /// `BSSID`, if fixed.
    pub bssid: Option<String>,
}

impl IbssConf {
    /// Parses the file's text; errors are one line naming `file` (and the line).
    pub fn parse(text: &str, file: &Path) -> Result<IbssConf, String> {
        let at = |n: usize, m: String| format!("{} line {n}: {m}", file.display());
        let (mut cell, mut freq, mut width, mut rate, mut bssid) = (None, None, None, None, None);
        for (n, line) in text.lines().enumerate().map(|(i, l)| (i + 1, l.trim())) {
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let Some((key, value)) = line.split_once('=') else {
                return Err(at(n, format!("expected KEY=VALUE: {line}")));
            };
            if value.is_empty() && ["BSSID", "REGDOM", "ADDRESS", "MTU"].contains(&key) {
                continue; // set but empty is unset, as the join script reads it
            }
            if value.is_empty() || value.contains(|c: char| c.is_whitespace() || "\"'".contains(c))
            {
                return Err(at(
                    n,
                    format!("{key}: expected a value without spaces or quotes"),
                ));
            }
            let number = |what: &str| {
                value
                    .parse::<u32>()
                    .map_err(|_| at(n, format!("{key} {value}: expected {what}")))
            };
            match key {
                "CELL" => cell = Some(value.to_owned()),
                "FREQ" => freq = Some(number("MHz, e.g. 5180")?),
                "WIDTH" => {
                    width = Some(
                        IbssWidth::NAMES
                            .iter()
                            .find(|(name, _)| *name == value)
                            .map(|(_, w)| *w)
                            .ok_or_else(|| {
                                at(n, format!("WIDTH {value}: expected NOHT, HT20, HT40+, HT40-, 5MHz, 10MHz, 80MHz or 160MHz"))
                            })?,
                    )
                }
                "MCAST_RATE" => rate = Some(number("Mbit/s, e.g. 6")?),
                "BSSID" => bssid = Some(value.to_owned()),
                // The MTU is checked against the kernel's (`mtu`), not the conf's.
                "REGDOM" | "ADDRESS" | "MTU" => {}
                other => return Err(at(n, format!("unknown key {other}"))),
            }
        }
        let required = |what: &str| format!("{}: {what} is required", file.display());
        Ok(IbssConf {
            cell: cell.ok_or_else(|| required("CELL"))?,
            freq_mhz: freq.ok_or_else(|| required("FREQ"))?,
            width: width.ok_or_else(|| required("WIDTH"))?,
            mcast_rate_mbps: rate,
            bssid,
        })
    }

    /// Reads and parses a file.
    pub fn load(file: &Path) -> Result<IbssConf, String> {
        let text = std::fs::read_to_string(file)
            .map_err(|e| format!("{}: cannot read: {e}", file.display()))?;
        IbssConf::parse(&text, file)
    }
}

/// Whether the team's UDP port could be bound.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum PortProbe {
    /// Free.
    Free,
    /// In use, and the configured API socket answers: the covisd of this config holds it.
    HeldByCovisd,
    /// In use, and the configured API socket exists but refuses this user (not in the
    /// socket's group): most likely covisd, not confirmed.
    HeldByUnconfirmed,
    /// In use by some other program.
    InUse,
    /// The probe failed otherwise.
    Failed(String),
}

/// Whether connecting to the API socket failed for lack of permission (the socket is there).
fn api_socket_refuses_us(e: &covis_contract::ClientError) -> bool {
    matches!(e, covis_contract::ClientError::Connect { source, .. }
        if source.kind() == std::io::ErrorKind::PermissionDenied)
}

/// Binds the port on all addresses (without SO_REUSEADDR, so any holder makes it fail).
pub fn probe_port(port: u16, api_socket: &Path) -> PortProbe {
    match UdpSocket::bind((Ipv4Addr::UNSPECIFIED, port)) {
        Ok(_) => PortProbe::Free,
        Err(e) if e.kind() == std::io::ErrorKind::AddrInUse => {
            match covis_contract::Client::connect(api_socket) {
                Ok(_) => PortProbe::HeldByCovisd,
                Err(e) if api_socket_refuses_us(&e) => PortProbe::HeldByUnconfirmed,
                Err(_) => PortProbe::InUse,
            }
        }
        Err(e) => PortProbe::Failed(e.to_string()),
    }
}

/// What the checks judge: the configuration and the files it leads to.
#[derive(Clone, Debug)]
pub struct Setup {
    /// The covisd configuration.
    pub config: Config,
    /// Its band and multicast rate.
    pub phy: Phy,
    /// The interface.
    pub interface: String,
    /// The IBSS conf file's path.
    pub ibss_file: PathBuf,
    /// The IBSS conf file, or why it cannot be read.
    pub ibss: Result<IbssConf, String>,
    /// The join record's path.
    pub applied_file: PathBuf,
    /// The join record, if it exists (or why it cannot be read).
    pub applied: Option<Result<IbssConf, String>>,
}

/// What was observed of the system.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Observed {
    /// The interface's index, if the kernel knows it.
    pub ifindex: Option<u32>,
    /// What nl80211 says of it (meaningless where `ifindex` is none).
    pub wireless: Result<InterfaceState, NotWireless>,
    /// Its IPv4 address.
    pub address: Option<InterfaceAddr>,
    /// Its MTU, if the kernel shows one.
    pub mtu: Option<usize>,
    /// The UDP port.
    pub port: PortProbe,
}

/// How one check came out.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Outcome {
    /// Passed.
    Ok(String),
    /// Failed: what is wrong and what to do.
    Fail(String),
    /// Not checked: an earlier check failed.
    Skip(String),
}

/// One check's line.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Finding {
    /// The check's name.
    pub check: &'static str,
    /// Its outcome.
    pub outcome: Outcome,
}

impl fmt::Display for Finding {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (tag, text) = match &self.outcome {
            Outcome::Ok(t) => ("ok  ", t),
            Outcome::Fail(t) => ("FAIL", t),
            Outcome::Skip(t) => ("skip", t),
        };
        write!(f, "{tag} {:<10} {text}", self.check)
    }
}

fn band_of(freq_mhz: u32) -> Option<Band> {
    match freq_mhz {
        2400..=2500 => Some(Band::Ghz2_4),
        4900..=5925 => Some(Band::Ghz5),
        _ => None,
    }
}

fn band_name(band: Band) -> &'static str {
    match band {
        Band::Ghz5 => "5",
        Band::Ghz2_4 => "2.4",
    }
}

/// The checks, in order, as a pure function of the setup and the observations.
pub fn checks(setup: &Setup, seen: &Observed) -> Vec<Finding> {
    let iface = &setup.interface;
    let finding = |check, outcome| Finding { check, outcome };
    let mut out = Vec::new();
    let Some(ifindex) = seen.ifindex else {
        out.push(finding(
            "interface",
            Outcome::Fail(format!(
                "{iface} does not exist (`ip link` lists the interfaces; covisd.toml `interface`)"
            )),
        ));
        for check in ["wireless", "mode", "channel", "time sync", "address", "mtu"] {
            out.push(finding(
                check,
                Outcome::Skip(format!("{iface} does not exist")),
            ));
        }
        out.extend([
            band_check(setup),
            rate_check(setup),
            port_check(setup, seen),
        ]);
        return out;
    };
    out.push(finding(
        "interface",
        Outcome::Ok(format!("{iface} exists (index {ifindex})")),
    ));
    out.extend(radio_checks(setup, &seen.wireless));
    out.push(band_check(setup));
    out.push(rate_check(setup));
    out.push(finding(
        "address",
        match seen.address {
            Some(a) if a.running => Outcome::Ok(format!("{iface} has {} (broadcast {})", a.addr, a.broadcast)),
            Some(a) => Outcome::Fail(format!("{iface} has {} but is down: `ip link set {iface} up`", a.addr)),
            None => Outcome::Fail(format!(
                "{iface} has no IPv4 address: set ADDRESS in {} or `ip addr add ADDR/PREFIX brd + dev {iface}`",
                setup.ibss_file.display()
            )),
        },
    ));
    out.push(mtu_check(setup, seen.mtu));
    out.push(port_check(setup, seen));
    out
}

/// Whether the interface carries `protocol.max_datagram_payload` unfragmented (covisd
/// refuses to start otherwise).
fn mtu_check(setup: &Setup, mtu: Option<usize>) -> Finding {
    let (iface, payload) = (&setup.interface, setup.config.protocol.max_datagram_payload);
    let outcome = match mtu {
        None => Outcome::Fail(format!("the kernel shows no MTU for {iface}")),
        Some(mtu) => match transport::mtu_refusal(iface, payload, mtu) {
            Some(why) => Outcome::Fail(why),
            None => Outcome::Ok(format!(
                "{iface}'s MTU {mtu} carries datagrams of protocol.max_datagram_payload = \
                 {payload} bytes whole"
            )),
        },
    };
    Finding {
        check: "mtu",
        outcome,
    }
}

/// Wireless, mode, channel and time sync: what nl80211 says against the IBSS conf.
fn radio_checks(setup: &Setup, wireless: &Result<InterfaceState, NotWireless>) -> Vec<Finding> {
    let iface = &setup.interface;
    let finding = |check, outcome| Finding { check, outcome };
    let radio_link = setup.config.protocol.radio_link;
    let state = match wireless {
        Ok(s) => s,
        Err(why) => {
            let time_sync = if radio_link {
                Outcome::Fail(format!(
                    "protocol.radio_link = true but {iface} is no radio: time sync would assume \
                     airtime that a wire does not take; set radio_link = false for a wired test"
                ))
            } else {
                Outcome::Ok(format!("radio_link = false suits a wired {iface}"))
            };
            return vec![
                finding(
                    "wireless",
                    Outcome::Fail(format!("{iface} is not wireless: {why}")),
                ),
                finding("mode", Outcome::Skip(format!("{iface} is not wireless"))),
                finding("channel", Outcome::Skip(format!("{iface} is not wireless"))),
                finding("time sync", time_sync),
            ];
        }
    };
    let wireless = finding(
        "wireless",
        Outcome::Ok(format!("{iface} is radio phy#{}", state.wiphy)),
    );
    let start = format!("`systemctl restart covis-ibss@{iface}`");
    let mode = if state.mode == Mode::Ibss {
        Outcome::Ok(format!("{iface} is in IBSS mode"))
    } else {
        Outcome::Fail(format!(
            "{iface} is in {} mode, not IBSS: {start}",
            state.mode
        ))
    };
    let channel = match (&setup.ibss, state.mode, state.channel) {
        (_, m, _) if m != Mode::Ibss => Outcome::Skip(format!("{iface} is not in IBSS mode")),
        (_, _, None) => Outcome::Fail(format!("{iface} has joined no IBSS cell: {start}")),
        (Err(e), _, Some(c)) => Outcome::Fail(format!(
            "{iface} is on {} MHz, {}; nothing to compare with: {e}",
            c.freq_mhz, c.width
        )),
        (Ok(conf), _, Some(c))
            if c.freq_mhz != conf.freq_mhz || !conf.width.matches(conf.freq_mhz, &c) =>
        {
            Outcome::Fail(format!(
                "{iface} is on {} MHz, {} (centre {} MHz); {} says {} MHz {}: {start}",
                c.freq_mhz,
                c.width,
                c.center_mhz,
                setup.ibss_file.display(),
                conf.freq_mhz,
                conf.width.name()
            ))
        }
        (Ok(conf), _, Some(c)) => Outcome::Ok(format!(
            "{iface} is on {} MHz, {} ({}), cell {}",
            c.freq_mhz,
            c.width,
            conf.width.name(),
            state.ssid.as_deref().unwrap_or("(name not reported)")
        )),
    };
    let time_sync = if radio_link {
        Outcome::Ok(format!("radio_link = true suits the radio {iface}"))
    } else {
        Outcome::Fail(format!(
            "protocol.radio_link = false on the radio {iface}: time sync would ignore each \
             frame's airtime and every peer would look late; set radio_link = true"
        ))
    };
    vec![
        wireless,
        finding("mode", mode),
        finding("channel", channel),
        finding("time sync", time_sync),
    ]
}

/// The IBSS conf's frequency lies in covisd.toml's band (the slots are sized from the band).
fn band_check(setup: &Setup) -> Finding {
    let want = band_name(setup.phy.band);
    let outcome =
        match &setup.ibss {
            Err(e) => Outcome::Fail(e.clone()),
            Ok(conf) => match band_of(conf.freq_mhz) {
                Some(b) if b == setup.phy.band => Outcome::Ok(format!(
                    "{} MHz lies in protocol.band = \"{want}\"",
                    conf.freq_mhz
                )),
                found => Outcome::Fail(format!(
                "{} FREQ={} is {} but covisd.toml protocol.band = \"{want}\": the slots would be \
                 sized for the wrong band",
                setup.ibss_file.display(),
                conf.freq_mhz,
                found.map_or("in no WiFi band".to_owned(), |b| format!("{} GHz", band_name(b)))
            )),
            },
        };
    Finding {
        check: "band",
        outcome,
    }
}

/// The multicast rate the join applied is covisd.toml's `phy_rate_mbps`.
fn rate_check(setup: &Setup) -> Finding {
    let want = setup.phy.rate.mbps();
    let iface = &setup.interface;
    let applied = setup.applied_file.display();
    let outcome = match (&setup.applied, &setup.ibss) {
        (None, _) => Outcome::Fail(format!(
            "no {applied}: the kernel does not report an IBSS's multicast rate, and \
             covis-ibss@{iface} has not recorded a join (`systemctl start covis-ibss@{iface}`)"
        )),
        (Some(Err(e)), _) => Outcome::Fail(e.clone()),
        (Some(Ok(a)), _) if a.mcast_rate_mbps.is_none() => Outcome::Fail(format!(
            "{applied}: joined without MCAST_RATE: Linux sends broadcast at the lowest basic \
             rate, not protocol.phy_rate_mbps = {want}"
        )),
        (Some(Ok(a)), _) if a.mcast_rate_mbps != Some(want) => Outcome::Fail(format!(
            "joined with multicast at {} Mbit/s but protocol.phy_rate_mbps = {want}: set \
             MCAST_RATE={want} in {} and restart covis-ibss@{iface}",
            a.mcast_rate_mbps.unwrap_or_default(),
            setup.ibss_file.display()
        )),
        (Some(Ok(a)), Ok(conf)) if a != conf => Outcome::Fail(format!(
            "{} changed since the join ({applied}): `systemctl restart covis-ibss@{iface}`",
            setup.ibss_file.display()
        )),
        (Some(Ok(_)), _) => Outcome::Ok(format!(
            "joined with multicast at {want} Mbit/s = protocol.phy_rate_mbps"
        )),
    };
    Finding {
        check: "mcast rate",
        outcome,
    }
}

fn port_check(setup: &Setup, seen: &Observed) -> Finding {
    let port = setup.config.port;
    let outcome = match &seen.port {
        PortProbe::Free => Outcome::Ok(format!("UDP port {port} is free")),
        PortProbe::HeldByCovisd => Outcome::Ok(format!(
            "UDP port {port} is held by the covisd running here (its API socket {} answers)",
            setup.config.api.socket.display()
        )),
        PortProbe::HeldByUnconfirmed => Outcome::Ok(format!(
            "UDP port {port} is held, most likely by covisd: its API socket {} is there but \
             refuses this user (not in its group), so not confirmed",
            setup.config.api.socket.display()
        )),
        PortProbe::InUse => Outcome::Fail(format!(
            "UDP port {port} is already in use by another program (`ss -ulpn 'sport = :{port}'`)"
        )),
        PortProbe::Failed(e) => Outcome::Fail(format!("cannot probe UDP port {port}: {e}")),
    };
    Finding {
        check: "port",
        outcome,
    }
}

/// Loads the configuration and the IBSS files (without the swarm key: `check-config` checks
/// that).
fn setup(config_file: &Path, ibss_file: Option<PathBuf>) -> Result<Setup, String> {
    let config = Config::load(config_file).map_err(|e| e.to_string())?;
    let err = |e: String| format!("{}: {e}", config_file.display());
    config.check_ranges().map_err(err)?;
    let phy = config.protocol.phy().map_err(err)?;
    let interface = match (config.transport, &config.interface) {
        (TransportKind::Air, _) => {
            return Err(err(
                "transport = \"air\" uses no radio: nothing to check".into()
            ))
        }
        (_, None) => return Err(err("`interface` is required".into())),
        (_, Some(i)) => i.clone(),
    };
    let ibss_file =
        ibss_file.unwrap_or_else(|| PathBuf::from(format!("/etc/covisd/ibss-{interface}.conf")));
    let applied_file = PathBuf::from(format!("/run/covis-ibss/{interface}/applied.conf"));
    let applied = applied_file.exists().then(|| IbssConf::load(&applied_file));
    Ok(Setup {
        ibss: IbssConf::load(&ibss_file),
        ibss_file,
        applied,
        applied_file,
        phy,
        interface,
        config,
    })
}

/// Observes the system for `setup`.
pub fn observe(setup: &Setup) -> Observed {
    let ifindex = sys::interface_index(&setup.interface);
    let wireless = match ifindex {
        Some(i) => fetch_interface(i).and_then(|bytes| parse_interface_reply(&bytes)),
        None => Err(NotWireless::NoWirelessDevice),
    };
    Observed {
        ifindex,
        wireless,
        address: sys::interface_addr(&setup.interface).ok().flatten(),
        mtu: sys::interface_mtu(&setup.interface).ok().flatten(),
        port: probe_port(setup.config.port, &setup.config.api.socket),
    }
}

/// `covisd doctor --config FILE [--ibss FILE]`: prints one line per check; an error if any
/// failed (or the configuration is bad).
pub fn command(config: &Path, ibss: Option<PathBuf>) -> Result<(), covis_cli::Error> {
    let setup = setup(config, ibss)?;
    let findings = checks(&setup, &observe(&setup));
    for f in &findings {
        covis_cli::line(f)?;
    }
    let failed = findings
        .iter()
        .filter(|f| matches!(f.outcome, Outcome::Fail(_)))
        .count();
    match failed {
        0 => Ok(()),
        n => Err(format!("doctor: {n} of {} checks failed", findings.len()).into()),
    }
}
