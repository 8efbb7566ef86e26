"""Reward normalisation by a running standard deviation of the discounted return.

The reward PPO learns from is r_t / σ_G, clipped to ±``clip``, where σ_G is the running
standard deviation (Brax's ``running_statistics``, over every environment and step seen so
far) of the discounted return G_t = r_t + γ (1 − done_{t−1}) G_{t−1} that each environment
accumulates over its current episode. This is what Gymnasium's ``NormalizeReward``, SB3's
``VecNormalize`` (``norm_reward``, clip 10) and PureJaxRL's normalising wrapper do (not the
φ_GCN reference, whose ``VecNormalize(envs, ret=False)`` leaves rewards raw): it puts every
task's reward on one scale (G's std ≈ 1), so a potential
Φ ∈ [0, 1] is on the reward's own scale instead of 0.1–1% of a MuJoCo payout's. Dividing
without centring keeps the reward's sign, and dividing by a positive number leaves the
optimal policy unchanged.

The statistics follow the reward the agent sees (for the delayed-reward tasks, the delayed
payouts), and are updated with a batch *before* that batch is normalised (Gymnasium's order).
Everything is pure and runs inside the compiled training loop; the discounted return is
kept per environment across batches, the statistics are shared by all environments.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.training.acme import running_statistics, specs
from flax import struct


@struct.dataclass
class RewardNormalizerState:
    """The running discounted return of every environment and the statistics of all of them."""

    discounted_return: jax.Array  # (num_envs,): G of each env's current episode so far
    statistics: running_statistics.RunningStatisticsState  # of every G_t seen (scalar)


def init(num_envs: int) -> RewardNormalizerState:
    """Statistics of no data (σ_G = 1 until the first update) and zero returns."""
    return RewardNormalizerState(
        discounted_return=jnp.zeros((num_envs,), jnp.float32),
        statistics=running_statistics.init_state(specs.Array((), jnp.float32)),
    )


def discounted_returns(
    initial: jax.Array, rewards: jax.Array, done: jax.Array, gamma: float
) -> tuple[jax.Array, jax.Array]:
    """G_t = r_t + γ (1 − done_{t−1}) G_{t−1} along a time-major ``(T, E)`` batch.

    ``initial`` is each environment's G before the batch (0 at an episode's start), and an
    episode that ends at step t (``done``, termination or truncation) starts the next one
    from G = 0. Returns ``(G carried into the next batch, G_t for every step)``.
    """

    def step(g, inputs):
        r, d = inputs
        g = r + gamma * g
        return g * (1.0 - d.astype(g.dtype)), g

    carry, returns = jax.lax.scan(step, initial, (rewards, done))
    return carry, returns


def update(state: RewardNormalizerState, rewards: jax.Array, done: jax.Array, gamma: float) -> RewardNormalizerState:
    """Absorb a ``(T, E)`` batch of rewards: advance every environment's G and add each G_t
    to the running statistics."""
    carry, returns = discounted_returns(state.discounted_return, rewards, done, gamma)
    return RewardNormalizerState(
        discounted_return=carry, statistics=running_statistics.update(state.statistics, returns)
    )


def normalize(state: RewardNormalizerState, rewards: jax.Array, clip: float) -> jax.Array:
    """r / σ_G, clipped to [−clip, clip] (``clip = inf`` for none)."""
    return jnp.clip(rewards / state.statistics.std, -clip, clip)
