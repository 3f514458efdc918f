"""cppo.make: Gymnasium's env checker, settings and their errors, seeding, copies, panics."""

import copy
import importlib.metadata
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import cppo

SCENARIOS = ["report", "crossing", "random", "custom"]


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_gymnasium_env_checker_passes(scenario):
    with warnings.catch_warnings():
        # Positions and velocities are unbounded: Box bounds of ±inf are the true ones.
        warnings.filterwarnings("ignore", message=".*infinity.*")
        # cppo.make has no registry spec; the gym.make call below checks the render modes.
        warnings.filterwarnings("ignore", message=".*alternative render modes.*")
        check_env(cppo.make(scenario), skip_render_check=False)
        check_env(gym.make(cppo.SCENARIOS[scenario]).unwrapped)


def test_spaces_have_the_true_bounds():
    env = cppo.make("crossing", obs={"last_actions": 2})
    names = env.obs_layout
    low, high = env.observation_space.low, env.observation_space.high
    assert len(names) == env.observation_space.shape[0] == 12 + 3 + 18 + 8
    assert high[names.index("pitch")] == np.float32(np.pi / 2)
    assert (low[names.index("obst0_present")], high[names.index("obst0_present")]) == (0, 1)
    assert high[names.index("act_t-1_0")] == 1 and low[names.index("act_t-2_3")] == -1
    assert np.isinf(high[names.index("vx")])
    assert env.action_space == gym.spaces.Box(-1, 1, (4,), np.float32)


def test_step_info_has_the_cost_channel():
    env = cppo.make("crossing", start_noise={"pos": 0, "rpy": 0, "vel": 0})
    env.reset(seed=0)
    # Full thrust on the two rotors of one side: the drone flips and crashes.
    infos = []
    while True:
        _, r, term, trunc, info = env.step(np.array([1, -1, -1, 1], np.float32))
        infos.append(info)
        if term or trunc:
            break
    assert isinstance(r, float) and set(infos[0]) >= {
        "cost", "crash", "clearance", "goal_reached", "goal_distance"}
    assert infos[-1]["crash"] in cppo.CRASH_NAMES[1:]
    assert all(i["crash"] == "" for i in infos[:-1])
    ep = infos[-1]["episode"]
    assert ep["l"] == len(infos) and ep["c"] == sum(i["cost"] for i in infos)
    # Hovering 0.8 m from the sphere: no cost; the straight line through it: cost.
    env.reset(seed=0)
    assert env.step(np.zeros(4, np.float32))[4]["cost"] == 0.0
    near = cppo.make("custom", custom={"start": [0, 0, 1], "goal": [1, 0, 1], "obstacles": [
        {"kind": "sphere", "center": [0.3, 0, 1], "radius": 0.1}]}, start_noise={"pos": 0})
    near.reset(seed=0)
    assert near.step(np.zeros(4, np.float32))[4]["cost"] == 1.0


def test_safety_gymnasium_wrapper_returns_six_values():
    env = cppo.SafetyGymnasiumEnv(cppo.make("crossing"))
    env.reset(seed=1)
    obs, reward, cost, term, trunc, info = env.step(env.action_space.sample())
    assert cost == info["cost"] and obs.shape == env.observation_space.shape
    venv = cppo.SafetyGymnasiumVectorEnv(cppo.make_vec(3))
    venv.reset(seed=1)
    out = venv.step(venv.action_space.sample())
    assert len(out) == 6 and np.array_equal(out[2], out[5]["cost"])


@pytest.mark.parametrize("kwargs, key", [
    ({"bogus": 1}, "env.bogus: unknown key"),
    ({"reward": {"crash_penalti": 1.0}}, "env.reward.crash_penalti: unknown key"),
    ({"reward.crash_penalti": 1.0}, "env.reward.crash_penalti: unknown key"),
    ({"action_scale": 2.0}, "env.action_scale: got 2, expected"),
    ({"action_scale": "big"}, "env.action_scale:"),
    ({"pyb_hz": -1}, "env.pyb_hz:"),
    ({"ctrl_hz": 7}, "env.ctrl_hz: got 7, expected a rate > 0 that divides env.pyb_hz"),
    ({"physics": "warp"}, "env.physics: got \"warp\", expected one of"),
    ({"reward": {"w_exp": float("nan")}}, "env.reward.w_exp: got NaN, expected"),
    ({"cost": {"kind": "huge"}}, "env.cost.kind:"),
    ({"obs": {"nearest_obstacles": 9}}, "env.obs.nearest_obstacles: got 9, expected"),
    ({"reward": {"w_exp": object()}}, "env.reward.w_exp: unsupported value"),
])
def test_bad_settings_raise_value_error_naming_the_key(kwargs, key):
    with pytest.raises(ValueError) as e:
        cppo.make("crossing", **kwargs)
    assert str(e.value).startswith(key), str(e.value)
    with pytest.raises(ValueError):
        cppo.make_vec(2, **kwargs)


