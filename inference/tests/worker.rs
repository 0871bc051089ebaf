//! The worker: batching, latest-wins, counted drops, a slow model that does not block the
//! caller, a failing model that does not stop the worker, and the BEV sum.

mod common;

use std::sync::mpsc::Receiver;
use std::time::{Duration, Instant};

use common::Rng;
use covis_inference::decode::quaternion_angle;
use covis_inference::oracle::{self, PlanarPose};
use covis_inference::{
    BevGrid, BevModels, BevPeer, Embedding, EmbeddingShape, Model, ModelKind, ModelOptions,
    PoseEstimate, Worker, WorkerConfig, WorkerEvent, RAW_LEN,
};

const SHAPE: EmbeddingShape = EmbeddingShape::DEPLOYED;
const WAIT: Duration = Duration::from_secs(20);

fn random_embedding(rng: &mut Rng) -> Embedding {
    Embedding::from_values(
        SHAPE,
        (0..SHAPE.len())
            .map(|_| rng.uniform(-1.0, 1.0) as f32)
            .collect(),
    )
    .unwrap()
}

fn next(events: &Receiver<WorkerEvent>) -> WorkerEvent {
    events
        .recv_timeout(WAIT)
        .expect("the worker sent nothing within 20 s")
}

fn next_pose(events: &Receiver<WorkerEvent>) -> PoseEstimate {
    match next(events) {
        WorkerEvent::Pose(p) => p,
        other => panic!("expected a pose, got {other:?}"),
    }
}

fn config(model: &str) -> WorkerConfig {
    let mut c = WorkerConfig::new(common::model(model));
    c.options.intra_threads = 1;
    c
}

#[test]
fn oracle_through_the_worker_batches_all_fresh_peers() {
    let mut cfg = config("oracle_f16.onnx");
    cfg.max_batch = 4; // 6 peers: two runs
    let (worker, events) = Worker::spawn(cfg).expect("worker starts");
    let own = PlanarPose::new(3.0, -4.0, 0.5);
    let mut rng = Rng::new(11);
    let mut peers = Vec::new();
    for id in [40u64, 7, 12, 3, 99, 5] {
        let peer = PlanarPose {
            x: rng.uniform(-30.0, 30.0),
            z: rng.uniform(-30.0, 30.0),
            heading: own.heading + rng.uniform(-1.5, 1.5),
        };
        worker
            .submit_peer(id, oracle::encode_pose(peer, SHAPE).unwrap(), 1_000 + id)
            .unwrap();
        peers.push((id, peer));
    }
    worker
        .submit_own(oracle::encode_pose(own, SHAPE).unwrap(), 2_000)
        .unwrap();
    peers.sort_by_key(|p| p.0);
    for (id, peer) in &peers {
        let est = next_pose(&events);
        assert_eq!(est.peer, *id, "estimates come in peer order");
        assert_eq!(
            (est.own_capture_time, est.peer_capture_time),
            (2_000, 1_000 + id)
        );
        let want = oracle::relative_pose(own, *peer);
        let err: f32 = est
            .position
            .iter()
            .zip(want.position)
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f32>()
            .sqrt();
        assert!(err < 1e-3, "peer {id}: position error {err}");
        let angle = quaternion_angle(est.rotation.map(f64::from), want.rotation.map(f64::from));
        assert!(
            angle.to_degrees() < 0.01,
            "peer {id}: rotation error {angle} rad"
        );
    }
    let stats = worker.stats();
    assert_eq!(
        (stats.runs, stats.poses, stats.failed_runs),
        (2, 6, 0),
        "{stats:?}"
    );
    assert_eq!((stats.own_submitted, stats.peer_submitted), (1, 6));
}

