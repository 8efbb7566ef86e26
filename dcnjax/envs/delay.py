"""The reward delay (seed §5.1): the reward accumulated and paid every ``delay`` steps and at
an episode's end, one rule for every env family that applies it in the program (the MJX envs'
:class:`~dcnjax.envs.mujoco.DelayedRewardWrapper`, MinAtar's :mod:`dcnjax.envs.minatar`).

The counters live in a state's ``info`` (:data:`COUNTERS`) and restart after every payout, hence
with every episode; ``delay=1`` pays every step's reward as it comes.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

#: The fields of ``info`` the delay keeps: the reward accumulated since the last payout, and the
#: steps since it.
COUNTERS: tuple[str, str] = ("delay_reward", "delay_steps")


def start(zero: jax.Array) -> dict[str, jax.Array]:
    """The counters of a new episode, given a zero reward of its shape."""
    return {"delay_reward": zero, "delay_steps": jnp.zeros_like(zero, jnp.int32)}


def pay(info: dict, reward: jax.Array, done: jax.Array, delay: int) -> tuple[jax.Array, dict[str, jax.Array]]:
    """One step of the delay: ``(paid, counters)``, the reward paid this step (the accumulated
    sum every ``delay`` steps or when ``done``, else 0) and ``info``'s counters after it."""
    accumulated = info["delay_reward"] + reward
    steps = info["delay_steps"] + 1
    due = (steps >= delay) | (done > 0)
    counters = {"delay_reward": jnp.where(due, 0.0, accumulated), "delay_steps": jnp.where(due, 0, steps)}
    return jnp.where(due, accumulated, 0.0), counters
