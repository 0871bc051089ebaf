//! The command line: keygen, check-config, and one-line errors for bad configs and keys.

use std::os::unix::fs::PermissionsExt;
use std::process::{Command, Output};

use covis_tests::{keyed_dir, TempDir};

fn covisd(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_covisd"))
        .args(args)
        .output()
        .unwrap()
}

fn one_line_error(out: &Output, needles: &[&str]) {
    assert!(!out.status.success(), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim_end().lines().count(), 1, "not one line: {err}");
    for n in needles {
        assert!(err.contains(n), "{n:?} missing in {err}");
    }
}

#[test]
fn keygen_writes_a_private_key_once() {
    let dir = TempDir::new("keygen");
    let key = dir.path("swarm.key");
    let k = key.to_str().unwrap();
    assert!(covisd(&["keygen", k]).status.success());
    let mode = std::fs::metadata(&key).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode, 0o600);
    let text = std::fs::read(&key).unwrap();
    covis_protocol::SwarmKey::parse_key_file(&text).unwrap();
    one_line_error(&covisd(&["keygen", k]), &[k, "exists"]);
    assert_eq!(std::fs::read(&key).unwrap(), text, "overwritten");
}

#[test]
fn check_config_accepts_good_and_names_the_file_of_bad() {
    let (dir, key) = keyed_dir("check", 1);
    let good = dir.path("good.toml");
    std::fs::write(
        &good,
        format!("interface = \"lo\"\nkey_file = \"{}\"\n", key.display()),
    )
    .unwrap();
    let out = covisd(&["check-config", good.to_str().unwrap()]);
    assert!(out.status.success(), "{out:?}");
    assert!(String::from_utf8_lossy(&out.stdout).contains("ok"));

    let bad = dir.path("bad.toml");
    let b = bad.to_str().unwrap();
    std::fs::write(&bad, "interface = \"lo\"\ninsecure = true\nporrt = 1\n").unwrap();
    one_line_error(&covisd(&["check-config", b]), &[b, "line 3", "porrt"]);
    one_line_error(&covisd(&["run", "--config", b]), &[b, "porrt"]);

    std::fs::write(&bad, "interface = \"lo\"\n").unwrap();
    one_line_error(&covisd(&["run", "--config", b]), &[b, "insecure = true"]);

    let missing = dir.path("missing.key");
    std::fs::write(
        &bad,
        format!("interface = \"lo\"\nkey_file = \"{}\"\n", missing.display()),
    )
    .unwrap();
    one_line_error(
        &covisd(&["run", "--config", b]),
        &[missing.to_str().unwrap(), "cannot read the key file"],
    );
    std::fs::write(&missing, "0123").unwrap();
    one_line_error(
        &covisd(&["check-config", b]),
        &[missing.to_str().unwrap(), "64"],
    );

    let nofile = dir.path("nofile.toml");
    one_line_error(
        &covisd(&["check-config", nofile.to_str().unwrap()]),
        &[nofile.to_str().unwrap(), "cannot read"],
    );
    assert!(!covisd(&["frobnicate"]).status.success());
}

#[test]
fn example_config_is_valid() {
    let (dir, key) = keyed_dir("example", 3);
    let example = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../deploy/covisd.toml"
    ))
    .unwrap();
    // The example names the systemd credential; point it at a file for the check.
    let text = example.replace("credential:swarm.key", key.to_str().unwrap());
    assert_ne!(text, example, "the example should use the credential form");
    // It names group covis, which exists on a robot (docs/deployment.md), not necessarily
    // here: root exists everywhere.
    let text = text.replace("group = \"covis\"", "group = \"root\"");
    let file = dir.path("covisd.toml");
    std::fs::write(&file, text).unwrap();
    let out = covisd(&["check-config", file.to_str().unwrap()]);
    assert!(out.status.success(), "{out:?}");
}
