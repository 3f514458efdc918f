"""Python trajectories and policy outputs equal the Rust ones bit for bit: a tiny checkpoint
trained by `cppo train`, evaluated by `cppo eval` (trajectories.csv, eval.json) and replayed
in Python with cppo.load_policy + cppo.make; and open-loop RPMs replayed by `cppo simulate`."""

import csv
import json

import numpy as np
import pytest

import cppo
from conftest import run

TINY = """seed = 1

[train]
epochs = 1
steps_per_epoch = 256
num_envs = 4
wall_clock = false

[algo]
minibatch_size = 64
hidden = [16, 16]

[env]
scenario = "{scenario}"
obs.last_actions = 1
"""


@pytest.fixture(scope="module", params=["random", "crossing"])
def evaluated(request, tmp_path_factory, cppo_bin):
    d = tmp_path_factory.mktemp(request.param)
    (d / "tiny.toml").write_text(TINY.format(scenario=request.param))
    run([cppo_bin, "train", "--config", d / "tiny.toml", "--out", d / "run", "--quiet"])
    ckpt = d / "run" / "checkpoint.json"
    run([cppo_bin, "eval", "--checkpoint", ckpt, "--episodes", "4", "--seed", "5",
         "--out", d / "eval"])
    paths = {}
    with open(d / "eval" / "trajectories.csv") as f:
        for row in csv.DictReader(f):
            paths.setdefault(int(row["episode"]), []).append(
                (int(row["episode_seed"]), [float(row[k]) for k in "xyz"]))
    summary = json.loads((d / "eval" / "eval.json").read_text())
    return ckpt, paths, summary["per_episode"]


def test_policy_and_env_replay_cppo_eval_bit_for_bit(evaluated):
    ckpt, paths, episodes = evaluated
    policy = cppo.load_policy(ckpt)
    env = policy.make_env()
    assert policy.obs_layout == env.obs_layout
    seeds = cppo.eval_episode_seeds(5, 4)
    for k, seed in enumerate(seeds):
        rust_path = paths[k]
        assert rust_path[0][0] == seed, "episode seeds are those of cppo eval"
        obs, info = env.reset(options={"episode_seed": seed})
        assert info["episode_seed"] == seed
        path = [env.drone_state()["position"]]
        ret = cost = 0.0
        steps = 0
        while True:
            # Observations carry the float64 position rounded to float32.
            assert np.array_equal(obs[:3], np.array(path[-1], dtype=np.float32))
            obs, r, term, trunc, info = env.step(policy(obs))
            ret += r
            cost += info["cost"]
            steps += 1
            path.append(env.drone_state()["position"])
            if term or trunc:
                break
        assert path == [p for _, p in rust_path], f"episode {k}: positions differ"
        rec = episodes[k]
        assert (ret, cost, steps) == (rec["ep_return"], rec["ep_cost"], rec["ep_len"])
        assert info["episode"]["r"] == rec["ep_return"]
        assert info["crash"] == (rec["crash"] or "")


def test_batched_policy_equals_one_at_a_time(evaluated):
    ckpt, _, _ = evaluated
    policy = cppo.load_policy(ckpt)
    venv = policy.make_vec(16)
    obs, _ = venv.reset(seed=3)
    batch = policy(obs)
    assert batch.dtype == np.float32 and batch.shape == (16, 4)
    for i in range(16):
        assert np.array_equal(policy(obs[i]), batch[i])
    # float64 observations are cast to float32 first, as the environment would produce them.
    assert np.array_equal(policy(obs.astype(np.float64)), batch)


def test_open_loop_rpms_match_cppo_simulate(tmp_path, cppo_bin):
    env = cppo.make("crossing", start_noise={"pos": 0.0, "rpy": 0.0, "vel": 0.0})
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    states, rpms = [], []
    for _ in range(60):
        _, _, term, trunc, _ = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
        s = env.drone_state()
        states.append(s)
        rpms.append(s["rpm"])
        if term or trunc:
            break
    (tmp_path / "rpm.csv").write_text(
        "rpm0,rpm1,rpm2,rpm3\n" + "".join(",".join(repr(v) for v in r) + "\n" for r in rpms))
    run([cppo_bin, "simulate", "--init", "0,0,1", "--rpm", tmp_path / "rpm.csv",
         "--out", tmp_path / "out.csv"])
    with open(tmp_path / "out.csv") as f:
        rows = list(csv.DictReader(f))[1:]
    assert len(rows) == len(states)
    for row, s in zip(rows, states):
        assert [float(row[k]) for k in ("x", "y", "z")] == s["position"]
        assert [float(row[k]) for k in ("vx", "vy", "vz")] == s["velocity"]
        assert [float(row[k]) for k in ("wx", "wy", "wz")] == s["angular_velocity"]
        # (The file's quaternion is PyBullet's reported, round-tripped one, not the state's.)
