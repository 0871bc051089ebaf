//! One emulated channel across two hosts: two network namespaces on a veth pair stand in for
//! two machines. covis-swarm and covis-air run in `hosta`; robots 3 and 4's daemons run in
//! `hostb`, started over ssh (`--remote 3-4=root@10.78.0.2`, an sshd of the test's own in
//! `hostb`), their API sockets forwarded by ssh. Every robot must deliver to every other, the
//! remote daemons must have sent from hostb's address, and nothing may be left behind on
//! either side. Needs root, iproute2 and OpenSSH (`.ci/run` installs it); without them the
//! test says so and does nothing.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use covis_tests::*;
use serde_json::Value;

const SSHD: &str = "/usr/sbin/sshd";

/// `hosta` (10.78.0.1) and `hostb` (10.78.0.2) on a veth pair.
fn two_hosts(tag: &str) -> (Netns, String, String) {
    let (a, b) = (format!("{tag}a"), format!("{tag}b"));
    let mut guard = Netns(Vec::new());
    for ns in [&a, &b] {
        ip(&["netns", "add", ns]);
        guard.0.push(ns.clone());
        ip(&["-n", ns, "link", "set", "lo", "up"]);
    }
    ip(&[
        "-n", &a, "link", "add", "eth0", "type", "veth", "peer", "name", "eth0", "netns", &b,
    ]);
    for (ns, addr) in [(&a, "10.78.0.1/24"), (&b, "10.78.0.2/24")] {
        ip(&["-n", ns, "addr", "add", addr, "dev", "eth0"]);
        ip(&["-n", ns, "link", "set", "eth0", "up"]);
    }
    (guard, a, b)
}

/// An sshd in `netns` on 10.78.0.2:22 that takes root with the key `dir/id` and nothing else.
struct Sshd(Child);

impl Sshd {
    fn start(netns: &str, dir: &Path) -> Sshd {
        for (key, kind) in [("host_key", "ed25519"), ("id", "ed25519")] {
            let ok = Command::new("ssh-keygen")
                .args(["-q", "-t", kind, "-N", "", "-f"])
                .arg(dir.join(key))
                .status()
                .unwrap();
            assert!(ok.success(), "ssh-keygen");
        }
        std::fs::copy(dir.join("id.pub"), dir.join("authorized_keys")).unwrap();
        let config = dir.join("sshd_config");
        let d = dir.display();
        std::fs::write(
            &config,
            format!(
                "ListenAddress 10.78.0.2\nHostKey {d}/host_key\nAuthorizedKeysFile {d}/authorized_keys\n\
                 PidFile {d}/sshd.pid\nPermitRootLogin prohibit-password\nPasswordAuthentication no\n\
                 KbdInteractiveAuthentication no\nUsePAM no\nStrictModes no\n\
                 AllowStreamLocalForwarding yes\n"
            ),
        )
        .unwrap();
        // The privilege-separation folder sshd insists on.
        std::fs::create_dir_all("/run/sshd").unwrap();
        let log = std::fs::File::create(dir.join("sshd.log")).unwrap();
        let child = Command::new("ip")
            .args(["netns", "exec", netns, SSHD, "-D", "-e", "-f"])
            .arg(&config)
            .stdin(Stdio::null())
            .stderr(log)
            .spawn()
            .unwrap();
        let mut sshd = Sshd(child);
        let up = eventually(Duration::from_secs(10), || {
            let log = std::fs::read_to_string(dir.join("sshd.log")).unwrap_or_default();
            if let Ok(Some(s)) = sshd.0.try_wait() {
                panic!("sshd exited with {s}: {log}");
            }
            log.contains("Server listening").then_some(())
        });
        assert!(up.is_some(), "sshd did not start");
        sshd
    }
}

