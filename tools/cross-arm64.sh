#!/usr/bin/env bash
# Cross-builds covisd in release for 64-bit ARM robots (aarch64-unknown-linux-gnu: a Jetson,
# a Raspberry Pi 4/5 on a 64-bit OS), checks with `file` that the result is an ARM aarch64
# ELF, and packages it (tools/package.sh with --target ... --no-build, which checks the
# .deb). Installs what is missing: gcc-aarch64-linux-gnu (apt-get, Debian/Ubuntu) and the
# Rust target (rustup). The linker is set for this build only, through
# CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER (and CC_aarch64_unknown_linux_gnu for the C and
# assembly ring builds): host builds are unchanged.
# docs/deployment.md, "ARM64 robots", has the steps and the time it takes.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
target=aarch64-unknown-linux-gnu

need=()
command -v aarch64-linux-gnu-gcc >/dev/null 2>&1 || need+=(gcc-aarch64-linux-gnu)
command -v file >/dev/null 2>&1 || need+=(file)
if ((${#need[@]})); then
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}"
fi
if ! rustup target list --installed | grep -qx "$target"; then
  rustup target add "$target"
fi

export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc
# ring (the AEAD's assembly) is compiled by the cc crate: the same cross compiler.
export CC_aarch64_unknown_linux_gnu=aarch64-linux-gnu-gcc
nice cargo build --release --locked -p covisd --target "$target"
bin="${CARGO_TARGET_DIR:-target}/$target/release/covisd"
kind="$(file -b "$bin")"
if [[ $kind != *"ELF 64-bit"*"ARM aarch64"* ]]; then
  echo "cross-arm64.sh: $bin is not an ARM aarch64 ELF: $kind" >&2
  exit 1
fi
echo "cross-arm64.sh: $bin: $kind" >&2
bash tools/package.sh --target "$target" --no-build
