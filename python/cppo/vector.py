"""The vector environment: ``cppo.make_vec`` / ``CppoVectorEnv``."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import _core

_CRASH = np.array(_core.CRASH_NAMES)
_MODES = {AutoresetMode.NEXT_STEP: "next_step", AutoresetMode.SAME_STEP: "same_step",
          AutoresetMode.DISABLED: "disabled"}


def _mode(m) -> AutoresetMode:
    if isinstance(m, AutoresetMode):
        return m
    for mode, name in _MODES.items():
        if m in (name, mode.value, mode.name):
            return mode
    raise ValueError(f"autoreset_mode: unknown mode {m!r}, expected one of "
                     f"{[n for n in _MODES.values()]} or a gymnasium.vector.AutoresetMode")


class CppoVectorEnv(VectorEnv):
    """``num_envs`` copies of the task stepped together in Rust (one call per batch, numpy
    arrays in and out, the GIL released), a ``gymnasium.vector.VectorEnv``.

    ``metadata["autoreset_mode"]`` is NEXT_STEP (default: an ended sub-environment restarts
    on the next ``step``, whose action for it is ignored and whose reward and cost for it are
    0), SAME_STEP (it restarts at once; its last observation is in ``infos["final_obs"]`` and
    its last info in ``infos["final_info"]``) or DISABLED (restart it with
    ``reset(options={"reset_mask": mask})``). Infos follow Gymnasium's vector layout (``key``
    array and ``_key`` mask) and equal those of ``gymnasium.vector.SyncVectorEnv`` over
    ``cppo.make`` environments, with one deliberate difference: ``infos["cost"]`` is a per-step
    channel like the reward, valid for every sub-environment on every step (its ``_cost`` mask
    is all true), so that SAME_STEP loses no final-step cost; SAME_STEP also keeps it in
    ``final_info``.

    Seeding as in Gymnasium: ``reset(seed=s)`` seeds sub-environment i with ``s + i``, a list
    seeds each; sub-environment i then plays exactly the episodes of ``cppo.make`` reset with
    that seed.
    """

    def __init__(self, num_envs: int, scenario: str = "crossing",
                 autoreset_mode: Any = AutoresetMode.NEXT_STEP, render_mode: str | None = None,
                 **overrides: Any):
        mode = _mode(autoreset_mode)
        overrides["scenario"] = scenario
        self._core = _core.VecCore(int(num_envs), _MODES[mode], **overrides)
        self.num_envs = self._core.num_envs
        low, high = self._core.obs_bounds()
        self.single_observation_space = spaces.Box(low, high, dtype=np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, (_core.ACT_DIM,), dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.metadata = {"autoreset_mode": mode, "render_modes": []}
        self.render_mode = render_mode
        self._same_step = mode == AutoresetMode.SAME_STEP
        self._all = np.ones(self.num_envs, dtype=np.bool_)
        self._no_crash = _CRASH[np.zeros(self.num_envs, dtype=np.intp)]
        self._seeded = False

    @property
    def config(self) -> dict:
        """The resolved ``[env]`` settings."""
        return _core.NavCore.from_toml(self._core.config_toml()).config()

    def reset(self, *, seed: int | list | None = None, options: dict | None = None):
        # Gymnasium seeds the vector env's own np_random from an int seed only.
        super().reset(seed=int(seed) if isinstance(seed, (int, np.integer)) else None)
        n = self.num_envs
        if seed is None:
            if self._seeded:
                seeds = None
            else:
                # Unseeded, as in Gymnasium: seeds from np_random.
                seeds = [int(s) for s in self.np_random.integers(0, 2**63, size=n)]
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = [None if s is None else int(s) for s in seed]
            if len(seeds) != n:
                raise ValueError(f"seed: {len(seeds)} seeds for num_envs={n}")
        self._seeded = True
        mask = None
        if options:
            unknown = set(options) - {"reset_mask"}
            if unknown:
                raise ValueError(f"reset options: unknown {sorted(unknown)}, expected 'reset_mask'")
            mask = options.get("reset_mask")
            if mask is not None:
                if not isinstance(mask, np.ndarray) or mask.dtype != np.bool_ or mask.shape != (n,):
                    raise ValueError(f"options['reset_mask'] must be a numpy bool array of shape ({n},)")
                if not mask.any():
                    raise ValueError("options['reset_mask'] must contain at least one True value")
        obs, episode_seeds = self._core.reset(seeds, None if mask is None else mask.tolist())
        done = self._all if mask is None else mask.copy()
        return obs, {"episode_seed": episode_seeds, "_episode_seed": done}

    def step(self, actions):
        if (type(actions) is not np.ndarray or actions.dtype != np.float32
                or actions.ndim != 2):
            actions = np.asarray(actions, dtype=np.float32).reshape(self.num_envs, -1)
        # Few arrays from Rust, rows taken as views: the per-call cost is a few microseconds.
        (obs, values, flags, crash, any_end,
         (final_obs, totals, reset_seeds)) = self._core.step(actions)
        rew, cost, clr, gd = values
        term, trunc, goal, auto, ended, valid, reported_end = flags
        names = self._no_crash.copy() if crash is None else _CRASH[crash]
        infos = _step_infos(names, goal, clr, gd, totals if any_end else None, reported_end,
                            valid)
        infos["cost"], infos["_cost"] = cost, self._all
        if reset_seeds is not None:
            started = ended if self._same_step else auto
            infos["episode_seed"], infos["_episode_seed"] = reset_seeds, started
        if final_obs is not None:
            fo = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(ended):
                fo[i] = final_obs[i]
            infos["final_obs"], infos["_final_obs"] = fo, ended
            final_info = _step_infos(names, goal, clr, gd, totals, ended, ended)
            final_info["cost"], final_info["_cost"] = cost, ended
            infos["final_info"], infos["_final_info"] = final_info, ended
        return obs, rew, term, trunc, infos

    def _step_repeat(self, actions: np.ndarray, steps: int) -> None:
        """Benchmark baseline: ``steps`` steps cycling through ``actions`` (K × N × 4),
        entirely in Rust, no Python objects per step."""
        a = np.ascontiguousarray(actions, dtype=np.float32).reshape(-1, _core.ACT_DIM)
        self._core._step_repeat(a, int(steps))

    def close_extras(self, **kwargs: Any) -> None:
        pass


def _step_infos(names, goal, clr, gd, totals, ended, mask) -> dict:
    """The step's info dict over ``mask``; with ``totals``, the episode totals of ``ended``
    (the episodes that ended and are reported under ``mask``: at least one)."""
    info = {"crash": names, "_crash": mask, "clearance": clr, "_clearance": mask,
            "goal_reached": goal, "_goal_reached": mask, "goal_distance": gd,
            "_goal_distance": mask}
    if totals is not None:
        r, c, length, g, mc = totals
        info["episode"] = {"r": r, "_r": ended, "c": c, "_c": ended, "l": length, "_l": ended,
                           "goal": g, "_goal": ended, "min_clearance": mc,
                           "_min_clearance": ended}
        info["_episode"] = ended
    return info


def make_vec(num_envs: int, scenario: str = "crossing",
             autoreset_mode: Any = AutoresetMode.NEXT_STEP, **overrides: Any) -> CppoVectorEnv:
    """A ``gymnasium.vector.VectorEnv`` of ``num_envs`` copies of the task; keyword
    arguments are ``[env]`` keys."""
    return CppoVectorEnv(num_envs, scenario=scenario, autoreset_mode=autoreset_mode, **overrides)
