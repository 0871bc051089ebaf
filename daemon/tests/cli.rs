//! The command line: keygen, check-config, and one-line errors for bad configs and keys;
//! help that writes nothing, the local API clients when the daemon goes away or their reader
//! does, logs without colour codes. (Every program's --help, --version, completions and man
//! page: tests/tests/cli.rs.)

use std::io::{BufRead, BufReader};
use std::os::unix::fs::PermissionsExt;
use std::process::{Command, Output, Stdio};

use covis_tests::{free_udp_port, keyed_dir, Daemon, TempDir};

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
    let out = covisd(&["frobnicate"]);
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    one_line_error(&out, &["covisd: unrecognized subcommand 'frobnicate'"]);
}

/// `covisd` run in `dir` (as its working directory).
fn covisd_in(dir: &TempDir, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_covisd"))
        .args(args)
        .current_dir(&dir.0)
        .output()
        .unwrap()
}

#[test]
fn help_prints_and_writes_nothing_and_keygen_dash_prints_the_key() {
    let dir = TempDir::new("keygen-help");
    for args in [
        &["keygen", "--help"][..],
        &["run", "--help"],
        &["help", "keygen"],
    ] {
        let out = covisd_in(&dir, args);
        assert_eq!(out.status.code(), Some(0), "{args:?}: {out:?}");
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(text.contains("Usage: covisd"), "{args:?}: {text}");
    }
    let entries = || std::fs::read_dir(&dir.0).unwrap().count();
    assert_eq!(entries(), 0, "help wrote a file");

    let out = covisd_in(&dir, &["keygen", "-"]);
    assert!(out.status.success(), "{out:?}");
    assert_eq!(entries(), 0, "`keygen -` wrote a file");
    assert_eq!(out.stdout.len(), 65, "64 hex digits and a newline");
    covis_protocol::SwarmKey::parse_key_file(&out.stdout).unwrap();
    let again = covisd_in(&dir, &["keygen", "-"]);
    assert_ne!(out.stdout, again.stdout, "a fresh key each time");

    // `run` without its file: a usage error naming what is missing.
    let out = covisd_in(&dir, &["run"]);
    assert_eq!(out.status.code(), Some(2));
    one_line_error(&out, &["--config <FILE>", "covisd --help"]);
}

/// A daemon on loopback (no key: the test needs none).
fn loopback_daemon(dir: &TempDir, name: &str) -> Daemon {
    let config = format!(
        "interface = \"lo\"\nnode_id = 9\nport = {}\ninsecure = true\n",
        free_udp_port()
    );
    Daemon::start(dir, name, &config)
}

#[test]
fn watch_fails_with_one_line_when_the_daemon_goes_away() {
    let dir = TempDir::new("watch-dies");
    let mut d = loopback_daemon(&dir, "dies");
    let mut watch = Command::new(env!("CARGO_BIN_EXE_covisd"))
        .args(["watch", "--events", "stats", "--socket"])
        .arg(&d.socket)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Once an event has arrived, watch is subscribed; then the daemon stops.
    let mut lines = BufReader::new(watch.stdout.take().unwrap()).lines();
    let first = lines.next().unwrap().unwrap();
    assert!(first.starts_with("stats: "), "{first}");
    d.terminate();
    for line in lines {
        line.unwrap();
    }
    let out = watch.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    one_line_error(
        &out,
        &["covisd: local API: the daemon at", "closed the connection"],
    );

    // Its log (stderr into a file, not a terminal) has no colour codes.
    let log = std::fs::read_to_string(dir.path("dies.log")).unwrap();
    assert!(log.contains("INFO"), "{log}");
    assert!(
        !log.contains('\x1b'),
        "colour codes in a redirected log: {log:?}"
    );
}

#[test]
fn a_closed_standard_output_ends_the_clients_quietly() {
    let dir = TempDir::new("closed-pipe");
    let d = loopback_daemon(&dir, "pipe");
    // `watch --json | head -1`: the reader leaves after the first line.
    let mut watch = Command::new(env!("CARGO_BIN_EXE_covisd"))
        .args(["watch", "--json", "--events", "stats", "--socket"])
        .arg(&d.socket)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut reader = BufReader::new(watch.stdout.take().unwrap());
    let mut first = String::new();
    reader.read_line(&mut first).unwrap();
    assert!(first.starts_with('{'), "{first}");
    drop(reader);
    let out = watch.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(0), "{out:?}");
    assert_eq!(String::from_utf8_lossy(&out.stderr), "", "said something");

    // `status --json | head -c1`, `peers | true`: the pipe is closed before they write.
    for args in [&["status", "--json"][..], &["peers"]] {
        let (reader, writer) = std::io::pipe().unwrap();
        drop(reader);
        let out = Command::new(env!("CARGO_BIN_EXE_covisd"))
            .args(args)
            .arg("--socket")
            .arg(&d.socket)
            .stdout(writer)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(0), "{args:?}: {out:?}");
        assert_eq!(String::from_utf8_lossy(&out.stderr), "", "{args:?}");
    }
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
    // ... and an interface this machine need not have.
    let text = text.replace("interface = \"wlan0\"", "interface = \"lo\"");
    // It names group covis, which exists on a robot (docs/deployment.md), not necessarily
    // here: root exists everywhere.
    let text = text.replace("group = \"covis\"", "group = \"root\"");
    let file = dir.path("covisd.toml");
    std::fs::write(&file, text).unwrap();
    let out = covisd(&["check-config", file.to_str().unwrap()]);
    assert!(out.status.success(), "{out:?}");
}

