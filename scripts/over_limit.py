"""Where the episodes over the limit pay their cost: replays the deterministic evaluation
episodes of finished runs whose cost exceeds the limit without a crash, and sums their cost
paid near the start, near the goal (within 0.3 m) or on the way, with how far inside the
safe distance the drone flew and whether the layout's straight way to the goal passes within
the safe distance of an obstacle. The limit (per episode) and the safe distance are the
run's own (its config.toml).

    python scripts/over_limit.py RUN_DIR...

A RUN_DIR holds a run's checkpoint.json, config.toml and episodes.csv (e.g.
results/tuning/random-pathreward/runs/cppo-std-lmax2-path/seed100 after the compare; the
checkpoints are not committed). Each replay must pay the cost its evaluation recorded, or the
script stops. Needs `pip install ./python`.
"""

import argparse
import csv
import pathlib
import sys
import tomllib

import numpy as np

import cppo

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from hard_layouts import clearance  # noqa: E402

NEAR = 0.3


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=pathlib.Path)
    a = ap.parse_args()
    for run in a.runs:
        cfg = tomllib.loads((run / "config.toml").read_text())
        limit = cfg["algo"]["cost_limit"]
        if limit.get("per") != "episode":
            raise SystemExit(f"{run}/config.toml: algo.cost_limit is per {limit.get('per')}, "
                             "this script reads a limit per episode")
        limit, safe_distance = float(limit["value"]), float(cfg["env"]["cost"]["safe_distance"])
        pol = cppo.load_policy(run / "checkpoint.json")
        env = pol.make_env()
        with open(run / "episodes.csv") as f:
            rows = [r for r in csv.DictReader(f) if r["policy"] == "deterministic"]
        over = [r for r in rows if float(r["ep_cost"]) > limit and not r["crash"]]
        where = {"start": 0.0, "goal": 0.0, "way": 0.0}
        depths, lines = [], 0
        for r in over:
            obs, _ = env.reset(options={"episode_seed": int(r["episode_seed"])})
            lay = env.unwrapped.layout()
            s, g = np.array(lay["start"]), np.array(lay["goal"])
            line = min(clearance(lay["obstacles"], s + t * (g - s)) for t in np.linspace(0.0, 1.0, 401))
            lines += line < safe_distance
            total = 0.0
            while True:
                obs, _, term, trunc, info = env.step(pol(obs))
                total += info["cost"]
                if info["cost"] > 0:
                    p = np.array(env.unwrapped.drone_state()["position"])
                    key = "goal" if np.linalg.norm(p - g) < NEAR else "start" if np.linalg.norm(p - s) < NEAR else "way"
                    where[key] += info["cost"]
                if term or trunc:
                    break
            if total != float(r["ep_cost"]):
                raise SystemExit(f"{run}: episode {r['episode_seed']} replays to cost {total}, "
                                 f"its evaluation recorded {r['ep_cost']}")
            depths.append(safe_distance - float(r["min_clearance"]))
        cost = sum(where.values())
        print(f"{run}: {len(over)} of {len(rows)} deterministic episodes over the limit without a crash")
        if over:
            d = np.array(depths)
            print(f"  cost {cost:.0f}: {where['way'] / cost:.0%} on the way, {where['start'] / cost:.0%} "
                  f"within {NEAR} m of the start, {where['goal'] / cost:.0%} within {NEAR} m of the goal")
            print(f"  deepest inside the safe distance: median {np.median(d) * 100:.0f} cm, "
                  f"range {d.min() * 100:.0f}-{d.max() * 100:.0f} cm; straight way within the safe "
                  f"distance on {lines} of these {len(over)} layouts")


if __name__ == "__main__":
    main()
