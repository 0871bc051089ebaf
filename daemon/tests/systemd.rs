//! `deploy/covisd.service`: `systemd-analyze verify` is clean (with ExecStart pointed at
//! the binary under test) and `systemd-analyze security --offline=yes` rates its exposure
//! at most 2.5. Needs `systemd-analyze` (Debian: `apt-get install systemd`).

use std::process::Command;

fn analyze(args: &[&str]) -> std::process::Output {
    Command::new("systemd-analyze")
        .args(args)
        .output()
        .expect("systemd-analyze is needed (apt-get install systemd)")
}

#[test]
fn unit_verifies_and_is_hardened() {
    let dir = covis_tests::TempDir::new("unit");
    let unit = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../deploy/covisd.service"
    ))
    .unwrap();
    assert!(unit.contains("ExecStart=/usr/local/bin/covisd run"));
    let local = unit.replace("/usr/local/bin/covisd", env!("CARGO_BIN_EXE_covisd"));
    let path = dir.path("covisd.service");
    std::fs::write(&path, local).unwrap();
    let p = path.to_str().unwrap();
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
        .unwrap_or_else(|| panic!("cannot read {line:?}"));
    assert!(level <= 2.5, "{line}");
}
