#!/usr/bin/env bash
# Provisions everything covis-inference needs at test and run time, into the git-ignored
# cache folder (default <repo>/.cache, or $COVIS_CACHE):
#   .cache/venv/                       python venv with pinned onnx + numpy (model generation)
#   .cache/onnxruntime/<ver>/          libonnxruntime.so from the pinned PyPI wheel
#   .cache/models/                     test models written by tools/make_test_models.py
# Idempotent: each step is skipped when its result is already there and current.
# Last line printed: ORT_DYLIB_PATH=<path of the library it provisioned>.
set -euo pipefail

ORT_VERSION=1.31.1   # matches ort 2.0.0-rc.15 with feature api-31
ONNX_VERSION=1.23.2
NUMPY_VERSION=2.4.6

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
CACHE="${COVIS_CACHE:-$ROOT/.cache}"
PYTHON="${PYTHON:-python3}"
VENV="$CACHE/venv"
ORT_DIR="$CACHE/onnxruntime/$ORT_VERSION"
MODELS="$CACHE/models"
say() { echo "setup-inference: $*" >&2; }
die() { say "error: $*"; exit 1; }

command -v "$PYTHON" >/dev/null || die "$PYTHON not found (Python >= 3.11 with pip is needed)"
mkdir -p "$CACHE"

# 1. venv with pinned onnx and numpy.
stamp="$VENV/.covis-pins"
pins="onnx==$ONNX_VERSION numpy==$NUMPY_VERSION"
if [[ ! -f "$stamp" || "$(cat "$stamp")" != "$pins" ]]; then
    say "creating $VENV ($pins)"
    "$PYTHON" -c 'import venv, ensurepip' 2>/dev/null \
        || die "the Python venv module is missing: on Debian run 'apt-get install python3-venv'"
    rm -rf "$VENV"
    "$PYTHON" -m venv "$VENV"
    "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check $pins
    echo "$pins" > "$stamp"
fi

# 2. libonnxruntime.so from the onnxruntime wheel (pip download, then unzip the library only).
lib="$ORT_DIR/libonnxruntime.so"
if [[ ! -f "$lib" ]]; then
    say "downloading onnxruntime==$ORT_VERSION"
    tmp="$(mktemp -d)"
    trap 'rm -rf "$tmp"' EXIT
    "$VENV/bin/python" -m pip download --quiet --disable-pip-version-check --no-deps \
        --only-binary=:all: "onnxruntime==$ORT_VERSION" -d "$tmp"
    whl=("$tmp"/onnxruntime-*.whl)
    "$VENV/bin/python" - "${whl[0]}" "$tmp/lib" <<'PY'
import sys, zipfile
whl, out = sys.argv[1], sys.argv[2]
with zipfile.ZipFile(whl) as z:
    names = [n for n in z.namelist() if n.startswith("onnxruntime/capi/libonnxruntime.so")]
    if not names:
        sys.exit(f"no libonnxruntime.so in {whl}")
    for n in names:
        z.extract(n, out)
PY
    mkdir -p "$ORT_DIR"
    # The wheel ships only the versioned file name (libonnxruntime.so.X.Y.Z); store it as the plain one.
    versioned=("$tmp"/lib/onnxruntime/capi/libonnxruntime.so*)
    cp "${versioned[0]}" "$lib.tmp" && mv "$lib.tmp" "$lib"
fi

# 3. Test models (regenerated when the generator changes).
gen="$ROOT/tools/make_test_models.py"
gen_sum="$(cat "$gen" "$ROOT/tools/onnx_flops.py" "$ROOT/tools/covis_convention.py" | sha256sum | cut -d' ' -f1)"
if [[ ! -f "$MODELS/.generator-sha256" || "$(cat "$MODELS/.generator-sha256")" != "$gen_sum" ]]; then
    say "generating test models into $MODELS"
    rm -rf "$MODELS"
    "$VENV/bin/python" "$gen" --out "$MODELS"
    echo "$gen_sum" > "$MODELS/.generator-sha256"
fi

echo "ORT_DYLIB_PATH=$lib"
