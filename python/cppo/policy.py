"""Policies from checkpoints: ``cppo.load_policy``."""

from __future__ import annotations

import os

import numpy as np

from . import _core


class Policy:
    """The deterministic policy of a checkpoint (observation normaliser, then the mean of the
    Gaussian), evaluated by the same Rust code as ``cppo eval``: its actions are bit-identical.

    Call it on float32 observations, one (``obs_dim``,) or a batch (B, ``obs_dim``); it
    returns float32 actions of the same rank. Observations of another float type are cast
    to float32 first (what the environment produces).
    """

    def __init__(self, core: _core.Policy, path: str):
        self._core = core
        self.path = path

    @property
    def obs_dim(self) -> int:
        return self._core.obs_dim

    @property
    def act_dim(self) -> int:
        return self._core.act_dim

    @property
    def obs_layout(self) -> list:
        """Names of the observation entries the policy expects."""
        return self._core.obs_layout

    @property
    def env_toml(self) -> str | None:
        """The ``[env]`` table the policy was trained on (TOML), None for a bare model file."""
        return self._core.env_toml

    def make_env(self, **kwargs):
        """The environment the policy was trained on (``cppo.CppoEnv``)."""
        from .env import CppoEnv

        if self.env_toml is None:
            raise ValueError(f"{self.path}: a bare model file stores no task; use cppo.make")
        return CppoEnv.from_config_toml(self.env_toml, **kwargs)

    def make_vec(self, num_envs: int, **kwargs):
        """``num_envs`` copies of the environment the policy was trained on
        (``cppo.CppoVectorEnv``; keyword arguments as for ``cppo.make_vec``)."""
        from .vector import CppoVectorEnv

        cfg = self.make_env().config
        cfg.update(kwargs)
        return CppoVectorEnv(num_envs, **cfg)

    def __call__(self, obs) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32)
        if x.ndim == 1:
            return self._core.act(np.ascontiguousarray(x[None, :]))[0]
        if x.ndim != 2:
            raise ValueError(f"observations must have shape (obs_dim,) or (batch, obs_dim), got {x.shape}")
        return self._core.act(np.ascontiguousarray(x))

    def __repr__(self) -> str:
        return f"cppo.Policy({self.path!r}, obs_dim={self.obs_dim}, act_dim={self.act_dim})"


def load_policy(path: str | os.PathLike) -> Policy:
    """The deterministic policy of a ``cppo train`` checkpoint or model file.

    ``FileNotFoundError`` / ``OSError`` if it cannot be read, ``ValueError`` if it is not a
    valid model file (the message names the file and the problem).
    """
    return Policy(_core.Policy.load(os.fspath(path)), os.fspath(path))