impl Drop for Sshd {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The processes in `netns` other than `except`.
fn processes_in(netns: &str, except: u32) -> Vec<String> {
    let out = Command::new("ip")
        .args(["netns", "pids", netns])
        .output()
        .unwrap();
    String::from_utf8_lossy(&out.stdout)
        .split_whitespace()
        .filter(|p| p.parse() != Ok(except))
        .map(|p| {
            std::fs::read_to_string(format!("/proc/{p}/cmdline"))
                .unwrap_or_default()
                .replace('\0', " ")
        })
        .filter(|c| !c.is_empty())
        .collect()
}

fn remote_folders() -> Vec<PathBuf> {
    std::fs::read_dir("/tmp")
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.to_string_lossy().starts_with("/tmp/covis-swarm-remote-"))
        .collect()
}

#[test]
fn daemons_on_two_hosts_share_one_channel() {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 || !Path::new(SSHD).exists() {
        eprintln!("SKIPPED: needs root (network namespaces) and OpenSSH's {SSHD}");
        return;
    }
    let _serial = serial();
    let tag = format!("cvr{}", std::process::id() % 100_000);
    let (_netns, a, b) = two_hosts(&tag);
    let dir = TempDir::new("remote-swarm");
    let sshd = Sshd::start(&b, &dir.path(""));
    let before = remote_folders();
    let json = dir.path("report.json");
    let id = dir.path("id");
    let ssh_options = [
        format!("IdentityFile={}", id.display()),
        "StrictHostKeyChecking=no".into(),
        "UserKnownHostsFile=/dev/null".into(),
        "LogLevel=ERROR".into(),
    ];
    let mut cmd = Command::new("ip");
    cmd.args(["netns", "exec", &a]).arg(bin("covis-swarm"));
    cmd.args([
        "--robots",
        "4",
        "--duration",
        "14",
        "--settle",
        "6",
        "--noise",
        "0",
    ]);
    cmd.args(["--table-every", "0", "--hub-listen", "10.78.0.1:0"]);
    cmd.args(["--remote", "3-4=root@10.78.0.2", "--remote-covisd"])
        .arg(bin("covisd"));
    for o in &ssh_options {
        cmd.args(["--ssh-option", o]);
    }
    let child = cmd
        .arg("--json")
        .arg(&json)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // While it runs, hostb runs robots 3 and 4's daemons.
    let remote_daemons = eventually(Duration::from_secs(30), || {
        let n = processes_in(&b, sshd.0.id())
            .iter()
            .filter(|c| c.contains("covisd run --config /tmp/covis-swarm-remote-"))
            .count();
        (n == 2).then_some(n)
    });
    let out = child.wait_with_output().unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "covis-swarm failed:\n{text}");
    assert_eq!(
        remote_daemons,
        Some(2),
        "hostb never ran both daemons:\n{text}"
    );
    let report: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let robots = report["robots"].as_array().unwrap();
    assert_eq!(robots.len(), 4);
    eprintln!("{text}");
    let rate = |r: &Value| r["received_per_s"].as_f64().unwrap_or(0.0);
    let local_best = robots[..2].iter().map(rate).fold(0.0, f64::max);
    for robot in robots {
        // 15 Hz from each of 3 peers is 45/s at most; a debug build on a loaded machine
        // keeps about half. Remote or not, every daemon takes part as much as the local ones.
        assert!(rate(robot) > 8.0, "{robot}");
        assert!(
            rate(robot) > 0.6 * local_best,
            "{robot} (best local {local_best})"
        );
        assert!(robot["sent_per_s"].as_f64() > Some(3.0), "{robot}");
        assert!(robot["drops"].get("auth_failed").is_none(), "{robot}");
        if robot["role"] == "follower" {
            // Its daemon's pose estimates of the leader came back through the forward.
            assert!(robot["estimates"].as_u64() > Some(30), "{robot}");
        }
    }
    // Nothing left: the remote daemons end with their ssh sessions, the folder is removed.
    let only_sshd = eventually(Duration::from_secs(10), || {
        let left = processes_in(&b, sshd.0.id());
        left.iter().all(|c| c.contains("sshd")).then_some(())
    });
    assert!(
        only_sshd.is_some(),
        "left in hostb: {:?}",
        processes_in(&b, sshd.0.id())
    );
    let after: Vec<PathBuf> = remote_folders()
        .into_iter()
        .filter(|p| !before.contains(p))
        .collect();
    assert!(after.is_empty(), "remote folders left: {after:?}");
}
