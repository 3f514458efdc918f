#!/usr/bin/env python3
"""Per-variant statistics of a compare's learning curves (curves.csv), over the last N epochs:
median policy steps per epoch (update_iters), standard deviation of J (j_cost) within each run,
mean λ and mean crash rate. Usage: scripts/curve_stats.py OUT_DIR [N=50]"""
import csv
import statistics
import sys
from collections import defaultdict

out = sys.argv[1]
last = int(sys.argv[2]) if len(sys.argv) > 2 else 50
runs = defaultdict(list)
with open(f"{out}/curves.csv", newline="") as f:
    for row in csv.DictReader(f):
        runs[(row["variant"], row["seed"])].append(row)
by_variant = defaultdict(list)
for (variant, seed), rows in runs.items():
    tail = rows[-last:]
    f = lambda k: [float(r[k]) for r in tail]
    by_variant[variant].append(
        dict(
            seed=seed,
            iters=statistics.median(f("update_iters")),
            j_sd=statistics.stdev(f("j_cost")),
            j_mean=statistics.mean(f("j_cost")),
            lam=statistics.mean(f("lambda")),
            crash=statistics.mean(f("crash_rate")),
            kl=statistics.mean(f("kl")),
        )
    )
print(f"last {last} epochs; per variant: mean over seeds (per-seed values in brackets)")
print("| variant | median policy steps/epoch | sd of J | mean J | mean λ | train crash rate | mean KL |")
print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
for variant, rs in by_variant.items():
    def cell(k, fmt):
        vals = [r[k] for r in rs]
        return f"{statistics.mean(vals):{fmt}} [" + ", ".join(f"{v:{fmt}}" for v in vals) + "]"
    print(f"| {variant} | {cell('iters', '.0f')} | {cell('j_sd', '.2f')} | {cell('j_mean', '.2f')} "
          f"| {cell('lam', '.2f')} | {cell('crash', '.3f')} | {cell('kl', '.4f')} |")
