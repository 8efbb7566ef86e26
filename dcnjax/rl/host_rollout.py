"""The rollouts of a :class:`~dcnjax.envs.host.HostVectorEnv` (:mod:`dcnjax.envs.host` says why
and how): :func:`collect`, in the program, a callback to the host envs per step; :func:`replay`,
the rollout of a batch the :class:`~dcnjax.rl.host_loop.HostLoop` stepped around the program; and
:func:`play_episodes`, the final policy's whole episodes on the host.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from dcnjax.envs.host import HostEnvState, HostStep, HostVectorEnv
from dcnjax.rl.policy import ActorCritic
from dcnjax.rl.rollout import FinishedEpisodes, Rollout, RunningReturns


def record(running: RunningReturns, finished: FinishedEpisodes, obs, raw_action, log_prob, out: HostStep):
    """One host step into the trainer's terms: the running true and learning returns of every
    env's scored episode, the episodes it ended, and the :class:`~dcnjax.rl.rollout.Rollout` entry
    (``done``: a learning episode's end, a lost life with Atari's episodic life; reported
    returns: whole episodes, ``episode_over``)."""
    over = out.episode_over
    true_return, learning_return = running.true + out.true_reward, running.delayed + out.reward
    running = RunningReturns(true=jnp.where(over, 0.0, true_return), delayed=jnp.where(over, 0.0, learning_return))
    finished = FinishedEpisodes(
        count=finished.count + jnp.sum(over),
        true_sum=finished.true_sum + jnp.sum(jnp.where(over, true_return, 0.0)),
        delayed_sum=finished.delayed_sum + jnp.sum(jnp.where(over, learning_return, 0.0)),
    )
    entry = Rollout(
        obs=obs, next_obs=out.next_obs, raw_action=raw_action, log_prob=log_prob, reward=out.reward,
        true_reward=out.true_reward, terminated=out.terminated.astype(jnp.float32),
        done=(out.terminated | out.truncated).astype(jnp.float32),
    )
    return running, finished, entry


def _no_games() -> FinishedEpisodes:
    zero = jnp.zeros(())
    return FinishedEpisodes(zero, zero, zero)


def step_keys(key: jax.Array, unroll_length: int) -> jax.Array:
    """The keys a rollout's steps act with, one per step: the schedule :func:`collect` and
    :class:`~dcnjax.rl.host_loop.HostLoop` share, so that both ways of stepping train the same runs."""
    return jax.random.split(key, unroll_length)


def collect(
    env: HostVectorEnv,
    actor: ActorCritic,
    params: Any,
    normalizer: Any,
    env_state: HostEnvState,
    running: RunningReturns,
    key: jax.Array,
    unroll_length: int,
    split: Callable[[Any], Any] = lambda tree: tree,
) -> tuple[HostEnvState, RunningReturns, FinishedEpisodes, Rollout]:
    """The rollout of :func:`dcnjax.rl.rollout.collect`'s signature for a :class:`~dcnjax.envs.host.HostVectorEnv`:
    ``unroll_length`` steps, each a callback to the host envs (step ``t`` acts with
    ``step_keys(key, unroll_length)[t]``)."""

    def step(carry, k):
        state, running, finished = carry
        with jax.named_scope("policy"):
            act = actor.act(params, normalizer, state.obs, k)
        with jax.named_scope("env_step"):
            next_state, out = env.step(state, act.action)
        running, finished, entry = record(running, finished, state.obs, act.raw_action, act.log_prob, out)
        return (next_state, running, finished), entry

    (env_state, running, finished), traj = jax.lax.scan(
        step, (env_state, running, _no_games()), step_keys(key, unroll_length))
    return env_state, running, finished, traj


@struct.dataclass
class HostBatch:
    """A batch the host loop collected, the program's input beside the training state
    (:func:`dcnjax.rl.trainer.Trainer`'s ``step``): each step's actions, log-probabilities and what
    the host shipped (the env's transfer: a :class:`~dcnjax.envs.host.HostStep` or frames). It
    starts from the observations of the state's :class:`~dcnjax.envs.host.HostEnvState`."""

    action: jax.Array  # (T, num_envs): what the envs were stepped with
    raw_action: jax.Array  # (T, num_envs): what the log-probability is of
    log_prob: jax.Array  # (T, num_envs)
    steps: Any  # what the transfer shipped, each field (T, num_envs, ...)


def replay(env, actor, params, normalizer, env_state: HostEnvState, running: RunningReturns, key, unroll_length,
           split=lambda tree: tree, *, batch: HostBatch):
    """The rollout of ``batch``, which the :class:`~dcnjax.rl.host_loop.HostLoop` collected from
    ``env_state`` (:func:`collect`'s signature and results, for the same keys, with the batch
    beside them); the env state it returns holds the observations the next batch acts on."""
    def step(carry, xs):
        obs, running, finished = carry
        a, lp, frames = xs
        out = env.transfer.unpack(obs, frames)
        running, finished, entry = record(running, finished, obs, a, lp, out)
        return (out.obs, running, finished), entry

    (obs, running, finished), traj = jax.lax.scan(
        step, (env_state.obs, running, _no_games()), (batch.raw_action, batch.log_prob, batch.steps)
    )
    return env_state.replace(obs=obs), running, finished, traj


def play_episodes(actor: ActorCritic, params, normalizer, env, key: jax.Array, max_steps: int) -> np.ndarray:
    """The final policy's returns: every env of the host vector ``env`` (fresh, reset here) plays
    one whole scored episode (on Atari a whole game, all its lives) with actions sampled from the
    policy as in training (PPO's Atari protocol); returns each env's true return (one episode
    each, so short episodes are not favoured). An episode unfinished after ``max_steps`` agent
    steps scores NaN."""
    act = jax.jit(actor.act)
    obs = env.reset()
    running, scores = np.zeros(env.num_envs), np.full(env.num_envs, np.nan)
    for k in jax.random.split(key, max_steps):
        step = env.step(np.asarray(act(params, normalizer, obs, k).action))
        running += step.true_reward
        first = step.episode_over & np.isnan(scores)
        scores[first] = running[first]
        running[step.episode_over] = 0.0
        obs = step.obs
        if not np.isnan(scores).any():
            break
    return scores
