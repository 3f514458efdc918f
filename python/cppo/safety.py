"""Safety-Gymnasium's API: ``step`` returns the cost as its own value.

Safety-Gymnasium and OmniSafe use ``(obs, reward, cost, terminated, truncated, info)``; these
wrappers give that over ``cppo.make`` / ``cppo.make_vec`` (the cost stays in ``info["cost"]``
too).
"""

from __future__ import annotations

import gymnasium as gym
from gymnasium.vector import VectorWrapper


class SafetyGymnasiumEnv(gym.Wrapper):
    """``step`` → ``(obs, reward, cost, terminated, truncated, info)``."""

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, info["cost"], terminated, truncated, info


class SafetyGymnasiumVectorEnv(VectorWrapper):
    """``step`` → ``(obs, rewards, costs, terminations, truncations, infos)``, batched."""

    def step(self, actions):
        obs, rewards, terminations, truncations, infos = self.env.step(actions)
        return obs, rewards, infos["cost"], terminations, truncations, infos
