"""Diagnostics of the potential: does Φ order the graph's nodes like their returns, and how much
do the labels say? (The shaping signal's, F against the reward and A_Φ against A, are the
trainer's: :mod:`dcnjax.rl.diagnostics`.)

Every function is pure, jit-able and reduces to a scalar; a ratio or correlation whose
denominator is zero (a constant input) is NaN, not a made-up number.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from dcnjax.graph import average_ranks


def _safe_divide(numerator: jax.Array, denominator: jax.Array) -> jax.Array:
    """numerator / denominator, NaN where the denominator is 0."""
    ok = denominator > 0
    return jnp.where(ok, numerator / jnp.where(ok, denominator, 1.0), jnp.nan)


def std_ratio(x: jax.Array, y: jax.Array) -> jax.Array:
    """std(x) / std(y) over all entries (NaN if y is constant).

    With x = F and y the reward PPO learns from this is ``shaping_to_reward_std``.
    """
    return _safe_divide(jnp.std(x), jnp.std(y))


def pearson(x: jax.Array, y: jax.Array, mask: jax.Array | None = None) -> jax.Array:
    """Pearson correlation of the entries of x and y (those where ``mask`` is set); NaN if
    either is constant there."""
    w = jnp.ones_like(x) if mask is None else mask.astype(x.dtype)
    n = jnp.sum(w)
    mean = lambda z: jnp.sum(w * z) / jnp.maximum(n, 1.0)
    dx, dy = x - mean(x), y - mean(y)
    cov = jnp.sum(w * dx * dy)
    return _safe_divide(cov, jnp.sqrt(jnp.sum(w * dx * dx) * jnp.sum(w * dy * dy)))


def spearman(x: jax.Array, y: jax.Array, mask: jax.Array) -> jax.Array:
    """Spearman rank correlation of the masked entries of two vectors (NaN if fewer than two
    distinct values on either side).

    With x = Φ at each node and y the node's mean return-to-go, over the nodes visited often
    enough to label, this is ``potential_return_spearman``.
    """
    return pearson(average_ranks(x, mask), average_ranks(y, mask), mask)


def binary_entropy(p: jax.Array) -> jax.Array:
    """H(p) = −p ln p − (1 − p) ln(1 − p) in nats (0 at p ∈ {0, 1}).

    The mean over the labelled nodes, ``label_entropy``, is the floor of eq. 15's
    cross-entropy ℓ₀: it is reached only where φ predicts every label exactly.
    """
    xlogx = lambda q: jnp.where(q > 0, q * jnp.log(jnp.where(q > 0, q, 1.0)), 0.0)
    return -(xlogx(p) + xlogx(1.0 - p))


def mean_label_entropy(labels: jax.Array, mask: jax.Array) -> jax.Array:
    """Mean of :func:`binary_entropy` over the labelled nodes (0 if none is labelled)."""
    w = mask.astype(labels.dtype)
    return jnp.sum(w * binary_entropy(labels)) / jnp.maximum(jnp.sum(w), 1.0)
