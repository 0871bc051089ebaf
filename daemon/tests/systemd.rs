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
