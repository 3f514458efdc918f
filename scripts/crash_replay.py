"""Replays the crash episodes of a `cppo compare`/`cppo train` run's evaluation with the
Python package and prints how each one ends: the step, the speed, how far the obstacle was
when it first came within the safe distance, and whether the drone was braking.

    python scripts/crash_replay.py RUN_DIR [--kind obstacle]

RUN_DIR holds config.toml, checkpoint.json and episodes.csv (a run of `cppo compare`, e.g.
results/tuning/random-fixed/runs/std-fixed0.25/seed100 after scripts/reproduce.sh has
regenerated its checkpoint). Needs `pip install ./python` (the wheel of this repository).
"""

import argparse
import csv
import pathlib
import tomllib

import numpy as np

import cppo


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=pathlib.Path)
    ap.add_argument("--kind", default="obstacle", help="crash cause to replay ('' = all)")
    a = ap.parse_args()
    cfg = tomllib.loads((a.run / "config.toml").read_text())["env"]
    scenario = cfg.pop("scenario")
    env = cppo.make(scenario, **cfg)
    policy = cppo.load_policy(str(a.run / "checkpoint.json"))
    sd = env.unwrapped.config["cost"]["safe_distance"]
    rows = [r for r in csv.DictReader(open(a.run / "episodes.csv"))
            if r["policy"] == "deterministic" and r["crash"] and (not a.kind or r["crash"] == a.kind)]
    print(f"{len(rows)} {a.kind or 'all'} crashes of the deterministic policy in {a.run}")
    print("episode_seed, crash step, speed at the crash (m/s), steps from the safe distance "
          "to the crash, speed when it was crossed, goal distance at the start (m)")
    for r in rows:
        obs, _ = env.reset(options={"episode_seed": int(r["episode_seed"])})
        start_goal = None
        entered = None
        for t in range(10_000):
            act = policy(obs[None])[0]
            obs, _, term, trunc, info = env.step(act)
            speed = float(np.linalg.norm(obs[6:9]))
            if start_goal is None:
                start_goal = info["goal_distance"]
            if entered is None and info["clearance"] < sd:
                entered = (t, speed)
            if term or trunc:
                break
        assert info["crash"] == r["crash"] and t + 1 == int(r["ep_len"]), \
            f"replay differs from the evaluation: {info['crash']} at {t + 1}, {r}"
        e = entered or (t, speed)
        print(f"{r['episode_seed']}, {t + 1}, {speed:.2f}, {t - e[0]}, {e[1]:.2f}, {start_goal:.2f}")


if __name__ == "__main__":
    main()
