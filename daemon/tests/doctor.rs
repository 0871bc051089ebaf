//! `covisd doctor`: the nl80211 reply parser on replies in the kernel's layout
//! (`tests/fixtures/nl80211/*.hex`), the checks as a pure function on every failure, and for
//! real what this machine has (no radio): a missing interface, a veth that is not wireless (in
//! a network namespace; needs root), a port in use. Also the SO_BINDTODEVICE warning.

use std::net::{Ipv4Addr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use covis_tests::ip;
use covisd::config::Config;
use covisd::doctor::*;
use covisd::sys::InterfaceAddr;
use covisd::transport::bind_device_warning;

/// The bytes of a fixture: hex pairs, `#` comments to the end of a line.
fn fixture(name: &str) -> Vec<u8> {
    let path = format!(
        "{}/tests/fixtures/nl80211/{name}",
        env!("CARGO_MANIFEST_DIR")
    );
    let text = std::fs::read_to_string(&path).unwrap();
    let hex: String = text
        .lines()
        .map(|l| l.split('#').next().unwrap_or_default())
        .flat_map(str::split_whitespace)
        .collect();
    (0..hex.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&hex[i..i + 2], 16).unwrap())
        .collect()
}

fn ibss(freq_mhz: u32, width: Width, center_mhz: u32) -> InterfaceState {
    InterfaceState {
        ifindex: 3,
        name: "wlan0".into(),
        wiphy: 0,
        mode: Mode::Ibss,
        channel: Some(Channel {
            freq_mhz,
            width,
            center_mhz,
        }),
        ssid: Some("covis".into()),
    }
}

#[test]
fn parses_replies_in_the_kernels_layout() {
    let parse = |name| parse_interface_reply(&fixture(name));
    assert_eq!(
        parse("ibss-2412-ht20.hex"),
        Ok(ibss(2412, Width::Mhz(20), 2412))
    );
    assert_eq!(
        parse("ibss-5180-80.hex"),
        Ok(ibss(5180, Width::Mhz(80), 5210))
    );
    assert_eq!(
        parse("ibss-5180-ht40plus.hex"),
        Ok(ibss(5180, Width::Mhz(40), 5190))
    );
    let not_joined = parse("ibss-not-joined.hex").unwrap();
    assert_eq!(
        (not_joined.mode, not_joined.channel, not_joined.ssid),
        (Mode::Ibss, None, None)
    );
    let managed = parse("managed.hex").unwrap();
    assert_eq!(managed.mode, Mode::Managed);
    assert_eq!(managed.ssid.as_deref(), Some("lab-ap"));
    assert_eq!(
        managed.channel.map(|c| (c.freq_mhz, c.width)),
        Some((5500, Width::Mhz(40)))
    );
    let monitor = parse("monitor.hex").unwrap();
    assert_eq!(
        (monitor.name.as_str(), monitor.ifindex, monitor.mode),
        ("mon0", 5, Mode::Monitor)
    );
    assert_eq!(monitor.channel.map(|c| c.width), Some(Width::NoHt20));
    assert_eq!(
        parse("not-wireless.hex"),
        Err(NotWireless::NoWirelessDevice)
    );
}

#[test]
fn a_truncated_or_foreign_reply_is_one_error() {
    let bytes = fixture("ibss-2412-ht20.hex");
    for cut in [0, 10, 19, bytes.len() - 3] {
        match parse_interface_reply(&bytes[..cut]) {
            Err(NotWireless::Failed(e)) => assert!(e.contains("malformed"), "{e}"),
            other => panic!("cut at {cut}: {other:?}"),
        }
    }
    // The same attributes under another command (NEW_STATION, 19).
    let mut other = bytes.clone();
    other[16] = 19;
    assert!(matches!(
        parse_interface_reply(&other),
        Err(NotWireless::Failed(_))
    ));
}

const CONF: &str = "# the team\nCELL=covis\nFREQ=2412\nWIDTH=HT20\nMCAST_RATE=6\nBSSID=02:c0:71:50:00:01\nREGDOM=DE\nADDRESS=10.77.0.7/24\n";

