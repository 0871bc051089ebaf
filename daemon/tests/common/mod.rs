//! Helpers for the daemon's integration tests: a `covis-air` hub in a thread, daemons as
//! child processes (killed on drop), local API clients, embeddings with recognisable bytes.

#![allow(dead_code)] // Each test binary uses a different subset.

use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use covis_contract::Client;
use covis_protocol::SwarmKey;
use covis_sim_net::air::{serve, Hub};
use covis_sim_net::{HostConfig, MediumConfig};
use serde_json::{json, Map, Value};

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
    pub fn new(tag: &str) -> TempDir {
        let n = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .subsec_nanos();
        let p = std::env::temp_dir().join(format!("covisd-{tag}-{}-{n}", std::process::id()));
        std::fs::create_dir_all(&p).unwrap();
        TempDir(p)
    }
    pub fn path(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Writes a key file with `byte` repeated.
/// A fresh temporary folder holding a swarm key file `swarm.key` of `byte`s.
pub fn keyed_dir(tag: &str, byte: u8) -> (TempDir, PathBuf) {
    let dir = TempDir::new(tag);
    let key = dir.path("swarm.key");
    write_key(&key, byte);
    (dir, key)
}

pub fn write_key(path: &Path, byte: u8) {
    std::fs::write(path, SwarmKey::from_bytes([byte; 32]).to_key_file()).unwrap();
}

/// A UDP port on 127.0.0.1 that was free a moment ago.
pub fn free_udp_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Starts an in-process hub for `secs` seconds; returns its port.
pub fn start_hub(secs: u64) -> u16 {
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
    pub child: Child,
    pub socket: PathBuf,
    pub config: PathBuf,
}

impl Daemon {
    /// Starts `covisd run` on a config file whose text is `config`; waits until its socket
    /// answers.
    pub fn start(dir: &TempDir, name: &str, config: &str) -> Daemon {
        Daemon::start_with(dir, name, config, &[])
    }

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
        let bin = env!("CARGO_BIN_EXE_covisd");
        let mut cmd = match netns {
            Some(ns) => {
                let mut c = Command::new("ip");
                c.args(["netns", "exec", ns, bin]);
                c
            }
            None => Command::new(bin),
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

    pub fn client(&self) -> Client {
        Client::connect(&self.socket).unwrap()
    }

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
