//! One swarm run: provision, start the processes, run the robots in real time, collect the
//! measurements, stop everything.
//!
//! Invariants: every child is stopped before [`run`] returns, on success, on error and on
//! Ctrl-C (and by `PR_SET_PDEATHSIG` if covis-swarm itself dies); a child that exits on its
//! own is an error naming it, its exit status and its log tail; the temporary folder is
//! removed unless `--keep`. The followers' controllers receive nothing but their daemons'
//! pose events; ground truth is used only to move the robots, to encode the cameras'
//! embeddings and to score.

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::net::{SocketAddr, UdpSocket};
use std::os::unix::fs::DirBuilderExt;
use std::path::{Path, PathBuf};
use std::time::Duration;

use covis_contract::air::Envelope;
use covis_contract::api::{Peer, Status};
use covis_contract::clock::monotonic_us;
use covis_contract::keyfile;
use covis_inference::embedding::{Dtype, EmbeddingShape};
use covis_inference::oracle::{encode_pose, relative_pose};
use covis_protocol::rng::{splitmix64, Rng};
use covis_protocol::EndpointConfig;
use covis_sim_net::swarm::DeliveryBound;
use serde_json::{json, Value};

use crate::camera::Camera;
use crate::children::{tail, Child};
use crate::controller::{ControllerConfig, Estimate, Follower, Mode};
use crate::daemon_config::{ApiSection, DaemonConfig, InferenceSection, ProtocolSection};
use crate::kinematics::{offset_pose, trajectory_scale, wrap, Command, Limits, PlanarPose, Robot};
use crate::link::{Link, PoseEvent};
use crate::options::Options;
use crate::stats::fixed;

/// Physics and control period, seconds.
pub const TICK_S: f64 = 0.02;
/// Camera rate, Hz: the daemons' own (their configs leave `camera_rate_hz` at its default).
pub const CAMERA_HZ: f64 = covis_protocol::DEFAULT_CAMERA_RATE_HZ as f64;
/// The leader's node id (robot 1).
pub const LEADER: u32 = 1;
/// Seconds a daemon gets to open its socket.
const START_TIMEOUT_S: f64 = 20.0;
/// Own capture history kept per robot (about 13 s at 15 Hz).
const HISTORY: usize = 200;
/// Pose-event ages the live table takes its median over.
const RECENT_AGES: usize = 200;
/// A restarted daemon's receive rate is not watched for isolation this long after its
/// restart (it is finding its peers again), seconds.
const RESTART_GRACE_S: f64 = 5.0;
/// Attacks per second of the `--insider` injector: each of its five attacks every 2.5 s
/// (a Sybil burst is one attack).
const INSIDER_RATE_HZ: f64 = 2.0;

/// The binaries a run starts.
#[derive(Clone, Debug)]
pub struct Binaries {
    /// `covisd`.
    pub covisd: PathBuf,
    /// `covis-air`.
    pub covis_air: PathBuf,
    /// `covis-swarm` itself (for the injector).
    pub swarm: PathBuf,
}

impl Binaries {
    /// Looks in `$COVIS_BIN_DIR`, then next to this executable (and one folder up, for
    /// test executables in `target/*/deps`).
    pub fn find() -> Result<Binaries, String> {
        let swarm = std::env::current_exe().map_err(|e| format!("current_exe: {e}"))?;
        let mut dirs = Vec::new();
        if let Some(d) = std::env::var_os("COVIS_BIN_DIR") {
            dirs.push(PathBuf::from(d));
        }
        if let Some(d) = swarm.parent() {
            dirs.push(d.to_path_buf());
            if let Some(up) = d.parent() {
                dirs.push(up.to_path_buf());
            }
        }
        let find = |name: &str| {
            dirs.iter()
                .map(|d| d.join(name))
                .find(|p| p.is_file())
                .ok_or_else(|| {
                    format!(
                        "{name} not found in {}: build it with `cargo build --release -p covisd -p covis-sim-net` \
                         (or set COVIS_BIN_DIR)",
                        dirs.iter().map(|d| d.display().to_string()).collect::<Vec<_>>().join(", ")
                    )
                })
        };
        Ok(Binaries {
            covisd: find("covisd")?,
            covis_air: find("covis-air")?,
            swarm,
        })
    }
}

/// The run's temporary folder, removed on drop unless kept.
struct Folder {
    path: PathBuf,
    keep: bool,
}

impl Folder {
    fn new(keep: bool) -> Result<Folder, String> {
        let n = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.subsec_nanos())
            .unwrap_or(0);
        let path = std::env::temp_dir().join(format!("covis-swarm-{}-{n:08x}", std::process::id()));
        // Fresh and private (it holds the swarm key): never an existing folder.
        std::fs::DirBuilder::new()
            .mode(0o700)
            .create(&path)
            .map_err(|e| format!("{}: {e}", path.display()))?;
        Ok(Folder { path, keep })
    }

    fn file(&self, name: &str) -> PathBuf {
        self.path.join(name)
    }
}

impl Drop for Folder {
    fn drop(&mut self) {
        if self.keep {
            eprintln!("covis-swarm: kept {}", self.path.display());
        } else {
            let _ = std::fs::remove_dir_all(&self.path);
        }
    }
}

/// A counter of a daemon's status that survives restarts: the sum over its lifetimes of
/// what it counted inside the measured window.
#[derive(Clone, Copy, Debug, Default)]
struct WindowCounter {
    done: u64,
    base: u64,
}

impl WindowCounter {
    /// The window opens with the daemon's counter at `value` (0 for a daemon that is down:
    /// its successor starts from 0).
    fn open(&mut self, value: u64) {
        *self = WindowCounter {
            done: 0,
            base: value,
        };
    }
    /// The daemon dies with its counter at `value` (None: unknown, its count is lost); its
    /// successor starts at 0.
    fn lifetime_ends(&mut self, value: Option<u64>) {
        self.done += value.map_or(0, |v| v.saturating_sub(self.base));
        self.base = 0;
    }
    fn total(&self, value: u64) -> u64 {
        self.done + value.saturating_sub(self.base)
    }
}

