#!/usr/bin/env bash
# Runs every test of the workspace on a fresh machine: provisions what the tests need
# (ONNX Runtime, pinned onnx/numpy, generated test models, ROS 2's Python packages for the
# bridge's end-to-end test; all into the ignored .cache/), then `cargo test`. This is the
# README's test command; .ci/run calls it.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

if [[ -f tools/setup-inference.sh ]]; then
  eval "$(bash tools/setup-inference.sh | grep '^ORT_DYLIB_PATH=' | sed 's/^/export /')"
fi
if [[ -f tools/setup-ros2.sh ]]; then
  eval "$(bash tools/setup-ros2.sh | grep '^ROS2_PYTHON=' | sed 's/^/export /')"
fi
cargo test --workspace --locked "$@"