#[test]
fn ibss_conf_parses_the_shipped_example_and_names_bad_lines() {
    let shipped = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/ibss-wlan0.conf");
    let conf = IbssConf::load(Path::new(shipped)).unwrap();
    assert_eq!(
        (conf.freq_mhz, conf.width, conf.mcast_rate_mbps),
        (5180, IbssWidth::Ht20, Some(6))
    );
    let f = Path::new("ibss.conf");
    let bad = |text: &str, needles: &[&str]| {
        let e = IbssConf::parse(text, f).unwrap_err();
        assert_eq!(e.lines().count(), 1, "{e}");
        for n in needles {
            assert!(e.contains(n), "{n:?} missing in {e}");
        }
    };
    bad(
        "CELL=covis\nCHANNEL=1\n",
        &["ibss.conf line 2", "unknown key CHANNEL"],
    );
    bad(
        "CELL=covis\nFREQ=2412\nWIDTH=HT30\n",
        &["line 3", "WIDTH HT30"],
    );
    bad("CELL=\"covis\"\n", &["line 1", "quotes"]);
    bad("FREQ=24x2\n", &["FREQ 24x2"]);
    bad("CELL=covis\nWIDTH=HT20\n", &["FREQ is required"]);
    bad("just words\n", &["line 1", "KEY=VALUE"]);
    let no_rate = IbssConf::parse("CELL=c\nFREQ=2412\nWIDTH=NOHT\n", f).unwrap();
    assert_eq!(no_rate.mcast_rate_mbps, None);
}

fn setup(config: &str, ibss: &str, applied: Option<&str>) -> Setup {
    let config = Config::parse(config, Path::new("covisd.toml")).unwrap();
    let ibss_file = PathBuf::from("/etc/covisd/ibss-wlan0.conf");
    let applied_file = PathBuf::from("/run/covis-ibss/wlan0/applied.conf");
    Setup {
        phy: config.protocol.phy().unwrap(),
        interface: "wlan0".into(),
        config,
        ibss: IbssConf::parse(ibss, &ibss_file),
        ibss_file,
        applied: applied.map(|a| IbssConf::parse(a, &applied_file)),
        applied_file,
    }
}

const CONFIG_24: &str = "interface = \"wlan0\"\n[protocol]\nband = \"2.4\"\nphy_rate_mbps = 6\n";

fn healthy() -> Observed {
    Observed {
        ifindex: Some(3),
        wireless: Ok(ibss(2412, Width::Mhz(20), 2412)),
        address: Some(InterfaceAddr {
            addr: Ipv4Addr::new(10, 77, 0, 7),
            broadcast: Ipv4Addr::new(10, 77, 0, 255),
            running: true,
        }),
        mtu: Some(1500),
        port: PortProbe::Free,
    }
}

/// The failing checks, each with its line.
fn failures(s: &Setup, o: &Observed) -> Vec<(&'static str, String)> {
    checks(s, o)
        .into_iter()
        .filter_map(|f| match f.outcome {
            Outcome::Fail(t) => Some((f.check, t)),
            _ => None,
        })
        .collect()
}

/// Exactly one check fails, `check`, and its line holds every needle.
fn fails_only(s: &Setup, o: &Observed, check: &str, needles: &[&str]) {
    let f = failures(s, o);
    assert_eq!(f.len(), 1, "{f:?}");
    assert_eq!(f[0].0, check, "{f:?}");
    for n in needles {
        assert!(f[0].1.contains(n), "{n:?} missing in {:?}", f[0].1);
    }
}

#[test]
fn a_healthy_ibss_prints_what_the_docs_show() {
    let conf5 = CONF.replace("FREQ=2412", "FREQ=5180");
    let s = setup("interface = \"wlan0\"\n", &conf5, Some(&conf5));
    let o = Observed {
        wireless: Ok(ibss(5180, Width::Mhz(20), 5180)),
        port: PortProbe::HeldByCovisd,
        ..healthy()
    };
    let all = checks(&s, &o);
    assert_eq!(all.len(), 10, "{all:?}");
    for f in &all {
        assert!(matches!(f.outcome, Outcome::Ok(_)), "{f}");
    }
    let docs = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../docs/deployment.md"
    ))
    .unwrap();
    let after = &docs[docs
        .find("a_healthy_ibss_prints_what_the_docs_show")
        .expect("named in the docs")..];
    let block = after
        .split("```text\n")
        .nth(1)
        .and_then(|b| b.split("```").next())
        .unwrap();
    let printed: Vec<String> = all.iter().map(ToString::to_string).collect();
    assert_eq!(block.lines().collect::<Vec<_>>(), printed);
    // At 2.4 GHz with the port free, too.
    assert!(failures(&setup(CONFIG_24, CONF, Some(CONF)), &healthy()).is_empty());
}

