//! Adaptive parity in the simulated medium: a loss-free clique settles at no parity, a lossy
//! one (2 % i.i.d. plus Gilbert-Elliott bursts, as `--loss 0.02 --burst-loss 0.01:3`)
//! raises it. (The figures come from `covis-sim sweep --parity adaptive`; see
//! docs/benchmarks.md.)

use covis_protocol::{ParitySetting, DEFAULT_MAX_ADAPTIVE_PARITY};
use covis_sim_net::channel::{GilbertElliott, LossConfig};
use covis_sim_net::swarm::{run, Report, SwarmConfig};

fn adaptive(n: usize, loss: LossConfig, seed: u64) -> Report {
    let mut config = SwarmConfig {
        warmup_s: 6.0,
        duration_s: 3.0,
        ..SwarmConfig::new(n, seed)
    };
    ParitySetting::Adaptive.apply(&mut config.endpoint, DEFAULT_MAX_ADAPTIVE_PARITY);
    config.medium.loss = loss;
    run(&config).expect("simulation runs")
}

#[test]
fn a_clean_clique_settles_at_no_parity_and_a_lossy_one_raises_it() {
    // Ten robots: more than fit one camera period, so the slot follows the parity.
    let clean = adaptive(10, LossConfig::default(), 1);
    assert_eq!((clean.parity_max, clean.parity_mean), (0, 0.0), "{clean:?}");
    assert!(clean.complete_ratio > 0.99, "{clean:?}");
    let lossy = adaptive(
        10,
        LossConfig {
            iid: 0.02,
            bursts: Some(GilbertElliott::from_mean(0.01, 3.0)),
        },
        1,
    );
    assert!(lossy.parity_mean >= 1.0, "{lossy:?}");
    assert!(lossy.parity_max <= DEFAULT_MAX_ADAPTIVE_PARITY);
    assert!(lossy.complete_ratio > 0.97, "{lossy:?}");
    // No parity on a clean channel is what lifts it towards the physical bound: the slot
    // carries the five data datagrams alone.
    assert!(
        clean.goodput_per_s > lossy.goodput_per_s,
        "{clean:?} {lossy:?}"
    );
}