def test_bad_scenario_and_calls():
    with pytest.raises(ValueError, match="env.scenario"):
        cppo.make("maze")
    env = cppo.make()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action has 3 entries"):
        env.step(np.zeros(3, np.float32))
    with pytest.raises(ValueError, match="reset options"):
        env.reset(options={"episode_sed": 3})


def test_settings_are_the_toml_keys():
    d = cppo.default_config()
    env = cppo.make("random", **{"reward.goal_bonus": 2, "termination": {"episode_s": 4}},
                    action_scale=np.float64(0.1))
    c = env.config
    assert set(c) == set(d)
    assert (c["scenario"], c["reward"]["goal_bonus"], c["action_scale"]) == ("random", 2.0, 0.1)
    assert c["reward"]["w_exp"] == d["reward"]["w_exp"] and env.horizon == 120
    # A resolved configuration passes back as keyword arguments unchanged.
    assert cppo.make(**c).config == c


def test_new_task_options_reach_python():
    # The velocity mode flies: a zero command hovers near the start, in the gym contract.
    env = cppo.make("crossing", action="velocity", velocity_limit=1.0)
    assert env.config["action"] == "velocity" and env.config["velocity_limit"] == 1.0
    obs, _ = env.reset(seed=3)
    start = obs[:3].copy()
    for _ in range(60):
        obs, _, term, trunc, info = env.step(np.zeros(4, np.float32))
        assert not term and not info["crash"]
    assert np.abs(obs[:3] - start).max() < 0.05
    # The heading frame renames the turned entries; the goal line adds five.
    plain = cppo.make("random")
    env = cppo.make("random", obs={"frame": "heading", "goal_line": True})
    names = env.unwrapped.obs_layout
    assert names[6:9] == ["vx_h", "vy_h", "vz_h"] and "line_clearance" in names
    assert env.observation_space.shape[0] == plain.observation_space.shape[0] + 5
    with pytest.raises(ValueError, match="env.velocity_limit"):
        cppo.make("crossing", velocity_limit=0.0)
    with pytest.raises(ValueError, match="env.obs.frame"):
        cppo.make("crossing", obs={"frame": "body"})


def test_seeding_is_deterministic_and_replayable():
    a, b = cppo.make("random"), cppo.make("random")
    oa, ia = a.reset(seed=42)
    ob, ib = b.reset(seed=42)
    assert np.array_equal(oa, ob) and ia == ib
    a2, _ = a.reset()
    assert not np.array_equal(a2, oa), "the next episode has another layout"
    # Any episode replays from its episode seed alone.
    o, _ = cppo.make("random").reset(options={"episode_seed": int(ia["episode_seed"])})
    assert np.array_equal(o, oa)
    acts = np.random.default_rng(0).uniform(-1, 1, (50, 4)).astype(np.float32)
    for env in (a, b):
        env.reset(seed=7)
    for act in acts:
        sa, sb = a.step(act), b.step(act)
        assert np.array_equal(sa[0], sb[0]) and sa[1:] == sb[1:]


@pytest.mark.parametrize("clone", [copy.deepcopy, lambda e: pickle.loads(pickle.dumps(e))])
def test_copies_continue_exactly(clone):
    env = cppo.make("random", obs={"last_actions": 2})
    env.reset(seed=3)
    rng = np.random.default_rng(1)
    for _ in range(5):
        env.step(rng.uniform(-0.3, 0.3, 4).astype(np.float32))
    twin = clone(env)
    acts = rng.uniform(-0.3, 0.3, (300, 4)).astype(np.float32)
    for act in acts:
        x, y = env.step(act), twin.step(act)
        assert np.array_equal(x[0], y[0]) and x[1:] == y[1:]
        if x[2] or x[3]:
            assert np.array_equal(env.reset()[0], twin.reset()[0]), "same seed stream"


def test_rust_panic_becomes_a_python_exception():
    with pytest.raises(RuntimeError, match="internal error in cppo.*boom"):
        cppo._core._panic_for_tests("boom")
    # RuntimeError is an Exception (pyo3's PanicException is not).
    assert issubclass(RuntimeError, Exception)


def test_version_is_the_package_version():
    assert cppo.VERSION == cppo.__version__ == importlib.metadata.version("cppo")


def test_load_policy_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.json"):
        cppo.load_policy(tmp_path / "nope.json")
    bad = tmp_path / "bad.json"
    bad.write_text('{"format_version": 1, "obs_layout": []')
    with pytest.raises(ValueError, match="bad.json"):
        cppo.load_policy(bad)