#[test]
fn slow_model_does_not_block_submit() {
    let (worker, events) = Worker::spawn(config("pose_slow.onnx")).expect("worker starts");
    let mut rng = Rng::new(5);
    let peer = random_embedding(&mut rng);
    let own: Vec<Embedding> = (0..3).map(|_| random_embedding(&mut rng)).collect();
    worker.submit_peer(1, peer.clone(), 0).unwrap();
    let started = Instant::now();
    worker.submit_own(own[0].clone(), 1).unwrap();
    // Wait until the worker has taken the first own embedding and is inside the slow run.
    while worker.stats().jobs == 0 && started.elapsed() < WAIT {
        std::thread::sleep(Duration::from_millis(1));
    }
    let mut slowest = Duration::ZERO;
    for n in 0..200u64 {
        let t = Instant::now();
        worker
            .submit_own(own[1 + (n as usize % 2)].clone(), 10 + n)
            .unwrap();
        worker.submit_peer(1, peer.clone(), 10 + n).unwrap();
        slowest = slowest.max(t.elapsed());
    }
    let submitted_by = started.elapsed();
    let first = next_pose(&events);
    let first_run = started.elapsed();
    let second = next_pose(&events);
    eprintln!(
        "slow run took {first_run:?}; 400 submits done after {submitted_by:?}, slowest {slowest:?}"
    );
    assert!(
        first_run > Duration::from_millis(150),
        "the slow model is not slow: {first_run:?}"
    );
    assert!(submitted_by < first_run / 2, "submits waited for the run");
    assert!(
        slowest < Duration::from_millis(20),
        "one submit took {slowest:?}"
    );
    assert_eq!(first.own_capture_time, 1);
    // Latest wins: of the 200 own embeddings submitted during the run only the last is used.
    assert_eq!(second.own_capture_time, 209);
    drop(worker); // waits for nothing more: no own embedding is pending
    assert_eq!(events.try_iter().count(), 0, "no third run");
}

#[test]
fn latest_wins_and_drops_are_counted() {
    let mut cfg = config("pose_tiny.onnx");
    cfg.max_peers = 3;
    cfg.event_capacity = 2;
    cfg.max_peer_age_us = 500_000;
    let (worker, events) = Worker::spawn(cfg).expect("worker starts");
    let mut rng = Rng::new(9);
    let e = random_embedding(&mut rng);
    worker.submit_peer(1, e.clone(), 900_000).unwrap();
    worker.submit_peer(1, e.clone(), 950_000).unwrap(); // supersedes the first, unused
    worker.submit_peer(2, e.clone(), 100_000).unwrap(); // stale for own at 1 s
    worker.submit_peer(3, e.clone(), 990_000).unwrap();
    let err = worker
        .submit_peer(4, e.clone(), 990_000)
        .unwrap_err()
        .to_string();
    assert!(err.contains("peer table full (3 peers)"), "{err}");
    let wrong = Embedding::from_values(
        EmbeddingShape {
            rows: 64,
            features: 24,
        },
        vec![0.0; 64 * 24],
    )
    .unwrap();
    let err = worker.submit_own(wrong, 0).unwrap_err().to_string();
    assert!(
        err.contains("shape 64x24, the worker expects 128x24"),
        "{err}"
    );
    worker.submit_own(e.clone(), 1_000_000).unwrap();
    let first = next_pose(&events);
    assert_eq!((first.peer, first.peer_capture_time), (1, 950_000));
    assert_eq!(next_pose(&events).peer, 3);
    // A third peer's estimate would not fit a channel of 2 when nobody reads: counted, not queued.
    worker.submit_peer(2, e.clone(), 1_000_000).unwrap();
    worker.submit_own(e.clone(), 1_100_000).unwrap();
    let deadline = Instant::now() + WAIT;
    while worker.stats().poses < 5 && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(2));
    }
    let stats = worker.stats();
    // Peer 1's first embedding, and peer 2's stale one: both replaced before any run used them.
    assert_eq!(stats.peer_superseded, 2, "{stats:?}");
    assert_eq!(stats.peer_rejected, 1, "{stats:?}");
    assert_eq!(stats.pairs_stale, 1, "{stats:?}");
    assert_eq!(stats.poses, 5, "{stats:?}");
    assert_eq!(stats.events_dropped, 1, "{stats:?}");
    assert_eq!(events.try_iter().count(), 2);
    assert!(worker.remove_peer(2) && !worker.remove_peer(2));
}

