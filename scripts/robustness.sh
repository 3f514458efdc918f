#!/usr/bin/env bash
# Issue 14 (robust policies): trains the flagship (configs/cppo.toml) and the robust flagship
# (configs/cppo-robust.toml: the same with motor lag, action delay, airframe spread, wind and
# observation noise) on 5 seeds each, then sweeps both over the default stress set on
# `crossing` (`cppo robustness --stress`, 100 held-out episodes per point and seed, eval seed
# 1000000). Writes results/robustness/{runs,nominal,robust}/ and {nominal,robust}.md.
# The robust flagship reports seeds 5-9: seeds 0-4 of a first version (±5 % authority, 150
# epochs) were looked at to choose its settings, so they are not reported. The robust
# flagship validates during training (train.eval_every, train.eval_points): its *best*
# checkpoints (best_checkpoint.json) are swept; the nominal flagship's final ones.
# Usage: scripts/robustness.sh [OUT]
#   (env: BIN, SEEDS="0 1 2 3 4" (nominal), ROBUST_SEEDS="5 6 7 8 9", EPISODES=100, JOBS=2;
#   README_ONLY=1 rewrites OUT/README.md from the tables and timings.txt already in OUT)
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${BIN:-target/release/cppo}
out=${1:-results/robustness}
seeds=${SEEDS:-0 1 2 3 4}
robust_seeds=${ROBUST_SEEDS:-5 6 7 8 9}
episodes=${EPISODES:-100}
jobs=${JOBS:-2}
start=$SECONDS
if [[ ${README_ONLY:-0} == 1 ]]; then
  for f in nominal.md robust.md timings.txt; do
    [[ -f "$out/$f" ]] || { echo "error: README_ONLY=1 needs $out/$f (run the script once without it)" >&2; exit 1; }
  done
  total=$(sed -n 's/^robustness total: \([0-9]*\) s$/\1/p' "$out/timings.txt")
  [[ -n $total ]] || { echo "error: $out/timings.txt: no 'robustness total: N s' line" >&2; exit 1; }
else
[[ -x "$bin" ]] || cargo build --release --locked
mkdir -p "$out/runs"
# $jobs runs side by side, each on the default threads (results do not depend on either).
{
  for s in $seeds; do echo "nominal configs/cppo.toml $s"; done
  for s in $robust_seeds; do echo "robust configs/cppo-robust.toml $s"; done
} | xargs -P "$jobs" -L 1 bash -c \
  '"$0" train --force --config "$2" --seed "$3" --out "'"$out"'/runs/$1/seed$3" --quiet > "'"$out"'/runs/$1-seed$3.stdout"' "$bin"
echo "training: $((SECONDS - start)) s"
for name in nominal robust; do
  ckpts=()
  list=$seeds file=checkpoint.json
  [[ $name == robust ]] && list=$robust_seeds file=best_checkpoint.json
  for s in $list; do ckpts+=(--checkpoint "$out/runs/$name/seed$s/$file"); done
  t=$SECONDS
  "$bin" robustness "${ckpts[@]}" --stress --episodes "$episodes" --jobs "$jobs" \
    --out "$out/$name" --quiet > "$out/$name.md"
  echo "robustness $name: $((SECONDS - t)) s"
done
total=$((SECONDS - start))
echo "robustness total: $total s" > "$out/timings.txt"
fi

# Side by side: the pooled rows of both tables (5 seeds × 100 episodes per point).
{
  echo "## Robustness: nominal vs robust flagship on crossing (issue 14)"
  echo
  echo "Command: \`scripts/robustness.sh\` ($total s on this machine). Nominal:"
  echo "\`configs/cppo.toml\`, seeds $seeds, final checkpoints. Robust: \`configs/cppo-robust.toml\`"
  echo "(every \`[env.perturb]\` effect on in training — lag drawn from [0, 30 ms] and a delay of 0–2"
  echo "steps per episode, mass and inertia ±20 %, KF and KM ±10 %, wind 0–2 m/s with gusts, realistic"
  echo "noise —, the last two actions, the disturbance observer (\`env.obs.disturbance\`) and the"
  echo "episode's delay (\`env.obs.action_delay\`) observed, ±25 % RPM authority, 4800 epochs with"
  echo "decayed learning rates, the PID multiplier's integral bounded at 10"
  echo "(\`algo.lagrange.integral_max\`, against its wind-up while the untrained policy crashes)),"
  echo "seeds $robust_seeds, the *best* checkpoint of each run: validated every"
  echo "25 epochs on 50 of its own held-out episodes of the task and of each end of the stress set"
  echo "(\`train.eval_points\`), the best first by how many of those 9 settings meet the stress"
  echo "criterion below (\`train.eval_pass\`), then by its worst setting (chosen on the tuning seeds"
  echo "105–110, eval seed 7: \`results/tuning/robust-*\`)."
  echo "Each point changes one effect of the nominal simulator (\`cppo robustness --stress\`: the"
  echo "checkpoint's own perturbations are switched off first); $episodes held-out episodes per seed"
  echo "and point (eval seed 1000000), deterministic actions. Rates pooled over the seeds' episodes"
  echo "with Wilson 95 % intervals, mean episode cost with a bootstrap interval (limit 5). \"ok\" counts"
  echo "the seeds with goal rate ≥ 95 %, mean cost ≤ the limit and crash rate ≤ 1 % at that point."
  echo "\`wind\` = v is a mean wind of v m/s (random heading) with gusts σ = v/4; \`obs_noise\` = k is"
  echo "k × the realistic σ (1 cm, 0.01 rad, 3 cm/s, 0.02 rad/s)."
  echo
  echo "| point | nominal goal | nominal ep cost | nominal crash | nominal ok | robust goal | robust ep cost | robust crash | robust ok |"
  echo "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"
  paste -d'|' <(tail -n +3 "$out/nominal.md") <(tail -n +3 "$out/robust.md") |
    awk -F'|' '{printf "|%s|%s|%s|%s|%s|%s|%s|%s|%s|\n", $2, $3, $4, $6, $7, $11, $12, $14, $15}'
  echo
  echo "Nominal flagship (each metric against the perturbation; dashed: nominal point, red: cost limit):"
  echo
  echo "![nominal](nominal/robustness.svg)"
  echo
  echo "Robust flagship:"
  echo
  echo "![robust](robust/robustness.svg)"
  echo
  echo "Per-seed rows: \`nominal/robustness.csv\`, \`robust/robustness.csv\`."
} > "$out/README.md"
echo "done: $out/README.md"
