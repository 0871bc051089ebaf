#!/usr/bin/env bash
# The README's main job on a fresh machine: provisions ONNX Runtime and the generated models
# (tools/setup-inference.sh, idempotent), builds covis-swarm, covisd, covis-air, covis-sim and
# covis-infer (the README's other commands) in release,
# then runs covis-swarm with the given arguments (none: 8 robots, 60 s, figure-8, TDMA at
# 6 Mbit/s). `bash tools/swarm.sh --help` lists the options.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

eval "$(bash tools/setup-inference.sh | grep '^ORT_DYLIB_PATH=' | sed 's/^/export /')"
cargo build --release --locked -p covis-swarm -p covisd -p covis-sim-net -p covis-inference --bins
exec "${CARGO_TARGET_DIR:-target}/release/covis-swarm" "$@"
