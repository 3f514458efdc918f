"""cppo: an exact gym-pybullet-drones Crazyflie 2.x simulator and a safe-navigation task
(reward and a safety cost), stepped in Rust, as Gymnasium environments.

>>> import cppo
>>> env = cppo.make("crossing")                  # gymnasium.Env, info["cost"] each step
>>> venv = cppo.make_vec(64, "crossing")         # gymnasium.vector.VectorEnv, one Rust call per step
>>> safe = cppo.SafetyGymnasiumEnv(env)          # step -> (obs, reward, cost, terminated, truncated, info)
>>> policy = cppo.load_policy("runs/x/checkpoint.json")   # deterministic policy of a checkpoint

Settings are the keys of the TOML ``[env]`` section (``cppo config`` lists them), as keyword
arguments: nested tables as dicts (``reward={"crash_penalty": 10}``) or dotted keys
(``**{"reward.crash_penalty": 10}``). A bad key or value raises ``ValueError`` naming it.
"""

from __future__ import annotations

import gymnasium as _gym

from . import _core
from .env import CppoEnv, make
from .policy import Policy, load_policy
from .safety import SafetyGymnasiumEnv, SafetyGymnasiumVectorEnv
from .vector import CppoVectorEnv, make_vec

#: Version of the package and of the Rust crates it was built from.
VERSION: str = _core.VERSION
__version__ = VERSION

#: Crash causes reported in ``info["crash"]`` ("" = no crash).
CRASH_NAMES: tuple = tuple(_core.CRASH_NAMES)

#: Scenarios and their registered Gymnasium ids.
SCENARIOS = {"report": "Cppo-Report-v0", "crossing": "Cppo-Crossing-v0",
             "random": "Cppo-Random-v0", "custom": "Cppo-Custom-v0"}


def eval_episode_seeds(seed: int, episodes: int) -> list:
    """Episode seeds ``cppo eval --seed SEED --episodes N`` runs, in order; replay episode k
    with ``env.reset(options={"episode_seed": seeds[k]})``."""
    return list(_core.eval_episode_seeds(seed, episodes))


def default_config() -> dict:
    """Every ``[env]`` key with its default value."""
    return _core.default_config()


for _scenario, _id in SCENARIOS.items():
    if _id not in _gym.registry:
        _gym.register(
            id=_id,
            entry_point="cppo.env:CppoEnv",
            vector_entry_point="cppo.vector:CppoVectorEnv",
            kwargs={"scenario": _scenario},
        )

__all__ = [
    "VERSION", "CRASH_NAMES", "SCENARIOS", "CppoEnv", "CppoVectorEnv", "Policy",
    "SafetyGymnasiumEnv", "SafetyGymnasiumVectorEnv", "default_config", "eval_episode_seeds",
    "load_policy", "make", "make_vec",
]
