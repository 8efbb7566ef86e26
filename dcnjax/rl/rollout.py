"""One batch of experience from auto-resetting on-device environments (Algorithm 1, line 3).

:func:`collect` steps ``num_envs`` Brax-style environments (``env.step(state, action)``, the
state's ``info`` carrying ``truncation``, ``true_reward`` and ``next_obs``: see
:func:`dcnjax.envs.mujoco.make_env`) for ``unroll_length`` steps in one ``lax.scan``, acting with an
:class:`~dcnjax.rl.policy.ActorCritic`. It keeps termination apart from truncation: a time
limit ends the episode (``done``) but is not ``terminated``, so values bootstrap across it.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
from flax import struct

from dcnjax.envs import brax_compat
from dcnjax.rl.policy import ActorCritic


@struct.dataclass
class Rollout:
    """One iteration's experience, time-major ``(unroll_length, num_envs, ...)``."""

    obs: jax.Array
    next_obs: jax.Array  # the true successor (terminal observation at episode ends)
    raw_action: jax.Array  # pre-tanh action, what the log-probability is of
    log_prob: jax.Array
    reward: jax.Array  # the (delayed) reward the env pays, before normalisation
    true_reward: jax.Array  # the undelayed reward of the same step (info['true_reward'])
    terminated: jax.Array
    done: jax.Array  # terminated or truncated


@struct.dataclass
class RunningReturns:
    """Each env's return of its current episode so far, ``(num_envs,)``: undelayed and delayed."""

    true: jax.Array
    delayed: jax.Array


@struct.dataclass
class FinishedEpisodes:
    """The episodes a batch finished: how many, and the sums of their returns."""

    count: jax.Array
    true_sum: jax.Array
    delayed_sum: jax.Array


def collect(
    env,
    actor: ActorCritic,
    params: Any,
    normalizer: Any,
    env_state: Any,
    running: RunningReturns,
    key: jax.Array,
    unroll_length: int,
    split: Callable[[Any], Any] = lambda tree: tree,
) -> tuple[Any, RunningReturns, FinishedEpisodes, Rollout]:
    """``unroll_length`` steps of every env under ``actor``; the auto-reset start states are
    drawn afresh for this batch. ``split`` places each step's arrays on the env mesh
    (:func:`dcnjax.rl.devices.split_envs`).

    Returns the envs' state after the batch, the running returns carried on, the episodes the
    batch finished and the :class:`Rollout`.
    """
    k_reset, key = jax.random.split(key)
    if not getattr(env, "fresh_starts", False):  # an env that draws each start itself needs no refresh
        with jax.named_scope("reset_states"):
            env_state = split(brax_compat.refresh_reset_states(env, env_state, k_reset))

    def step(carry, k):
        env_state, running, finished = carry
        with jax.named_scope("policy"):
            act = actor.act(params, normalizer, env_state.obs, k)
        with jax.named_scope("env_step"):
            next_state = split(env.step(env_state, act.action))
        done = next_state.done
        truncated = next_state.info["truncation"]
        ep_true = running.true + next_state.info["true_reward"]
        ep_delayed = running.delayed + next_state.reward
        running = RunningReturns(true=ep_true * (1 - done), delayed=ep_delayed * (1 - done))
        finished = FinishedEpisodes(
            count=finished.count + jnp.sum(done),
            true_sum=finished.true_sum + jnp.sum(ep_true * done),
            delayed_sum=finished.delayed_sum + jnp.sum(ep_delayed * done),
        )
        record = Rollout(
            obs=env_state.obs,
            next_obs=next_state.info["next_obs"],
            raw_action=act.raw_action,
            log_prob=act.log_prob,
            reward=next_state.reward,
            true_reward=next_state.info["true_reward"],
            terminated=done * (1 - truncated),
            done=done,
        )
        return (next_state, running, finished), split(record)

    zero = jnp.zeros(())
    keys = jax.random.split(key, unroll_length)
    (env_state, running, finished), traj = jax.lax.scan(step, (env_state, running, FinishedEpisodes(zero, zero, zero)), keys)
    return env_state, running, finished, traj


def as_segments(tree: Any, segments: int) -> Any:
    """Cut time-major ``(segments · T, N, ...)`` arrays into ``segments`` consecutive unrolls
    of ``T`` steps laid side by side, ``(T, N · segments, ...)``, each env's unrolls together
    (env-major, so a split of the env axis over devices keeps each env on its device). GAE
    then treats each unroll as a segment bootstrapped at its end, as Brax's PPO does."""
    if segments == 1:
        return tree

    def cut(x):
        steps, n = x.shape[:2]
        x = x.reshape((segments, steps // segments, n) + x.shape[2:])
        return jnp.moveaxis(x, 0, 2).reshape((steps // segments, n * segments) + x.shape[3:])

    return jax.tree.map(cut, tree)


#: Training episodes the reference's score averages (``control/main.py:128``, ``deque(maxlen=100)``).
RECENT_EPISODES = 100


@struct.dataclass
class RecentReturns:
    """The undelayed returns of the last :data:`RECENT_EPISODES` training episodes, a ring
    buffer (``count``: episodes finished so far; slot ``k % size`` holds the k-th)."""

    returns: jax.Array
    count: jax.Array

    def mean(self) -> jax.Array:
        """The mean of the buffered returns, the φ_GCN reference's score (NaN before any episode)."""
        filled = jnp.arange(self.returns.shape[0]) < self.count
        return jnp.where(self.count > 0, jnp.sum(jnp.where(filled, self.returns, 0.0)) / jnp.maximum(
            jnp.minimum(self.count, self.returns.shape[0]), 1), jnp.nan)


def no_recent_returns(size: int = RECENT_EPISODES) -> RecentReturns:
    return RecentReturns(returns=jnp.zeros((size,), jnp.float32), count=jnp.zeros((), jnp.int32))


def record_returns(recent: RecentReturns, start: jax.Array, true_reward: jax.Array, done: jax.Array) -> RecentReturns:
    """``recent`` with the episodes a batch finished, in the order they finished (time-major,
    env by env within a step). ``start``: each env's undelayed return before the batch,
    ``(num_envs,)``; ``true_reward`` and ``done``: the batch's, ``(T, num_envs)``."""

    def step(running, inputs):
        r, d = inputs
        total = running + r
        return total * (1 - d), total

    _, totals = jax.lax.scan(step, start, (true_reward, done.astype(true_reward.dtype)))
    ended = done.reshape(-1).astype(bool)
    rank = jnp.cumsum(ended) - 1  # the k-th episode of the batch
    finished = jnp.sum(ended)
    size = recent.returns.shape[0]
    keep = ended & (rank >= finished - size)  # a batch of more episodes than slots keeps its last ones
    slots = jnp.where(keep, (recent.count + rank) % size, size)  # out of range: dropped
    returns = recent.returns.at[slots].set(totals.reshape(-1).astype(jnp.float32), mode="drop")
    return RecentReturns(returns=returns, count=recent.count + finished.astype(jnp.int32))