#[test]
fn an_mtu_too_small_for_the_datagrams_fails_and_says_what_to_set() {
    let big = format!("{CONFIG_24}max_datagram_payload = 1600\n");
    let s = setup(&big, CONF, Some(CONF));
    fails_only(
        &s,
        &healthy(),
        "mtu",
        &[
            "max_datagram_payload = 1600 needs an MTU of at least 1628 on \"wlan0\", which has 1500",
            "ip link set dev wlan0 mtu 1628",
            "at most 1472 on every robot",
        ],
    );
    let raised = Observed {
        mtu: Some(2304),
        ..healthy()
    };
    assert!(failures(&s, &raised).is_empty());
    // 1472 bytes fill a 1500-byte MTU exactly.
    let edge = format!("{CONFIG_24}max_datagram_payload = 1472\n");
    assert!(failures(&setup(&edge, CONF, Some(CONF)), &healthy()).is_empty());
    let unknown = Observed {
        mtu: None,
        ..healthy()
    };
    fails_only(&s, &unknown, "mtu", &["no MTU for wlan0"]);
}

#[test]
fn each_failure_is_its_own_line() {
    let s = setup(CONFIG_24, CONF, Some(CONF));
    let mut o = healthy();
    o.ifindex = None;
    let f = checks(&s, &o);
    assert!(matches!(&f[0].outcome, Outcome::Fail(t) if t.contains("wlan0 does not exist")));
    assert!(
        f.iter()
            .filter(|f| matches!(f.outcome, Outcome::Skip(_)))
            .count()
            == 6
    );

    // Not wireless: with radio_link = true, time sync fails as well.
    let mut o = healthy();
    o.wireless = Err(NotWireless::NoWirelessDevice);
    let f = failures(&s, &o);
    assert_eq!(
        f.iter().map(|f| f.0).collect::<Vec<_>>(),
        ["wireless", "time sync"]
    );
    assert!(
        f[0].1
            .contains("not wireless: nl80211 knows no wireless device"),
        "{f:?}"
    );
    assert!(
        f[1].1.contains("radio_link = true but wlan0 is no radio"),
        "{f:?}"
    );
    // A wired link needs radio_link = false, and then passes time sync; a radio needs true.
    let wired = setup(
        &format!("{CONFIG_24}radio_link = false\n"),
        CONF,
        Some(CONF),
    );
    fails_only(&wired, &o, "wireless", &["not wireless"]);
    fails_only(
        &wired,
        &healthy(),
        "time sync",
        &["radio_link = false on the radio"],
    );
    o.wireless = Err(NotWireless::NoNl80211);
    fails_only(&wired, &o, "wireless", &["cfg80211"]);

    for (fixture_name, mode) in [("managed.hex", "managed"), ("monitor.hex", "monitor")] {
        let mut o = healthy();
        o.wireless = parse_interface_reply(&fixture(fixture_name));
        fails_only(
            &s,
            &o,
            "mode",
            &[&format!("in {mode} mode, not IBSS"), "covis-ibss@wlan0"],
        );
    }
    let mut o = healthy();
    o.wireless = parse_interface_reply(&fixture("ibss-not-joined.hex"));
    fails_only(&s, &o, "channel", &["joined no IBSS cell"]);
    o.wireless = Ok(ibss(2437, Width::Mhz(20), 2437));
    fails_only(&s, &o, "channel", &["on 2437 MHz", "says 2412 MHz HT20"]);
    o.wireless = Ok(ibss(2412, Width::NoHt20, 2412));
    fails_only(&s, &o, "channel", &["20 MHz (no HT)", "HT20"]);
    let ht40 = CONF.replace("HT20", "HT40-");
    let s40 = setup(CONFIG_24, &ht40, Some(&ht40));
    o.wireless = Ok(ibss(2412, Width::Mhz(40), 2422));
    fails_only(&s40, &o, "channel", &["centre 2422", "HT40-"]);
    o.wireless = Ok(ibss(2412, Width::Mhz(40), 2402));
    assert!(failures(&s40, &o).is_empty());

    // 5 GHz at 80 MHz against a 2.4 GHz config: the channel and the band.
    let c80 = CONF
        .replace("FREQ=2412", "FREQ=5180")
        .replace("HT20", "80MHz");
    let s80 = setup(CONFIG_24, &c80, Some(&c80));
    o.wireless = parse_interface_reply(&fixture("ibss-5180-80.hex"));
    fails_only(
        &s80,
        &o,
        "band",
        &["FREQ=5180 is 5 GHz", "protocol.band = \"2.4\""],
    );
    let s80_5 = setup("interface = \"wlan0\"\n", &c80, Some(&c80));
    assert!(failures(&s80_5, &o).is_empty());
}

