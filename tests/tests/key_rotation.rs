//! Key rotation without a flag day, live: three daemons over a `covis-air` hub exchange
//! embeddings while each is reloaded (SIGHUP) with the next key, promoted, and its old key
//! retired; a fourth that never gets the next key is locked out, counted. The datagrams the
//! three miss of each other's while rotating are compared with a control window of the
//! same run. And every mistake an operator can make gets one line.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use covis_contract::ClientError;
use covis_tests::*;
use serde_json::{json, Map, Value};

/// Rewrites `d`'s configuration with `key_file = key` and, if given, `next_key_file = next`,
/// and sends it SIGHUP.
fn reload_with(d: &Daemon, key: &Path, next: Option<&Path>) {
    write_keys(d, key, next);
    hangup(d);
}

/// Rewrites `d`'s configuration with `key_file = key` and, if given, `next_key_file = next`.
fn write_keys(d: &Daemon, key: &Path, next: Option<&Path>) {
    let text = std::fs::read_to_string(&d.config).unwrap();
    let mut lines: Vec<String> = text
        .lines()
        .filter(|l| !l.starts_with("next_key_file ="))
        .map(|l| {
            if l.starts_with("key_file =") {
                format!("key_file = \"{}\"", key.display())
            } else {
                l.to_owned()
            }
        })
        .collect();
    if let Some(next) = next {
        let at = lines
            .iter()
            .position(|l| l.starts_with("key_file ="))
            .unwrap();
        lines.insert(at + 1, format!("next_key_file = \"{}\"", next.display()));
    }
    std::fs::write(&d.config, lines.join("\n") + "\n").unwrap();
}

fn hangup(d: &Daemon) {
    // SAFETY: kill(2) on our own child's pid.
    unsafe { libc::kill(d.child.id() as i32, libc::SIGHUP) };
}

fn keys(d: &Daemon) -> Map<String, Value> {
    d.client().request(&json!({"op": "keys"}), &[]).unwrap()
}

/// Waits until `d`'s keys show `phase` with `current` as the current key's id.
fn await_phase(d: &Daemon, phase: &str, current: &str) {
    let seen = eventually(Duration::from_secs(10), || {
        let k = keys(d);
        (k["phase"] == phase && k["current"] == current).then_some(())
    });
    assert!(seen.is_some(), "phase {phase} never came: {:?}", keys(d));
}

/// The id of the key in `path`, as the daemons show it.
fn key_id(path: &Path) -> String {
    let text = std::fs::read(path).unwrap();
    covis_protocol::SwarmKey::parse_key_file(&text)
        .unwrap()
        .id()
        .to_string()
}

/// Per receiver among `team`, per sender among `team`: (datagrams accepted, missed).
fn link_counts(team: &[Daemon], ids: &[u32]) -> Vec<(u64, u64)> {
    let mut out = Vec::new();
    for d in team {
        let reply = d.client().request(&json!({"op": "peers"}), &[]).unwrap();
        for p in reply["peers"].as_array().unwrap() {
            if ids.contains(&(p["node_id"].as_u64().unwrap() as u32)) {
                let n = |f: &str| p[f].as_u64().unwrap();
                out.push((n("datagrams_accepted"), n("datagrams_missed")));
            }
        }
    }
    out
}

/// The share of the datagrams the team sent each other between two samples that were
/// never accepted (counters below the highest accepted that never came).
fn missed_share(before: &[(u64, u64)], after: &[(u64, u64)]) -> (f64, u64) {
    assert_eq!(before.len(), after.len());
    let (mut accepted, mut missed) = (0, 0);
    for ((a0, m0), (a1, m1)) in before.iter().zip(after) {
        accepted += a1 - a0;
        missed += m1 - m0;
    }
    assert!(accepted > 0, "nothing accepted between the samples");
    (missed as f64 / (accepted + missed) as f64, missed)
}

fn auth_failed(d: &Daemon) -> u64 {
    stat(&d.status(), &["stats", "auth_failed"])
}

/// Publishes an embedding at every daemon 15 times a second until stopped (a daemon that
/// was stopped is skipped).
fn publish_all(daemons: &[Daemon], stop: Arc<AtomicBool>) -> std::thread::JoinHandle<()> {
    let mut clients: Vec<_> = daemons.iter().map(Daemon::client).collect();
    std::thread::spawn(move || {
        let mut counter = 0;
        while !stop.load(Ordering::Relaxed) {
            for (i, c) in clients.iter_mut().enumerate() {
                let header = json!({"op": "publish", "model_id": "oyu1brtpe18", "dtype": "f16",
                                    "rows": 128, "features": 24});
                let _ = c.request(&header, &tensor(i as u32 + 1, counter));
            }
            counter += 1;
            std::thread::sleep(Duration::from_millis(66));
        }
    })
}

