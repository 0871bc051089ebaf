//! One swarm run: provision, start the processes, run the robots in real time, collect the
//! measurements, stop everything.
//!
//! Invariants: every child is stopped before [`run`] returns, on success, on error and on
//! Ctrl-C (and by `PR_SET_PDEATHSIG` if covis-swarm itself dies); a child that exits on its
//! own is an error naming it, its exit status and its log tail; the temporary folder is
//! removed unless `--keep`. The followers' controllers receive nothing but their daemons'
//! pose events; ground truth is used only to move the robots, to encode the cameras'
//! embeddings (with `--bev`, what each camera sees of the obstacles) and to score.
//!
//! This module is the orchestration: it starts the processes (`launch.rs`: the programs,
//! the folder, the configs, the hub), drives the robots' parts (`robot.rs`: the body and
//! controller, the camera feed, the estimate bookkeeping, the counters that outlive a
//! daemon) from one real-time loop, supervises the children, kills and restarts daemons
//! for `--kill-at` and `--kill-every`, and assembles the report.

use std::collections::BTreeMap;
use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::time::Duration;

use covis_contract::air::Envelope;
use covis_contract::api::{Peer, Status};
use covis_contract::clock::monotonic_us;
use covis_contract::keyfile;
use covis_protocol::rng::{splitmix64, Rng};
use covis_protocol::{DropReason, Dtype, EndpointConfig, EndpointStats};
use covis_sim_net::swarm::DeliveryBound;
use serde_json::{json, Value};

use crate::children::{tail, Child};
use crate::controller::Mode;
use crate::counters::{merge_drops, WindowCounter};
use crate::daemon_config::{ApiSection, DaemonConfig, InferenceSection, ProtocolSection};
use crate::kinematics::{
    offset_pose, trajectory_scale, wrap, Command, Crossing, Limits, PlanarPose,
};
use crate::launch::{hub_frames, start_hub, write_daemon_config, Binaries, Folder, HubFrames};
use crate::link::Link;
use crate::options::Options;
use crate::remote::RemoteHost;
use crate::report::RobotMeasures;
use crate::robot::RobotSim;
use crate::table::Row;
use crate::world::World;

/// Physics and control period, seconds.
pub const TICK_S: f64 = 0.02;
/// Camera rate, Hz: the daemons' own (their configs leave `camera_rate_hz` at its default).
pub const CAMERA_HZ: f64 = covis_protocol::DEFAULT_CAMERA_RATE_HZ as f64;
/// Seconds a daemon gets to open its socket.
const START_TIMEOUT_S: f64 = 20.0;
/// A restarted daemon's receive rate is not watched for isolation this long after its
/// restart (it is finding its peers again), seconds.
const RESTART_GRACE_S: f64 = 5.0;
/// Attacks per second of the `--insider` injector: each of its five attacks every 2.5 s
/// (a Sybil burst is one attack).
const INSIDER_RATE_HZ: f64 = 2.0;