#[test]
fn failing_model_does_not_stop_the_worker() {
    let (worker, events) = Worker::spawn(config("pose_failing.onnx")).expect("worker starts");
    let mut rng = Rng::new(6);
    let good = random_embedding(&mut rng);
    let mut poison = good.values().to_vec();
    poison[0] = 1000.0; // the model fails when x_i[b,0,0] > 100
    let poison = Embedding::from_values(SHAPE, poison).unwrap();
    worker.submit_peer(8, good.clone(), 0).unwrap();
    worker.submit_own(poison, 1).unwrap();
    match next(&events) {
        WorkerEvent::Failure(f) => {
            assert_eq!((f.own_capture_time, f.peers.clone()), (1, vec![8]));
            assert!(
                f.error.to_string().contains("model run failed"),
                "{}",
                f.error
            );
        }
        other => panic!("expected a failure, got {other:?}"),
    }
    worker.submit_own(good, 2).unwrap();
    assert_eq!(next_pose(&events).own_capture_time, 2);
    let stats = worker.stats();
    assert_eq!(
        (stats.failed_runs, stats.runs, stats.poses),
        (1, 1, 1),
        "{stats:?}"
    );
}

#[test]
fn bev_is_bevdec_of_the_sum_of_neighbour_and_self_terms() {
    let mut cfg = config("pose_tiny.onnx");
    cfg.bev = Some(BevModels::new(
        common::model("bev_tiny.onnx"),
        common::model("bevdec_tiny.onnx"),
    ));
    cfg.max_batch = 2; // 3 neighbours + self: the bev sum spans two runs
    let (worker, events) = Worker::spawn(cfg.clone()).expect("worker starts");
    let mut rng = Rng::new(21);
    let own = random_embedding(&mut rng);
    let peers: Vec<Embedding> = (0..3).map(|_| random_embedding(&mut rng)).collect();
    for (id, p) in peers.iter().enumerate() {
        worker.submit_peer(id as u64, p.clone(), 0).unwrap();
    }
    worker.submit_own(own.clone(), 0).unwrap();
    let mut raws = Vec::new();
    for _ in 0..3 {
        let p = next_pose(&events);
        raws.push(p);
    }
    let grid = match next(&events) {
        WorkerEvent::Bev(g) => g,
        other => panic!("expected a BEV grid, got {other:?}"),
    };
    let ids: Vec<u64> = grid.peers.iter().map(|p| p.peer).collect();
    assert_eq!(ids, vec![0, 1, 2]);
    assert!(grid.peers.iter().all(|p| p.capture_time == 0));
    assert_eq!(grid.logits.len(), 60 * 60);

    // The same computation by hand, with the models loaded separately.
    let load = |kind, name: &str| {
        Model::load(kind, &common::model(name), SHAPE, &ModelOptions::default())
            .expect("model loads")
    };
    let mut pose = load(ModelKind::Pose, "pose_tiny.onnx");
    let mut bev = load(ModelKind::Bev, "bev_tiny.onnx");
    let mut bevdec = load(ModelKind::BevDec, "bevdec_tiny.onnx");
    let pairs: Vec<(&Embedding, &Embedding)> = peers.iter().map(|p| (&own, p)).collect();
    let raw = pose.pose(&pairs).unwrap();
    let zeros = [0.0f32; RAW_LEN];
    let mut sum = bev.bev(&[(&own, &own, &zeros)]).unwrap().remove(0);
    let self_only = bevdec.bevdec(&[&sum]).unwrap().remove(0);
    for (p, r) in peers.iter().zip(&raw) {
        let term = bev.bev(&[(&own, p, r)]).unwrap().remove(0);
        assert_eq!(term.len(), 384);
        sum.iter_mut().zip(&term).for_each(|(s, t)| *s += t);
    }
    let want = bevdec.bevdec(&[&sum]).unwrap().remove(0);
    let diff = grid
        .logits
        .iter()
        .zip(&want)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(
        diff < 1e-4,
        "worker grid differs from bevdec(sum) by {diff}"
    );
    let self_diff = grid
        .logits
        .iter()
        .zip(&self_only)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(
        self_diff > 1e-2,
        "the neighbour terms changed nothing ({self_diff})"
    );

    // With no peers the grid is the self-loop term alone.
    worker.remove_peer(0);
    worker.remove_peer(1);
    worker.remove_peer(2);
    worker.submit_own(own, 1).unwrap();
    match next(&events) {
        WorkerEvent::Bev(g) => {
            assert!(g.peers.is_empty());
            let d = g
                .logits
                .iter()
                .zip(&self_only)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            assert!(d < 1e-4, "self-only grid differs by {d}");
        }
        other => panic!("expected a BEV grid, got {other:?}"),
    }
}

