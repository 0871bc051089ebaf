//! `deploy/covisd.service`, alone and with the GPU drop-in `deploy/covisd-gpu.conf`:
//! `systemd-analyze verify` is clean (with ExecStart pointed at the binary under test) and
//! `systemd-analyze security --offline=yes` rates its exposure at most 2.5. Needs
//! `systemd-analyze` (Debian: `apt-get install systemd`).

use std::process::Command;

fn analyze(args: &[&str]) -> std::process::Output {
    Command::new("systemd-analyze")
        .args(args)
        .output()
        .expect("systemd-analyze is needed (apt-get install systemd)")
}

/// Writes the unit (ExecStart pointed at the binary under test) and, with `gpu`, the GPU
/// drop-in beside it; checks that `verify` is clean; returns the exposure line and level.
fn verify_and_rate(gpu: bool) -> (String, f64) {
    let dir = covis_tests::TempDir::new(if gpu { "unit-gpu" } else { "unit" });
    let deploy = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy");
    let unit = std::fs::read_to_string(format!("{deploy}/covisd.service")).unwrap();
    assert!(unit.contains("ExecStart=/usr/bin/covisd run"));
    let local = unit.replace("/usr/bin/covisd", env!("CARGO_BIN_EXE_covisd"));
    let path = dir.path("covisd.service");
    std::fs::write(&path, local).unwrap();
    if gpu {
        // systemd-analyze reads drop-ins from <unit>.d/ beside the unit it is given.
        std::fs::create_dir_all(dir.path("covisd.service.d")).unwrap();
        std::fs::copy(
            format!("{deploy}/covisd-gpu.conf"),
            dir.path("covisd.service.d/gpu.conf"),
        )
        .unwrap();
    }
    let p = path.to_str().unwrap();
    let out = analyze(&["verify", p]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success() && err.trim().is_empty(),
        "verify (gpu: {gpu}): {err}"
    );
    let out = analyze(&["security", "--offline=yes", p]);
    let text = String::from_utf8_lossy(&out.stdout);
    if gpu {
        // The drop-in is in force: the private /dev is off (the device allow-list stays).
        let private = text
            .lines()
            .find(|l| l.contains("PrivateDevices="))
            .unwrap_or_else(|| panic!("no PrivateDevices line in {text}"));
        assert!(private.contains('✗'), "{private}");
    }
    let line = text
        .lines()
        .find(|l| l.contains("Overall exposure level"))
        .unwrap_or_else(|| panic!("no exposure line in {text}"))
        .to_owned();
    let level: f64 = line
        .split(':')
        .nth(1)
        .and_then(|r| r.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("cannot read {line:?}"));
    (line, level)
}

#[test]
fn unit_verifies_and_is_hardened() {
    let (line, level) = verify_and_rate(false);
    eprintln!("{line}");
    assert!(level <= 2.5, "{line}");
}

/// `deploy/covisd-gpu.conf` opens the GPU's device nodes and what CUDA needs; the unit with
/// it still verifies and stays within the same exposure bound.
#[test]
fn gpu_drop_in_verifies_and_stays_hardened() {
    let (line, level) = verify_and_rate(true);
    eprintln!("with the GPU drop-in: {line}");
    assert!(level <= 2.5, "{line}");
}

