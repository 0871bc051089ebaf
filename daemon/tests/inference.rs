//! The inference hookup with the oracle pose model: two daemons over `covis-air`, each
//! publishing an embedding that encodes its robot's true pose; each reports the other's
//! exact relative pose; with the oracle BEV pair, each paints the other's view into its own
//! grid. And a slow model slows poses, not networking; a slow BEV model slows neither poses
//! nor networking. Needs ONNX Runtime
//! and the generated models (`bash tools/setup-inference.sh`); without them the test
//! fails, saying so.

use std::time::{Duration, Instant};

use covis_inference::oracle::{self, encode_pose, relative_pose, PlanarPose};
use covis_inference::runtime::{default_dylib_path, models_dir, PROVISION_COMMAND};
use covis_inference::{Dtype, EmbeddingShape};
use covis_tests::*;
use serde_json::{json, Value};

fn model(name: &str) -> std::path::PathBuf {
    let p = models_dir().join(name);
    assert!(
        p.is_file() && default_dylib_path().is_file(),
        "{} or {} is missing: run `{PROVISION_COMMAND}`",
        p.display(),
        default_dylib_path().display()
    );
    p
}

fn config(port: u16, node: u32, key: &std::path::Path, model: &std::path::Path) -> String {
    format!(
        "{}[inference]\npose_model = \"{}\"\nruntime = \"{}\"\n",
        air_config(port, node, key),
        model.display(),
        default_dylib_path().display()
    )
}

/// `config` with the BEV models.
fn bev_config(base: String, bev: &std::path::Path, bevdec: &std::path::Path) -> String {
    format!(
        "{base}bev_model = \"{}\"\nbevdec_model = \"{}\"\n",
        bev.display(),
        bevdec.display()
    )
}

fn pose_bytes(p: PlanarPose) -> Vec<u8> {
    encode_pose(p, EmbeddingShape::DEPLOYED)
        .unwrap()
        .to_le_bytes(Dtype::F16)
        .unwrap()
}

/// Asserts that the JSON array `got` equals `want` within `tolerance` everywhere.
fn assert_close(got: &serde_json::Value, want: &[f32], tolerance: f64) {
    let got: Vec<f64> = got
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(got.len(), want.len(), "{got:?} vs {want:?}");
    for (g, w) in got.iter().zip(want) {
        assert!((g - f64::from(*w)).abs() < tolerance, "{got:?} vs {want:?}");
    }
}

#[test]
fn oracle_poses_are_exact_through_two_daemons() {
    let _serial = serial();
    let oracle = model("oracle_f16.onnx");
    let (dir, key) = keyed_dir("oracle", 0x31);
    let port = start_hub(60);
    let poses = [
        PlanarPose::new(1.0, 2.0, 0.3),
        PlanarPose::new(4.0, -2.0, 0.8),
    ];
    let daemons: Vec<Daemon> = (0..2)
        .map(|i| Daemon::start(&dir, &format!("o{i}"), &config(port, i + 1, &key, &oracle)))
        .collect();
    let subs: Vec<_> = daemons
        .iter()
        .map(|d| {
            let mut c = d.client();
            c.request(&json!({"op": "subscribe", "events": ["pose"]}), &[])
                .unwrap();
            std::thread::spawn(move || loop {
                match c.read() {
                    Ok(Some(f)) if f.header["event"] == "pose" => return Some(f.header),
                    Ok(Some(_)) => {}
                    _ => return None,
                }
            })
        })
        .collect();
    let mut clients: Vec<_> = daemons.iter().map(|d| d.client()).collect();
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(20) && subs.iter().any(|s| !s.is_finished()) {
        for (c, p) in clients.iter_mut().zip(poses) {
            publish(c, &pose_bytes(p));
        }
        std::thread::sleep(Duration::from_millis(66));
    }
    for (i, s) in subs.into_iter().enumerate() {
        assert!(s.is_finished(), "daemon {} reported no pose", i + 1);
        let h = s.join().unwrap().expect("pose event");
        let (own, peer) = (poses[i], poses[1 - i]);
        assert_eq!(h["peer"], 2 - i as u64);
        let want = relative_pose(own, peer);
        assert_close(&h["position"], &want.position, 1e-3);
        assert_close(&h["rotation"], &want.rotation, 1e-4);
    }
    let s = daemons[0].status();
    assert!(s["inference"]["poses"].as_u64().unwrap() > 0, "{s:?}");
    assert_eq!(s["inference"]["healthy"], Value::Bool(true));
}