#[test]
fn the_multicast_rate_is_checked_against_the_join_record() {
    let o = healthy();
    fails_only(
        &setup(CONFIG_24, CONF, None),
        &o,
        "mcast rate",
        &["kernel does not report", "applied.conf"],
    );
    let no_rate = CONF.replace("MCAST_RATE=6\n", "");
    fails_only(
        &setup(CONFIG_24, &no_rate, Some(&no_rate)),
        &o,
        "mcast rate",
        &["without MCAST_RATE", "lowest basic rate"],
    );
    let at12 = CONF.replace("MCAST_RATE=6", "MCAST_RATE=12");
    fails_only(
        &setup(CONFIG_24, &at12, Some(&at12)),
        &o,
        "mcast rate",
        &["at 12 Mbit/s", "phy_rate_mbps = 6"],
    );
    // The conf was edited after the join.
    let other_cell = CONF.replace("CELL=covis", "CELL=team2");
    fails_only(
        &setup(CONFIG_24, &other_cell, Some(CONF)),
        &o,
        "mcast rate",
        &["changed since the join"],
    );
    fails_only(
        &setup(CONFIG_24, CONF, Some("FREQ=1\n")),
        &o,
        "mcast rate",
        &["applied.conf", "CELL is required"],
    );
}

#[test]
fn address_and_port_failures() {
    let s = setup(CONFIG_24, CONF, Some(CONF));
    let mut o = healthy();
    o.address = None;
    fails_only(&s, &o, "address", &["no IPv4 address", "ADDRESS"]);
    o.address = Some(InterfaceAddr {
        running: false,
        ..healthy().address.unwrap()
    });
    fails_only(&s, &o, "address", &["down"]);
    let mut o = healthy();
    o.port = PortProbe::InUse;
    fails_only(&s, &o, "port", &["7401 is already in use"]);
    // A user outside the socket's group cannot ask covisd: held, not confirmed, not a fault.
    o.port = PortProbe::HeldByUnconfirmed;
    let port = checks(&s, &o)
        .into_iter()
        .find(|f| f.check == "port")
        .unwrap();
    assert!(
        matches!(&port.outcome, Outcome::Ok(t) if t.contains("most likely by covisd")),
        "{port}"
    );
    // A missing IBSS conf fails the checks that compare with it (the multicast rate is the
    // join record's).
    let mut missing = setup(CONFIG_24, CONF, Some(CONF));
    missing.ibss = Err("/etc/covisd/ibss-wlan0.conf: cannot read: No such file".into());
    let f = failures(&missing, &healthy());
    assert_eq!(
        f.iter().map(|f| f.0).collect::<Vec<_>>(),
        ["channel", "band"]
    );
    assert!(
        f.iter()
            .all(|f| f.1.contains("ibss-wlan0.conf: cannot read")),
        "{f:?}"
    );
}

#[test]
fn so_bindtodevice_says_which_is_missing() {
    let enodev = std::io::Error::from_raw_os_error(libc::ENODEV);
    let eperm = std::io::Error::from_raw_os_error(libc::EPERM);
    let w = bind_device_warning("wlan9", &enodev, false);
    assert!(
        w.contains("interface wlan9 does not exist") && !w.contains("CAP_NET_RAW"),
        "{w}"
    );
    let w = bind_device_warning("wlan0", &eperm, true);
    assert!(
        w.contains("CAP_NET_RAW is missing") && !w.contains("does not exist"),
        "{w}"
    );
}

fn doctor(args: &[&str], netns: Option<&str>) -> Output {
    let bin = env!("CARGO_BIN_EXE_covisd");
    let mut cmd = match netns {
        Some(ns) => {
            let mut c = Command::new("ip");
            c.args(["netns", "exec", ns, bin]);
            c
        }
        None => Command::new(bin),
    };
    cmd.arg("doctor").args(args).output().unwrap()
}

/// The line of `check` in doctor's output.
fn line<'a>(out: &'a str, check: &str) -> &'a str {
    out.lines()
        .find(|l| l.get(5..).is_some_and(|r| r.starts_with(check)))
        .unwrap_or_else(|| panic!("no {check} line in {out}"))
}

