"""Advantage estimates for PPO with shaping (docs/method.md §10; seed §4.3 and Algorithm 1 line 9)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from dcnjax.returns import gae  # noqa: F401 (the λ-returns are the method's too: the labels' return-to-go)


def standardize(x: jax.Array, eps: float = 1e-8) -> jax.Array:
    """(x − mean) / (std + eps) over all entries."""
    return (x - jnp.mean(x)) / (jnp.std(x) + eps)


def mix_advantages(advantages: jax.Array, shaped_advantages: jax.Array, delta: float, shaped_weight=None) -> jax.Array:
    """δ · norm(A) + (1 − δ) · norm(A_Φ) (docs/method.md §10; seed §4.3's Q_comb, Table 1's δ = 0.9).

    A comes from the environment reward, A_Φ from the shaped reward r + F; each is
    standardised before the mix. (The seed's Algorithm 1 writes this weight as μ; the φ_GCN
    reference code builds the mix but weights the shaped term by zero. Neither is copied.)
    ``shaped_weight`` is 1 − δ given apart, for a δ held as float32 data (:mod:`dcnjax.rl.arms`):
    rounded once from the Python float, it weighs A_Φ exactly as a Python δ's 1 − δ does.
    """
    shaped_weight = 1.0 - delta if shaped_weight is None else shaped_weight
    return delta * standardize(advantages) + shaped_weight * standardize(shaped_advantages)


def monte_carlo_advantage(
    rewards: jax.Array,
    potentials: jax.Array,
    next_potentials: jax.Array,
    next_values: jax.Array,
    terminated: jax.Array,
    done: jax.Array,
    gamma: float,
) -> jax.Array:
    """The φ_GCN reference's A_comb (``control/storage.py:81-91``) over time-major ``(T, ...)``
    arrays: the λ = 1 sum of δ_t = r_t + γ (1 − term_t) b_t − Φ(s_t), cut at every episode end,

        A_t = δ_t + γ (1 − done_t) A_{t+1},

    where b_t = Φ(s'_t) inside a segment and V(s'_t) where it is cut without a termination (the
    rollout's last step, a truncation). The Φ terms telescope: A_t = Σ_k γ^k r_{t+k} + γ^n V(s_cut)
    − Φ(s_t), the discounted return to the segment's end minus Φ(s_t), so with a constant Φ it
    is the Monte-Carlo return shifted by a constant.

    Where it differs from the reference, on purpose (docs/method.md §14): Φ(s_t) is the state's
    own (the reference's stored Φ is one step late, ``storage.py:44``), and a segment that ends
    with the episode on the rollout's last step is not bootstrapped (``storage.py:87`` adds
    γV of the reset state there).
    """
    dtype = jnp.result_type(rewards, potentials)
    not_terminated = 1.0 - terminated.astype(dtype)
    last = jnp.zeros(rewards.shape[0], bool).at[-1].set(True).reshape((-1,) + (1,) * (rewards.ndim - 1))
    cut = (done.astype(bool) | last) & (terminated.astype(dtype) == 0)
    bootstrap = jnp.where(cut, next_values, next_potentials)
    deltas = rewards + gamma * not_terminated * bootstrap - potentials
    carry_on = gamma * (1.0 - done.astype(dtype))

    def backward(acc, step):
        delta, keep = step
        acc = delta + keep * acc
        return acc, acc

    _, advantages = jax.lax.scan(backward, jnp.zeros_like(deltas[0]), (deltas, carry_on), reverse=True)
    return advantages