/// Kill-and-restart bookkeeping for `--kill-at` and `--kill-every`: the latest kill.
#[derive(Clone, Debug, Default)]
pub(crate) struct Restart {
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
    /// `--bev`: the obstacles.
    world: Option<World>,
    window_opened_s: Option<f64>,
    /// covis-air's frame counts per node when the window opened (empty if it did not answer).
    frames_at_open: BTreeMap<u32, HubFrames>,
    markers: Vec<(f64, String)>,
    /// Where daemons run: this machine first, then each `--remote` placement. Dropped after
    /// the children (a remote folder is removed then).
    sites: Vec<Site>,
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
    let models = covis_inference::runtime::models_dir();
    let oracle = models.join("oracle_f16.onnx");
    let runtime = covis_inference::runtime::default_dylib_path();
    let bev = options.bev.then(|| {
        (
            models.join("bev_oracle.onnx"),
            models.join("bevdec_oracle.onnx"),
        )
    });
    let bev_files = bev.iter().flat_map(|(a, b)| [a, b]);
    for p in [&oracle, &runtime].into_iter().chain(bev_files) {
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
    let models = Models {
        oracle,
        runtime,
        bev,
    };
    let mut swarm = Swarm::start(options, &binaries, folder, models)?;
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
        models: Models,
    ) -> Result<Swarm<'a>, String> {
        let key = folder.file("swarm.key");
        keyfile::generate(&key).map_err(|e| e.to_string())?;
        let here = Site {
            host: None,
            key,
            models,
        };
        // The remote hosts first: one that cannot be reached ends the run before anything
        // else has started.
        let mut sites = Vec::with_capacity(1 + options.remote.len());
        for spec in &options.remote {
            sites.push(Site::remote(&spec.dest, options, &here)?);
        }
        sites.insert(0, here);
        let (hub, hub_addr) = start_hub(options, binaries, &folder)?;
        let bound = delivery_bound(options)?;
        let offsets = options.formation.offsets(per_formation(options) - 1)?;
        let scale = trajectory_scale(&offsets);
        let daemons = DaemonFiles {
            folder: &folder,
            hub_addr,
            covisd: &binaries.covisd,
            sites: &sites,
        };
        let robots = provision(options, &offsets, scale, &daemons)?;
        let world = options.bev.then(|| world_for(options, &offsets, scale));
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
            world,
            window_opened_s: None,
            frames_at_open: BTreeMap::new(),
            markers: Vec::new(),
            sites,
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
                self.sites[0].key.display().to_string(),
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
        let (program, args) = &r.daemon_command;
        r.daemon = Some(Child::spawn(
            &format!("robot {}'s covisd", r.number),
            program,
            args,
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
                x: r.body.pose().x,
                y: r.body.pose().z,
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
        // On a terminal the table is redrawn in place; into a file or pipe (or with
        // NO_COLOR set), appended.
        let terminal = covis_cli::colour(&std::io::stdout());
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
                if let Some(world) = &self.world {
                    for r in &mut self.robots {
                        r.score_bevs(world, t, t >= o.settle_s);
                    }
                }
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
                    // Cursor up over the last table, clear to the end of the screen.
                    let redraw = if terminal && drawn_lines > 0 {
                        format!("\x1b[{drawn_lines}A\x1b[J")
                    } else {
                        String::new()
                    };
                    match covis_cli::line(format_args!("{redraw}{table}")) {
                        // Nobody reads the tables any more (`| head`): stop, as if told to; the
                        // report then finds standard output closed too, and nothing is said.
                        Err(covis_cli::Error::Closed) => return Ok(()),
                        other => other.map_err(|e| e.to_string())?,
                    }
                    drawn_lines = table.lines().count();
                    next_table_s += o.table_every_s;
                }
                tick += 1;
                next_tick_us = self.start_us + (tick as f64 * TICK_S * 1e6) as u64;
            }
            let next_capture_s = self
                .robots
                .iter()
                .map(|r| r.camera.next_capture_s())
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
        r.counts.lifetime_ends(last.as_ref());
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
                if scheduled(&s) {
                    r.restart.scheduled_after_s = Some(now_s - restarted);
                }
            }
        }
        Ok(())
    }

    fn open_window(&mut self, t: f64) {
        for r in &mut self.robots {
            let now = r.link.as_mut().and_then(|l| l.status().ok());
            r.counts.open(now.as_ref());
            let peers = r.link.as_mut().and_then(|l| l.peers().ok());
            r.peers_at_open = peers
                .unwrap_or_default()
                .iter()
                .map(|p| (p.node_id, p.embeddings_received))
                .collect();
        }
        self.window_opened_s = Some(t);
        self.frames_at_open = hub_frames(self.hub_addr);
    }

    /// Hands each follower its daemon's new estimates of its leader and scores them.
    fn take_estimates(&mut self, t: f64) {
        let settled = t >= self.options.settle_s;
        let start_us = self.start_us;
        let size = per_formation(self.options);
        for formation in self.robots.chunks_mut(size) {
            take_formation_estimates(formation, t, settled, start_us);
        }
    }

    /// Publishes every camera frame that is due; `since_step_s` is the time since the last
    /// physics step (the pose is extrapolated by it).
    fn capture(&mut self, t: f64, since_step_s: f64) {
        for i in 0..self.robots.len() {
            if !self.robots[i].camera.due(t) {
                continue;
            }
            let leader_truth = self.robots[self.robots[i].leader]
                .body
                .pose_after(since_step_s);
            let r = &mut self.robots[i];
            let truth = r.body.pose_after(since_step_s);
            let Some(link) = r.link.as_mut() else {
                continue;
            };
            let view = self
                .world
                .as_ref()
                .map(|w| w.view(truth))
                .unwrap_or_default();
            let Some(tensor) = r.camera.frame(t, truth, leader_truth, &view) else {
                continue;
            };
            match link.publish(&tensor) {
                Ok(capture_us) => r.camera.published(capture_us, truth),
                Err(_) => r.camera.publish_errors += 1,
            }
        }
    }

    /// Moves every robot by `dt` (the leaders along their references).
    fn step(&mut self, t: f64, dt: f64) {
        for r in &mut self.robots {
            let reference = reference(self.options, r.formation, t, self.scale);
            r.body.step(t, reference, &self.limits, dt);
        }
    }

    /// Each robot's leader's true pose now.
    fn leader_poses(&self) -> Vec<PlanarPose> {
        self.robots
            .iter()
            .map(|r| self.robots[r.leader].body.pose())
            .collect()
    }

    /// Samples tracking errors and traces.
    fn record(&mut self, t: f64) {
        let settled = t >= self.options.settle_s;
        let leaders = self.leader_poses();
        for (r, &leader) in self.robots.iter_mut().zip(&leaders) {
            r.trace.record(t, &r.body, r.offset, leader, settled);
        }
    }

    /// The live table now.
    fn table(&self, t: f64) -> String {
        let rows: Vec<Row> = self
            .robots
            .iter()
            .zip(self.leader_poses())
            .map(|(r, leader)| r.table_row(leader))
            .collect();
        crate::table::render(t, &rows)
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
        let frames = hub_frames(self.hub_addr);
        let report = crate::report::build(&crate::report::Inputs {
            options: self.options,
            robots: &self.robots_view(&finals, &peer_lists, window_s, &frames),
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

    /// What the report takes of each robot, from its daemon's final status and peer list;
    /// `frames` are covis-air's counts at the end.
    fn robots_view(
        &self,
        finals: &[Option<Status>],
        peer_lists: &[Vec<Peer>],
        window_s: Option<f64>,
        frames: &BTreeMap<u32, HubFrames>,
    ) -> Vec<RobotMeasures> {
        let opened = window_s.is_some() && !self.frames_at_open.is_empty();
        self.robots
            .iter()
            .zip(finals)
            .zip(peer_lists)
            .map(|((r, fin), peers)| {
                let mut m = measures(r, fin.as_ref(), window_s);
                m.received_from_formation_per_s =
                    window_s.map(|w| self.received_from_formation(r, peers) as f64 / w);
                m.frames = frames
                    .get(&r.node)
                    .filter(|_| opened)
                    .map(|end| end.since(self.frames_at_open.get(&r.node)));
                m
            })
            .collect()
    }

    /// Embeddings `r`'s daemon received in the window from the rest of its formation, by
    /// its final peer list (a count below the window's start: the daemon restarted, and
    /// counts from zero).
    fn received_from_formation(&self, r: &RobotSim, peers: &[Peer]) -> u64 {
        peers
            .iter()
            .filter(|p| {
                self.robots
                    .iter()
                    .any(|o| o.node == p.node_id && o.formation == r.formation && o.node != r.node)
            })
            .map(|p| {
                let open = r.peers_at_open.get(&p.node_id).copied().unwrap_or(0);
                p.embeddings_received
                    .checked_sub(open)
                    .unwrap_or(p.embeddings_received)
            })
            .sum()
    }

    fn plot_data(&self) -> crate::plot::PlotData {
        crate::plot::PlotData {
            title: format!(
                "covis-swarm: {} robots, {}, {} at {} Mbit/s, {} formation",
                self.options.robots,
                self.options.path_name(),
                self.options.scheduler.as_str(),
                self.options.rate_mbps,
                self.options.formation.name()
            ),
            robots: self
                .robots
                .iter()
                .map(|r| crate::plot::RobotTrace {
                    name: if r.offset.is_none() {
                        format!("leader (robot {})", r.number)
                    } else {
                        format!("robot {}", r.number)
                    },
                    is_leader: r.offset.is_none(),
                    truth: r.trace.truth.clone(),
                    desired: r.trace.desired.clone(),
                    estimated_leader: r.estimates.trace.clone(),
                    tracking_error: r.trace.error.clone(),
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
            obstacles: self
                .world
                .iter()
                .flat_map(|w| &w.obstacles)
                .map(|o| [o.x0, o.z0, o.x1, o.z1])
                .collect(),
            bev: self
                .robots
                .iter()
                .filter_map(|r| {
                    let latest = r.bev.latest.as_ref()?;
                    Some(crate::bev_plot::BevPanel {
                        name: format!("robot {}", r.number),
                        t: latest.t,
                        peers: latest.peers.clone(),
                        iou_own: r.bev.own.value(),
                        iou_team: r.bev.team.value(),
                        truth: latest.truth.clone(),
                        own: latest.own.clone(),
                        team: latest.team.clone(),
                    })
                })
                .take(crate::bev_plot::MAX_PANELS)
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

/// The model files and runtime every robot's daemon is started with.
struct Models {
    oracle: PathBuf,
    runtime: PathBuf,
    /// `--bev`: the oracle BEV pair.
    bev: Option<(PathBuf, PathBuf)>,
}

/// Where daemons run (this machine, or a `--remote` host) and the swarm key and models there.
struct Site {
    /// None: this machine.
    host: Option<RemoteHost>,
    key: PathBuf,
    models: Models,
}

impl Site {
    /// A `--remote` site on `dest`: a private folder there with this site's key and model
    /// files copied in (ONNX Runtime is not copied: `--remote-runtime`, else the same path).
    fn remote(dest: &str, options: &Options, here: &Site) -> Result<Site, String> {
        let host = RemoteHost::open(dest, &options.ssh, options.keep)?;
        let copy = |p: &Path| {
            let name = p.file_name().map(|n| n.to_string_lossy().into_owned());
            host.copy(
                p,
                &name.ok_or_else(|| format!("{}: no file name", p.display()))?,
            )
        };
        let models = Models {
            oracle: copy(&here.models.oracle)?,
            runtime: options
                .ssh
                .runtime
                .clone()
                .unwrap_or_else(|| here.models.runtime.clone()),
            bev: match &here.models.bev {
                Some((bev, bevdec)) => Some((copy(bev)?, copy(bevdec)?)),
                None => None,
            },
        };
        Ok(Site {
            key: copy(&here.key)?,
            models,
            host: Some(host),
        })
    }
}

/// What every robot's daemon is started with.
struct DaemonFiles<'f> {
    folder: &'f Folder,
    hub_addr: SocketAddr,
    /// covisd here.
    covisd: &'f Path,
    /// This machine first, then one per `--remote` placement.
    sites: &'f [Site],
}

impl DaemonFiles<'_> {
    /// Writes robot `number`'s configuration (copied to its host if remote) and returns its
    /// daemon's command line and local API socket here.
    fn daemon(
        &self,
        options: &Options,
        number: usize,
    ) -> Result<((PathBuf, Vec<String>), PathBuf), String> {
        let place = options
            .remote
            .iter()
            .position(|s| s.robots.contains(&number));
        let site = &self.sites[place.map_or(0, |k| k + 1)];
        let socket = self.folder.file(&format!("robot{number}.sock"));
        let config = self.folder.file(&format!("robot{number}.toml"));
        let daemon_socket = site.host.as_ref().map_or_else(
            || socket.clone(),
            |h| h.file(&format!("robot{number}.sock")),
        );
        let models = &site.models;
        write_daemon_config(
            &config,
            DaemonConfig {
                transport: "air",
                node_id: number as u32,
                air_hub: self.hub_addr,
                key_file: &site.key,
                protocol: ProtocolSection {
                    scheduler: options.scheduler.as_str(),
                    phy_rate_mbps: options.rate_mbps,
                    wire_dtype: (options.dtype != Dtype::F16).then(|| options.dtype.name()),
                    max_datagram_payload: options.max_datagram_payload,
                },
                api: ApiSection {
                    socket: &daemon_socket,
                },
                inference: InferenceSection {
                    pose_model: &models.oracle,
                    runtime: &models.runtime,
                    bev_model: models.bev.as_ref().map(|b| b.0.as_path()),
                    bevdec_model: models.bev.as_ref().map(|b| b.1.as_path()),
                },
            },
            number,
        )?;
        let command = match &site.host {
            None => {
                let args = ["run", "--config"].map(String::from);
                let mut args = args.to_vec();
                args.push(config.display().to_string());
                (self.covisd.to_path_buf(), args)
            }
            Some(host) => {
                let remote = host.copy(&config, &format!("robot{number}.toml"))?;
                host.daemon_command(&remote, &daemon_socket, &socket)
            }
        };
        Ok((command, socket))
    }
}

/// `--bev`'s room: around the leader's reference and every formation place along it,
/// sampled every 0.25 s over the run (at most two minutes: the references repeat sooner).
fn world_for(options: &Options, offsets: &[(f64, f64)], scale: f64) -> World {
    let mut places = Vec::new();
    let samples = (options.duration_s.min(120.0) / 0.25) as usize;
    for k in 0..=samples {
        let (leader, _) = options.trajectory.reference(k as f64 * 0.25, scale);
        places.push((leader.x, leader.z));
        places.extend(offsets.iter().map(|&o| {
            let p = offset_pose(leader, o);
            (p.x, p.z)
        }));
    }
    World::around(&places, splitmix64(options.seed ^ 0xb0b))
}

/// The channel's bound B(N) at the run's rate and size.
fn delivery_bound(options: &Options) -> Result<DeliveryBound, String> {
    let endpoint = EndpointConfig {
        phy: covis_protocol::airtime::Phy::new(
            covis_protocol::airtime::Band::Ghz5,
            covis_protocol::airtime::Rate::from_mbps(options.rate_mbps).ok_or("bad rate")?,
        ),
        max_datagram_payload: options.max_datagram_payload,
        ..EndpointConfig::default()
    };
    DeliveryBound::new(&endpoint, options.robots, options.dtype).map_err(|e| e.to_string())
}

/// Robots in each formation: all of them, or with `--crossing` half.
pub(crate) fn per_formation(options: &Options) -> usize {
    options.robots / options.crossing.map_or(1, |_| Crossing::FORMATIONS)
}

/// Formation `formation`'s leader reference at `t` seconds: the `--trajectory` drawn at
/// `scale`, or its lane of `--crossing`.
fn reference(options: &Options, formation: usize, t: f64, scale: f64) -> (PlanarPose, Command) {
    match options.crossing {
        Some(c) => c.reference(formation, t),
        None => options.trajectory.reference(t, scale),
    }
}

/// The robots at their start poses, each with its daemon's configuration written (each
/// formation's followers at `offsets` from its leader, the reference drawn at `scale`).
fn provision(
    options: &Options,
    offsets: &[(f64, f64)],
    scale: f64,
    daemons: &DaemonFiles,
) -> Result<Vec<RobotSim>, String> {
    let mut rng = Rng::new(splitmix64(options.seed ^ 0x5a5a));
    let size = per_formation(options);
    let mut robots = Vec::new();
    for number in 1..=options.robots {
        let (formation, rank) = ((number - 1) / size, (number - 1) % size);
        let (leader_start, _) = reference(options, formation, 0.0, scale);
        let offset = (rank > 0).then(|| offsets[rank - 1]);
        let pose = start_pose(leader_start, offset, &mut rng);
        let (command, socket) = daemons.daemon(options, number)?;
        let mut robot = RobotSim::new(
            number,
            offset,
            pose,
            options,
            rng.f64() / CAMERA_HZ,
            command,
            socket,
        );
        robot.formation = formation;
        robot.leader = formation * size;
        robots.push(robot);
    }
    Ok(robots)
}

/// Whether a daemon whose status is `status` sends on a settled schedule (TDMA: it holds
/// a slot).
fn scheduled(status: &Status) -> bool {
    status.scheduler.state.is_sending(status.scheduler.slot)
}

/// What the report takes of robot `r`, its daemon's final status `fin` (None: down or not
/// answering), the measured window `window_s` long (None: it never opened).
fn measures(r: &RobotSim, fin: Option<&Status>, window_s: Option<f64>) -> RobotMeasures {
    let total = |c: &WindowCounter, count: fn(&EndpointStats) -> u64| {
        window_s?;
        Some(c.total(count(&fin?.stats.endpoint)))
    };
    let rate = |c: &WindowCounter, count: fn(&EndpointStats) -> u64| {
        Some(total(c, count)? as f64 / window_s?)
    };
    let mut drops = r.earlier_drops.clone();
    if let Some(s) = fin {
        merge_drops(&mut drops, s);
    }
    // Fragments their message did not need (docs/swarm.md, "Surplus parity"): no drop.
    let surplus_parity = drops.remove(DropReason::Redundant.as_str()).unwrap_or(0);
    let c = &r.counts;
    let scored = &r.estimates.scored;
    RobotMeasures {
        number: r.number,
        role_leader: r.is_leader(),
        offset: r.offset,
        formation: r.formation,
        tracking_s: r.trace.tracking.iter().map(|x| x.0).collect(),
        tracking_m: r.trace.tracking.iter().map(|x| x.1).collect(),
        tracking_deg: r.trace.tracking.iter().map(|x| x.2).collect(),
        estimate_m: scored.iter().map(|x| x.error_m).collect(),
        estimate_deg: scored.iter().map(|x| x.error_deg).collect(),
        leader_age_ms: scored.iter().map(|x| x.age_ms).collect(),
        ages_ms: r.estimates.ages_ms.clone(),
        received_per_s: rate(&c.received, |s| s.embeddings_received),
        sent_per_s: rate(&c.sent, |s| s.embeddings_sent),
        datagrams: total(&c.missed, |s| s.datagrams_missed)
            .zip(total(&c.accepted, |s| s.datagrams_accepted)),
        drops,
        surplus_parity,
        modes: Mode::ALL
            .iter()
            .map(|&m| (m.name(), r.trace.ticks_in(m)))
            .collect(),
        publish_errors: r.camera.publish_errors,
        unmatched_poses: r.estimates.unmatched,
        lost_events: r.link.as_ref().map_or((0, 0), Link::lost_events),
        kills: r.restart.kills,
        longest_silence_s: r.longest_silence_s,
        down_s: r.down_in_window_s,
        killed_s: r.restart.killed_s,
        restarted_s: r.restart.restarted_s,
        scheduled_after_s: r.restart.scheduled_after_s,
        tracking_after_s: r.restart.tracking_after_s,
        bev: r.bev.clone(),
        frames: None,
        received_from_formation_per_s: None,
    }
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

/// Hands each follower of `formation` (its leader first) its daemon's new estimates of the
/// leader and scores them; times the return of the leader's poses after a restart.
fn take_formation_estimates(formation: &mut [RobotSim], t: f64, settled: bool, start_us: u64) {
    let (head, followers) = formation.split_at_mut(1);
    let leader = &mut head[0];
    // The leader's own pose events (of its followers) count only towards ages.
    leader.drain_poses(settled);
    let mut leader_tracking_at = None;
    for r in followers {
        for p in r.drain_poses(settled) {
            if p.peer != leader.node {
                continue;
            }
            let Some(leader_capture_s) = r.take_estimate(&p, &leader.camera, t, settled, start_us)
            else {
                continue;
            };
            if let (Some(restarted), None) = (r.restart.restarted_s, r.restart.tracking_after_s) {
                r.restart.tracking_after_s = Some(t - restarted);
            }
            if let (Some(restarted), None) =
                (leader.restart.restarted_s, leader.restart.tracking_after_s)
            {
                if leader_capture_s >= restarted && leader_tracking_at.is_none() {
                    leader_tracking_at = Some(t - restarted);
                }
            }
        }
    }
    if let Some(a) = leader_tracking_at {
        leader.restart.tracking_after_s = Some(a);
    }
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

#[cfg(test)]
mod tests {
    use covis_contract::api::{SchedulerKind, SchedulerState};

    use super::*;
    use crate::fixtures::{drops, status};

    #[test]
    fn a_daemon_is_scheduled_once_it_sends_on_its_schedule() {
        let mut s = status();
        assert!(scheduled(&s));
        // TDMA active but still without a slot, or listening: not yet.
        s.scheduler.slot = None;
        assert!(!scheduled(&s));
        s.scheduler.state = SchedulerState::Listening;
        s.scheduler.slot = Some(2);
        assert!(!scheduled(&s));
        // The slotless schedulers send at once.
        s.scheduler.kind = SchedulerKind::Limeric;
        s.scheduler.state = SchedulerState::RateControlled;
        s.scheduler.slot = None;
        assert!(scheduled(&s));
    }

    fn follower() -> RobotSim {
        let options = Options::default();
        let pose = PlanarPose::new(0.0, 0.0, 0.0);
        RobotSim::new(
            2,
            Some((1.0, 1.0)),
            pose,
            &options,
            0.0,
            ("covisd".into(), Vec::new()),
            "s".into(),
        )
    }

    #[test]
    fn the_report_takes_rates_over_the_window_and_drops_over_every_lifetime() {
        let mut r = follower();
        // The window opened with the first daemon at 100 received, 50 sent; it was killed
        // at 400 and 350 with 2 stale drops; its successor ends at 150 and 140.
        // Of its datagrams, 1000 accepted and 10 missed in the first lifetime, 500 and 40
        // in the second.
        let mut first = status();
        first.stats.endpoint.embeddings_received = 100;
        first.stats.endpoint.embeddings_sent = 50;
        r.counts.open(Some(&first));
        let mut killed = status();
        killed.stats.endpoint.embeddings_received = 400;
        killed.stats.endpoint.embeddings_sent = 350;
        (
            killed.stats.endpoint.datagrams_accepted,
            killed.stats.endpoint.datagrams_missed,
        ) = (1000, 10);
        killed.stats.endpoint.drops = drops(&[(DropReason::Stale, 2)]);
        r.counts.lifetime_ends(Some(&killed));
        merge_drops(&mut r.earlier_drops, &killed);
        let mut last = status();
        last.stats.endpoint.embeddings_received = 150;
        last.stats.endpoint.embeddings_sent = 140;
        (
            last.stats.endpoint.datagrams_accepted,
            last.stats.endpoint.datagrams_missed,
        ) = (500, 40);
        last.stats.endpoint.drops = drops(&[(DropReason::Stale, 1), (DropReason::Redundant, 7)]);
        r.trace.tracking = vec![(10.0, 0.5, 3.0), (10.02, 0.25, 4.0)];
        r.trace.modes = [(Mode::Tracking, 2), (Mode::Turning, 1)].into();
        r.camera.publish_errors = 3;
        r.estimates.unmatched = 4;
        let m = measures(&r, Some(&last), Some(10.0));
        assert_eq!(
            (m.number, m.role_leader, m.offset),
            (2, false, Some((1.0, 1.0)))
        );
        assert_eq!(m.received_per_s, Some(45.0));
        assert_eq!(m.sent_per_s, Some(44.0));
        let drops: Vec<(&str, u64)> = m.drops.iter().map(|(k, v)| (k.as_str(), *v)).collect();
        assert_eq!(drops, [("stale", 3)], "surplus parity is no drop");
        assert_eq!(m.surplus_parity, 7);
        assert_eq!(m.datagrams, Some((50, 1500)));
        assert_eq!(
            (m.tracking_m, m.tracking_deg),
            (vec![0.5, 0.25], vec![3.0, 4.0])
        );
        assert_eq!(
            m.modes,
            [
                ("tracking", 2),
                ("cautious", 0),
                ("turning", 1),
                ("holding", 0)
            ]
        );
        assert_eq!((m.publish_errors, m.unmatched_poses), (3, 4));
        assert_eq!((m.killed_s, m.lost_events), (None, (0, 0)));
        // Its daemon not answering at the end: no rates, the killed lifetimes' drops only.
        let down = measures(&r, None, Some(10.0));
        assert_eq!((down.received_per_s, down.sent_per_s), (None, None));
        assert_eq!(down.datagrams, None);
        assert_eq!(down.drops, r.earlier_drops);
        // The window never opened: no rates either.
        assert_eq!(measures(&r, Some(&last), None).received_per_s, None);
    }
}