#[test]
fn three_daemons_rotate_while_exchanging_and_lose_nothing_a_fourth_is_locked_out() {
    let _serial = serial();
    let dir = TempDir::new("keyrot");
    let (k1, k2) = (dir.path("k1.key"), dir.path("k2.key"));
    write_key(&k1, 1);
    write_key(&k2, 2);
    let (id1, id2) = (key_id(&k1), key_id(&k2));
    let port = start_hub(120);
    let mut all: Vec<Daemon> = (1..=4)
        .map(|n| Daemon::start(&dir, &format!("d{n}"), &air_config(port, n, &k1)))
        .collect();
    let stop = Arc::new(AtomicBool::new(false));
    let publisher = publish_all(&all, Arc::clone(&stop));
    let team = &all[..3];
    let ids = [1, 2, 3];
    let formed = eventually(Duration::from_secs(30), || {
        team.iter()
            .all(|d| stat(&d.status(), &["peers_live"]) == 3)
            .then_some(())
    });
    assert!(formed.is_some(), "the team never formed");
    std::thread::sleep(Duration::from_secs(2));

    // Control: the same traffic, no rotation.
    let c0 = link_counts(team, &ids);
    std::thread::sleep(Duration::from_secs(6));
    let c1 = link_counts(team, &ids);

    // Rotation. 1: each daemon in turn reloaded with the next key.
    for d in team {
        reload_with(d, &k1, Some(&k2));
        await_phase(d, "receiving_next", &id1);
        assert_eq!(keys(d)["next"], id2.as_str());
        std::thread::sleep(Duration::from_millis(500));
    }
    // 2: each promoted (the first through the command line).
    promote_all(team, &id2);
    let before_retire = team.iter().map(auth_failed).collect::<Vec<_>>();
    assert_eq!(
        before_retire,
        [0, 0, 0],
        "a datagram of the team was refused"
    );
    // Daemon 4 cannot open the promoted team's datagrams.
    assert!(auth_failed(&all[3]) > 0);
    // 3: retire. Daemon 4 still seals with the old key: refused unless forced.
    retire_two_by_force(team, &id2);
    // Daemon 4 is locked out at the two that retired: its datagrams fail there, counted.
    let locked = eventually(Duration::from_secs(5), || {
        (auth_failed(&team[0]) > 0 && auth_failed(&team[1]) > 0).then_some(())
    });
    assert!(locked.is_some(), "daemon 4 still accepted after retirement");
    // Daemon 3 retires by reload once daemon 4 is gone (lost after the peer timeout).
    all[3].terminate();
    let team = &all[..3];
    let gone = eventually(Duration::from_secs(10), || {
        keys(&team[2])["peers_on_current"]
            .as_array()
            .is_some_and(Vec::is_empty)
            .then_some(())
    });
    assert!(gone.is_some(), "{:?}", keys(&team[2]));
    // Every datagram the team refuses from now on would be its own: none is.
    let refused_then = team.iter().map(auth_failed).collect::<Vec<_>>();
    reload_with(&team[2], &k2, None);
    await_phase(&team[2], "single", &id2);
    std::thread::sleep(Duration::from_secs(1));
    let r1 = link_counts(team, &ids);
    stop.store(true, Ordering::Relaxed);
    publisher.join().unwrap();
    assert_eq!(
        team.iter().map(auth_failed).collect::<Vec<_>>(),
        refused_then
    );

    let (control, control_missed) = missed_share(&c0, &c1);
    let (rotating, rotating_missed) = missed_share(&c1, &r1);
    eprintln!(
        "missed datagrams: control {control_missed} ({:.3} %), rotating {rotating_missed} ({:.3} %)",
        control * 100.0,
        rotating * 100.0
    );
    // No datagram of the team's was refused (above); what the three missed is what a loaded
    // machine drops anyway: 0.4 to 3.8 % in the control windows of eight runs here. Two
    // points above the control: one daemon cut off by a wrong step for half a second
    // (7 messages of 6 datagrams at each of two receivers) would miss about 6 %.
    assert!(
        rotating <= control + 0.02,
        "rotating {rotating}, control {control}"
    );
    for d in team {
        let s = d.status();
        assert_eq!(s["keys"]["current"], id2.as_str(), "{s:?}");
        assert_eq!(stat(&s, &["peers_live"]), 2, "{s:?}");
    }
    let log = std::fs::read_to_string(dir.path("d3.log")).unwrap();
    assert!(log.contains(&format!("retired key {id1}")), "{log}");
}

