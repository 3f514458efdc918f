"""Train Stable-Baselines3 PPO on cppo's `crossing` task, vectorised in Rust, and evaluate it.

Not run in CI (it needs torch):

    pip install ./python stable-baselines3
    python python/examples/sb3_ppo.py --timesteps 300000 --envs 16

SB3 has its own VecEnv interface (step_async/step_wait, a list of info dicts,
`terminal_observation`, `TimeLimit.truncated`); `CppoSB3VecEnv` below implements it over
`cppo.make_vec(..., autoreset_mode="same_step")`, so all environments step in one Rust call
(SB3's DummyVecEnv would loop over them in Python). Costs reach SB3 as `info["cost"]`; the
callback logs the episode cost next to SB3's episode return. PPO itself ignores the cost: for a
constrained method use cppo's own CPPO (`cppo train`) or OmniSafe (see the README).
"""

import argparse

import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv

import cppo


class CppoSB3VecEnv(VecEnv):
    """cppo's vector env as an SB3 VecEnv (SAME_STEP autoreset: SB3's convention)."""

    def __init__(self, num_envs: int, scenario: str = "crossing", seed: int = 0, **overrides):
        self.venv = cppo.make_vec(num_envs, scenario, autoreset_mode="same_step", **overrides)
        super().__init__(num_envs, self.venv.single_observation_space,
                         self.venv.single_action_space)
        self._base_seed = seed
        self._first_reset = True
        self._actions = None

    def reset(self):
        seeds = list(self._seeds) if any(s is not None for s in self._seeds) else None
        if seeds is None and self._first_reset:
            seeds = [self._base_seed + i for i in range(self.num_envs)]
        self._first_reset = False
        obs, _ = self.venv.reset(seed=seeds)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions):
        self._actions = np.asarray(actions, dtype=np.float32)

    def step_wait(self):
        obs, rewards, term, trunc, info = self.venv.step(self._actions)
        dones = term | trunc
        infos = [{"cost": float(c)} for c in info["cost"]]
        if dones.any():
            final = info["final_info"]
            for i in np.flatnonzero(dones):
                infos[i]["terminal_observation"] = info["final_obs"][i]
                infos[i]["TimeLimit.truncated"] = bool(trunc[i] and not term[i])
                infos[i]["crash"] = str(final["crash"][i])
                # SB3's Monitor format, so that ep_rew_mean / ep_len_mean are logged.
                ep = final["episode"]
                infos[i]["episode"] = {"r": float(ep["r"][i]), "l": int(ep["l"][i]), "t": 0.0,
                                       "c": float(ep["c"][i]), "goal": bool(ep["goal"][i])}
        return obs, rewards.astype(np.float32), dones, infos

    def close(self):
        self.venv.close()

    def get_attr(self, attr_name, indices=None):
        return [getattr(self.venv, attr_name)] * len(self._get_indices(indices))

    def set_attr(self, attr_name, value, indices=None):
        raise AttributeError("cppo sub-environments have no settable attributes")

    def env_method(self, method_name, *args, indices=None, **kwargs):
        raise AttributeError(f"cppo sub-environments have no method {method_name!r}")

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * len(self._get_indices(indices))

    def _get_indices(self, indices):
        if indices is None:
            return range(self.num_envs)
        return [indices] if isinstance(indices, int) else indices


class CostLogger(BaseCallback):
    """Logs the mean episode cost, goal and crash rates of finished episodes."""

    def __init__(self):
        super().__init__()
        self.costs, self.goals, self.crashes = [], [], []

    def _on_step(self) -> bool:
        for info in self.locals["infos"]:
            if "episode" in info:
                self.costs.append(info["episode"]["c"])
                self.goals.append(info["episode"]["goal"])
                self.crashes.append(bool(info.get("crash")))
        return True

    def _on_rollout_end(self) -> None:
        if self.costs:
            self.logger.record("rollout/ep_cost_mean", float(np.mean(self.costs)))
            self.logger.record("rollout/goal_rate", float(np.mean(self.goals)))
            self.logger.record("rollout/crash_rate", float(np.mean(self.crashes)))
            self.costs, self.goals, self.crashes = [], [], []


def evaluate(model, episodes: int, seed: int):
    env = cppo.make("crossing")
    env.reset(seed=seed)
    returns, costs, goals = [], [], []
    for _ in range(episodes):
        obs, _ = env.reset()
        while True:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, term, trunc, info = env.step(action)
            if term or trunc:
                returns.append(info["episode"]["r"])
                costs.append(info["episode"]["c"])
                goals.append(info["episode"]["goal"])
                break
    print(f"evaluation over {episodes} episodes (seed {seed}): return {np.mean(returns):.2f}, "
          f"cost {np.mean(costs):.2f}, goal rate {np.mean(goals):.2f}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--timesteps", type=int, default=300_000)
    ap.add_argument("--envs", type=int, default=16)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="sb3_ppo_crossing")
    a = ap.parse_args()
    env = CppoSB3VecEnv(a.envs, "crossing", seed=a.seed)
    model = PPO("MlpPolicy", env, n_steps=256, batch_size=512, n_epochs=10, gamma=0.99,
                seed=a.seed, verbose=1)
    model.learn(total_timesteps=a.timesteps, callback=CostLogger())
    model.save(a.out)
    evaluate(model, episodes=50, seed=1_000_000 + a.seed)


if __name__ == "__main__":
    main()