#[test]
fn a_slow_model_slows_poses_not_networking() {
    let _serial = serial();
    let slow = model("pose_slow.onnx");
    let (dir, key) = keyed_dir("slowmodel", 0x32);
    let port = start_hub(60);
    let a = Daemon::start(&dir, "a", &config(port, 1, &key, &slow));
    let b = Daemon::start(&dir, "b", &air_config(port, 2, &key));
    let (mut ca, mut cb) = (a.client(), b.client());
    let start = Instant::now();
    let mut n = 0;
    while start.elapsed() < Duration::from_secs(5) {
        publish(&mut ca, &tensor(1, n));
        publish(&mut cb, &tensor(2, n));
        n += 1;
        std::thread::sleep(Duration::from_millis(66));
    }
    let s = a.status();
    let sb = b.status();
    // The daemon with the 0.3 s model receives about as much as the one without.
    let received = s["stats"]["embeddings_received"].as_u64().unwrap();
    let received_b = sb["stats"]["embeddings_received"].as_u64().unwrap();
    assert!(received_b > 10, "{sb:?}");
    assert!(
        received as f64 >= 0.7 * received_b as f64,
        "with the slow model {received}, without {received_b}"
    );
    let runs = s["inference"]["runs"].as_u64().unwrap();
    assert!(runs < received, "runs {runs}, received {received}");
}

/// SIGTERM with inference on: the daemon exits within a second, even while its worker is
/// inside a run of the slow model (a few hundred ms per run), which it no longer waits for.
#[test]
fn sigterm_exits_within_a_second_with_inference_on() {
    let _serial = serial();
    let (dir, key) = keyed_dir("sigterm-inference", 0x33);
    let port = start_hub(60);
    for name in ["oracle_f16.onnx", "pose_slow.onnx"] {
        let m = model(name);
        let mut a = Daemon::start(&dir, "a", &config(port, 1, &key, &m));
        let b = Daemon::start(&dir, "b", &air_config(port, 2, &key));
        let (mut ca, mut cb) = (a.client(), b.client());
        let start = Instant::now();
        let mut n = 0;
        // Until the worker has run the model, then on into a run in progress.
        while start.elapsed() < Duration::from_secs(10)
            && (n < 30 || a.status()["inference"]["runs"].as_u64() == Some(0))
        {
            publish(&mut ca, &tensor(1, n));
            publish(&mut cb, &tensor(2, n));
            n += 1;
            std::thread::sleep(Duration::from_millis(66));
        }
        assert!(a.status()["inference"]["runs"].as_u64().unwrap() > 0);
        let (code, took) = a.terminate();
        eprintln!("SIGTERM with inference on ({name}): exited in {took:?}");
        assert_eq!(code, Some(0), "{name}");
        assert!(
            took < Duration::from_secs(1),
            "{name}: SIGTERM took {took:?}"
        );
    }
}