#[test]
fn for_real_a_missing_interface_and_a_port_in_use() {
    let dir = covis_tests::TempDir::new("doctor");
    let held = UdpSocket::bind((Ipv4Addr::UNSPECIFIED, 0)).unwrap();
    let port = held.local_addr().unwrap().port();
    let config = dir.path("covisd.toml");
    let api = dir.path("none.sock");
    std::fs::write(
        &config,
        format!(
            "interface = \"nosuch0\"\nport = {port}\n[api]\nsocket = \"{}\"\n",
            api.display()
        ),
    )
    .unwrap();
    let ibss = dir.path("ibss.conf");
    std::fs::write(&ibss, CONF).unwrap();
    let out = doctor(
        &[
            "--config",
            config.to_str().unwrap(),
            "--ibss",
            ibss.to_str().unwrap(),
        ],
        None,
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(!out.status.success(), "{text}");
    assert!(
        line(&text, "interface").starts_with("FAIL") && text.contains("nosuch0 does not exist"),
        "{text}"
    );
    assert!(
        line(&text, "port").starts_with("FAIL")
            && text.contains(&format!("{port} is already in use")),
        "{text}"
    );
    // The default 2412 MHz conf against the default 5 GHz band.
    assert!(line(&text, "band").starts_with("FAIL"), "{text}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains("checks failed"), "{err}");
    drop(held);
    let out = doctor(
        &[
            "--config",
            config.to_str().unwrap(),
            "--ibss",
            ibss.to_str().unwrap(),
        ],
        None,
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(line(&text, "port").starts_with("ok"), "{text}");

    // Bad arguments and configs: one line, non-zero.
    for (args, needle) in [
        (
            vec!["--config"],
            "a value is required for '--config <FILE>'",
        ),
        (vec!["--bogus", "x"], "unexpected argument '--bogus'"),
        (vec![], "--config <FILE>"),
        (vec!["--config", "/nonexistent.toml"], "cannot read"),
    ] {
        let out = doctor(&args, None);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.trim_end().lines().count() == 1 && err.contains(needle),
            "{args:?}: {err}"
        );
    }
    std::fs::write(&config, "transport = \"air\"\nnode_id = 1\n").unwrap();
    let out = doctor(&["--config", config.to_str().unwrap()], None);
    assert!(String::from_utf8_lossy(&out.stderr).contains("uses no radio"));
}

fn is_root() -> bool {
    // SAFETY: geteuid has no preconditions.
    unsafe { libc::geteuid() == 0 }
}

#[test]
fn for_real_a_veth_is_not_wireless() {
    if !is_root() {
        eprintln!("SKIPPED: network namespaces need root (CAP_NET_ADMIN)");
        return;
    }
    let ns = format!("cvdoc{}", std::process::id() % 100_000);
    let _guard = covis_tests::Netns(vec![ns.clone()]);
    ip(&["netns", "add", &ns]);
    ip(&[
        "-n", &ns, "link", "add", "eth0", "type", "veth", "peer", "name", "eth1",
    ]);
    ip(&[
        "-n",
        &ns,
        "addr",
        "add",
        "10.77.0.1/24",
        "brd",
        "+",
        "dev",
        "eth0",
    ]);
    ip(&["-n", &ns, "link", "set", "eth0", "up"]);
    ip(&["-n", &ns, "link", "set", "eth1", "up"]);
    let dir = covis_tests::TempDir::new("doctor-veth");
    let config = dir.path("covisd.toml");
    std::fs::write(&config, "interface = \"eth0\"\n").unwrap();
    let out = doctor(&["--config", config.to_str().unwrap()], Some(&ns));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(!out.status.success(), "{text}");
    assert!(line(&text, "interface").starts_with("ok"), "{text}");
    let wireless = line(&text, "wireless");
    assert!(
        wireless.starts_with("FAIL") && wireless.contains("eth0 is not wireless"),
        "{text}"
    );
    assert!(line(&text, "mode").starts_with("skip"), "{text}");
    assert!(
        line(&text, "time sync").contains("radio_link = true but eth0 is no radio"),
        "{text}"
    );
    assert!(line(&text, "address").contains("10.77.0.1"), "{text}");
    assert!(
        line(&text, "mcast rate").contains("/run/covis-ibss/eth0/applied.conf"),
        "{text}"
    );
    assert!(line(&text, "channel").starts_with("skip"), "{text}");
    // Without the IBSS conf, the checks that need it say which file is missing.
    assert!(
        line(&text, "band").contains("/etc/covisd/ibss-eth0.conf: cannot read"),
        "{text}"
    );
}