#[test]
fn check_config_and_run_refuse_what_would_fail_later_with_one_line() {
    let (dir, key) = keyed_dir("refuse", 2);
    let bad = dir.path("bad.toml");
    let b = bad.to_str().unwrap();
    let k = key.display();

    // A missing interface: refused at once, or after `wait_for_interface` seconds by run.
    let missing = format!("interface = \"nosuch9\"\nkey_file = \"{k}\"\n");
    std::fs::write(&bad, &missing).unwrap();
    let needles = [
        b,
        "interface \"nosuch9\" does not exist",
        "wait_for_interface",
    ];
    one_line_error(&covisd(&["check-config", b]), &needles);
    one_line_error(&covisd(&["run", "--config", b]), &needles);
    std::fs::write(&bad, format!("{missing}wait_for_interface = 1\n")).unwrap();
    let out = covisd(&["check-config", b]);
    assert!(out.status.success(), "{out:?}");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("interface nosuch9 absent now (run waits up to 1 s)"),
        "{text}"
    );
    let start = std::time::Instant::now();
    let out = covisd(&["run", "--config", b]);
    let waited = start.elapsed();
    assert!(!out.status.success(), "{out:?}");
    // The log said it waits; the error is the last line.
    let err = String::from_utf8_lossy(&out.stderr);
    let last = err.trim_end().lines().last().unwrap_or_default();
    assert!(last.starts_with(&format!("covisd: {b}: ")), "{err}");
    assert!(last.contains("does not exist after waiting 1 s"), "{err}");
    assert!(waited >= std::time::Duration::from_secs(1), "{waited:?}");

    // A key file that others can read: refused like ssh does, unless explicitly allowed.
    let good = format!("interface = \"lo\"\nkey_file = \"{k}\"\n");
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o644)).unwrap();
    std::fs::write(&bad, &good).unwrap();
    let chmod = format!("chmod 600 {k}");
    let needles = [key.to_str().unwrap(), "mode 0644", chmod.as_str()];
    one_line_error(&covisd(&["check-config", b]), &needles);
    one_line_error(&covisd(&["run", "--config", b]), &needles);
    std::fs::write(
        &bad,
        format!("{good}allow_insecure_key_permissions = true\n"),
    )
    .unwrap();
    let out = covisd(&["check-config", b]);
    assert!(out.status.success(), "{out:?}");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("\nwarning: the swarm key file"), "{text}");
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();

    // A queue that would exhaust memory, and a value below a range.
    std::fs::write(&bad, format!("{good}[api]\nclient_queue = 1000000000\n")).unwrap();
    let needles = [
        b,
        "api.client_queue = 1000000000 is out of range: expected 1..=4096",
    ];
    one_line_error(&covisd(&["check-config", b]), &needles);
    one_line_error(&covisd(&["run", "--config", b]), &needles);
    std::fs::write(&bad, format!("{good}[protocol]\npeer_timeout_ms = 0\n")).unwrap();
    let needles = [
        b,
        "protocol.peer_timeout_ms = 0 is out of range: expected 100..=60000",
    ];
    one_line_error(&covisd(&["check-config", b]), &needles);

    // Inference on, its model missing (and a runtime that is not there).
    let model = dir.path("missing.onnx");
    let m = model.display();
    std::fs::write(&bad, format!("{good}[inference]\npose_model = \"{m}\"\n")).unwrap();
    let pose_model = format!("inference.pose_model {m}: ");
    one_line_error(&covisd(&["check-config", b]), &[b, &pose_model]);
    one_line_error(&covisd(&["run", "--config", b]), &[b, &pose_model]);
    std::fs::write(&model, b"").unwrap();
    let runtime = dir.path("libonnxruntime.so");
    let r = runtime.display();
    let text = format!("{good}[inference]\npose_model = \"{m}\"\nruntime = \"{r}\"\n");
    std::fs::write(&bad, text).unwrap();
    let needle = format!("inference.runtime {r}: ");
    one_line_error(&covisd(&["check-config", b]), &[b, &needle]);
}