/// Robot 2 sees a point robot 1 does not: robot 1's `bev` event, documented geometry and a
/// 60 x 60 f32 payload, has robot 2 among its peers and the point's cell occupied in robot
/// 1's frame, through the oracle's relative pose.
#[test]
fn bev_events_paint_a_peers_view_in_the_own_frame() {
    let _serial = serial();
    let (oracle, bev, bevdec) = (
        model("oracle_f16.onnx"),
        model("bev_oracle.onnx"),
        model("bevdec_oracle.onnx"),
    );
    let (dir, key) = keyed_dir("bev", 0x34);
    let port = start_hub(60);
    let poses = [
        PlanarPose::new(0.0, 0.0, 0.0),
        PlanarPose::new(1.0, 0.5, 1.2),
    ];
    // A world point 1.4 m ahead and 1 m to the right of robot 1, in robot 2's frame.
    let (s, c) = poses[1].heading.sin_cos();
    let (dx, dz) = (1.0 - poses[1].x, -1.4 - poses[1].z);
    let seen = [(c * dx - s * dz) as f32, (s * dx + c * dz) as f32];
    let embeddings: Vec<Vec<u8>> = poses
        .iter()
        .zip([vec![], vec![seen]])
        .map(|(p, view)| {
            let e = encode_pose(*p, EmbeddingShape::DEPLOYED).unwrap();
            oracle::encode_view(&e, &view)
                .unwrap()
                .to_le_bytes(Dtype::F16)
                .unwrap()
        })
        .collect();
    let daemons: Vec<Daemon> = (0..2)
        .map(|i| {
            let base = config(port, i + 1, &key, &oracle);
            Daemon::start(&dir, &format!("b{i}"), &bev_config(base, &bev, &bevdec))
        })
        .collect();
    let mut sub = daemons[0].client();
    sub.request(&json!({"op": "subscribe", "events": ["bev"]}), &[])
        .unwrap();
    let grid = std::thread::spawn(move || loop {
        match sub.read() {
            Ok(Some(f)) if f.header["event"] == "bev" && f.header["peers"][0]["peer"] == 2 => {
                return Some((f.header, f.payload))
            }
            Ok(Some(_)) => {}
            _ => return None,
        }
    });
    let mut clients: Vec<_> = daemons.iter().map(|d| d.client()).collect();
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(20) && !grid.is_finished() {
        for (c, e) in clients.iter_mut().zip(&embeddings) {
            publish(c, e);
        }
        std::thread::sleep(Duration::from_millis(66));
    }
    assert!(
        grid.is_finished(),
        "robot 1 reported no grid with robot 2 in it"
    );
    let (h, payload) = grid.join().unwrap().expect("bev event");
    assert_eq!(
        (&h["frame"], &h["rows"], &h["columns"], &h["dtype"]),
        (&json!("robot"), &json!(60), &json!(60), &json!("f32"))
    );
    assert_close(&h["origin_m"], &[-3.0, -3.0], 1e-6);
    assert_close(&json!([h["cell_m"]]), &[0.1], 1e-6);
    let peer = &h["peers"][0];
    let age =
        h["own_capture_time_us"].as_i64().unwrap() - peer["capture_time_us"].as_i64().unwrap();
    assert_eq!(peer["age_us"].as_i64(), Some(age));
    assert!(age.abs() < 1_000_000, "{h:?}");
    // Computed after its own capture, within a second (the ROS bridge stamps with it).
    let own_age = h["own_capture_age_us"].as_u64().unwrap();
    assert!(own_age > 0 && own_age < 1_000_000, "{h:?}");
    assert_eq!(payload.len(), 60 * 60 * 4);
    let logit = |row: usize, column: usize| {
        let at = 4 * (row * 60 + column);
        f32::from_le_bytes(payload[at..at + 4].try_into().unwrap())
    };
    // (x, z) = (1, -1.4): column (1 + 3) / 0.1 = 40, row (-1.4 + 3) / 0.1 = 16.
    assert!(logit(16, 40) > 0.0, "the peer's point is not painted");
    assert!(logit(45, 15) < 0.0, "an unseen cell is painted");
    let painted = (0..60 * 60).filter(|i| logit(i / 60, i % 60) > 0.0).count();
    assert_eq!(painted, 9, "one coarse cell of 3 x 3");
    let s = daemons[0].status();
    assert!(s["inference"]["bev_grids"].as_u64().unwrap() > 0, "{s:?}");
}