fn next_grid(events: &Receiver<WorkerEvent>) -> BevGrid {
    loop {
        match next(events) {
            WorkerEvent::Bev(g) => return g,
            WorkerEvent::Pose(_) => {}
            other => panic!("expected a BEV grid, got {other:?}"),
        }
    }
}

#[test]
fn bev_leaves_out_peers_older_than_its_age() {
    let mut cfg = config("pose_tiny.onnx");
    let mut bev = BevModels::new(
        common::model("bev_tiny.onnx"),
        common::model("bevdec_tiny.onnx"),
    );
    bev.max_peer_age_us = 100;
    cfg.bev = Some(bev);
    let (worker, events) = Worker::spawn(cfg).expect("worker starts");
    let mut rng = Rng::new(23);
    // Peer 1 is 150 us old, peer 2 is 50 us old, peer 3 captured 20 us after the own.
    for (id, t) in [(1, 850), (2, 950), (3, 1_020)] {
        worker
            .submit_peer(id, random_embedding(&mut rng), t)
            .unwrap();
    }
    worker
        .submit_own(random_embedding(&mut rng), 1_000)
        .unwrap();
    let grid = next_grid(&events);
    assert_eq!(
        grid.peers,
        vec![
            BevPeer {
                peer: 2,
                capture_time: 950
            },
            BevPeer {
                peer: 3,
                capture_time: 1_020
            }
        ]
    );
    let stats = worker.stats();
    assert_eq!((stats.poses, stats.bev_peers_stale), (3, 1), "{stats:?}");
}

/// A BEV model of a few hundred ms per run: poses still come for every own embedding, the
/// BEV keeps only the latest job (the others superseded and counted).
#[test]
fn slow_bev_does_not_delay_poses() {
    let mut cfg = config("pose_tiny.onnx");
    cfg.bev = Some(BevModels::new(
        common::model("bev_slow.onnx"),
        common::model("bevdec_tiny.onnx"),
    ));
    let (worker, events) = Worker::spawn(cfg).expect("worker starts");
    let mut rng = Rng::new(29);
    worker
        .submit_peer(1, random_embedding(&mut rng), 0)
        .unwrap();
    let own = random_embedding(&mut rng);
    let frames = 40u64;
    let mut poses = Vec::new();
    let mut grids = 0;
    for n in 0..frames {
        worker.submit_own(own.clone(), n).unwrap();
        // The pose of this frame comes before the next frame is due (20 ms).
        let deadline = Instant::now() + Duration::from_millis(20);
        while let Ok(event) =
            events.recv_timeout(deadline.saturating_duration_since(Instant::now()))
        {
            match event {
                WorkerEvent::Pose(p) => poses.push(p.own_capture_time),
                WorkerEvent::Bev(_) => grids += 1,
                other => panic!("unexpected {other:?}"),
            }
        }
    }
    // The pose thread hands each run's BEV job over after its poses: wait (a loaded machine
    // may lag) until every frame has either run or been superseded by the next.
    let settled = Instant::now() + Duration::from_secs(5);
    let mut stats = worker.stats();
    while stats.bev_submitted + stats.own_superseded < frames && Instant::now() < settled {
        std::thread::sleep(Duration::from_millis(5));
        stats = worker.stats();
    }
    // Every frame's pose (the tiny pose model takes well under 20 ms), far fewer grids.
    assert!(
        poses.len() as u64 >= frames - 2,
        "{} poses of {frames}: {stats:?}",
        poses.len()
    );
    assert!(grids < frames / 4, "{grids} grids: {stats:?}");
    assert!(stats.bev_superseded > 0, "{stats:?}");
    // One BEV job per pose run: every frame not superseded before its run.
    assert_eq!(stats.own_submitted, frames, "{stats:?}");
    assert_eq!(
        stats.bev_submitted,
        frames - stats.own_superseded,
        "{stats:?}"
    );
}

#[test]
fn bad_worker_config_is_an_error() {
    let mut cfg = config("pose_tiny.onnx");
    cfg.max_batch = 0;
    let err = Worker::spawn(cfg).err().expect("max_batch 0").to_string();
    assert!(err.contains("max_batch must be at least 1"), "{err}");
    let mut cfg = config("pose_tiny.onnx");
    cfg.pose = common::model("bev_tiny.onnx");
    assert!(Worker::spawn(cfg).is_err());
}
