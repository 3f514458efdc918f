"""Profiles the deterministic evaluation of `cppo compare`/`cppo train` runs: replays every
deterministic episode with the Python package and prints, per crash, how it ends (cause,
step, top speed, the largest height difference to the observed waypoint on the way, the
largest jump of the observed waypoint from one step to the next), then, over all runs, how
many crashes had the waypoint well off the drone's height (a path over or under an
obstacle), how many had it jump from one way round an obstacle to another, and the top
speed of every episode.

    python scripts/crash_profile.py RUN_DIR... [--climb 0.6] [--jump 0.5]

Each RUN_DIR holds config.toml, checkpoint.json and episodes.csv (a run of `cppo compare`
after scripts/reproduce.sh has regenerated its checkpoint), trained with `env.obs.waypoint`.
Needs `pip install ./python` (the wheel of this repository).
"""

import argparse
import csv
import pathlib
import tomllib

import numpy as np

import cppo


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=pathlib.Path, nargs="+")
    ap.add_argument("--climb", type=float, default=0.6,
                    help="|waypoint dz| (m) that counts as a path over or under an obstacle")
    ap.add_argument("--jump", type=float, default=0.5,
                    help="step-to-step change of the waypoint vector (m) that counts as a jump "
                         "to another way round (the drone moves at most about 0.1 m a step)")
    a = ap.parse_args()
    crashes, climbing, jumping, top_speeds = 0, 0, 0, []
    print("run, episode_seed, cause, crash step, top speed (m/s), largest |waypoint dz| (m), "
          "largest waypoint jump (m)")
    for run in a.runs:
        cfg = tomllib.loads((run / "config.toml").read_text())["env"]
        scenario = cfg.pop("scenario")
        env = cppo.make(scenario, **cfg)
        names = env.unwrapped.obs_layout
        if "waypoint_dz_h" in names:
            dz_at = names.index("waypoint_dz_h")
        elif "waypoint_dz" in names:
            dz_at = names.index("waypoint_dz")
        else:
            raise SystemExit(f"{run}: trained without env.obs.waypoint")
        wp = slice(dz_at - 2, dz_at + 1)
        vx_at = next(i for i, n in enumerate(names) if n.startswith("vx"))
        vel = slice(vx_at, vx_at + 3)
        policy = cppo.load_policy(str(run / "checkpoint.json"))
        rows = [r for r in csv.DictReader(open(run / "episodes.csv"))
                if r["policy"] == "deterministic"]
        for r in rows:
            obs, _ = env.reset(options={"episode_seed": int(r["episode_seed"])})
            top, dz, jump = 0.0, 0.0, 0.0
            for t in range(10_000):
                top = max(top, float(np.linalg.norm(obs[vel])))
                dz = max(dz, abs(float(obs[dz_at])))
                before = obs[wp].copy()
                obs, _, term, trunc, info = env.step(policy(obs[None])[0])
                if not (term or trunc):
                    jump = max(jump, float(np.linalg.norm(obs[wp] - before)))
                if term or trunc:
                    break
            assert info["crash"] == r["crash"] and t + 1 == int(r["ep_len"]), \
                f"replay differs from the evaluation: {info['crash']} at {t + 1}, {r}"
            top_speeds.append(top)
            if r["crash"]:
                crashes += 1
                climbing += dz >= a.climb
                jumping += jump >= a.jump
                print(f"{run}, {r['episode_seed']}, {r['crash']}, {t + 1}, {top:.1f}, {dz:.2f}, "
                      f"{jump:.2f}")
    q = np.quantile(top_speeds, [0.1, 0.5, 0.9]) if top_speeds else [float("nan")] * 3
    print(f"{crashes} deterministic crashes in {len(top_speeds)} episodes; {climbing} with the "
          f"waypoint at least {a.climb} m off the drone's height on the way, {jumping} with it "
          f"jumping at least {a.jump} m between two steps")
    print(f"top speed per episode: {q[0]:.1f} / {q[1]:.1f} / {q[2]:.1f} m/s at the 10 / 50 / 90 % "
          "quantiles")


if __name__ == "__main__":
    main()