/// A BEV model of a few hundred ms per run: pose events still come for nearly every own
/// embedding and the daemon receives as much as one without models, while grids are fewer
/// (latest wins, the rest superseded and counted).
#[test]
fn a_slow_bev_model_slows_grids_not_poses_or_networking() {
    let _serial = serial();
    let (oracle, slow, bevdec) = (
        model("oracle_f16.onnx"),
        model("bev_slow.onnx"),
        model("bevdec_tiny.onnx"),
    );
    let (dir, key) = keyed_dir("slowbev", 0x35);
    let port = start_hub(60);
    let a = Daemon::start(
        &dir,
        "a",
        &bev_config(config(port, 1, &key, &oracle), &slow, &bevdec),
    );
    let b = Daemon::start(&dir, "b", &air_config(port, 2, &key));
    let mut sub = a.client();
    sub.request(&json!({"op": "subscribe", "events": ["pose", "bev"]}), &[])
        .unwrap();
    let counts = std::thread::spawn(move || {
        let (mut poses, mut grids) = (std::collections::BTreeSet::new(), 0u64);
        while let Ok(Some(f)) = sub.read() {
            match f.header["event"].as_str() {
                Some("pose") => {
                    poses.insert(f.header["own_capture_time_us"].as_u64().unwrap());
                }
                Some("bev") => grids += 1,
                _ => {}
            }
        }
        (poses.len() as u64, grids)
    });
    let (mut ca, mut cb) = (a.client(), b.client());
    let start = Instant::now();
    let (mut n, mut paired) = (0, None);
    while start.elapsed() < Duration::from_secs(6) {
        publish(&mut ca, &pose_bytes(PlanarPose::new(0.0, 0.0, 0.0)));
        publish(&mut cb, &pose_bytes(PlanarPose::new(1.0, 0.0, 0.0)));
        n += 1;
        if paired.is_none() && a.status()["inference"]["poses"].as_u64() > Some(0) {
            paired = Some(n);
        }
        std::thread::sleep(Duration::from_millis(66));
    }
    let s = a.status();
    let sb = b.status();
    drop(a);
    let (poses, grids) = counts.join().unwrap();
    let frames = n - paired.expect("no pose at all");
    // Poses for nearly every own embedding since the first one; far fewer grids.
    assert!(
        poses as f64 >= 0.8 * frames as f64,
        "{poses} poses for {frames} frames: {s:?}"
    );
    // Fewer grids than poses: how many fewer depends on the machine's speed (the slow model
    // takes a few camera periods per run), so only that some were superseded is asserted.
    assert!(
        grids > 0 && grids < poses,
        "{grids} grids, {poses} poses: {s:?}"
    );
    assert!(
        s["inference"]["bev_superseded"].as_u64().unwrap() > 0,
        "{s:?}"
    );
    let received = s["stats"]["embeddings_received"].as_u64().unwrap();
    let received_b = sb["stats"]["embeddings_received"].as_u64().unwrap();
    assert!(received_b > 10, "{sb:?}");
    assert!(
        received as f64 >= 0.7 * received_b as f64,
        "with the slow BEV {received}, without {received_b}"
    );
}

