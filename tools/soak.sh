#!/usr/bin/env bash
# The soak (not in CI; issue 11): the 8-robot swarm, release build, for an hour with the keyless
# injector (--hostile) and a daemon killed (SIGKILL) and restarted every five minutes, robots in
# turn. Every 10 s it samples each process's resident memory and CPU time (covis-air, each
# covisd, covis-swarm, the injectors) and each daemon's network-time offset and receive rate,
# into a CSV; at the end it prints the summary (tools/soak.py: RSS and CPU rate at minute 1 and
# at the end, the largest change after minute 1, the offsets' range, panics in the logs, robots
# isolated) and draws the SVG. Exits non-zero if the swarm failed or a check did.
#
#   bash tools/soak.sh [--duration S (3600)] [--kill-every S (300)] [--robots N (8)]
#                      [--sample S (10)] [--insider] [--baseline CLEAN.json] [--out DIR (target/soak-DATE)]
#
# --baseline: a clean run's covis-swarm --json report of as many robots (judges the received
# rates in the swarm's verdict line against it instead of the bound; docs/swarm.md).
#
# A short try: bash tools/soak.sh --duration 120 --kill-every 40
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

duration=3600 kill_every=300 robots=8 sample=10 insider=() baseline=() out=""
while [[ $# -gt 0 ]]; do
  case "$1" in
    --duration) duration="$2"; shift 2 ;;
    --kill-every) kill_every="$2"; shift 2 ;;
    --robots) robots="$2"; shift 2 ;;
    --sample) sample="$2"; shift 2 ;;
    --insider) insider=(--insider); shift ;;
    --baseline) baseline=(--baseline "$2"); shift 2 ;;
    --out) out="$2"; shift 2 ;;
    *) echo "soak.sh: unknown argument $1 (see the header of tools/soak.sh)" >&2; exit 2 ;;
  esac
done
out="${out:-target/soak-$(date -u +%Y%m%dT%H%M%SZ)}"
mkdir -p "$out"

eval "$(bash tools/setup-inference.sh | grep '^ORT_DYLIB_PATH=' | sed 's/^/export /')"
cargo build --release --locked -p covis-swarm -p covisd -p covis-sim-net --bins
bin="${CARGO_TARGET_DIR:-target}/release"

"$bin/covis-swarm" --robots "$robots" --duration "$duration" --hostile "${insider[@]}" "${baseline[@]}" \
  --kill-every "$kill_every" --table-every 60 --keep \
  --json "$out/report.json" --plot "$out/swarm.svg" >"$out/swarm.log" 2>&1 &
swarm=$!
python3 tools/soak.py sample --pid "$swarm" --every "$sample" --csv "$out/soak.csv" \
  --covisd "$bin/covisd" &
sampler=$!
swarm_rc=0
wait "$swarm" || swarm_rc=$?
wait "$sampler" || true

# The swarm's folder (daemon, hub and injector logs), kept by --keep.
folder=$(sed -n 's/^covis-swarm: kept //p' "$out/swarm.log" | tail -n 1)
grep -E '^(verdict|hostile|insider|goodput):' "$out/swarm.log" || true
# CPU rates over 60 s windows; a short try (under 10 minutes) over 30 s ones.
window=$(( ${duration%.*} >= 600 ? 60 : 30 ))
python3 tools/soak.py plot --csv "$out/soak.csv" --svg "$out/soak.svg" --window "$window"
summary_rc=0
python3 tools/soak.py summary --csv "$out/soak.csv" --window "$window" --logs "$out" ${folder:+"$folder"} \
  | tee "$out/summary.txt" || summary_rc=$?
echo "soak: CSV $out/soak.csv, plot $out/soak.svg, report $out/report.json, logs ${folder:-none}"
if [[ $swarm_rc -ne 0 ]]; then
  echo "soak: covis-swarm exited with $swarm_rc (see $out/swarm.log)" >&2
  exit "$swarm_rc"
fi
exit "$summary_rc"
