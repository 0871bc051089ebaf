//! `covis-tests`: the workspace's cross-crate end-to-end tests live in this package's
//! `tests/` (daemons over covis-air, daemons in network namespaces, the swarm), and this
//! library holds what every program-level test shares: the workspace's binaries, built on
//! demand ([`bin`]), a `covis-air` hub in a thread, daemons as child processes (killed on
//! drop), local API clients, embeddings with recognisable bytes.
//!
//! Invariant: a test never runs a stale binary. [`bin`] runs `cargo build` for the
//! programs once per test process, in the profile the test itself was built in, because a
//! package's integration tests can only name the binaries of their own package.

use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use std::sync::OnceLock;

use covis_contract::Client;
use covis_protocol::SwarmKey;
use covis_sim_net::air::{serve, Hub};
use covis_sim_net::{HostConfig, MediumConfig};
use serde_json::{json, Map, Value};

/// The packages whose binaries the end-to-end tests run.
const PROGRAM_PACKAGES: [&str; 4] = ["covisd", "covis-sim-net", "covis-swarm", "covis-inference"];

/// The path of the workspace binary `name` (`covisd`, `covis-air`, `covis-sim`,
/// `covis-swarm`, `covis-infer`), built up to date in this test's profile. Panics with cargo's output if the
/// build fails.
pub fn bin(name: &str) -> PathBuf {
    static BUILT: OnceLock<PathBuf> = OnceLock::new();
    let dir = BUILT.get_or_init(|| {
        // Test executables live in <target>/<profile>/deps/.
        let exe = std::env::current_exe().expect("the test's own path");
        let profile_dir = exe
            .parent()
            .and_then(Path::parent)
            .expect("a test executable under <target>/<profile>/deps")
            .to_path_buf();
        let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
        let mut build = Command::new(cargo);
        build
            .arg("build")
            .arg("--bins")
            .arg("--manifest-path")
            .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("../Cargo.toml"));
        for package in PROGRAM_PACKAGES {
            build.args(["-p", package]);
        }
        if profile_dir.file_name().is_some_and(|p| p == "release") {
            build.arg("--release");
        }
        let out = build.output().expect("cargo runs");
        assert!(
            out.status.success(),
            "building the programs failed:\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        profile_dir
    });
    let path = dir.join(name);
    assert!(path.exists(), "{} was not built", path.display());
    path
}

/// The repository's root folder (for its docs, clients and deploy files).
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ sits in the repository")
        .to_path_buf()
}

/// Tests of one binary that run daemons take this lock, so that they run one at a time:
/// a dozen daemons and several hubs at once would overload a two-core machine and make
/// the wall-clock assertions flaky.
pub fn serial() -> std::sync::MutexGuard<'static, ()> {
    static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// A fresh directory under the system temp dir, removed on drop.
pub struct TempDir(pub PathBuf);