/// One model per team: a peer publishing embeddings of another model id is counted,
/// reported in `status` (with a warning) and never paired; same-model peers still are.
#[test]
fn a_peer_of_another_model_is_reported_and_never_paired() {
    let _serial = serial();
    let oracle = model("oracle_f16.onnx");
    let (dir, key) = keyed_dir("othermodel", 0x34);
    let port = start_hub(60);
    let a = Daemon::start(&dir, "a", &config(port, 1, &key, &oracle));
    let b = Daemon::start(&dir, "b", &air_config(port, 2, &key));
    let c = Daemon::start(&dir, "c", &air_config(port, 3, &key));
    let (mut ca, mut cb, mut cc) = (a.client(), b.client(), c.client());
    let poses = [
        PlanarPose::new(0.0, 0.0, 0.0),
        PlanarPose::new(0.0, -5.0, 0.0),
        PlanarPose::new(2.0, 0.0, 0.0),
    ];
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(20)
        && (a.status()["inference"]["poses"].as_u64() < Some(10)
            || a.status()["inference"]["other_model_embeddings"].as_u64() < Some(10))
    {
        publish(&mut ca, &pose_bytes(poses[0]));
        publish(&mut cb, &pose_bytes(poses[1]));
        cc.request(
            &json!({"op": "publish", "model_id": "another-model", "dtype": "f16",
                    "rows": 128, "features": 24}),
            &pose_bytes(poses[2]),
        )
        .unwrap();
        std::thread::sleep(Duration::from_millis(66));
    }
    let s = a.status();
    let inference = &s["inference"];
    assert_eq!(inference["model_id"], "oyu1brtpe18", "{s:?}");
    assert_eq!(
        inference["model_mismatch"],
        json!([{"peer": 3, "model_id": "another-model"}]),
        "{s:?}"
    );
    assert!(inference["other_model_embeddings"].as_u64().unwrap() >= 10);
    assert!(inference["poses"].as_u64().unwrap() >= 10, "{s:?}");
    let warnings = s["warnings"].as_array().unwrap();
    assert!(
        warnings.iter().any(|w| w
            .as_str()
            .unwrap()
            .contains("peer 3 runs model \"another-model\"")),
        "{warnings:?}"
    );
    // Poses from here on: only of peer 2, the same model's.
    let mut sub = a.client();
    sub.request(&json!({"op": "subscribe", "events": ["pose"]}), &[])
        .unwrap();
    let reader = std::thread::spawn(move || {
        let mut peers = Vec::new();
        while peers.len() < 10 {
            match sub.read() {
                Ok(Some(f)) if f.header["event"] == "pose" => peers.push(f.header["peer"].clone()),
                Ok(Some(_)) => {}
                _ => break,
            }
        }
        peers
    });
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(10) && !reader.is_finished() {
        publish(&mut ca, &pose_bytes(poses[0]));
        publish(&mut cb, &pose_bytes(poses[1]));
        cc.request(
            &json!({"op": "publish", "model_id": "another-model", "dtype": "f16",
                    "rows": 128, "features": 24}),
            &pose_bytes(poses[2]),
        )
        .unwrap();
        std::thread::sleep(Duration::from_millis(66));
    }
    let peers = reader.join().unwrap();
    assert_eq!(peers.len(), 10);
    assert!(peers.iter().all(|p| p == 2), "{peers:?}");
}

/// A GPU provider on this CPU-only machine and ONNX Runtime: `run` fails with one line that
/// names the provider, what to install and the way to the CPU; with `provider_fallback =
/// "cpu"` the daemon starts, computes poses, and warns in its log and `status`.
#[test]
fn a_missing_gpu_provider_fails_clearly_or_falls_back_to_the_cpu() {
    let _serial = serial();
    let oracle = model("oracle_f16.onnx");
    let (dir, key) = keyed_dir("provider", 0x35);
    let port = start_hub(60);
    let gpu = format!(
        "{}execution_provider = \"tensorrt\"\nfp16 = true\nengine_cache = \"{}\"\n",
        config(port, 1, &key, &oracle),
        dir.path("trt").display()
    );
    let path = dir.path("gpu.toml");
    std::fs::write(
        &path,
        format!(
            "{gpu}[api]\nsocket = \"{}\"\n",
            dir.path("g.sock").display()
        ),
    )
    .unwrap();
    let out = std::process::Command::new(bin("covisd"))
        .args(["run", "--config"])
        .arg(&path)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    let last = err.trim_end().lines().last().unwrap_or_default();
    for needle in [
        "execution provider tensorrt (device 0) is not usable",
        "built without TensorrtExecutionProvider",
        "docs/deployment.md, \"GPU robots\"",
        "provider_fallback",
    ] {
        assert!(last.contains(needle), "{needle:?} missing in {err}");
    }
    assert!(!err.contains("setup-inference"), "{err}");

    let fallback = gpu.replace(
        "execution_provider = \"tensorrt\"",
        "execution_provider = \"tensorrt\"\nprovider_fallback = \"cpu\"",
    );
    let a = Daemon::start(&dir, "a", &fallback);
    let b = Daemon::start(&dir, "b", &config(port, 2, &key, &oracle));
    let (mut ca, mut cb) = (a.client(), b.client());
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(20)
        && a.status()["inference"]["poses"].as_u64() == Some(0)
    {
        publish(&mut ca, &pose_bytes(PlanarPose::new(0.0, 0.0, 0.0)));
        publish(&mut cb, &pose_bytes(PlanarPose::new(0.0, -5.0, 0.0)));
        std::thread::sleep(Duration::from_millis(66));
    }
    let s = a.status();
    assert!(s["inference"]["poses"].as_u64().unwrap() > 0, "{s:?}");
    let warnings = serde_json::to_string(&s["warnings"]).unwrap();
    assert!(
        warnings.contains("inference runs on the CPU: execution provider tensorrt"),
        "{warnings}"
    );
}