/// `deploy/covis-ibss@.service` (ExecStart pointed at `deploy/covis-ibss`), as the instance
/// `covis-ibss@wlan0.service`: `verify` is clean and the exposure at most 2.5.
#[test]
fn ibss_unit_verifies_and_is_hardened() {
    let dir = covis_tests::TempDir::new("unit-ibss");
    let deploy = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy");
    let unit = std::fs::read_to_string(format!("{deploy}/covis-ibss@.service")).unwrap();
    for needle in [
        "ExecStart=/usr/lib/covisd/covis-ibss join %I /etc/covisd/ibss-%I.conf",
        "Before=covisd.service",
        "BindsTo=sys-subsystem-net-devices-%i.device",
    ] {
        assert!(unit.contains(needle), "{needle:?} missing");
    }
    let local = unit.replace(
        "/usr/lib/covisd/covis-ibss",
        &format!("{deploy}/covis-ibss"),
    );
    std::fs::write(dir.path("covis-ibss@.service"), local).unwrap();
    let instance = dir.path("covis-ibss@wlan0.service");
    let p = instance.to_str().unwrap();
    let out = analyze(&["verify", p]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success() && err.trim().is_empty(),
        "verify: {err}"
    );
    let out = analyze(&["security", "--offline=yes", p]);
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text
        .lines()
        .find(|l| l.contains("Overall exposure level"))
        .unwrap_or_else(|| panic!("no exposure line in {text}"));
    eprintln!("{line}");
    let level: f64 = line
        .split(':')
        .nth(1)
        .and_then(|r| r.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap();
    assert!(level <= 2.5, "{line}");
}

/// What `iw phy phy0 info` prints of the interface modes (abridged), with and without IBSS.
const PHY_INFO_IBSS: &str = "Wiphy phy0\n\tmax # scan SSIDs: 4\n\tSupported interface modes:\n\t\t * IBSS\n\t\t * managed\n\t\t * AP\n\t\t * monitor\n\tBand 1:\n";
const PHY_INFO_NO_IBSS: &str = "Wiphy phy0\n\tSupported interface modes:\n\t\t * managed\n\t\t * AP\n\t\t * monitor\n\t\t * P2P-client\n\tBand 1:\n\t\tCapabilities: 0x1862\n";

/// A folder with stand-in `iw`, `ip` and `nmcli` (each logs its arguments to `log`), a fake
/// sysfs with `wlan0` on `phy0`, and a runtime directory.
struct Stage {
    dir: covis_tests::TempDir,
}

impl Stage {
    fn new(tag: &str, phy_info: &str, nm_state: &str) -> Stage {
        let dir = covis_tests::TempDir::new(tag);
        let bin = dir.path("bin");
        std::fs::create_dir_all(&bin).unwrap();
        std::fs::write(dir.path("phy-info"), phy_info).unwrap();
        let log = dir.path("log");
        for tool in ["iw", "ip"] {
            let script = format!(
                "#!/bin/sh\necho \"{tool} $*\" >> {log}\n[ \"$1 $3\" = \"phy info\" ] && cat {}\nexit 0\n",
                dir.path("phy-info").display(),
                log = log.display()
            );
            write_executable(&bin.join(tool), &script);
        }
        write_executable(
            &bin.join("nmcli"),
            &format!("#!/bin/sh\necho 'wlan0:{nm_state}'\n"),
        );
        let net = dir.path("sys/class/net/wlan0/phy80211");
        std::fs::create_dir_all(&net).unwrap();
        std::fs::write(net.join("name"), "phy0\n").unwrap();
        std::fs::write(dir.path("sys/class/net/wlan0/mtu"), "1500\n").unwrap();
        std::fs::create_dir_all(dir.path("sys/class/net/eth0")).unwrap();
        Stage { dir }
    }

    fn run(&self, args: &[&str]) -> std::process::Output {
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/covis-ibss");
        Command::new("bash")
            .arg(script)
            .args(args)
            .env(
                "PATH",
                format!("{}:/usr/bin:/bin", self.dir.path("bin").display()),
            )
            .env("COVIS_IBSS_SYSFS", self.dir.path("sys"))
            .env("RUNTIME_DIRECTORY", self.dir.path("run"))
            .output()
            .unwrap()
    }

    fn log(&self) -> String {
        std::fs::read_to_string(self.dir.path("log")).unwrap_or_default()
    }
}

fn write_executable(path: &std::path::Path, text: &str) {
    use std::os::unix::fs::PermissionsExt;
    std::fs::write(path, text).unwrap();
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o755)).unwrap();
}

fn shipped_conf() -> String {
    concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/ibss-wlan0.conf").to_owned()
}