/// Kill-and-restart bookkeeping for `--kill-at` and `--kill-every`: the latest kill.
#[derive(Clone, Debug, Default)]
struct Restart {
    /// Kills so far.
    kills: u32,
    killed_s: Option<f64>,
    /// When the restart is due.
    due_s: Option<f64>,
    restarted_s: Option<f64>,
    /// Its scheduler active again (TDMA: holding a slot).
    scheduled_after_s: Option<f64>,
    /// Poses of the leader flowing again (at this follower, or at any follower when the
    /// leader was restarted).
    tracking_after_s: Option<f64>,
}

/// One estimate the follower received, scored.
#[derive(Clone, Copy, Debug)]
struct ScoredEstimate {
    /// Against the true relative pose at the two capture times, metres and degrees.
    error_m: f64,
    error_deg: f64,
    /// Age of the leader's embedding when the estimate arrived, ms.
    age_ms: f64,
}

/// A robot and everything measured about it.
struct RobotSim {
    number: usize,
    node: u32,
    offset: Option<(f64, f64)>,
    body: Robot,
    camera: Camera,
    follower: Option<Follower>,
    next_capture_s: f64,
    /// (capture time the daemon gave, true pose then), newest last.
    history: VecDeque<(u64, PlanarPose)>,
    config: PathBuf,
    socket: PathBuf,
    daemon: Option<Child>,
    link: Option<Link>,
    mode: Mode,
    modes: HashMap<Mode, u64>,
    /// (t, position error m, heading error deg), after settling.
    tracking: Vec<(f64, f64, f64)>,
    estimates: Vec<ScoredEstimate>,
    /// Age of every peer embedding behind its pose events, after settling, ms.
    ages_ms: Vec<f64>,
    /// The latest [`RECENT_AGES`] of them, settled or not, for the live table.
    recent_ages_ms: VecDeque<f64>,
    truth_trace: Vec<(f64, f64, f64)>,
    desired_trace: Vec<(f64, f64, f64)>,
    estimate_trace: Vec<(f64, f64, f64)>,
    error_trace: Vec<(f64, f64)>,
    received: WindowCounter,
    sent: WindowCounter,
    /// Drop counters of daemons that were killed, by reason.
    earlier_drops: BTreeMap<String, u64>,
    publish_errors: u64,
    unmatched_poses: u64,
    restart: Restart,
    network_offset_us: i64,
    /// Arrival (CLOCK_MONOTONIC us) of the first status of the current run of statuses
    /// saying it received nothing in the last second, while watched.
    silent_since_us: Option<u64>,
    /// Arrival of the latest status looked at.
    last_status_us: u64,
    /// The longest such run, seconds (status arrival to status arrival, plus the second
    /// the first one covers).
    longest_silence_s: f64,
    /// Time its daemon was down (killed, not yet restarted) inside the measured window.
    down_in_window_s: f64,
}

impl RobotSim {
    /// Robot `number` (its node id) at `pose`, its daemon not started yet.
    fn new(
        number: usize,
        offset: Option<(f64, f64)>,
        pose: PlanarPose,
        options: &Options,
        first_capture_s: f64,
        config: PathBuf,
        socket: PathBuf,
    ) -> RobotSim {
        let node = number as u32;
        RobotSim {
            number,
            node,
            offset,
            body: Robot::at(pose),
            camera: Camera::new(
                options.error_model,
                splitmix64(options.seed ^ u64::from(node)),
            ),
            follower: offset.map(|o| Follower::new(ControllerConfig::default(), o)),
            // Cameras are not synchronised: a random phase each.
            next_capture_s: first_capture_s,
            history: VecDeque::with_capacity(HISTORY),
            config,
            socket,
            daemon: None,
            link: None,
            mode: Mode::Holding,
            modes: HashMap::new(),
            tracking: Vec::new(),
            estimates: Vec::new(),
            ages_ms: Vec::new(),
            recent_ages_ms: VecDeque::with_capacity(RECENT_AGES),
            truth_trace: Vec::new(),
            desired_trace: Vec::new(),
            estimate_trace: Vec::new(),
            error_trace: Vec::new(),
            received: WindowCounter::default(),
            sent: WindowCounter::default(),
            earlier_drops: BTreeMap::new(),
            publish_errors: 0,
            unmatched_poses: 0,
            restart: Restart::default(),
            network_offset_us: 0,
            silent_since_us: None,
            last_status_us: 0,
            longest_silence_s: 0.0,
            down_in_window_s: 0.0,
        }
    }

    /// Network time at CLOCK_MONOTONIC `local_us`, by this robot's daemon's sync offset.
    fn now_network_us(&self, local_us: u64) -> u64 {
        local_us.saturating_add_signed(self.network_offset_us)
    }

    /// CLOCK_MONOTONIC at network time `network_us`.
    fn local_us(&self, network_us: u64) -> u64 {
        network_us.saturating_add_signed(-self.network_offset_us)
    }

    /// Age of the peer embedding behind `p` when the event arrived, ms (network time then,
    /// not when a tick read it).
    fn age_ms(&self, p: &PoseEvent) -> f64 {
        self.now_network_us(p.received_us)
            .saturating_sub(p.peer_capture_us) as f64
            / 1e3
    }

    /// The pose events that arrived since the last call, their ages recorded; also takes
    /// the daemon's sync offset from its latest status.
    fn drain_poses(&mut self, settled: bool) -> Vec<PoseEvent> {
        let Some(link) = self.link.as_mut() else {
            return Vec::new();
        };
        if let Some((_, s)) = link.latest_status() {
            self.network_offset_us = s.scheduler.network_offset_us;
        }
        let poses = link.drain_poses();
        for p in &poses {
            let age = self.age_ms(p);
            if settled {
                self.ages_ms.push(age);
            }
            if self.recent_ages_ms.len() == RECENT_AGES {
                self.recent_ages_ms.pop_front();
            }
            self.recent_ages_ms.push_back(age);
        }
        poses
    }

