#!/usr/bin/env bash
# Issue 13's thread-scaling check: the flagship (`configs/cppo.toml`, or $CONFIG) trained on
# 1 and on 2 threads with the same seed, then as two 1-thread runs side by side. Prints each
# wall-clock time, the speed-up, and the machine's own two-core ceiling: how much more work
# two independent 1-thread runs get done together than one alone (2 x one alone / the pair),
# which a threaded run is not expected to beat (up to noise). Also prints the share of the
# CPU time the VM's host took (steal, from /proc/stat) during each phase: a figure measured
# under steal says little.
# Checks that curve.csv, checkpoint.json and summary.json are byte-identical across all four
# runs (wall-clock columns are zeroed with train.wall_clock = false, so the files hold no
# timing). Extra arguments go to `cppo train` (e.g. --set algo.target_kl=0).
# Usage: scripts/thread-scaling.sh [EPOCHS] [cppo train arguments...]   (default: the config's epochs)
set -euo pipefail
cd "$(dirname "$0")/.."
CONFIG=${CONFIG:-configs/cppo.toml}
BIN=${BIN:-target/release/cppo}
[[ -x $BIN ]] || cargo build --release --locked -p cppo-cli
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
sets=(--set train.wall_clock=false)
[[ $# -ge 1 ]] && { sets+=(--set "train.epochs=$1"); shift; }
sets+=("$@")
# steal and total jiffies of all CPUs.
cpu_ticks() { awk '/^cpu /{print $9, $2+$3+$4+$5+$6+$7+$8+$9}' /proc/stat; }
declare -A wall steal
phase() { # name, then the commands' thread counts: runs them side by side
  local name=$1 start before after i pid pids=()
  shift
  read -ra before < <(cpu_ticks)
  start=$(date +%s.%N)
  i=0
  for threads in "$@"; do
    "$BIN" train --config "$CONFIG" "${sets[@]}" --threads "$threads" --out "$out/$name-$i" --quiet >/dev/null &
    pids+=($!)
    i=$((i + 1))
  done
  for pid in "${pids[@]}"; do
    wait "$pid" || { echo "FAIL: a training of phase '$name' failed" >&2; exit 1; }
  done
  wall[$name]=$(echo "$(date +%s.%N) - $start" | bc)
  read -ra after < <(cpu_ticks)
  steal[$name]=$(echo "100 * (${after[0]} - ${before[0]}) / (${after[1]} - ${before[1]} + 1)" | bc -l)
  printf '%-22s %6.1f s wall, steal %4.1f %%\n' "$name:" "${wall[$name]}" "${steal[$name]}"
}
phase "1 thread" 1
phase "2 threads" 2
phase "two 1-thread runs" 1 1
printf 'speed-up 2 threads / 1 thread: %.2fx; two-core ceiling (2 x 1 thread / two runs): %.2fx (load average now: %s)\n' \
  "$(echo "${wall[1 thread]} / ${wall[2 threads]}" | bc -l)" \
  "$(echo "2 * ${wall[1 thread]} / ${wall[two 1-thread runs]}" | bc -l)" "$(cut -d' ' -f1-3 /proc/loadavg)"
for f in curve.csv checkpoint.json summary.json; do
  for other in "2 threads-0" "two 1-thread runs-0" "two 1-thread runs-1"; do
    cmp "$out/1 thread-0/$f" "$out/$other/$f" || { echo "FAIL: $f differs between 1 thread and $other" >&2; exit 1; }
  done
done
echo "curve.csv, checkpoint.json, summary.json byte-identical in all four runs"
