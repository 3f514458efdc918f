"""The single environment: ``cppo.make`` / ``CppoEnv``."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import _core

_CRASH = tuple(_core.CRASH_NAMES)


class CppoEnv(gym.Env):
    """The cppo navigation task as a ``gymnasium.Env``.

    Observations are float32 (layout in ``obs_layout``), actions a ∈ [-1, 1]^4 (clipped).
    ``step`` returns ``(obs, reward, terminated, truncated, info)`` with ``info["cost"]`` (the
    safety cost of the step), ``info["crash"]`` ("" or the cause), ``info["clearance"]`` (m to
    the nearest obstacle surface), ``info["goal_reached"]``, ``info["goal_distance"]``, and on
    the last step of an episode ``info["episode"]`` = {"r": return, "c": cost, "l": length,
    "goal": reached, "min_clearance": m}. Terminated (goal, crash) and truncated (time limit)
    are kept apart.

    Seeding: ``reset(seed=s)`` restarts the episode-seed stream (stream 0 of ``s``); each
    reset draws the next episode seed, and an episode (layout, start noise) is a pure function
    of it. ``reset(options={"episode_seed": k})`` plays episode ``k`` exactly (see
    ``cppo.eval_episode_seeds`` to replay ``cppo eval``). ``reset_info["episode_seed"]`` tells
    which one was played.
    """

    metadata = {"render_modes": ["ansi"], "render_fps": 30}

    def __init__(self, scenario: str = "crossing", render_mode: str | None = None,
                 **overrides: Any):
        overrides["scenario"] = scenario
        self._core = _core.NavCore(**overrides)
        self._init_spaces()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode: {render_mode!r} is not one of {self.metadata['render_modes']}")
        self.render_mode = render_mode

    @classmethod
    def from_config_toml(cls, text: str, render_mode: str | None = None) -> "CppoEnv":
        """An environment from the TOML text of an ``[env]`` table (e.g. ``Policy.env_toml``)."""
        env = cls.__new__(cls)
        env._core = _core.NavCore.from_toml(text)
        env._init_spaces()
        env.render_mode = render_mode
        return env

    def _init_spaces(self) -> None:
        low, high = self._core.obs_bounds()
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (_core.ACT_DIM,), dtype=np.float32)
        self.metadata = dict(self.metadata, render_fps=self.config["ctrl_hz"])
        self._seeded = False

    @property
    def config(self) -> dict:
        """The resolved ``[env]`` settings."""
        return self._core.config()

    @property
    def obs_layout(self) -> list:
        """Names of the observation entries, in order."""
        return self._core.obs_layout()

    @property
    def horizon(self) -> int:
        """Episode length limit, control steps."""
        return self._core.horizon

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._core.seed(int(seed))
        elif not self._seeded:
            # Unseeded, as in Gymnasium: a seed from the environment's np_random.
            self._core.seed(int(self.np_random.integers(0, 2**63)))
        self._seeded = True
        episode_seed = None
        if options:
            unknown = set(options) - {"episode_seed"}
            if unknown:
                raise ValueError(f"reset options: unknown {sorted(unknown)}, expected 'episode_seed'")
            episode_seed = options.get("episode_seed")
            if episode_seed is not None:
                episode_seed = int(episode_seed)
        obs, s = self._core.reset(episode_seed)
        return obs, {"episode_seed": np.uint64(s)}

    def step(self, action):
        if type(action) is not np.ndarray or action.dtype != np.float32 or action.ndim != 1:
            action = np.asarray(action, dtype=np.float32).reshape(-1)
        obs, r, term, trunc, cost, goal, crash, clr, gd, ep = self._core.step(action)
        info = {"cost": cost, "crash": _CRASH[crash], "clearance": clr,
                "goal_reached": goal, "goal_distance": gd}
        if ep is not None:
            info["episode"] = {"r": ep[0], "c": ep[1], "l": ep[2], "goal": ep[3],
                               "min_clearance": ep[4]}
        return obs, r, term, trunc, info

    def drone_state(self) -> dict:
        """The drone's full float64 state (position, quaternion, rpy, velocity,
        angular_velocity, rpm)."""
        return self._core.drone_state()

    def layout(self) -> dict:
        """Start, goal and obstacles of the current episode."""
        return self._core.layout()

    def render(self):
        if self.render_mode != "ansi":
            return None
        s = self._core.drone_state()
        lay = self._core.layout()
        p = ", ".join(f"{v:+.3f}" for v in s["position"])
        g = ", ".join(f"{v:+.3f}" for v in lay["goal"])
        return f"pos ({p}) goal ({g}) obstacles {len(lay['obstacles'])}"


def make(scenario: str = "crossing", **overrides: Any) -> CppoEnv:
    """A ``gymnasium.Env`` of the task; keyword arguments are ``[env]`` keys."""
    return CppoEnv(scenario=scenario, **overrides)
