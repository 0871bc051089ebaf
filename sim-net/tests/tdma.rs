//! The TDMA scheduler in the simulated medium: invariants with margins, deterministic seeds.
//! (The figures themselves come from `covis-sim sweep`; see docs/benchmarks.md.)

use covis_protocol::{EndpointConfig, SchedulerKind};
use covis_sim_net::swarm::{run, Report, SwarmConfig};

fn simulate(scheme: SchedulerKind, n: usize, warmup_s: f64, duration_s: f64, seed: u64) -> Report {
    let config = SwarmConfig {
        endpoint: EndpointConfig {
            scheduler: scheme,
            ..EndpointConfig::default()
        },
        warmup_s,
        duration_s,
        ..SwarmConfig::new(n, seed)
    };
    run(&config).expect("simulation runs")
}

#[test]
fn few_robots_send_every_camera_frame_without_collisions() {
    for seed in [1, 2] {
        let r = simulate(SchedulerKind::Tdma, 4, 2.0, 4.0, seed);
        assert!(r.efficiency > 0.97, "N=4 seed {seed}: E = {}", r.efficiency);
        assert_eq!(r.collisions_per_s, 0.0, "seed {seed}");
        assert!(r.jain > 0.99);
        assert!(r.aoi_mean_ms < 1.15 * r.aoi_reference_ms, "{r:?}");
    }
}

#[test]
fn a_full_channel_is_shared_fairly_without_collisions() {
    // 12 robots need more slots than fit in a camera period: the cycle stretches.
    let r = simulate(SchedulerKind::Tdma, 12, 4.0, 4.0, 3);
    assert!(r.efficiency > 0.9, "E = {}", r.efficiency);
    assert_eq!(r.collisions_per_s, 0.0);
    assert_eq!(r.queue_drops_per_s, 0.0, "no queue builds up");
    assert!(r.jain > 0.98, "Jain = {}", r.jain);
    assert!(r.aoi_p99_ms < 2.0 * r.aoi_reference_ms, "{r:?}");
}

#[test]
fn tdma_beats_plain_broadcast_where_it_collapses() {
    let naive = simulate(SchedulerKind::Naive, 8, 1.0, 3.0, 4);
    let tdma = simulate(SchedulerKind::Tdma, 8, 3.0, 3.0, 4);
    assert!(
        tdma.efficiency > 2.0 * naive.efficiency,
        "tdma {} vs naive {}",
        tdma.efficiency,
        naive.efficiency
    );
}
