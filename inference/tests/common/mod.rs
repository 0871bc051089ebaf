//! Shared helpers of the integration tests: the provisioned runtime and generated models.
//! Both come from `tools/setup-inference.sh`; when they are missing the tests fail, saying so.
#![allow(dead_code)] // each test binary uses its own subset of these helpers

use std::path::PathBuf;

use covis_inference::runtime::{self, Runtime, PROVISION_COMMAND};

/// Loads ONNX Runtime (default path) or fails the test with the loader's message, which
/// names the path tried and the provisioning command.
pub fn runtime() -> &'static Runtime {
    Runtime::get(None).unwrap_or_else(|e| panic!("{e}"))
}

/// A generated test model, or a test failure naming the command that generates it.
pub fn model(name: &str) -> PathBuf {
    runtime();
    let path = runtime::models_dir().join(name);
    assert!(
        path.is_file(),
        "test model `{}` is missing: run `{PROVISION_COMMAND}` first",
        path.display()
    );
    path
}

/// A small seeded generator (SplitMix64), so tests need no extra crate.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Rng {
        Rng(seed)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}