/// `deploy/covis-ibss join` with the shipped conf gives `iw` and `ip` exactly the bring-up,
/// whatever mode the interface was in, and records what doctor reads; `leave` leaves.
#[test]
fn ibss_script_joins_as_the_conf_says_and_records_it() {
    let stage = Stage::new("ibss-join", PHY_INFO_IBSS, "unmanaged");
    let out = stage.run(&["join", "wlan0", &shipped_conf()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let expected = "iw phy phy0 info
iw reg set DE
ip link set wlan0 down
iw dev wlan0 set type ibss
ip link set wlan0 up
iw dev wlan0 ibss join covis 5180 HT20 fixed-freq 02:c0:71:50:00:01 mcast-rate 6
iw dev wlan0 set power_save off
ip addr replace 10.77.0.7/24 brd + dev wlan0
";
    assert_eq!(stage.log(), expected);
    let applied = stage.dir.path("run/applied.conf");
    let record = covisd::doctor::IbssConf::load(&applied).unwrap();
    let conf = covisd::doctor::IbssConf::load(std::path::Path::new(&shipped_conf())).unwrap();
    assert_eq!(
        record, conf,
        "doctor must read the record as the conf it was joined from"
    );
    assert!(stage.run(&["leave", "wlan0"]).status.success());
    assert!(!applied.exists());
    assert!(
        stage.log().ends_with("iw dev wlan0 ibss leave\n"),
        "{}",
        stage.log()
    );
    // With the MTU set in the conf: set while the interface is down, before the join.
    let sized = Stage::new("ibss-mtu", PHY_INFO_IBSS, "unmanaged");
    let conf = std::fs::read_to_string(shipped_conf())
        .unwrap()
        .replace("#MTU=1828", "MTU=1828");
    let file = sized.dir.path("mtu.conf");
    std::fs::write(&file, conf).unwrap();
    let out = sized.run(&["join", "wlan0", file.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        sized.log().contains(
            "iw dev wlan0 set type ibss\nip link set wlan0 mtu 1828\nip link set wlan0 up\n"
        ),
        "{}",
        sized.log()
    );
    assert!(covisd::doctor::IbssConf::load(&file).is_ok());
    // Joined again (the MTU already raised), then left: the MTU from before the first join.
    std::fs::write(sized.dir.path("sys/class/net/wlan0/mtu"), "1828\n").unwrap();
    assert!(sized
        .run(&["join", "wlan0", file.to_str().unwrap()])
        .status
        .success());
    assert!(sized.run(&["leave", "wlan0"]).status.success());
    assert!(
        sized
            .log()
            .ends_with("iw dev wlan0 ibss leave\nip link set wlan0 mtu 1500\n"),
        "{}",
        sized.log()
    );
    assert!(!sized.dir.path("run/mtu-before").exists());
    // An `iw` whose output lists no interface modes: warned, and the join goes ahead.
    let unlisted = Stage::new("ibss-unlisted", "Wiphy phy0\n", "unmanaged");
    let out = unlisted.run(&["join", "wlan0", &shipped_conf()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stderr).contains("trying IBSS anyway"));
    assert!(
        unlisted.log().contains("ibss join covis 5180"),
        "{}",
        unlisted.log()
    );
}

/// Each refusal is one line on stderr, a non-zero exit, and no change to the radio.
#[test]
fn ibss_script_refuses_with_one_line() {
    let one_line = |stage: &Stage, args: &[&str], needle: &str| {
        let out = stage.run(args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} succeeded");
        assert_eq!(err.trim_end().lines().count(), 1, "{err}");
        assert!(err.contains(needle), "{needle:?} missing in {err}");
        assert!(
            !stage.log().contains("set type"),
            "{args:?} touched the radio: {}",
            stage.log()
        );
    };
    let conf = shipped_conf();
    let ok = Stage::new("ibss-refuse", PHY_INFO_IBSS, "unmanaged");
    one_line(&ok, &["join", "wlan9", &conf], "wlan9 does not exist");
    one_line(&ok, &["join", "eth0", &conf], "eth0 is not a wireless");
    one_line(&ok, &["join", "wlan0", "/nonexistent.conf"], "cannot read");
    one_line(&ok, &["join", "wlan0"], "usage");
    for (bad, needle) in [
        ("CELL=covis\nCHANNEL=36\n", "line 2: unknown key CHANNEL"),
        (
            "CELL=covis\nFREQ=5180\nWIDTH=HT20\nMCAST_RATE=7\n",
            "MCAST_RATE 7",
        ),
        (
            "CELL=covis\nFREQ=5180\nWIDTH=VHT80\nMCAST_RATE=6\n",
            "WIDTH VHT80",
        ),
        ("CELL=\"covis\"\n", "line 1: expected KEY=VALUE"),
        ("FREQ=5180\nWIDTH=HT20\nMCAST_RATE=6\n", "CELL is required"),
        (
            "CELL=covis\nFREQ=5180\nWIDTH=HT20\nMCAST_RATE=6\nMTU=3000\n",
            "MTU 3000: expected bytes from 1052 to 2304",
        ),
        (
            "CELL=covis\nFREQ=5180\nWIDTH=HT20\nMCAST_RATE=6\nMTU=0999\n",
            "MTU 0999: expected bytes",
        ),
        (
            "CELL=covis\nFREQ=5180\nWIDTH=HT20\nMCAST_RATE=6\nMTU=1000\n",
            "MTU 1000: expected bytes",
        ),
        (
            "CELL=covis\nFREQ=5180\nWIDTH=HT20\nMCAST_RATE=6\nMTU=abc\n",
            "MTU abc: expected bytes",
        ),
    ] {
        let file = ok.dir.path("bad.conf");
        std::fs::write(&file, bad).unwrap();
        one_line(&ok, &["join", "wlan0", file.to_str().unwrap()], needle);
    }
    let no_ibss = Stage::new("ibss-nodrv", PHY_INFO_NO_IBSS, "unmanaged");
    one_line(&no_ibss, &["join", "wlan0", &conf], "does not support IBSS");
    let managed = Stage::new("ibss-nm", PHY_INFO_IBSS, "disconnected");
    one_line(
        &managed,
        &["join", "wlan0", &conf],
        "NetworkManager manages wlan0",
    );
}
