//! `[api] group`: the socket is given the group at bind, so that a real unprivileged user in
//! the group may connect and one outside it may not (`docs/deployment.md`); a group that
//! does not exist stops the daemon with one line. Needs root (to create the users and run
//! clients as them); skipped with a message otherwise.

use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::Path;
use std::process::{Command, Output};

use covis_tests::*;

const GROUP: &str = "covis-test";
const USER_IN: &str = "covis-test-in";
const USER_OUT: &str = "covis-test-out";

fn is_root() -> bool {
    // SAFETY: geteuid has no preconditions.
    unsafe { libc::geteuid() == 0 }
}

fn run(cmd: &mut Command) -> Output {
    let out = cmd.output().unwrap();
    assert!(out.status.success(), "{cmd:?}: {out:?}");
    out
}

/// The numeric id `getent DB NAME` reports (third field), creating the entry first with
/// `create` if it is missing.
fn ensure(db: &str, name: &str, create: &mut Command) -> u32 {
    let lookup = || Command::new("getent").args([db, name]).output().unwrap();
    if !lookup().status.success() {
        run(create);
    }
    let text = String::from_utf8(lookup().stdout).unwrap();
    text.split(':').nth(2).unwrap().trim().parse().unwrap()
}

/// `covisd status --socket SOCKET` run as user `uid` (primary group `gid`) with exactly the
/// supplementary groups `groups`.
fn status_as(covisd: &Path, socket: &Path, uid: u32, gid: u32, groups: &[u32]) -> Output {
    let mut cmd = Command::new("setpriv");
    cmd.arg(format!("--reuid={uid}"))
        .arg(format!("--regid={gid}"));
    if groups.is_empty() {
        cmd.arg("--clear-groups");
    } else {
        let list: Vec<String> = groups.iter().map(u32::to_string).collect();
        cmd.arg(format!("--groups={}", list.join(",")));
    }
    cmd.arg(covisd)
        .args(["status", "--socket"])
        .arg(socket)
        .output()
        .unwrap()
}

#[test]
fn members_of_the_api_group_may_connect_and_others_may_not() {
    if !is_root() {
        eprintln!("SKIPPED: needs root to create users and run clients as them");
        return;
    }
    let _serial = serial();
    let gid = ensure(
        "group",
        GROUP,
        Command::new("groupadd").args(["--system", GROUP]),
    );
    let user = |name: &str| {
        let args = [
            "--system",
            "--no-create-home",
            "--shell",
            "/usr/sbin/nologin",
        ];
        let uid = ensure("passwd", name, Command::new("useradd").args(args).arg(name));
        let primary = String::from_utf8(run(Command::new("id").args(["-g", name])).stdout)
            .unwrap()
            .trim()
            .parse::<u32>()
            .unwrap();
        (uid, primary)
    };
    let (uid_in, gid_in) = user(USER_IN);
    let (uid_out, gid_out) = user(USER_OUT);
    let (dir, key) = keyed_dir("api-group", 3);
    // The binary where the unprivileged users can run it.
    let covisd = dir.path("covisd");
    std::fs::copy(bin("covisd"), &covisd).unwrap();
    std::fs::set_permissions(&dir.0, std::fs::Permissions::from_mode(0o755)).unwrap();
    let config = format!(
        "interface = \"lo\"\nnode_id = 4\nport = {}\nkey_file = \"{}\"\n[api]\n\
         socket_mode = \"0660\"\ngroup = \"{GROUP}\"\n",
        free_udp_port(),
        key.display()
    );
    let d = Daemon::start(&dir, "grouped", &config);
    let meta = std::fs::metadata(&d.socket).unwrap();
    assert_eq!((meta.gid(), meta.mode() & 0o777), (gid, 0o660));
    let member = status_as(&covisd, &d.socket, uid_in, gid_in, &[gid]);
    assert!(member.status.success(), "member refused: {member:?}");
    let text = String::from_utf8_lossy(&member.stdout).to_string();
    let node = text.lines().find_map(|l| l.strip_prefix("node id"));
    assert_eq!(node.map(str::trim), Some("4"), "{member:?}");
    let outsider = status_as(&covisd, &d.socket, uid_out, gid_out, &[]);
    assert!(
        !outsider.status.success(),
        "outsider connected: {outsider:?}"
    );
    let why = String::from_utf8_lossy(&outsider.stderr).to_lowercase();
    assert!(why.contains("permission denied"), "{outsider:?}");
    // The member's primary group alone is not enough either.
    let no_group = status_as(&covisd, &d.socket, uid_in, gid_in, &[]);
    assert!(!no_group.status.success(), "{no_group:?}");
}

#[test]
fn a_missing_api_group_stops_the_daemon_with_one_line() {
    let (dir, key) = keyed_dir("api-nogroup", 3);
    let config = dir.path("c.toml");
    std::fs::write(
        &config,
        format!(
            "interface = \"lo\"\nnode_id = 4\nkey_file = \"{}\"\n[api]\nsocket = \"{}\"\n\
             group = \"no-such-group-covis\"\n",
            key.display(),
            dir.path("s.sock").display()
        ),
    )
    .unwrap();
    for command in [&["check-config"][..], &["run", "--config"]] {
        let out = Command::new(bin("covisd"))
            .args(command)
            .arg(&config)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{command:?}: {out:?}");
        assert!(
            err.contains("api.group \"no-such-group-covis\": no such group"),
            "{command:?}: {err}"
        );
        assert!(!dir.path("s.sock").exists());
    }
}