impl TempDir {
    /// Creates the folder, named after `tag`, this process and the clock.
    pub fn new(tag: &str) -> TempDir {
        let n = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .subsec_nanos();
        let p = std::env::temp_dir().join(format!("covisd-{tag}-{}-{n}", std::process::id()));
        std::fs::create_dir_all(&p).unwrap();
        TempDir(p)
    }
    /// The path of `name` inside the folder.
    pub fn path(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A fresh temporary folder holding a swarm key file `swarm.key` of `byte`s.
pub fn keyed_dir(tag: &str, byte: u8) -> (TempDir, PathBuf) {
    let dir = TempDir::new(tag);
    let key = dir.path("swarm.key");
    write_key(&key, byte);
    (dir, key)
}

/// Writes a new swarm key file (mode 0600) at `path` whose 32 key bytes are all `byte`.
pub fn write_key(path: &Path, byte: u8) {
    covis_contract::keyfile::write(path, &SwarmKey::from_bytes([byte; 32])).unwrap();
}

/// A UDP port on 127.0.0.1 that was free a moment ago.
pub fn free_udp_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Starts an in-process hub for `secs` seconds; returns its port. The programs the hub's
/// daemons run are built first ([`bin`]): the first build of a test binary can take
/// minutes on a loaded machine, and counted in the hub's lifetime it left the daemons of
/// the first test a hub that had already stopped (a run of `air.rs` on a loaded machine
/// failed so).
pub fn start_hub(secs: u64) -> u16 {
    bin("covisd");
    let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = socket.local_addr().unwrap().port();
    std::thread::spawn(move || {
        let config = MediumConfig {
            host: HostConfig::ideal(),
            ..MediumConfig::default()
        };
        let mut hub = Hub::new(config, 1, 64);
        let _ = serve(&socket, &mut hub, Some(Duration::from_secs(secs)), 500);
    });
    port
}

/// A running daemon.
pub struct Daemon {
    /// The `covisd` process (or `ip netns exec`, which execs it).
    pub child: Child,
    /// Its local API socket.
    pub socket: PathBuf,
    /// Its configuration file.
    pub config: PathBuf,
}

impl Daemon {
    /// Starts `covisd run` on a config file whose text is `config`; waits until its socket
    /// answers.
    pub fn start(dir: &TempDir, name: &str, config: &str) -> Daemon {
        Daemon::start_with(dir, name, config, &[])
    }

    /// Like [`Daemon::start`], with extra environment variables.
    pub fn start_with(dir: &TempDir, name: &str, config: &str, env: &[(&str, &str)]) -> Daemon {
        Daemon::start_in(dir, name, config, env, None)
    }

    /// Like [`Daemon::start_with`], inside network namespace `netns` if given
    /// (`ip netns exec` execs the daemon, so the child is the daemon itself).
    pub fn start_in(
        dir: &TempDir,
        name: &str,
        config: &str,
        env: &[(&str, &str)],
        netns: Option<&str>,
    ) -> Daemon {
        let socket = dir.path(&format!("{name}.sock"));
        let config_path = dir.path(&format!("{name}.toml"));
        let line = format!("socket = \"{}\"\n", socket.display());
        let text = if config.contains("[api]\n") {
            config.replace("[api]\n", &format!("[api]\n{line}"))
        } else {
            format!("{config}\n[api]\n{line}")
        };
        std::fs::write(&config_path, text).unwrap();
        let log = std::fs::File::create(dir.path(&format!("{name}.log"))).unwrap();
        let bin = bin("covisd");
        let mut cmd = match netns {
            Some(ns) => {
                let mut c = Command::new("ip");
                c.args(["netns", "exec", ns]).arg(&bin);
                c
            }
            None => Command::new(&bin),
        };
        cmd.args(["run", "--config"])
            .arg(&config_path)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log)
            .env_remove("NOTIFY_SOCKET")
            .env_remove("JOURNAL_STREAM");
        for (k, v) in env {
            cmd.env(k, v);
        }
        let child = cmd.spawn().unwrap();
        let mut d = Daemon {
            child,
            socket,
            config: config_path,
        };
        d.wait_ready(dir, name);
        d
    }

    fn wait_ready(&mut self, dir: &TempDir, name: &str) {
        let start = Instant::now();
        while start.elapsed() < Duration::from_secs(20) {
            if let Ok(Some(status)) = self.child.try_wait() {
                let log = std::fs::read_to_string(dir.path(&format!("{name}.log"))).unwrap();
                panic!("daemon {name} exited with {status}: {log}");
            }
            if Client::connect(&self.socket).is_ok() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        panic!("daemon {name} did not open its socket");
    }

    /// A new local API client of this daemon.
    pub fn client(&self) -> Client {
        Client::connect(&self.socket).unwrap()
    }

    /// The daemon's `status` reply, as JSON (tests check the JSON itself).
    pub fn status(&self) -> Map<String, Value> {
        self.client()
            .request(&json!({"op": "status"}), &[])
            .unwrap()
    }

    /// Sends SIGTERM and waits; returns the exit code and how long it took.
    pub fn terminate(&mut self) -> (Option<i32>, Duration) {
        let start = Instant::now();
        // SAFETY: kill(2) on our own child's pid.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                return (s.code(), start.elapsed());
            }
            assert!(Instant::now() < deadline, "daemon ignored SIGTERM");
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// An air-transport config for `node`.
pub fn air_config(port: u16, node: u32, key: &Path) -> String {
    format!(
        "transport = \"air\"\nnode_id = {node}\nair_hub = \"127.0.0.1:{port}\"\nkey_file = \"{}\"\n",
        key.display()
    )
}

/// A 128 x 24 f16 tensor whose bytes name the node and a counter.
pub fn tensor(node: u32, counter: u32) -> Vec<u8> {
    let mut t = vec![0u8; 128 * 24 * 2];
    for (i, b) in t.iter_mut().enumerate() {
        // Keep every f16 finite: the high byte of each value stays below 0x7c.
        *b = if i % 2 == 1 {
            ((node as usize * 7 + i / 2) % 0x7b) as u8
        } else {
            (counter as usize + i) as u8
        };
    }
    t
}

/// Publishes one embedding through `client`.
pub fn publish(client: &mut Client, tensor: &[u8]) -> Map<String, Value> {
    client
        .request(
            &json!({"op": "publish", "model_id": "oyu1brtpe18", "dtype": "f16",
                    "rows": 128, "features": 24, "stream": 0}),
            tensor,
        )
        .unwrap()
}

/// Reads `status[path...]` as u64.
pub fn stat(s: &Map<String, Value>, path: &[&str]) -> u64 {
    let root = Value::Object(s.clone());
    let v = path.iter().fold(&root, |v, p| &v[*p]);
    v.as_u64().unwrap_or_else(|| panic!("{path:?} in {s:?}"))
}

/// Waits up to `limit` for `f` to return Some.
pub fn eventually<T>(limit: Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let start = Instant::now();
    while start.elapsed() < limit {
        if let Some(t) = f() {
            return Some(t);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    None
}

/// Network namespaces (`ip netns`), deleted on drop with their veths: for tests that need
/// root and iproute2.
pub struct Netns(pub Vec<String>);

impl Drop for Netns {
    fn drop(&mut self) {
        for ns in &self.0 {
            let _ = std::process::Command::new("ip")
                .args(["netns", "del", ns])
                .status();
        }
    }
}

/// Runs `ip ARGS`, panicking with its standard error if it fails.
pub fn ip(args: &[&str]) {
    let out = std::process::Command::new("ip")
        .args(args)
        .output()
        .expect("iproute2 `ip`");
    assert!(
        out.status.success(),
        "ip {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
}
