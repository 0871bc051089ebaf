//! covis-swarm end to end: the real binaries (covis-swarm, covisd, covis-air) on localhost.
//! Short runs of 3 robots; each test takes a lock so that only one swarm runs at a time
//! (several would overload a two-core machine and make the timing claims meaningless).
//! The assertions are loose where wall-clock timing on shared CPUs enters.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

fn serial() -> std::sync::MutexGuard<'static, ()> {
    static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn bin() -> PathBuf {
    covis_tests::bin("covis-swarm")
}

fn scratch(tag: &str) -> PathBuf {
    let p = std::env::temp_dir().join(format!("covis-swarm-test-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&p).unwrap();
    p
}

/// Runs covis-swarm with `args` (split at spaces) plus `--json`; returns the report. Also
/// checks that it left no temporary folder behind.
fn run(tag: &str, args: &str) -> Value {
    let args: Vec<&str> = args.split_whitespace().collect();
    let dir = scratch(tag);
    let json = dir.join("report.json");
    let child = Command::new(bin())
        .args(&args)
        .args(["--table-every", "0", "--json"])
        .arg(&json)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let pid = child.id();
    let out = child.wait_with_output().unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "covis-swarm {args:?} failed:\n{text}");
    eprintln!("{text}");
    assert!(
        temp_folders_of(pid).is_empty(),
        "covis-swarm left its folder"
    );
    let report: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    report
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

#[test]
fn three_robots_hold_the_formation_and_every_daemon_delivers() {
    let _serial = serial();
    // Exact estimates (--noise 0): what remains is the controller's lag and the embeddings'
    // age, so the followers must close in on their places.
    let r = run("converge", "--robots 3 --duration 12 --settle 6 --noise 0");
    let robots = r["robots"].as_array().unwrap();
    assert_eq!(robots.len(), 3);
    for robot in robots {
        // Every daemon sent and received embeddings: 15 Hz from each of 2 peers is 30/s.
        assert!(f(&robot["received_per_s"]) > 20.0, "{robot}");
        assert!(f(&robot["sent_per_s"]) > 12.0, "{robot}");
        // The link figures arrive: a loss rate (the channel model loses a few per cent at
        // most here) and, with one parity datagram per embedding, surplus parity, not a drop.
        assert!((0.0..0.1).contains(&f(&robot["loss_rate"])), "{robot}");
        assert!(robot["surplus_parity"].as_u64() > Some(100), "{robot}");
        assert!(robot["drops"].get("redundant").is_none(), "{robot}");
        if robot["role"] == "follower" {
            // Started up to 0.57 m and 14 degrees off their places.
            assert!(f(&robot["median_tracking_error_m"]) < 0.25, "{robot}");
            // The heading lags the leader's turns on the figure-8: medians of 4.6 to 5.3
            // degrees in runs on the loaded 2-core machine, so 5 was too tight a bound.
            assert!(f(&robot["median_heading_error_deg"]) < 6.5, "{robot}");
            assert!(robot["estimates"].as_u64().unwrap() > 30, "{robot}");
            // Exact up to the f16 encoding and the oracle's float32 arithmetic.
            assert!(f(&robot["median_estimate_error_m"]) < 0.01, "{robot}");
        }
    }
    assert!(f(&r["efficiency"]) > 0.8, "{r}");
    assert!(r["drops"].get("auth_failed").is_none(), "{r}");
}

/// `--crossing`: two formations of two, each follower steering by its own leader's
/// estimates only, and the report splits the figures by formation, with covis-air's frame
/// counts.
#[test]
fn two_formations_follow_their_own_leaders() {
    let _serial = serial();
    let r = run(
        "crossing",
        "--robots 4 --crossing 20 --duration 14 --settle 5 --noise 0",
    );
    let c = &r["crossing"];
    assert_eq!(c["gap_m"], 20.0, "{c}");
    let formations = c["formations"].as_array().unwrap();
    assert_eq!(formations.len(), 2);
    for (k, g) in formations.iter().enumerate() {
        assert_eq!(g["leader"], 2 * k + 1, "{g}");
        assert_eq!(
            g["robots"],
            serde_json::json!([2 * k + 1, 2 * k + 2]),
            "{g}"
        );
        // Two robots: each receives the other's up to 15 Hz, the whole bound of 15 per
        // robot (9.9/s, E 0.66, in a loaded CI run of the debug build).
        assert!(f(&g["received_from_formation_per_s"]) > 6.0, "{g}");
        assert!(f(&g["efficiency"]) > 0.4, "{g}");
        assert!(g["frames"]["transmitted"].as_u64().unwrap() > 500, "{g}");
        // 20 m apart at the start and closest at 16.7 s: together the whole run.
        assert!(f(&g["median_tracking_error_m_together"]) < 0.5, "{g}");
        assert!(g["median_tracking_error_m_apart"].is_null(), "{g}");
    }
    for robot in r["robots"].as_array().unwrap() {
        if robot["role"] == "follower" {
            assert!(robot["estimates"].as_u64().unwrap() > 30, "{robot}");
            assert!(f(&robot["median_estimate_error_m"]) < 0.01, "{robot}");
        }
    }
    assert!(r["frames"]["transmitted"].as_u64().unwrap() > 1000, "{r}");
}

/// `--bev` with exact estimates: every daemon sends grids with both peers in them, each
/// within a few milliseconds of its poses (median), and the neighbours' views raise the
/// pooled IoU above the own views'. The oracle BEV pair: this checks the pipeline and the
/// frames, not a learned model.
#[test]
fn with_bev_the_neighbours_views_raise_the_iou() {
    let _serial = serial();
    let r = run("bev", "--robots 3 --duration 14 --settle 4 --noise 0 --bev");
    let team = &r["bev"];
    for robot in r["robots"].as_array().unwrap() {
        let b = &robot["bev"];
        assert!(b["grids"].as_u64().unwrap() > 50, "{robot}");
        assert!(f(&b["mean_peers"]) > 1.5, "{robot}");
        assert!(f(&b["median_after_pose_ms"]) < 20.0, "{robot}");
        assert!(f(&b["iou_own_view"]) > 0.0, "{robot}");
    }
    assert!(
        f(&team["iou_with_neighbours"]) > f(&team["iou_own_view"]),
        "{team}"
    );
    assert_eq!(team["unmatched"], 0, "{team}");
}

/// The children of `pid` (from /proc), recursively.
fn descendants(pid: u32) -> Vec<u32> {
    let mut out = Vec::new();
    let tasks = std::fs::read_dir(format!("/proc/{pid}/task"))
        .into_iter()
        .flatten();
    for task in tasks.flatten() {
        let children = std::fs::read_to_string(task.path().join("children")).unwrap_or_default();
        for c in children.split_whitespace().filter_map(|c| c.parse().ok()) {
            out.push(c);
            out.extend(descendants(c));
        }
    }
    out
}

fn alive(pid: u32) -> bool {
    // A zombie is dead for this purpose, but only its parent can reap it.
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(s) => !s
            .rsplit_once(") ")
            .is_some_and(|(_, rest)| rest.starts_with('Z')),
        Err(_) => false,
    }
}

/// Starts covis-swarm and waits until it has its hub and three daemons running.
// The running child is handed to the caller, which waits for it.
#[allow(clippy::zombie_processes)]
fn start_swarm(extra: &[&str]) -> (std::process::Child, Vec<u32>) {
    let mut child = Command::new(bin())
        .args(["--robots", "3", "--duration", "120", "--table-every", "1"])
        .args(extra)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let kids = descendants(child.id());
        // covis-air and three covisd.
        if kids.len() >= 4 {
            return (child, kids);
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("swarm did not start its children");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn wait_gone(pids: &[u32], limit: Duration) {
    let deadline = Instant::now() + limit;
    while pids.iter().any(|p| alive(*p)) {
        assert!(
            Instant::now() < deadline,
            "still running: {:?}",
            pids.iter().filter(|p| alive(**p)).collect::<Vec<_>>()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn temp_folders_of(pid: u32) -> Vec<PathBuf> {
    std::fs::read_dir(std::env::temp_dir())
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with(&format!("covis-swarm-{pid}-")))
        })
        .collect()
}

#[test]
fn ctrl_c_or_sigkill_leaves_no_orphans_and_no_files() {
    let _serial = serial();
    // Ctrl-C: covis-swarm stops its children itself (SIGTERM: the daemons log it), reports
    // what it measured, removes its folder.
    let dir = scratch("ctrl-c");
    let json = dir.join("report.json");
    let json_arg = json.display().to_string();
    let (mut swarm, kids) = start_swarm(&["--settle", "1", "--json", &json_arg]);
    assert_eq!(temp_folders_of(swarm.id()).len(), 1);
    std::thread::sleep(Duration::from_secs(4));
    let logs: Vec<PathBuf> = (1..=3)
        .map(|n| temp_folders_of(swarm.id())[0].join(format!("robot{n}.log")))
        .collect();
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(swarm.id() as i32, libc::SIGINT) };
    // Read the daemons' logs before covis-swarm removes them: poll until each says it was
    // told to stop, which only covis-swarm's SIGTERM does (PR_SET_PDEATHSIG is SIGKILL).
    let mut stopped = [false; 3];
    let deadline = Instant::now() + Duration::from_secs(10);
    while !stopped.iter().all(|s| *s) && Instant::now() < deadline {
        for (s, log) in stopped.iter_mut().zip(&logs) {
            *s |= std::fs::read_to_string(log).is_ok_and(|t| t.contains("SIGTERM"));
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let status = swarm.wait().unwrap();
    assert!(!status.success(), "an interrupted run exits non-zero");
    assert!(
        stopped.iter().all(|s| *s),
        "daemons stopped by SIGTERM: {stopped:?}"
    );
    wait_gone(&kids, Duration::from_secs(5));
    assert!(temp_folders_of(swarm.id()).is_empty());
    let mut err = String::new();
    std::io::Read::read_to_string(swarm.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert!(err.contains("interrupted"), "{err}");
    let r: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(r["interrupted"], true);
    let e = f(&r["efficiency"]);
    assert!(e > 0.3 && e <= 1.05, "{r}");
    let _ = std::fs::remove_dir_all(&dir);

    // SIGKILL: nothing runs on in covis-swarm, so the children go by PR_SET_PDEATHSIG.
    let (mut swarm, kids) = start_swarm(&[]);
    swarm.kill().unwrap();
    swarm.wait().unwrap();
    wait_gone(&kids, Duration::from_secs(5));
    // (Its folder stays: nothing is left to remove it. Clean up after the test.)
    for d in temp_folders_of(swarm.id()) {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn a_killed_daemon_is_back_in_the_schedule_within_two_seconds() {
    let _serial = serial();
    // The window opens (3 s) before the kill (5 s): the restarted daemon's counters must
    // join the killed one's.
    let r = run(
        "kill",
        "--robots 3 --duration 14 --settle 3 --kill-at 2:5:2",
    );
    let k = &r["kill_at"];
    assert_eq!(k["robot"], 2);
    let scheduled = f(&k["scheduled_after_s"]);
    let tracking = f(&k["tracking_after_s"]);
    // Both from the moment the daemon was started again.
    assert!((0.0..2.0).contains(&scheduled), "{k}");
    assert!((0.0..3.0).contains(&tracking), "{k}");
    // Two peers at 15 Hz at most, less the 2 s it was down out of the 11 s measured.
    let robot2 = &r["robots"][1];
    let rx = f(&robot2["received_per_s"]);
    assert!((15.0..=30.5).contains(&rx), "{robot2}");
    // Its peers saw it restart with a new boot epoch: nothing refused as a replay.
    for reason in ["auth_failed", "replayed", "stale_epoch"] {
        assert!(r["drops"].get(reason).is_none(), "{reason}: {r}");
    }
}

#[test]
fn hostile_datagrams_are_all_refused_and_tracking_goes_on() {
    let _serial = serial();
    let r = run("hostile", "--robots 3 --duration 12 --settle 6 --hostile");
    let h = &r["hostile"];
    assert_eq!(h["forged_or_replayed_accepted"], false, "{h}");
    let sent = h["injector"]["sent"].as_u64().unwrap();
    assert!(sent > 100, "{h}");
    // Each hostile datagram reaches up to three daemons; all are refused and counted.
    let rejected = h["rejected_total"].as_u64().unwrap();
    assert!(rejected >= sent, "{h}");
    for reason in ["auth_failed", "replayed", "auth_mode_mismatch"] {
        assert!(
            h["rejected_by_reason"][reason].as_u64().unwrap() > 0,
            "{reason}: {h}"
        );
    }
    // With the default estimate error (median about 0.33 m) tracking error is of that size.
    assert!(f(&r["median_tracking_error_m"]) < 0.7, "{r}");
}

#[test]
fn bad_options_and_missing_binaries_fail_clearly() {
    let out = Command::new(bin())
        .args(["--robots", "1"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--robots 1: want 2..=64"));
    let empty = scratch("nobin");
    // A copy of covis-swarm alone in a folder finds no covisd next to it.
    let lonely = empty.join("covis-swarm");
    std::fs::copy(bin(), &lonely).unwrap();
    let out = Command::new(&lonely)
        .args(["--robots", "2", "--duration", "1", "--settle", "0"])
        .env_remove("COVIS_BIN_DIR")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("covisd not found"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(Path::new(&empty));
}

#[test]
fn a_daemon_dying_on_its_own_ends_the_run_with_its_status_and_log() {
    let _serial = serial();
    let (mut swarm, kids) = start_swarm(&[]);
    std::thread::sleep(Duration::from_secs(2));
    let daemon = *kids
        .iter()
        .find(|p| {
            std::fs::read_to_string(format!("/proc/{p}/comm")).is_ok_and(|c| c.trim() == "covisd")
        })
        .expect("a covisd child");
    // SAFETY: kill(2) on a process this test's child started.
    unsafe { libc::kill(daemon as i32, libc::SIGKILL) };
    let status = swarm.wait().unwrap();
    let mut err = String::new();
    std::io::Read::read_to_string(swarm.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert!(!status.success());
    assert!(
        err.contains("covisd") && err.contains("ended unexpectedly: killed by signal 9"),
        "{err}"
    );
    // The tail of its log: the daemon logged its start.
    assert!(err.contains("last lines of"), "{err}");
    wait_gone(&kids, Duration::from_secs(10));
    assert!(temp_folders_of(swarm.id()).is_empty());
}

#[test]
fn covisd_accepts_the_config_the_swarm_writes() {
    use covis_swarm::daemon_config::{ApiSection, DaemonConfig, InferenceSection, ProtocolSection};
    let dir = scratch("config");
    let key = dir.join("swarm key \"1\".key");
    covis_contract::keyfile::generate(&key).unwrap();
    let socket = dir.join("robot 1.sock");
    // check-config wants the model and the runtime to exist (their contents are run's).
    for file in [
        "oracle.onnx",
        "libonnxruntime.so",
        "bev.onnx",
        "bevdec.onnx",
    ] {
        std::fs::write(dir.join(file), b"").unwrap();
    }
    let config = DaemonConfig {
        transport: "air",
        node_id: 1,
        air_hub: "127.0.0.1:7400".parse().unwrap(),
        key_file: &key,
        protocol: ProtocolSection {
            scheduler: "limeric",
            phy_rate_mbps: 12,
            wire_dtype: Some("u8"),
            max_datagram_payload: 1800,
        },
        api: ApiSection { socket: &socket },
        inference: InferenceSection {
            pose_model: &dir.join("oracle.onnx"),
            runtime: &dir.join("libonnxruntime.so"),
            bev_model: Some(&dir.join("bev.onnx")),
            bevdec_model: Some(&dir.join("bevdec.onnx")),
        },
    };
    let file = dir.join("robot1.toml");
    std::fs::write(&file, config.to_toml(1).unwrap()).unwrap();
    let covisd = bin().with_file_name("covisd");
    let out = Command::new(&covisd)
        .arg("check-config")
        .arg(&file)
        .output()
        .unwrap_or_else(|e| panic!("{}: {e}", covisd.display()));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for part in [
        "transport air",
        "node id 1",
        "scheduler limeric",
        "12 Mbit/s",
        "sends u8",
        "inference on",
    ] {
        assert!(text.contains(part), "{part}: {text}");
    }
    assert!(text.contains(&*socket.to_string_lossy()), "{text}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Issue 11's key holder (`--insider`: time pushes, a cycle stretch, counter jumps, a Sybil
/// burst) must not stop the team: none is isolated, every network offset stays bounded and
/// every robot keeps most of the clean rate (before the bounds on announced fields every
/// robot got 0 %, docs/benchmarks.md, "Under attack"). The 90 % of the target is
/// judged on release builds there: these debug builds on a shared 2-core machine kept 82-91 %
/// (load 10), where release builds under the same load kept 97 %, and 85 % alone, but 66 %
/// once in a full local CI run (2026-12-17): hence half, which still fails the collapse to
/// nothing that the bounds ended.
#[test]
fn an_insider_cannot_stop_the_team() {
    let _serial = serial();
    let r = run("insider", "--robots 3 --duration 16 --settle 4 --insider");
    let v = &r["verdict"];
    assert_eq!(v["isolated"], serde_json::json!([]), "{v}");
    // Three robots get the whole bound in a clean run (E = 1.000), so its share is the
    // clean-run rate.
    assert!(f(&v["lowest"]["kept"]) >= 0.5, "{v}");
    let sent = &r["insider"]["injector"]["by_attack"];
    for attack in [
        "time_push_hour",
        "time_push_far",
        "cycle_stretch",
        "counter_jump",
        "sybil",
    ] {
        assert!(sent[attack].as_u64().unwrap_or(0) > 0, "{attack}: {sent}");
    }
    for robot in r["insider"]["robots"].as_array().unwrap() {
        assert!(f(&robot["network_offset_s"]).abs() < 1.0, "{robot}");
    }
}

/// Issue 11's replay after restart: old epochs replayed to robots that restarted after
/// their sender must lock nobody out (failed before the boot-epoch rule).
#[test]
fn replays_of_old_epochs_after_restarts_lock_nobody_out() {
    let _serial = serial();
    // Kills at 5 s (robot 1), 10 s (robot 2) and 15 s (robot 3), 2 s down each.
    let r = run(
        "replay-restart",
        "--robots 3 --duration 20 --settle 3 --hostile --kill-every 5",
    );
    assert!(
        r["hostile"]["injector"]["by_attack"]["replay_old_epoch"]
            .as_u64()
            .unwrap_or(0)
            > 0,
        "{}",
        r["hostile"]
    );
    let v = &r["verdict"];
    assert_eq!(v["isolated"], serde_json::json!([]), "{v}");
    // No live epoch was retired: every `stale_epoch` drop is a replay of a retired epoch
    // reaching one of the 3 robots (before the rule, thousands of the live epochs'
    // datagrams were dropped so).
    let sent = &r["hostile"]["injector"]["by_attack"];
    let replays =
        sent["replay_old"].as_u64().unwrap_or(0) + sent["replay_old_epoch"].as_u64().unwrap_or(0);
    let stale = r["drops"]["stale_epoch"].as_u64().unwrap_or(0);
    assert!(
        stale <= 3 * replays,
        "stale_epoch {stale}, replays {replays}"
    );
    // Rates are judged on release builds (docs/benchmarks.md): debug builds on a loaded
    // machine kept 80-84 % while up, most of it the cost of the kills themselves, and 65.5 %
    // in one run of the whole suite at once; a robot locked out keeps nothing.
    assert!(f(&v["lowest"]["kept"]) >= 0.5, "{v}");
}

#[test]
fn a_reader_that_leaves_stops_the_run_quietly() {
    let _serial = serial();
    // `covis-swarm ... | head -1` once head has gone: the first live table finds the pipe
    // closed, the run stops as if interrupted, and nothing is said.
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let start = Instant::now();
    let child = Command::new(bin())
        .args(["--robots", "2", "--duration", "40", "--table-every", "1"])
        .stdout(writer)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let pid = child.id();
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{err}");
    assert!(
        !err.contains("Broken pipe") && !err.contains("panicked"),
        "{err}"
    );
    // Stopped at the first table, not at the end of the run (the margin is for slow CPUs).
    assert!(
        start.elapsed() < Duration::from_secs(30),
        "{:?}",
        start.elapsed()
    );
    assert!(
        temp_folders_of(pid).is_empty(),
        "covis-swarm left its folder"
    );
}
