#!/usr/bin/env bash
# Instructions per env step and per training epoch, counted by callgrind: the price of the
# robustness effects (issue 14) in a measure the shared VM's load does not move.
#
#   scripts/instructions.sh [OUT]     (default OUT: results/robustness/instructions.txt)
#
# - env: `vec_env_step_flying` and `vec_env_step_hovering` of `cargo bench -p cppo-env`,
#   each variant (nominal, every effect, one effect at a time) run for 10 and for 30 samples
#   of 480 env steps; the difference over the 20 extra samples is the count per env step, so
#   the set-up cancels out.
# - training: `cppo train` of `configs/cppo-robust.toml` on one thread (callgrind serialises
#   threads, and the update crew's spinning would count) with the KL stop off (the same
#   update work on both sides) and epochs of 1024 env steps (callgrind runs the update's
#   vector code about a thousand times slower than the CPU; the update's work per env step
#   does not depend on the epoch's length), with and without its `[env.perturb]` effects,
#   for 1 and for 3 epochs; the difference over 2 epochs is the count per env step.
#
# Needs valgrind (`apt-get install valgrind`). Takes about 10 minutes on the 2-core VM.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-results/robustness/instructions.txt}
command -v valgrind >/dev/null || { echo "error: valgrind not found (apt-get install valgrind)" >&2; exit 1; }

cargo build --release --locked -p cppo-cli
bench=$(cargo bench -p cppo-env --no-run --locked 2>&1 | sed -n 's/.*Executable benches\/env.rs (\(.*\))/\1/p')
[ -x "$bench" ] || { echo "error: no env bench binary found" >&2; exit 1; }
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

# Instructions of one callgrind run (its "Collected" total).
collected() {
    local n
    n=$(valgrind --tool=callgrind --callgrind-out-file="$tmp/cg.out" "$@" 2>&1 >/dev/null |
        sed -n 's/.*Collected : \([0-9]*\).*/\1/p')
    [[ $n =~ ^[0-9]+$ ]] || { echo "error: callgrind counted nothing for: $*" >&2; return 1; }
    echo "$n"
}

# The robust flagship trained for $1 epochs, KL stop off; the rest of the arguments are added.
train() {
    local epochs=$1
    shift
    collected target/release/cppo train --config configs/cppo-robust.toml \
        --set algo.target_kl=0 --set train.threads=1 --set train.epochs="$epochs" \
        --set train.steps_per_epoch=1024 \
        --set train.eval_every=1000 \
        "$@" --force --out "$tmp/run"
}

{
    echo "# scripts/instructions.sh at $(git rev-parse --short HEAD) on $(date -u +%F), $(valgrind --version)"
    for b in vec_env_step_flying vec_env_step_hovering; do
        echo "## $b: instructions per env step"
        for e in nominal perturbed motor delay airframe wind noise; do
            a=$(collected "$bench" --bench "$b::$e\$" --sample-count 10 --sample-size 1)
            z=$(collected "$bench" --bench "$b::$e\$" --sample-count 30 --sample-size 1)
            echo "$e $(((z - a) / (20 * 480)))"
        done
    done
    echo "## training: cppo train configs/cppo-robust.toml, KL stop off: instructions per env step"
    a=$(train 1 --set 'env.perturb={}')
    z=$(train 3 --set 'env.perturb={}')
    echo "nominal $(((z - a) / 2048))"
    a=$(train 1)
    z=$(train 3)
    echo "perturbed $(((z - a) / 2048))"
} | tee "$tmp/report"

python3 - "$tmp/report" <<'PY' | tee -a "$tmp/report"
import sys
rows, section = {}, None
for line in open(sys.argv[1]):
    if line.startswith("## "):
        section = line[3:].split(":")[0]
    elif section and not line.startswith("#") and line.split():
        k, v = line.split()
        rows[(section, k)] = int(v)
for s in ["vec_env_step_flying", "vec_env_step_hovering", "training"]:
    n, p = rows[(s, "nominal")], rows[(s, "perturbed")]
    print(f"# {s}: the effects are {100 * (p - n) / p:.1f} % of the perturbed count "
          f"({n} nominal, {p} perturbed)")
PY

mkdir -p "$(dirname "$out")"
cp "$tmp/report" "$out.tmp" && mv "$out.tmp" "$out"
echo "wrote $out"