    /// Looks at its latest status, if new, for a receive rate of zero (isolation); `watched`
    /// says whether now counts (settled, and not just restarted).
    fn watch_isolation(&mut self, watched: bool) {
        let Some((at_us, status)) = self.link.as_ref().and_then(Link::latest_status) else {
            self.silent_since_us = None;
            return;
        };
        if at_us == self.last_status_us {
            return;
        }
        self.last_status_us = at_us;
        if !watched || status.receive_rate_hz > 0.0 {
            self.silent_since_us = None;
            return;
        }
        let since = *self.silent_since_us.get_or_insert(at_us);
        let silence_s = 1.0 + at_us.saturating_sub(since) as f64 / 1e6;
        self.longest_silence_s = self.longest_silence_s.max(silence_s);
    }

    fn truth_at(&self, capture_us: u64) -> Option<PlanarPose> {
        self.history
            .iter()
            .rev()
            .find(|(t, _)| *t == capture_us)
            .map(|(_, p)| *p)
    }
}

/// Where a run stands, shared by its steps.
struct Swarm<'a> {
    options: &'a Options,
    binaries: &'a Binaries,
    robots: Vec<RobotSim>,
    hub: Option<Child>,
    hub_addr: SocketAddr,
    /// The injectors running, by mode (`hostile`, `insider`).
    injectors: Vec<(&'static str, Child)>,
    /// `--kill-at` and `--kill-every`, in time order, and the next one due.
    kill_plan: Vec<crate::options::KillAt>,
    next_kill: usize,
    /// Each robot's received rate in the `--baseline` clean run.
    baseline: Option<Vec<f64>>,
    positions: UdpSocket,
    start_us: u64,
    limits: Limits,
    /// The reference trajectory's scale for this formation.
    scale: f64,
    bound: DeliveryBound,
    window_opened_s: Option<f64>,
    markers: Vec<(f64, String)>,
    /// Last: dropped after every child (fields drop in order), so no child writes into
    /// it while it is removed.
    folder: Folder,
}

/// What a run measured (the report is built from it).
pub struct Outcome {
    /// The report as JSON (also the source of the text report).
    pub report: Value,
    /// The plot's data.
    pub plot: crate::plot::PlotData,
}

/// Runs the swarm `options` describes.
pub fn run(options: &Options) -> Result<Outcome, String> {
    let binaries = Binaries::find()?;
    let oracle = covis_inference::runtime::models_dir().join("oracle_f16.onnx");
    let runtime = covis_inference::runtime::default_dylib_path();
    for p in [&oracle, &runtime] {
        if !p.is_file() {
            return Err(format!(
                "{} is missing: run `{}` first",
                p.display(),
                covis_inference::runtime::PROVISION_COMMAND
            ));
        }
    }
    // Read before the run, so that a bad file is found before an hour's run, not after.
    let baseline = options
        .baseline
        .as_deref()
        .map(|path| read_baseline(path, options.robots))
        .transpose()?;
    let folder = Folder::new(options.keep)?;
    let mut swarm = Swarm::start(options, &binaries, folder, &oracle, &runtime)?;
    swarm.baseline = baseline;
    let result = swarm.drive();
    let outcome = match result {
        Ok(()) => swarm.finish(),
        Err(e) => Err(e),
    };
    swarm.stop_all();
    outcome
}

