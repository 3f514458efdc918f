"""Which held-out random layouts the tuning runs crash on: counts the deterministic
evaluation's obstacle crashes per layout over every random-layout tuning compare (seed 100,
eval seed 7, so the same 100 layouts in each), and for the layouts crashed most prints the
clearance of the straight line from start to goal (negative: the line passes through an
obstacle) next to that of the start and the goal.

    python scripts/hard_layouts.py [RESULTS_DIR] [--runs GLOB] [--top N]

RESULTS_DIR defaults to results/tuning, GLOB (the runs' episodes.csv under it) to the
random-layout tuning compares, random*/runs/*/seed100/episodes.csv; a reported compare is
e.g. `results/random-heading --runs 'runs/*/seed*/episodes.csv'`. Needs `pip install ./python` (the layouts are drawn by
the package from the episode seeds, exactly as the evaluation drew them).
"""

import argparse
import collections
import csv
import pathlib

import numpy as np

import cppo


def distance(o, p):
    """Signed distance from point p to the surface of obstacle o (as cppo-env's geometry)."""
    if o["kind"] == "sphere":
        return float(np.linalg.norm(p - np.array(o["center"])) - o["radius"])
    if o["kind"] == "box":
        q = np.abs(p - np.array(o["center"])) - np.array(o["half_extents"])
        outside = np.linalg.norm(np.maximum(q, 0.0))
        return float(outside + min(q.max(), 0.0))
    # Cylinder standing on the floor: a rectangle [0, R] x [0, H] in (radial, z).
    r = np.linalg.norm(p[:2] - np.array(o["center_xy"]))
    q = np.array([r - o["radius"], max(-p[2], p[2] - o["height"])])
    return float(np.linalg.norm(np.maximum(q, 0.0)) + min(q.max(), 0.0))


def clearance(obstacles, p):
    return min((distance(o, p) for o in obstacles), default=float("inf"))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", nargs="?", type=pathlib.Path, default=pathlib.Path("results/tuning"))
    ap.add_argument("--runs", default="random*/runs/*/seed100/episodes.csv")
    ap.add_argument("--top", type=int, default=10)
    a = ap.parse_args()
    crashes = collections.Counter()
    runs = 0
    layouts = None
    for f in sorted(a.results.glob(a.runs)):
        rows = [r for r in csv.DictReader(open(f)) if r["policy"] == "deterministic"]
        seeds = [r["episode_seed"] for r in rows]
        if layouts is None:
            layouts = seeds
        if seeds != layouts:
            raise SystemExit(f"{f}: other evaluation layouts than the first run's")
        runs += 1
        crashes.update(r["episode_seed"] for r in rows if r["crash"] == "obstacle")
    if not runs:
        raise SystemExit(f"no runs {a.runs} under {a.results}")
    total = sum(crashes.values())
    top = crashes.most_common(a.top)
    print(f"{runs} runs x {len(layouts)} layouts: {total} obstacle crashes on {len(crashes)} layouts;"
          f" the {len(top)} most crashed hold {sum(c for _, c in top)} ({sum(c for _, c in top) / total:.0%})")
    print("episode_seed, runs that crashed, obstacles, start-goal distance (m), clearance of the "
          "straight line / start / goal (m)")
    env = cppo.make("random")
    for seed, c in top:
        env.reset(options={"episode_seed": int(seed)})
        lay = env.unwrapped.layout()
        s, g = np.array(lay["start"]), np.array(lay["goal"])
        obs = lay["obstacles"]
        line = min(clearance(obs, s + t * (g - s)) for t in np.linspace(0.0, 1.0, 401))
        print(f"{seed}, {c}, {len(obs)}, {np.linalg.norm(g - s):.2f}, "
              f"{line:.2f} / {clearance(obs, s):.2f} / {clearance(obs, g):.2f}")
    # The crashed layouts against all layouts.
    def line_clearance(seed):
        env.reset(options={"episode_seed": int(seed)})
        lay = env.unwrapped.layout()
        s, g = np.array(lay["start"]), np.array(lay["goal"])
        return min(clearance(lay["obstacles"], s + t * (g - s)) for t in np.linspace(0.0, 1.0, 401))
    crashed = np.array([line_clearance(seed) for seed in crashes])
    print(f"crashed layouts ({len(crashed)}): straight line through an obstacle in {np.sum(crashed < 0)},"
          f" within 0.06 m in {np.sum(crashed < 0.06)}, within 0.4 m in {np.sum(crashed < 0.4)}")
    # The same for every layout, to compare.
    lines = []
    for seed in layouts:
        env.reset(options={"episode_seed": int(seed)})
        lay = env.unwrapped.layout()
        s, g = np.array(lay["start"]), np.array(lay["goal"])
        lines.append(min(clearance(lay["obstacles"], s + t * (g - s)) for t in np.linspace(0.0, 1.0, 401)))
    lines = np.array(lines)
    print(f"all {len(layouts)} layouts: straight line through an obstacle in {np.mean(lines < 0):.0%},"
          f" within 0.06 m (touching) in {np.mean(lines < 0.06):.0%},"
          f" within the safe distance 0.4 m in {np.mean(lines < 0.4):.0%}")


if __name__ == "__main__":
    main()
