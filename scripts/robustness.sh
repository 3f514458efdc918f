#!/usr/bin/env bash
# Issue 14 (robust policies): trains the flagship (configs/cppo.toml) and the robust flagship
# (configs/cppo-robust.toml: the same with motor lag, action delay, airframe spread, wind and
# observation noise) on 5 seeds each, then sweeps both over the default stress set on
# `crossing` (`cppo robustness --stress`, 100 held-out episodes per point and seed, eval seed
# 1000000). Writes results/robustness/{runs,nominal,robust}/ and {nominal,robust}.md.
# Usage: scripts/robustness.sh [OUT]   (env: BIN, SEEDS="0 1 2 3 4", EPISODES=100, JOBS=2)
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${BIN:-target/release/cppo}
out=${1:-results/robustness}
seeds=${SEEDS:-0 1 2 3 4}
episodes=${EPISODES:-100}
jobs=${JOBS:-2}
[[ -x "$bin" ]] || cargo build --release --locked
mkdir -p "$out/runs"
start=$SECONDS
# Each run is single-threaded; $jobs of them side by side (results do not depend on it).
for name in nominal robust; do
  cfg=configs/cppo.toml
  [[ $name == robust ]] && cfg=configs/cppo-robust.toml
  for s in $seeds; do echo "$name $cfg $s"; done
done | xargs -P "$jobs" -L 1 bash -c \
  '"$0" train --config "$2" --seed "$3" --out "'"$out"'/runs/$1/seed$3" --quiet > "'"$out"'/runs/$1-seed$3.stdout"' "$bin"
echo "training: $((SECONDS - start)) s"
for name in nominal robust; do
  ckpts=()
  for s in $seeds; do ckpts+=(--checkpoint "$out/runs/$name/seed$s/checkpoint.json"); done
  t=$SECONDS
  "$bin" robustness "${ckpts[@]}" --stress --episodes "$episodes" --jobs "$jobs" \
    --out "$out/$name" --quiet > "$out/$name.md"
  echo "robustness $name: $((SECONDS - t)) s"
done
echo "done: $out/{nominal,robust}.md, $out/*/robustness.{csv,svg}"
