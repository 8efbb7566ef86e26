"""Generalised advantages and λ-returns (Schulman et al. 2016): PPO's advantages (:mod:`dcnjax.rl`), and
the return-to-go that labels the graph's nodes (docs/method.md §7), which the Gymnasium wrappers
compute without the trainer."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def gae(
    rewards: jax.Array,
    values: jax.Array,
    next_values: jax.Array,
    terminated: jax.Array,
    done: jax.Array,
    gamma: float,
    lam: float,
) -> tuple[jax.Array, jax.Array]:
    """Generalised advantage estimation over time-major ``(T, ...)`` arrays.

    δ_t = r_t + γ (1 − term_t) V(s'_t) − V(s_t), A_t = δ_t + γλ (1 − done_t) A_{t+1}.

    ``next_values`` is V of the *true* successor s'_t (the terminal observation at an episode
    end), so a time-limit truncation (``done`` but not ``terminated``) bootstraps from V(s'_t)
    instead of being dropped, and the recursion is cut at every episode end.

    Returns:
      ``(advantages, returns)``, returns = advantages + values (the critic's targets).
    """
    not_terminated = 1.0 - terminated.astype(values.dtype)
    deltas = rewards + gamma * not_terminated * next_values - values
    carry_on = gamma * lam * (1.0 - done.astype(values.dtype))

    def backward(acc, step):
        delta, keep = step
        acc = delta + keep * acc
        return acc, acc

    _, advantages = jax.lax.scan(backward, jnp.zeros_like(deltas[0]), (deltas, carry_on), reverse=True)
    return advantages, advantages + values
