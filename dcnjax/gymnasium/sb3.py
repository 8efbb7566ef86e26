"""φ_DCN shaping of a Stable-Baselines3 ``VecEnv``: one transition graph for all its envs.

    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from dcnjax.gymnasium import DelayedReward, SB3VecDCNShaping

    venv = SB3VecDCNShaping(make_vec_env("Hopper-v5", n_envs=8, wrapper_class=DelayedReward,
                                         wrapper_kwargs={"delay": 20}), gamma=0.99, fit_every=256)
    PPO("MlpPolicy", venv, gamma=0.99, n_steps=256).learn(1_000_000)

SB3's vector envs reset an env in the step that ends its episode: ``dones`` is termination or
truncation, ``infos[i]["TimeLimit.truncated"]`` tells a truncation, and the step's true
successor is ``infos[i]["terminal_observation"]``; the observation returned is already the new
episode's first. The wrapper reads them so: F = γΦ(s') − Φ(s) with s' the true successor,
Φ(s') = 0 at a termination, kept at a truncation. ``infos[i]["env_reward"]`` is r and
``infos[i]["shaping_reward"]`` F. SB3's ``Monitor`` inside each env (``make_vec_env`` adds it)
logs the env's own, unshaped reward; a ``VecMonitor`` outside this wrapper would log r + F.

Imported only by :data:`dcnjax.gymnasium.SB3VecDCNShaping` (SB3 is an optional dependency).
"""

from __future__ import annotations

import numpy as np

from dcnjax import extras

extras.require("sb3", "dcnjax.gymnasium.sb3 (the Stable-Baselines3 wrapper)", "stable_baselines3")

from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper  # noqa: E402

from dcnjax.gymnasium.wrappers import GraphShaper, vector_obs_dim
from dcnjax.shaping import ShapingConfig


class SB3VecDCNShaping(VecEnvWrapper):
    """``rewards + F`` for every env of an SB3 ``VecEnv``, F from one :class:`GraphShaper` fed by
    all of them (``fit_every`` steps of every env per fit: with PPO, its ``n_steps``). The keyword
    arguments are :class:`GraphShaper`'s; ``shaper`` is it."""

    def __init__(self, venv: VecEnv, config: ShapingConfig | None = None, **kwargs):
        super().__init__(venv)
        self.shaper = GraphShaper(vector_obs_dim(venv.observation_space), venv.num_envs, config, **kwargs)
        self._obs: np.ndarray | None = None

    def reset(self) -> np.ndarray:
        obs = self.venv.reset()
        self.shaper.end_episodes()
        self._obs = np.array(obs, np.float32)
        return obs

    def step_wait(self):
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        obs, rewards, dones, infos = self.venv.step_wait()
        next_obs = np.array(obs, np.float32)
        truncated = np.array([bool(info.get("TimeLimit.truncated", False)) for info in infos]) & dones
        for i in np.flatnonzero(dones):
            next_obs[i] = infos[i]["terminal_observation"]
        F = self.shaper.step(self._obs, next_obs, rewards, dones & ~truncated, truncated)
        self._obs = np.array(obs, np.float32)
        for info, r, f in zip(infos, rewards, F):
            info["env_reward"], info["shaping_reward"] = float(r), float(f)
        return obs, (rewards + F).astype(np.float32), dones, infos