#[test]
fn every_rotation_mistake_gets_one_line_and_changes_nothing() {
    let _serial = serial();
    let dir = TempDir::new("keyrot-errors");
    let (k1, k2, k3) = (dir.path("k1.key"), dir.path("k2.key"), dir.path("k3.key"));
    write_key(&k1, 1);
    write_key(&k2, 2);
    write_key(&k3, 3);
    let port = start_hub(60);
    let d = Daemon::start(&dir, "d", &air_config(port, 1, &k1));
    let id1 = key_id(&k1);
    // Promote and retire without a next key.
    for action in ["promote", "retire"] {
        let out = std::process::Command::new(bin("covisd"))
            .args(["key", action, "--socket"])
            .arg(&d.socket)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(1), "{out:?}");
        assert_eq!(
            String::from_utf8_lossy(&out.stderr),
            "covisd: no next key: set next_key_file in the configuration and reload (SIGHUP)\n"
        );
    }
    let log_path = dir.path("d.log");
    let refusals = || {
        std::fs::read_to_string(&log_path)
            .unwrap()
            .lines()
            .filter(|l| l.contains("reload refused"))
            .map(str::to_owned)
            .collect::<Vec<_>>()
    };
    let reload_refused = |key: &Path, next: Option<&Path>, what: &str| {
        let n = refusals().len();
        reload_with(&d, key, next);
        let line = eventually(Duration::from_secs(10), || refusals().get(n).cloned())
            .unwrap_or_else(|| panic!("no refusal for {what}"));
        assert!(line.contains(what), "{line}");
        let k = keys(&d);
        assert_eq!(
            (&k["phase"], &k["current"]),
            (&json!("single"), &json!(id1))
        );
    };
    // A next key file that is missing, the current key again, an unrelated key_file.
    reload_refused(
        &k1,
        Some(&dir.path("missing.key")),
        "cannot read the key file",
    );
    reload_refused(
        &k1,
        Some(&k1),
        "next_key_file holds the same key as key_file",
    );
    reload_refused(&k3, None, "neither the current key");
    // The next key in key_file before it was promoted.
    reload_with(&d, &k1, Some(&k2));
    await_phase(&d, "receiving_next", &id1);
    let n = refusals().len();
    reload_with(&d, &k2, None);
    let line = eventually(Duration::from_secs(10), || refusals().get(n).cloned()).unwrap();
    assert!(line.contains("promote the next key first"), "{line}");
    // An option that cannot change at run time.
    write_keys(&d, &k1, Some(&k2));
    let text = std::fs::read_to_string(&d.config).unwrap();
    std::fs::write(
        &d.config,
        text.replace("[api]\n", "[api]\nmax_clients = 3\n"),
    )
    .unwrap();
    let n = refusals().len();
    hangup(&d);
    let line = eventually(Duration::from_secs(10), || refusals().get(n).cloned()).unwrap();
    assert!(
        line.contains("api.max_clients changed: only key_file and next_key_file"),
        "{line}"
    );
    assert_eq!(keys(&d)["phase"], "receiving_next");
    assert_eq!(stat(&d.status(), &["peers_known"]), 0);
}

/// Promotes every daemon of `team` to send with the next key `next_id`: the first through
/// `covisd key promote`, the others through the local API, half a second apart.
fn promote_all(team: &[Daemon], next_id: &str) {
    let out = std::process::Command::new(bin("covisd"))
        .args(["key", "promote", "--socket"])
        .arg(&team[0].socket)
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
    let shown = String::from_utf8_lossy(&out.stdout);
    assert!(
        shown.contains(&format!("sending with      {next_id}")),
        "{shown}"
    );
    std::thread::sleep(Duration::from_millis(500));
    for d in &team[1..] {
        let k = d
            .client()
            .request(&json!({"op": "key_promote"}), &[])
            .unwrap();
        assert_eq!(
            (&k["phase"], &k["sending"]),
            (&json!("sending_next"), &json!(next_id))
        );
        std::thread::sleep(Duration::from_millis(500));
    }
}

/// Retiring at the first of `team` is refused while daemon 4 seals with the old key; the
/// first two then retire by force and keep `next_id` alone.
fn retire_two_by_force(team: &[Daemon], next_id: &str) {
    let refused = team[0]
        .client()
        .request(&json!({"op": "key_retire"}), &[])
        .unwrap_err();
    let ClientError::Refused(text) = refused else {
        panic!("{refused:?}")
    };
    assert!(
        text.starts_with("live peers 4 still seal with the current key"),
        "{text}"
    );
    for d in &team[..2] {
        let k = d
            .client()
            .request(&json!({"op": "key_retire", "force": true}), &[])
            .unwrap();
        assert_eq!(
            (&k["phase"], &k["current"]),
            (&json!("single"), &json!(next_id))
        );
    }
}