impl<'a> Swarm<'a> {
    fn start(
        options: &'a Options,
        binaries: &'a Binaries,
        folder: Folder,
        oracle: &Path,
        runtime: &Path,
    ) -> Result<Swarm<'a>, String> {
        let key = folder.file("swarm.key");
        keyfile::generate(&key).map_err(|e| e.to_string())?;
        let (hub, hub_addr) = start_hub(options, binaries, &folder)?;
        let endpoint = EndpointConfig {
            phy: covis_protocol::airtime::Phy {
                band: covis_protocol::airtime::Band::Ghz5,
                rate: covis_protocol::airtime::Rate::from_mbps(options.rate_mbps)
                    .ok_or("bad rate")?,
            },
            ..EndpointConfig::default()
        };
        let bound = DeliveryBound::new(&endpoint, options.robots).map_err(|e| e.to_string())?;
        let offsets = options.formation.offsets(options.robots - 1)?;
        let mut rng = Rng::new(splitmix64(options.seed ^ 0x5a5a));
        let scale = trajectory_scale(&offsets);
        let (leader_start, _) = options.trajectory.reference(0.0, scale);
        let mut robots = Vec::new();
        for number in 1..=options.robots {
            let node = number as u32;
            let offset = (number > 1).then(|| offsets[number - 2]);
            let pose = start_pose(leader_start, offset, &mut rng);
            let socket = folder.file(&format!("robot{number}.sock"));
            let config = folder.file(&format!("robot{number}.toml"));
            write_daemon_config(
                &config,
                DaemonConfig {
                    transport: "air",
                    node_id: node,
                    air_hub: hub_addr,
                    key_file: &key,
                    protocol: ProtocolSection {
                        scheduler: options.scheduler.as_str(),
                        phy_rate_mbps: options.rate_mbps,
                    },
                    api: ApiSection { socket: &socket },
                    inference: InferenceSection {
                        pose_model: oracle,
                        runtime,
                    },
                },
                number,
            )?;
            robots.push(RobotSim::new(
                number,
                offset,
                pose,
                options,
                rng.f64() / CAMERA_HZ,
                config,
                socket,
            ));
        }
        let positions = UdpSocket::bind("127.0.0.1:0").map_err(|e| format!("bind: {e}"))?;
        let mut swarm = Swarm {
            options,
            binaries,
            folder,
            robots,
            hub: Some(hub),
            hub_addr,
            injectors: Vec::new(),
            kill_plan: kill_plan(options),
            next_kill: 0,
            baseline: None,
            positions,
            start_us: 0,
            limits: Limits::default(),
            scale,
            bound,
            window_opened_s: None,
            markers: Vec::new(),
        };
        swarm.send_positions();
        for i in 0..swarm.robots.len() {
            swarm.start_daemon(i)?;
        }
        for i in 0..swarm.robots.len() {
            swarm.connect(i, START_TIMEOUT_S)?;
        }
        if options.hostile {
            swarm.start_injector("hostile")?;
        }
        if options.insider {
            swarm.start_injector("insider")?;
        }
        swarm.start_us = monotonic_us();
        Ok(swarm)
    }

    /// Starts an injector as a node of the hub: `hostile` (`--hostile`, no key) or
    /// `insider` (`--insider`, the swarm key).
    fn start_injector(&mut self, mode: &'static str) -> Result<(), String> {
        let log = self.folder.file(&format!("{mode}-injector.log"));
        let mut args: Vec<String> = vec![
            "inject".into(),
            "--hub".into(),
            self.hub_addr.to_string(),
            "--seed".into(),
            self.options.seed.to_string(),
        ];
        if mode == "insider" {
            args.extend([
                "--insider".into(),
                "--key-file".into(),
                self.folder.file("swarm.key").display().to_string(),
                "--node".into(),
                crate::inject::DEFAULT_INSIDER_NODE.to_string(),
                "--rate".into(),
                INSIDER_RATE_HZ.to_string(),
            ]);
            if let Some(list) = &self.options.insider_attacks {
                args.extend(["--attacks".into(), list.clone()]);
            }
        } else {
            args.extend(["--node".into(), crate::inject::DEFAULT_NODE.to_string()]);
        }
        let child = Child::spawn(
            &format!("the {mode} injector"),
            &self.binaries.swarm,
            &args,
            &log,
        )?;
        self.injectors.push((mode, child));
        Ok(())
    }

    fn start_daemon(&mut self, i: usize) -> Result<(), String> {
        let r = &mut self.robots[i];
        let log = self.folder.file(&format!("robot{}.log", r.number));
        r.daemon = Some(Child::spawn(
            &format!("robot {}'s covisd", r.number),
            &self.binaries.covisd,
            &[
                "run".into(),
                "--config".into(),
                r.config.display().to_string(),
            ],
            &log,
        )?);
        Ok(())
    }

    /// Waits up to `timeout_s` for robot `i`'s daemon to answer, then links to it.
    fn connect(&mut self, i: usize, timeout_s: f64) -> Result<(), String> {
        let deadline = monotonic_us() + (timeout_s * 1e6) as u64;
        loop {
            let r = &mut self.robots[i];
            if let Some(d) = r.daemon.as_mut() {
                if let Some(msg) = d.exited() {
                    return Err(msg);
                }
            }
            if let Ok(link) = Link::connect(&r.socket) {
                r.link = Some(link);
                return Ok(());
            }
            if crate::signal::stop_requested() {
                return Err("interrupted while starting the daemons".into());
            }
            if monotonic_us() > deadline {
                return Err(format!(
                    "robot {}'s covisd did not open {} within {timeout_s} s",
                    r.number,
                    r.socket.display()
                ));
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn t_s(&self, now_us: u64) -> f64 {
        now_us.saturating_sub(self.start_us) as f64 / 1e6
    }

    fn send_positions(&self) {
        for r in &self.robots {
            let e = Envelope::Position {
                node: r.node,
                x: r.body.pose.x,
                y: r.body.pose.z,
            };
            // Lost position updates only delay link changes by a tick.
            let _ = self.positions.send_to(&e.encode(), self.hub_addr);
        }
    }

    /// The real-time loop: a physics and control tick every [`TICK_S`], and each camera
    /// frame published at its own time in between (a 20 ms grid would jitter frames against
    /// the TDMA slots that follow them).
    fn drive(&mut self) -> Result<(), String> {
        let o = self.options;
        let mut tick: u64 = 0;
        let mut next_tick_us = self.start_us;
        let mut last_step_us = self.start_us;
        let mut next_table_s = o.table_every_s;
        // On a terminal the table is redrawn in place; into a file or pipe, appended.
        // SAFETY: isatty has no preconditions.
        let terminal = unsafe { libc::isatty(1) } == 1;
        let mut drawn_lines = 0;
        loop {
            let now_us = monotonic_us();
            let t = self.t_s(now_us);
            if t >= o.duration_s {
                return Ok(());
            }
            if crate::signal::stop_requested() {
                eprintln!("covis-swarm: interrupted at {t:.1} s; stopping");
                return Ok(());
            }
            self.capture(t, (now_us - last_step_us) as f64 / 1e6);
            if now_us >= next_tick_us {
                self.supervise()?;
                self.kill_and_restart(t)?;
                if self.window_opened_s.is_none() && t >= o.settle_s {
                    self.open_window(t);
                }
                self.take_estimates(t);
                for r in &mut self.robots {
                    let grace = r
                        .restart
                        .restarted_s
                        .is_some_and(|s| t - s < RESTART_GRACE_S);
                    r.watch_isolation(t >= o.settle_s && !grace);
                }
                let dt = ((now_us - last_step_us) as f64 / 1e6).min(0.1);
                last_step_us = now_us;
                self.step(t, dt);
                if tick.is_multiple_of(5) {
                    self.send_positions();
                }
                self.record(t);
                if o.table_every_s > 0.0 && t >= next_table_s {
                    let table = self.table(t);
                    if terminal && drawn_lines > 0 {
                        // Cursor up over the last table, clear to the end of the screen.
                        print!("\x1b[{drawn_lines}A\x1b[J");
                    }
                    println!("{table}");
                    drawn_lines = table.lines().count();
                    next_table_s += o.table_every_s;
                }
                tick += 1;
                next_tick_us = self.start_us + (tick as f64 * TICK_S * 1e6) as u64;
            }
            let next_capture_s = self
                .robots
                .iter()
                .map(|r| r.next_capture_s)
                .fold(f64::INFINITY, f64::min);
            let next_capture_us = self.start_us + (next_capture_s * 1e6) as u64;
            let wake = next_tick_us.min(next_capture_us);
            std::thread::sleep(Duration::from_micros(wake.saturating_sub(monotonic_us())));
        }
    }

    /// Fails if a child died on its own.
    fn supervise(&mut self) -> Result<(), String> {
        if let Some(h) = self.hub.as_mut() {
            if let Some(msg) = h.exited() {
                return Err(msg);
            }
        }
        for (_, inj) in &mut self.injectors {
            if let Some(msg) = inj.exited() {
                return Err(msg);
            }
        }
        for r in &mut self.robots {
            if let Some(d) = r.daemon.as_mut() {
                if let Some(msg) = d.exited() {
                    return Err(msg);
                }
            }
            if r.link.as_ref().is_some_and(Link::closed) {
                return Err(format!(
                    "robot {}'s covisd closed its event connection while running",
                    r.number
                ));
            }
        }
        Ok(())
    }

    /// `--kill-at` and `--kill-every`: kills the daemons due, restarts them later without
    /// stalling the loop (a link is made once its socket answers), and times their return.
    fn kill_and_restart(&mut self, t: f64) -> Result<(), String> {
        while let Some(&k) = self.kill_plan.get(self.next_kill) {
            if t < k.at_s {
                break;
            }
            self.next_kill += 1;
            self.kill(k, t);
        }
        for i in 0..self.robots.len() {
            self.restart_if_due(i, t)?;
        }
        Ok(())
    }

    /// Kills robot `k.robot`'s daemon (one that is down already stays down as planned).
    fn kill(&mut self, k: crate::options::KillAt, t: f64) {
        let r = &mut self.robots[k.robot - 1];
        let Some(daemon) = r.daemon.take() else {
            return;
        };
        // Final counters of the daemon about to die, so the window counts stay whole.
        let last = r.link.as_mut().and_then(|l| l.status().ok());
        r.received
            .lifetime_ends(last.as_ref().map(|s| s.stats.embeddings_received));
        r.sent
            .lifetime_ends(last.as_ref().map(|s| s.stats.embeddings_sent));
        if let Some(s) = &last {
            merge_drops(&mut r.earlier_drops, s);
        }
        daemon.kill();
        r.link = None;
        r.restart = Restart {
            kills: r.restart.kills + 1,
            killed_s: Some(t),
            due_s: Some(k.at_s + k.down_s),
            ..Restart::default()
        };
        self.markers.push((t, format!("robot {} killed", k.robot)));
    }

    /// Restarts robot `i`'s daemon when due, links to it once it answers, and times when
    /// its scheduler sends again.
    fn restart_if_due(&mut self, i: usize, t: f64) -> Result<(), String> {
        let r = &self.robots[i];
        if r.restart.restarted_s.is_none() && r.restart.due_s.is_some_and(|due| t >= due) {
            self.start_daemon(i)?;
            let opened = self.window_opened_s;
            let r = &mut self.robots[i];
            r.restart.restarted_s = Some(t);
            r.down_in_window_s += down_in_window(r.restart.killed_s, opened, t);
            self.markers
                .push((t, format!("robot {} restarted", r.number)));
        }
        let now_s = self.t_s(monotonic_us());
        let r = &mut self.robots[i];
        let Some(restarted) = r.restart.restarted_s else {
            return Ok(());
        };
        if r.link.is_none() {
            if t - restarted > START_TIMEOUT_S {
                return Err(format!(
                    "robot {}'s restarted covisd did not open {} within {START_TIMEOUT_S} s",
                    r.number,
                    r.socket.display()
                ));
            }
            r.link = Link::connect(&r.socket).ok();
        }
        if r.restart.scheduled_after_s.is_none() {
            if let Some(s) = r.link.as_mut().and_then(|l| l.status().ok()) {
                if s.scheduler.state.is_sending(s.scheduler.slot) {
                    r.restart.scheduled_after_s = Some(now_s - restarted);
                }
            }
        }
        Ok(())
    }

    fn open_window(&mut self, t: f64) {
        for r in &mut self.robots {
            let now = r.link.as_mut().and_then(|l| l.status().ok());
            r.received
                .open(now.as_ref().map_or(0, |s| s.stats.embeddings_received));
            r.sent
                .open(now.as_ref().map_or(0, |s| s.stats.embeddings_sent));
        }
        self.window_opened_s = Some(t);
    }

    /// Hands each follower its daemon's new estimates of the leader and scores them.
    fn take_estimates(&mut self, t: f64) {
        let settled = t >= self.options.settle_s;
        let start_us = self.start_us;
        let (head, followers) = self.robots.split_at_mut(1);
        let leader = &mut head[0];
        // The leader's own pose events (of its followers) count only towards ages.
        leader.drain_poses(settled);
        let mut leader_tracking_at = None;
        for r in followers {
            for p in r.drain_poses(settled) {
                if p.peer != LEADER {
                    continue;
                }
                let Some(own_then) = r.truth_at(p.own_capture_us) else {
                    r.unmatched_poses += 1;
                    continue;
                };
                let leader_capture_s =
                    (r.local_us(p.peer_capture_us) as f64 - start_us as f64) / 1e6;
                let estimate = to_estimate(&p, own_then, leader_capture_s);
                if let Some(f) = r.follower.as_mut() {
                    f.on_estimate(&estimate);
                }
                let seen = estimate.leader_in_world();
                r.estimate_trace.push((t, seen.x, seen.z));
                if let (Some(restarted), None) = (r.restart.restarted_s, r.restart.tracking_after_s)
                {
                    r.restart.tracking_after_s = Some(t - restarted);
                }
                if let (Some(restarted), None) =
                    (leader.restart.restarted_s, leader.restart.tracking_after_s)
                {
                    if leader_capture_s >= restarted && leader_tracking_at.is_none() {
                        leader_tracking_at = Some(t - restarted);
                    }
                }
                let leader_then = leader.truth_at(p.peer_capture_us);
                if let (Some(leader_then), true) = (leader_then, settled) {
                    let truth = relative_pose(own_then, leader_then);
                    let (ex, ez) = (
                        estimate.position.0 - f64::from(truth.position[0]),
                        estimate.position.1 - f64::from(truth.position[2]),
                    );
                    let true_heading = wrap(leader_then.heading - own_then.heading);
                    r.estimates.push(ScoredEstimate {
                        error_m: ex.hypot(ez),
                        error_deg: wrap(estimate.relative_heading - true_heading)
                            .abs()
                            .to_degrees(),
                        age_ms: r.age_ms(&p),
                    });
                }
            }
        }
        if let Some(a) = leader_tracking_at {
            leader.restart.tracking_after_s = Some(a);
        }
    }

    /// Publishes every camera frame that is due; `since_step_s` is the time since the last
    /// physics step (the pose is extrapolated by it).
    fn capture(&mut self, t: f64, since_step_s: f64) {
        let at = |body: &Robot| {
            let p = body.pose;
            PlanarPose::new(
                p.x + body.velocity.0 * since_step_s,
                p.z + body.velocity.1 * since_step_s,
                wrap(p.heading + body.turn_rate * since_step_s),
            )
        };
        let leader_truth = at(&self.robots[0].body);
        let shape = EmbeddingShape::DEPLOYED;
        for r in &mut self.robots {
            if t < r.next_capture_s {
                continue;
            }
            while r.next_capture_s <= t {
                r.next_capture_s += 1.0 / CAMERA_HZ;
            }
            let truth = at(&r.body);
            let Some(link) = r.link.as_mut() else {
                continue;
            };
            let seen = r.camera.capture(t, truth, leader_truth);
            let tensor = match encode_pose(seen, shape) {
                Ok(e) => e.to_le_bytes(Dtype::F16),
                Err(_) => {
                    r.publish_errors += 1;
                    continue;
                }
            };
            match link.publish(&tensor) {
                Ok(capture_us) => {
                    if r.history.len() == HISTORY {
                        r.history.pop_front();
                    }
                    r.history.push_back((capture_us, truth));
                }
                Err(_) => r.publish_errors += 1,
            }
        }
    }

    /// Moves every robot by `dt`.
    fn step(&mut self, t: f64, dt: f64) {
        let (reference, feed) = self.options.trajectory.reference(t, self.scale);
        let limits = self.limits;
        for r in &mut self.robots {
            let (cmd, mode) = match &r.follower {
                None => (leader_command(r.body.pose, reference, feed), Mode::Tracking),
                Some(f) => f.command(t, r.body.pose),
            };
            r.mode = mode;
            r.body.step(cmd, &limits, dt);
        }
    }

    /// Samples tracking errors and traces.
    fn record(&mut self, t: f64) {
        let settled = t >= self.options.settle_s;
        let leader = self.robots[0].body.pose;
        for r in &mut self.robots {
            r.truth_trace.push((t, r.body.pose.x, r.body.pose.z));
            let Some(offset) = r.offset else {
                continue;
            };
            let want = offset_pose(leader, offset);
            let e = (want.x - r.body.pose.x).hypot(want.z - r.body.pose.z);
            let h = wrap(leader.heading - r.body.pose.heading)
                .abs()
                .to_degrees();
            r.desired_trace.push((t, want.x, want.z));
            r.error_trace.push((t, e));
            if settled {
                r.tracking.push((t, e, h));
                *r.modes.entry(r.mode).or_default() += 1;
            }
        }
    }

    fn table(&self, t: f64) -> String {
        let mut out = format!(
            "t {t:5.1} s   {:<6} {:>9} {:>8} {:>9} {:>8} {:>7} {:>9}\n",
            "robot", "error m", "head deg", "mode", "age ms", "rx/s", "slot"
        );
        let leader = self.robots[0].body.pose;
        for r in &self.robots {
            // Now, from the true poses: the place's distance and the heading difference.
            let (e, h) = match r.offset {
                Some(o) => {
                    let want = offset_pose(leader, o);
                    (
                        (want.x - r.body.pose.x).hypot(want.z - r.body.pose.z),
                        wrap(leader.heading - r.body.pose.heading)
                            .abs()
                            .to_degrees(),
                    )
                }
                None => (f64::NAN, f64::NAN),
            };
            let age = crate::stats::median(&r.recent_ages_ms.iter().copied().collect::<Vec<_>>());
            let (rx, slot) = match r.link.as_ref().and_then(Link::latest_status) {
                Some((_, s)) => (
                    s.receive_rate_hz,
                    format!(
                        "{}/{}",
                        s.scheduler.slot.map_or("-".into(), |x| x.to_string()),
                        s.scheduler.cycle_slots
                    ),
                ),
                None => (f64::NAN, "down".into()),
            };
            let role = if r.offset.is_none() { "L" } else { " " };
            out.push_str(&format!(
                "             {:<6} {:>9} {:>8} {:>9} {:>8} {:>7} {:>9}\n",
                format!("{}{}", r.number, role),
                fixed(e, 2),
                fixed(h, 1),
                if r.offset.is_some() {
                    r.mode.name()
                } else {
                    "leader"
                },
                fixed(age, 0),
                fixed(rx, 1),
                slot
            ));
        }
        out.pop();
        out
    }

    /// Reads the final counters and builds the outcome.
    fn finish(&mut self) -> Result<Outcome, String> {
        let end_s = self.t_s(monotonic_us());
        // A run stopped before the window opened measured no rates.
        let window_s = self.window_opened_s.map(|opened| end_s - opened);
        for r in &mut self.robots {
            if r.daemon.is_none() {
                r.down_in_window_s +=
                    down_in_window(r.restart.killed_s, self.window_opened_s, end_s);
            }
        }
        let mut finals: Vec<Option<Status>> = Vec::new();
        let mut peer_lists: Vec<Vec<Peer>> = Vec::new();
        let mut peers_seen = Vec::new();
        for r in &mut self.robots {
            let (s, p) = match r.link.as_mut() {
                Some(l) => (l.status().ok(), l.peers().unwrap_or_default()),
                None => (None, Vec::new()),
            };
            finals.push(s);
            peer_lists.push(p);
            peers_seen.push(r.link.as_ref().map(Link::peers_seen).unwrap_or_default());
        }
        let injectors = self.stop_injectors();
        let report = crate::report::build(&crate::report::Inputs {
            options: self.options,
            robots: &self.robots_view(&finals, window_s),
            window_s: window_s.unwrap_or(0.0),
            trajectory_scale: self.scale,
            bound: self.bound,
            peer_lists: &peer_lists,
            peers_seen: &peers_seen,
            finals: &finals,
            injectors,
            baseline: self.baseline.clone(),
            interrupted: crate::signal::stop_requested(),
            duration_run_s: end_s,
        });
        Ok(Outcome {
            report,
            plot: self.plot_data(),
        })
    }

    fn robots_view(
        &self,
        finals: &[Option<Status>],
        window_s: Option<f64>,
    ) -> Vec<crate::report::RobotMeasures> {
        self.robots
            .iter()
            .zip(finals)
            .map(|(r, fin)| {
                let rate = |c: &WindowCounter, count: fn(&Status) -> u64| {
                    let s = fin.as_ref()?;
                    Some(c.total(count(s)) as f64 / window_s?)
                };
                let mut drops = r.earlier_drops.clone();
                if let Some(s) = fin {
                    merge_drops(&mut drops, s);
                }
                crate::report::RobotMeasures {
                    number: r.number,
                    role_leader: r.offset.is_none(),
                    offset: r.offset,
                    tracking_m: r.tracking.iter().map(|x| x.1).collect(),
                    tracking_deg: r.tracking.iter().map(|x| x.2).collect(),
                    estimate_m: r.estimates.iter().map(|x| x.error_m).collect(),
                    estimate_deg: r.estimates.iter().map(|x| x.error_deg).collect(),
                    leader_age_ms: r.estimates.iter().map(|x| x.age_ms).collect(),
                    ages_ms: r.ages_ms.clone(),
                    received_per_s: rate(&r.received, |s| s.stats.embeddings_received),
                    sent_per_s: rate(&r.sent, |s| s.stats.embeddings_sent),
                    drops,
                    modes: Mode::ALL
                        .iter()
                        .map(|m| (m.name(), r.modes.get(m).copied().unwrap_or(0)))
                        .collect(),
                    publish_errors: r.publish_errors,
                    unmatched_poses: r.unmatched_poses,
                    lost_events: r.link.as_ref().map_or((0, 0), Link::lost_events),
                    kills: r.restart.kills,
                    longest_silence_s: r.longest_silence_s,
                    down_s: r.down_in_window_s,
                    killed_s: r.restart.killed_s,
                    restarted_s: r.restart.restarted_s,
                    scheduled_after_s: r.restart.scheduled_after_s,
                    tracking_after_s: r.restart.tracking_after_s,
                }
            })
            .collect()
    }

    fn plot_data(&self) -> crate::plot::PlotData {
        crate::plot::PlotData {
            title: format!(
                "covis-swarm: {} robots, {}, {} at {} Mbit/s, {} formation",
                self.options.robots,
                self.options.trajectory.name(),
                self.options.scheduler.as_str(),
                self.options.rate_mbps,
                self.options.formation.name()
            ),
            robots: self
                .robots
                .iter()
                .map(|r| crate::plot::RobotTrace {
                    name: if r.offset.is_none() {
                        "leader (robot 1)".into()
                    } else {
                        format!("robot {}", r.number)
                    },
                    is_leader: r.offset.is_none(),
                    truth: r.truth_trace.clone(),
                    desired: r.desired_trace.clone(),
                    estimated_leader: r.estimate_trace.clone(),
                    tracking_error: r.error_trace.clone(),
                })
                .collect(),
            markers: self
                .markers
                .iter()
                .map(|(t, label)| crate::plot::Marker {
                    t: *t,
                    label: label.clone(),
                })
                .collect(),
        }
    }

    /// Stops the injectors and reads the reports they printed, by mode.
    fn stop_injectors(&mut self) -> BTreeMap<&'static str, Value> {
        std::mem::take(&mut self.injectors)
            .into_iter()
            .map(|(mode, inj)| {
                let log = inj.log.clone();
                let _ = inj.stop(Duration::from_secs(5));
                let text = std::fs::read_to_string(&log).unwrap_or_default();
                let report = text
                    .lines()
                    .rev()
                    .find_map(|l| serde_json::from_str::<Value>(l).ok())
                    .unwrap_or_else(|| {
                        json!({"error": format!("no report in {}: {}", log.display(), tail(&log, 5))})
                    });
                (mode, report)
            })
            .collect()
    }

    /// Stops every child: daemons first (they may be mid-send), then the injector and hub.
    /// The daemons are all told at once, so stopping takes one grace period, not one each.
    fn stop_all(&mut self) {
        let daemons: Vec<Child> = self
            .robots
            .iter_mut()
            .filter_map(|r| {
                r.link = None;
                r.daemon.take()
            })
            .collect();
        for d in &daemons {
            d.signal(libc::SIGTERM);
        }
        for d in daemons {
            let _ = d.stop(Duration::from_secs(5));
        }
        for (_, inj) in std::mem::take(&mut self.injectors) {
            let _ = inj.stop(Duration::from_secs(5));
        }
        if let Some(h) = self.hub.take() {
            let _ = h.stop(Duration::from_secs(5));
        }
    }
}

fn to_estimate(p: &PoseEvent, own_then: PlanarPose, leader_capture_s: f64) -> Estimate {
    Estimate {
        own_at_capture: own_then,
        position: (p.position[0], p.position[2]),
        relative_heading: p.relative_heading(),
        position_var: 0.5 * (p.position_var[0] + p.position_var[2]),
        leader_capture_s,
    }
}

/// The leader's trajectory tracking: the reference's velocity and turn rate plus
/// proportional feedback on the pose error. The leader knows its true pose, like the
/// paper's, whose reference was driven with motion capture.
fn leader_command(pose: PlanarPose, reference: PlanarPose, feed: Command) -> Command {
    let h = reference.heading;
    let v_ref = (-feed.forward * h.sin(), -feed.forward * h.cos());
    Command::from_world(
        pose.heading,
        (
            v_ref.0 + 1.5 * (reference.x - pose.x),
            v_ref.1 + 1.5 * (reference.z - pose.z),
        ),
        feed.turn_rate + 2.0 * wrap(h - pose.heading),
    )
}

/// Where a robot starts: the leader at the reference's start; followers near, not at, their
/// places, so the run shows them converge.
fn start_pose(leader_start: PlanarPose, offset: Option<(f64, f64)>, rng: &mut Rng) -> PlanarPose {
    let Some(o) = offset else {
        return leader_start;
    };
    let place = offset_pose(leader_start, o);
    PlanarPose::new(
        place.x + 0.8 * (rng.f64() - 0.5),
        place.z + 0.8 * (rng.f64() - 0.5),
        wrap(place.heading + 0.5 * (rng.f64() - 0.5)),
    )
}

/// Each robot's `received_per_s` in the clean run's report at `path` (`--baseline`), which
/// must be of as many robots.
fn read_baseline(path: &Path, robots: usize) -> Result<Vec<f64>, String> {
    let bad = |e: String| format!("--baseline {}: {e}", path.display());
    let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
    let report: Value = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
    let rates: Vec<f64> = report["robots"]
        .as_array()
        .ok_or_else(|| bad("not a covis-swarm --json report".into()))?
        .iter()
        .map(|r| r["received_per_s"].as_f64().filter(|x| *x > 0.0))
        .collect::<Option<_>>()
        .ok_or_else(|| bad("a robot without a positive received_per_s".into()))?;
    if rates.len() != robots {
        return Err(bad(format!(
            "{} robots, this run has {robots}",
            rates.len()
        )));
    }
    Ok(rates)
}

/// How much of the time from `killed_s` to `until_s` lies inside a window opened at
/// `opened_s` (nothing if either is unknown), seconds.
fn down_in_window(killed_s: Option<f64>, opened_s: Option<f64>, until_s: f64) -> f64 {
    match (killed_s, opened_s) {
        (Some(killed), Some(opened)) => (until_s - killed.max(opened)).max(0.0),
        _ => 0.0,
    }
}

/// The kills `--kill-at` and `--kill-every` ask for, in time order.
fn kill_plan(options: &Options) -> Vec<crate::options::KillAt> {
    let mut plan: Vec<_> = options.kill_at.into_iter().collect();
    if let Some(every) = options.kill_every {
        plan.extend(every.plan(options.robots, options.duration_s));
    }
    plan.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
    plan
}

/// Starts covis-air and waits for its address.
fn start_hub(
    options: &Options,
    binaries: &Binaries,
    folder: &Folder,
) -> Result<(Child, SocketAddr), String> {
    let hub_log = folder.file("covis-air.log");
    let mut hub = Child::spawn(
        "covis-air",
        &binaries.covis_air,
        &[
            "--listen".into(),
            "127.0.0.1:0".into(),
            "--rate-mbps".into(),
            options.rate_mbps.to_string(),
            "--propagation".into(),
            "indoor".into(),
            "--seed".into(),
            options.seed.to_string(),
            "--max-nodes".into(),
            "300".into(),
        ],
        &hub_log,
    )?;
    let hub_addr = wait_for_hub(&mut hub, &hub_log)?;
    Ok((hub, hub_addr))
}

/// Writes one robot's covisd configuration file.
fn write_daemon_config(path: &Path, config: DaemonConfig, robot: usize) -> Result<(), String> {
    let text = config
        .to_toml(robot)
        .map_err(|e| format!("{}: {e}", path.display()))?;
    std::fs::write(path, text).map_err(|e| format!("{}: {e}", path.display()))
}

/// Waits for covis-air's `listening on ADDR` line.
fn wait_for_hub(hub: &mut Child, log: &Path) -> Result<SocketAddr, String> {
    let deadline = monotonic_us() + 10_000_000;
    loop {
        if let Some(msg) = hub.exited() {
            return Err(msg);
        }
        let text = std::fs::read_to_string(log).unwrap_or_default();
        if let Some(addr) = text
            .lines()
            .find_map(|l| l.strip_prefix("listening on "))
            .and_then(|a| a.trim().parse().ok())
        {
            return Ok(addr);
        }
        if monotonic_us() > deadline {
            return Err(format!("covis-air did not start: {}", tail(log, 5)));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Adds a status's drop counts to `into`.
fn merge_drops(into: &mut BTreeMap<String, u64>, status: &Status) {
    for (k, v) in &status.stats.drops {
        *into.entry(k.clone()).or_default() += v;
    }
}
