"""cppo.make_vec: Gymnasium's vector contract, checked against gymnasium's own
SyncVectorEnv over N cppo.make environments in every autoreset mode."""

import copy
import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import cppo

N = 5


def _masked_equal(ours, theirs, key):
    """Info `key` of the two vector envs: same mask, same values where the mask holds."""
    mask = theirs[f"_{key}"]
    assert np.array_equal(ours[f"_{key}"], mask), key
    a, b = np.asarray(ours[key])[mask], np.asarray(theirs[key])[mask]
    assert a.tolist() == b.tolist(), key


def _infos_equal(ours, theirs):
    for key in theirs:
        if key.startswith("_") or key == "cost":
            continue
        assert key in ours, key
        if key == "final_obs":
            assert np.array_equal(ours["_final_obs"], theirs["_final_obs"])
            for i in np.flatnonzero(theirs["_final_obs"]):
                assert np.array_equal(ours[key][i], theirs[key][i])
        elif isinstance(theirs[key], dict):
            assert np.array_equal(ours[f"_{key}"], theirs[f"_{key}"]), key
            _infos_equal(ours[key], theirs[key])
        else:
            _masked_equal(ours, theirs, key)
    extra = {k for k in ours if not k.startswith("_")} - set(theirs) - {"cost"}
    assert not extra, f"keys SyncVectorEnv does not have: {extra}"


@pytest.mark.parametrize("mode", list(AutoresetMode))
@pytest.mark.parametrize("scenario", ["crossing", "random"])
def test_matches_gymnasium_sync_vector_env(mode, scenario):
    kw = {"termination": {"episode_s": 1.0}}  # 30-step episodes: many ends and resets
    ours = cppo.make_vec(N, scenario, autoreset_mode=mode, **kw)
    theirs = SyncVectorEnv([lambda: cppo.make(scenario, **kw) for _ in range(N)],
                           autoreset_mode=mode)
    assert ours.metadata["autoreset_mode"] == mode
    assert ours.single_observation_space == theirs.single_observation_space
    assert ours.single_action_space == theirs.single_action_space
    assert ours.observation_space == theirs.observation_space
    assert ours.action_space == theirs.action_space
    o1, i1 = ours.reset(seed=11)
    o2, i2 = theirs.reset(seed=11)
    assert np.array_equal(o1, o2)
    _infos_equal(i1, i2)
    rng = np.random.default_rng(0)
    ends = 0
    for t in range(100):
        act = rng.uniform(-1, 1, (N, 4)).astype(np.float32)
        s1, s2 = ours.step(act), theirs.step(act)
        for a, b in zip(s1[:4], s2[:4]):
            assert np.array_equal(a, b), t
        assert s1[1].dtype == np.float64 and s1[2].dtype == np.bool_
        _infos_equal(s1[4], s2[4])
        # The cost is a per-step channel like the reward: always valid, and it equals the
        # single envs' info["cost"] wherever they report it.
        c = s1[4]["cost"]
        assert s1[4]["_cost"].all() and c.dtype == np.float64
        for src in (s2[4], s2[4].get("final_info", {})):
            if "cost" in src:
                m = src["_cost"]
                assert np.array_equal(c[m], src["cost"][m])
        ends += int((s1[2] | s1[3]).sum())
        if mode == AutoresetMode.DISABLED and (s1[2] | s1[3]).any():
            # The user restarts ended sub-environments (Gymnasium requires it).
            mask = s1[2] | s1[3]
            o1, i1 = ours.reset(options={"reset_mask": mask})
            o2, i2 = theirs.reset(options={"reset_mask": mask})
            assert np.array_equal(o1, o2)
            _infos_equal(i1, i2)
    assert ends >= N, "the run covered episode ends"


def test_make_vec_is_registered_and_equals_single_envs():
    venv = gym.make_vec("Cppo-Random-v0", num_envs=3, vectorization_mode="vector_entry_point")
    assert isinstance(venv.unwrapped, cppo.CppoVectorEnv)
    singles = [cppo.make("random") for _ in range(3)]
    obs, _ = venv.reset(seed=[4, 9, 2])
    for env, seed, row in zip(singles, [4, 9, 2], obs):
        assert np.array_equal(env.reset(seed=seed)[0], row)


def test_bad_arguments():
    with pytest.raises(ValueError, match="autoreset_mode"):
        cppo.make_vec(2, autoreset_mode="sometimes")
    with pytest.raises(ValueError, match="num_envs"):
        cppo.make_vec(0)
    venv = cppo.make_vec(3)
    venv.reset(seed=0)
    with pytest.raises(ValueError):
        venv.step(np.zeros((2, 4), np.float32))
    with pytest.raises(ValueError, match="reset_mask"):
        venv.reset(options={"reset_mask": np.zeros(3, bool)})


@pytest.mark.parametrize("clone", [copy.deepcopy, lambda e: pickle.loads(pickle.dumps(e))])
def test_vector_copies_continue_exactly(clone):
    venv = cppo.make_vec(4, "random", termination={"episode_s": 0.5})
    venv.reset(seed=5)
    rng = np.random.default_rng(2)
    for _ in range(7):
        venv.step(rng.uniform(-1, 1, (4, 4)).astype(np.float32))
    twin = clone(venv)
    for _ in range(40):
        act = rng.uniform(-1, 1, (4, 4)).astype(np.float32)
        a, b = venv.step(act), twin.step(act)
        for x, y in zip(a[:4], b[:4]):
            assert np.array_equal(x, y)


def test_actions_of_other_dtypes_and_layouts():
    venv = cppo.make_vec(4)
    venv.reset(seed=1)
    twin = copy.deepcopy(venv)
    act = np.random.default_rng(3).uniform(-1, 1, (4, 4))
    a = venv.step(act)  # float64, cast to float32
    b = twin.step(np.asfortranarray(act.astype(np.float32)))  # not C-contiguous
    assert np.array_equal(a[0], b[0])