/// No ONNX Runtime where the config says: the error names the install step, not the
/// development checkout's script.
#[test]
fn a_missing_runtime_names_the_install_step() {
    let _serial = serial();
    let oracle = model("oracle_f16.onnx");
    let (dir, key) = keyed_dir("noruntime", 0x36);
    let port = start_hub(10);
    let empty = dir.path("libonnxruntime.so");
    std::fs::write(&empty, b"not a library").unwrap();
    let text = format!(
        "{}[inference]\npose_model = \"{}\"\nruntime = \"{}\"\n[api]\nsocket = \"{}\"\n",
        air_config(port, 1, &key),
        oracle.display(),
        empty.display(),
        dir.path("r.sock").display()
    );
    let path = dir.path("r.toml");
    std::fs::write(&path, text).unwrap();
    let out = std::process::Command::new(bin("covisd"))
        .args(["run", "--config"])
        .arg(&path)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    let last = err.trim_end().lines().last().unwrap_or_default();
    for needle in [
        "cannot load ONNX Runtime from",
        "inference.runtime",
        "docs/deployment.md, \"5. ONNX Runtime and the models\"",
    ] {
        assert!(last.contains(needle), "{needle:?} missing in {err}");
    }
    assert!(!err.contains("setup-inference"), "{err}");
}

/// A pose event places this robot's capture on the daemon's monotonic clock:
/// `computed_at_us - own_capture_age_us` is when the own embedding was captured (here 300 ms
/// before its network time was read), not when the pose was computed.
#[test]
fn pose_events_place_the_own_capture_on_the_monotonic_clock() {
    use covis_contract::clock::monotonic_us;
    let _serial = serial();
    let oracle = model("oracle_f16.onnx");
    let (dir, key) = keyed_dir("captureage", 0x37);
    let port = start_hub(60);
    let a = Daemon::start(&dir, "a", &config(port, 1, &key, &oracle));
    let b = Daemon::start(&dir, "b", &air_config(port, 2, &key));
    let (mut ca, mut cb) = (a.client(), b.client());
    let mut sub = a.client();
    sub.request(&json!({"op": "subscribe", "events": ["pose"]}), &[])
        .unwrap();
    let reader = std::thread::spawn(move || {
        let mut poses = Vec::new();
        while poses.len() < 10 {
            match sub.read() {
                Ok(Some(f)) if f.header["event"] == "pose" => poses.push(f.header),
                Ok(Some(_)) => {}
                _ => break,
            }
        }
        poses
    });
    let mut published = std::collections::HashMap::new();
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(20) && !reader.is_finished() {
        let before = monotonic_us();
        let network = stat(&a.status(), &["network_time_us"]);
        let after = monotonic_us();
        let capture = network - 300_000;
        ca.request(
            &json!({"op": "publish", "model_id": "oyu1brtpe18", "dtype": "f16", "rows": 128,
                    "features": 24, "capture_time_us": capture}),
            &pose_bytes(PlanarPose::new(0.0, 0.0, 0.0)),
        )
        .unwrap();
        published.insert(capture, (before - 300_000, after - 300_000));
        publish(&mut cb, &pose_bytes(PlanarPose::new(0.0, -5.0, 0.0)));
        std::thread::sleep(Duration::from_millis(66));
    }
    let poses = reader.join().unwrap();
    assert_eq!(poses.len(), 10);
    for h in poses {
        let u = |k: &str| h[k].as_u64().unwrap();
        let (before, after) = published[&u("own_capture_time_us")];
        let capture = u("computed_at_us") - u("own_capture_age_us");
        // 1 ms of slack: the network thread refreshes the offset once per loop iteration.
        assert!(
            before.saturating_sub(1000) <= capture && capture <= after + 1000,
            "capture at {capture}, published within [{before}, {after}]: {h:?}"
        );
    }
}
