#!/usr/bin/env bash
# Issue 13's thread-scaling check: the flagship (`configs/cppo.toml`, or $CONFIG) trained on
# 1 and on 2 threads with the same seed. Prints each wall-clock time and the speed-up, and
# checks that curve.csv, checkpoint.json and summary.json are byte-identical (wall-clock
# columns are zeroed with train.wall_clock = false, so the files hold no timing).
# A speed-up means something only on an otherwise idle machine.
# Usage: scripts/thread-scaling.sh [EPOCHS]   (default: the config's epochs)
set -euo pipefail
cd "$(dirname "$0")/.."
CONFIG=${CONFIG:-configs/cppo.toml}
BIN=${BIN:-target/release/cppo}
[[ -x $BIN ]] || cargo build --release --locked -p cppo-cli
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
sets=(--set train.wall_clock=false)
[[ $# -ge 1 ]] && sets+=(--set "train.epochs=$1")
declare -A wall
for threads in 1 2; do
  start=$(date +%s.%N)
  "$BIN" train --config "$CONFIG" "${sets[@]}" --threads "$threads" --out "$out/t$threads" --quiet >/dev/null
  wall[$threads]=$(echo "$(date +%s.%N) - $start" | bc)
  printf '%s threads: %.1f s wall\n' "$threads" "${wall[$threads]}"
done
printf 'speed-up 2 threads / 1 thread: %.2fx (load average now: %s)\n' \
  "$(echo "${wall[1]} / ${wall[2]}" | bc -l)" "$(cut -d' ' -f1-3 /proc/loadavg)"
for f in curve.csv checkpoint.json summary.json; do
  cmp "$out/t1/$f" "$out/t2/$f" || { echo "FAIL: $f differs between 1 and 2 threads" >&2; exit 1; }
done
echo "curve.csv, checkpoint.json, summary.json byte-identical on 1 and 2 threads"
