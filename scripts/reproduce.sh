#!/usr/bin/env bash
# Regenerates everything in results/ from a clean checkout: builds the release binary, runs
# every comparison, evaluates and plots. Usage: scripts/reproduce.sh [--quick]
# (--quick: 2 seeds, to check the pipeline). ONLY="crossing ablations" scripts/reproduce.sh
# reruns just those comparisons and keeps the others' outputs.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --locked
bin=target/release/cppo
out=results
mkdir -p "$out"
quick=()
if [[ "${1:-}" == "--quick" ]]; then
  out=results-quick
  mkdir -p "$out"
  quick=(quick)
fi

venv=target/python-venv
python_venv() { # the Python package in a venv of its own, as scripts/test-python.sh builds it
  [[ -x $venv/bin/python ]] || python3 -m venv "$venv"
  "$venv/bin/python" -m pip install -q "maturin>=1.5,<2" numpy "gymnasium>=1.1"
  "$venv/bin/python" -m pip install -q --force-reinstall --no-deps ./python
}

run_compare() { # name config
  local name=$1 cfg=$2 file=$2
  if [[ -n "${ONLY:-}" && " $ONLY " != *" $name "* ]]; then return; fi
  if [[ ${#quick[@]} -gt 0 ]]; then
    file="$out/$name.quick.toml"
    sed -e 's/^seeds = .*/seeds = [0, 1]/' "$cfg" > "$file"
    sed -i "s#^base = \"\\(.*\\)\"#base = \"$(pwd)/configs/\\1\"#" "$file"
  fi
  local start=$SECONDS
  # --force: regenerating replaces the older comparison in the folder (compare refuses otherwise).
  "$bin" compare --config "$file" --out "$out/$name" --force --quiet > "$out/$name.stdout"
  grep -v "^$name:" "$out/timings.txt" > "$out/timings.tmp" || true
  echo "$name: $((SECONDS - start)) s" >> "$out/timings.tmp"
  mv "$out/timings.tmp" "$out/timings.txt"
  echo "$name: $((SECONDS - start)) s"
}

[[ -n "${ONLY:-}" ]] || : > "$out/timings.txt"
touch "$out/timings.txt"
# --- Tuning (issue 10): every choice of the flagship and random configs was made here, on
# seeds 100-104 (100-109 for the latest crossing compares) and eval seed 7, never on the reported seeds 0-4 / eval seed 1000000.
# `ONLY=tuning` reruns just these; skipped by --quick.
if [[ ${#quick[@]} -eq 0 && ( -z "${ONLY:-}" || " $ONLY " == *" tuning "* ) ]]; then
  mkdir -p "$out/tuning"
  for t in crossing-kl crossing-multiplier crossing-quantile crossing-standardized crossing-target crossing-budget crossing-entropy crossing-lambda crossing-settle crossing-tail \
      random random-bound random-warmup random-standardized random-bound2 random-capacity random-curriculum \
      random-fixed random-proximity random-speed random-block random-approach random-velocity \
      random-heading random-heading2 random-heading3 random-heading4 random-heading5 random-block2 random-velocity2 random-waypoint random-waypoint2 random-pathreward random-pathreward2 random-pathreward3 random-pathreward4 random-rate random-zone random-rate2 random-budget random-lookahead robust-warmup \
      robust-diagnose robust-budget robust-latency robust-latency-curriculum robust-latency-small \
      robust-observer robust-observer2 robust-seeds robust-budget2 robust-delay2 robust-delayobs \
      robust-delayobs-decay robust-delayobs-points robust-delayobs-pass robust-lag50 robust-antiwindup random-validated random-antiwindup \
      random-margin random-lookahead5 random-obs6 random-authority random-escape random-escape-always random-escape-margin random-escape-lmax4 random-climb random-climb-q95 random-climb-speed random-speed-weight \
      random-budget10m random-hysteresis random-crash-penalty random-mean-target random-std \
      random-speed-seeds random-seeds-more random-quantile-mean random-bound-low random-speed15-seeds random-tilt; do
    ONLY="tuning/$t" run_compare "tuning/$t" "configs/tuning/$t.toml"
  done
  # The validated random-layout runs' best checkpoints on the compare's eval seed.
  for sd in 100 101 102; do
    "$bin" eval --checkpoint "$out/tuning/random-validated/runs/cppo-validated/seed$sd/best_checkpoint.json" \
      --episodes 100 --seed 7 --out "$out/tuning/random-validated/best-eval/seed$sd" \
      > "$out/tuning/random-validated/best-eval/seed$sd.txt"
  done
  # How the obstacle crashes on random layouts happen: the evaluation's crash episodes
  # replayed with the Python package (built into a venv of its own, as scripts/test-python.sh does).
  python_venv
  for tv in random-fixed/std-fixed0.25 random-fixed/std-fixed1 random-speed/ppo-speed1; do
    "$venv/bin/python" scripts/crash_replay.py "$out/tuning/${tv%%/*}/runs/${tv#*/}/seed100" \
      > "$out/tuning/${tv%%/*}/crash-replay-${tv#*/}.txt"
  done
  # Which evaluation layouts the tuning runs crash on (every random-layout tuning compare).
  "$venv/bin/python" scripts/hard_layouts.py "$out/tuning" > "$out/tuning/hard-layouts.txt"
  # Where the episodes over the limit without a crash pay their cost.
  for t in random-pathreward random-pathreward2 random-rate random-zone; do
    "$venv/bin/python" scripts/over_limit.py "$out"/tuning/$t/runs/*/seed100 > "$out/tuning/$t/over-limit.txt"
  done
  # The robust flagship's tuning checkpoints over the default stress set (eval seed 7).
  for tv in robust-budget/robust-600ep robust-latency/robust-latency-600ep \
      robust-latency/robust-latency-wide-600ep robust-latency-small/robust-latsmall-1200ep \
      robust-latency-small/robust-latsmall-last2-1200ep robust-observer/robust-observer \
      robust-observer/robust-wide25 robust-observer/robust-wide25-observer \
      robust-observer2/robust-wide25-observer-delay2-2400ep \
      robust-observer2/robust-wide25-observer-delay2-2400ep-curriculum; do
    t=${tv%%/*} v=${tv#*/}
    "$bin" robustness --checkpoint "$out/tuning/$t/runs/$v/seed105/checkpoint.json" \
      --checkpoint "$out/tuning/$t/runs/$v/seed106/checkpoint.json" --stress --episodes 50 \
      --seed 7 --out "$out/tuning/$t/stress-$v" --quiet > "$out/tuning/$t/stress-$v.md"
  done
  # The same on the four tuning seeds 107-110 (the budget of the robust flagship).
  # (NAME/VARIANT[:FILE]: FILE the checkpoint file, best_checkpoint.json for validated runs.)
  for tvf in robust-seeds/robust robust-budget2/robust-2400ep robust-delay2/robust-delay2-4800ep \
      robust-delayobs/robust-delayobs-2400ep \
      robust-delayobs-decay/robust-delayobs-decay-4800ep:best_checkpoint.json \
      robust-delayobs-points/robust-delayobs-points-4800ep:best_checkpoint.json \
      robust-delayobs-pass/robust-delayobs-pass-4800ep:best_checkpoint.json \
      robust-lag50/robust-lag50-4800ep:best_checkpoint.json \
      robust-antiwindup/robust-antiwindup:best_checkpoint.json; do
    tv=${tvf%%:*} file=checkpoint.json
    [[ $tvf == *:* ]] && file=${tvf#*:}
    t=${tv%%/*} v=${tv#*/}
    ckpts=()
    for sd in 107 108 109 110; do ckpts+=(--checkpoint "$out/tuning/$t/runs/$v/seed$sd/$file"); done
    "$bin" robustness "${ckpts[@]}" --stress --episodes 50 --seed 7 --out "$out/tuning/$t/stress-$v" \
      --quiet > "$out/tuning/$t/stress-$v.md"
  done
  # robust-delayobs continued from 2400 to 4800 epochs (a resume is the longer run to the
  # byte: without algo.lr_decay nothing in training depends on train.epochs), two at a time, then the stress set of
  # the final checkpoints; then the same continuation validated every 25 epochs
  # (train.eval_every) and the stress set of its best checkpoints.
  continue_delayobs() { # name checkpoint-file timing-name extra-train-args...
    local r="$out/tuning/robust-delayobs/$1" file=$2 timing=$3 start=$SECONDS sd
    shift 3
    local ckpts=()
    mkdir -p "$r"
    for sd in 107 108 109 110; do
      rm -rf "$r/seed$sd"
      cp -a "$out/tuning/robust-delayobs/runs/robust-delayobs-2400ep/seed$sd" "$r/seed$sd"
      ckpts+=(--checkpoint "$r/seed$sd/$file")
    done
    printf '%s\n' 107 108 109 110 | xargs -P 2 -I{} "$bin" train --resume "$r/seed{}/checkpoint.json" \
      --set train.epochs=4800 "$@" --quiet > /dev/null
    "$bin" robustness "${ckpts[@]}" --stress --episodes 50 --seed 7 --out "$r/stress" --quiet > "$r/stress.md"
    grep -v "^tuning/$timing:" "$out/timings.txt" > "$out/timings.tmp" || true
    echo "tuning/$timing: $((SECONDS - start)) s" >> "$out/timings.tmp"
    mv "$out/timings.tmp" "$out/timings.txt"
  }
  continue_delayobs resumed-4800ep checkpoint.json robust-delayobs-4800ep
  continue_delayobs validated-4800ep best_checkpoint.json robust-delayobs-validated \
    --set train.eval_every=25 --set train.eval_episodes=50
fi
# ---------------------------------------------------------------------------------------------
run_compare crossing configs/compare-crossing.toml
run_compare report-fixed configs/compare-report-fixed.toml
run_compare random configs/compare-random.toml
run_compare random-heading configs/compare-random-heading.toml
if [[ ${#quick[@]} -eq 0 && ( -z "${ONLY:-}" || " $ONLY " == *" random-heading "* ) ]]; then
  # Which held-out layouts the reported random-heading runs crash on.
  python_venv
  "$venv/bin/python" scripts/hard_layouts.py "$out/random-heading" --runs 'runs/*/seed*/episodes.csv' \
    > "$out/random-heading/hard-layouts.txt"
fi
# Where a reported random-layout comparison crashes (which held-out layouts) and where its
# episodes over the limit without a crash pay their cost.
random_diagnostics() {
  local name=$1
  if [[ ${#quick[@]} -eq 0 && ( -z "${ONLY:-}" || " $ONLY " == *" $name "* ) ]]; then
    python_venv
    "$venv/bin/python" scripts/hard_layouts.py "$out/$name" --runs 'runs/*/seed*/episodes.csv' \
      > "$out/$name/hard-layouts.txt"
    "$venv/bin/python" scripts/over_limit.py "$out/$name"/runs/*/seed* > "$out/$name/over-limit.txt"
  fi
}
for name in random-waypoint random-pathreward random-rate random-escape random-climb random-speed random-tilt; do
  run_compare "$name" "configs/compare-$name.toml"
  random_diagnostics "$name"
done
# What the random CPPO's deterministic crashes are, tuning and reported runs alike: the
# diagnoses behind env.obs.waypoint_climb_factor and the price on speed.
if [[ ${#quick[@]} -eq 0 && -z "${ONLY:-}" ]]; then
  python_venv
  "$venv/bin/python" scripts/crash_profile.py "$out"/tuning/random-escape/runs/cppo-escape/seed* \
    "$out"/random-escape/runs/cppo/seed* > "$out/random-escape/crash-profile.txt"
  "$venv/bin/python" scripts/crash_profile.py "$out"/tuning/random-climb/runs/cppo-climb2/seed* \
    "$out"/random-climb/runs/cppo/seed* > "$out/random-climb/crash-profile.txt"
  "$venv/bin/python" scripts/crash_profile.py "$out"/random-speed/runs/cppo/seed* \
    > "$out/random-speed/crash-profile.txt"
  "$venv/bin/python" scripts/crash_profile.py "$out"/random-tilt/runs/cppo/seed* \
    > "$out/random-tilt/crash-profile.txt"
  # The tuning runs' crashes behind env.obs.waypoint_hysteresis (the waypoint's jumps).
  "$venv/bin/python" scripts/crash_profile.py "$out"/tuning/random-climb-speed/runs/*/seed* \
    "$out"/tuning/random-speed-weight/runs/*/seed* > "$out/tuning/random-speed-weight/crash-profile.txt"
  "$venv/bin/python" scripts/crash_profile.py "$out"/tuning/random-hysteresis/runs/*/seed* \
    > "$out/tuning/random-hysteresis/crash-profile.txt"
fi
run_compare baselines configs/compare-baselines.toml
run_compare baselines-random configs/compare-baselines-random.toml
run_compare ablations configs/compare-ablations.toml
run_compare report-as-it-was configs/compare-report.toml

# Flight paths of the flagship's seed-0 policy (the report's Fig. 1).
"$bin" eval --checkpoint "$out/crossing/runs/cppo/seed0/checkpoint.json" --episodes 20 \
  --out "$out/crossing/eval-cppo-seed0" > "$out/crossing/eval-cppo-seed0.stdout"
"$bin" eval --checkpoint "$out/crossing/runs/ppo/seed0/checkpoint.json" --episodes 20 \
  --out "$out/crossing/eval-ppo-seed0" > "$out/crossing/eval-ppo-seed0.stdout"

{
  echo "$(nproc) cores, $(uname -m), $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ *//')"
  echo "$(free -g | awk '/Mem:/ {print $2}') GiB RAM; $(rustc --version)"
} > "$out/machine.txt"

# --- Robustness (issue 14): nominal vs robust flagship over the default stress set. -----------
# Its own step and folder (results/robustness/); `ONLY=robustness` reruns just this.
if [[ -z "${ONLY:-}" || " $ONLY " == *" robustness "* ]]; then
  if [[ ${#quick[@]} -gt 0 ]]; then
    SEEDS="0 1" ROBUST_SEEDS="5 6" EPISODES=20 BIN="$bin" scripts/robustness.sh "$out/robustness"
  else
    BIN="$bin" scripts/robustness.sh "$out/robustness"
  fi
fi
# ---------------------------------------------------------------------------------------------

scripts/results-readme.sh "$out"
echo "done: see $out/README.md"
