"""The DCN training loss of eqs. 14–16 (docs/method.md §6)."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from dcnjax import validation


class DCNLoss(NamedTuple):
    """ℓ = ℓ₀ + η ℓ_prop and its two parts (eqs. 14–16)."""

    total: jax.Array
    supervised: jax.Array
    propagation: jax.Array


def supervised_loss(logits: jax.Array, labels: jax.Array, label_mask: jax.Array) -> jax.Array:
    """ℓ₀ = H(P(O|S), φ(S)) over the labelled nodes (eq. 15).

    Binary cross-entropy between the soft label ``y = P(O = 1 | S)`` and class 1 of
    ``φ = softmax(logits)``: ``−[y log φ₁ + (1 − y) log φ₀]``, averaged over nodes with
    ``label_mask`` set (0 if none is labelled). For more than two classes the remaining
    classes together count as "not optimal". The seed prints eq. 15 without the minus
    sign; the minus is what makes it a loss.
    """
    log_probs = jax.nn.log_softmax(logits, axis=-1)
    log_p1 = log_probs[..., 1]
    log_p0 = jax.nn.logsumexp(jnp.delete(log_probs, 1, axis=-1), axis=-1)
    per_node = -(labels * log_p1 + (1.0 - labels) * log_p0)
    mask = label_mask.astype(per_node.dtype)
    return jnp.sum(per_node * mask) / jnp.maximum(jnp.sum(mask), 1.0)


def propagation_loss(probs: jax.Array, edge_weights: jax.Array) -> jax.Array:
    """ℓ_prop = Σ_ij Ã_ij ‖φ(X_i) − φ(X_j)‖² (eq. 16).

    Computed without the (n, n, classes) difference tensor, by expanding the square:
    ``Σ_ij Ã_ij (‖ψ_i‖² + ‖ψ_j‖²) − 2 Σ_i ψ_i · (Ã ψ)_i``; O(n² · classes) like one matmul.

    ``ψ = φ − μ`` with ``μ`` the edge-weighted mean of the φ's (``w_i = Σ_j Ã_ij + Σ_j Ã_ji``):
    the loss is the same for any common shift ``μ``, but the expansion is a difference of sums
    of ``‖·‖²``, and its absolute rounding error is about ``ε · Σ_ij Ã_ij (‖ψ_i‖² + ‖ψ_j‖²)``.
    Unshifted (``ψ = φ``, terms of order ``‖φ‖² ≈ 1/classes``), that error is ``ε ≈ 1e-7`` of a
    loss that is itself of order 1e-5 when the φ's are nearly equal (an untrained network), so
    its value (and its gradient) would change by a percent with the reductions' summation order,
    which differs between programs and CPUs. Shifted, every term is of the size of the spread of
    the φ's, and the error is ``ε`` of the loss (``tests/test_losses.py`` checks both against a
    float64 double sum). ``μ`` carries no gradient: the loss does not depend on it.
    """
    row = jnp.sum(edge_weights, axis=1)
    col = jnp.sum(edge_weights, axis=0)
    w = row + col
    mu = jax.lax.stop_gradient(jnp.dot(w, probs) / jnp.maximum(jnp.sum(w), jnp.finfo(probs.dtype).tiny))
    psi = probs - mu
    sq = jnp.sum(psi * psi, axis=-1)
    cross = jnp.sum(psi * jnp.dot(edge_weights, psi))
    return jnp.dot(row, sq) + jnp.dot(col, sq) - 2.0 * cross


def dcn_loss(
    logits: jax.Array,
    labels: jax.Array,
    label_mask: jax.Array,
    edge_weights: jax.Array,
    eta: float | jax.Array = 10.0,
) -> DCNLoss:
    """ℓ = ℓ₀ + η ℓ_prop (eq. 14), with ℓ₀ of eq. 15 and ℓ_prop of eq. 16.

    Args:
      logits: network output ``(n, classes)``, ``φ = softmax(logits)``.
      labels: soft labels ``P(O = 1 | S)`` in [0, 1], shape ``(n,)``.
      label_mask: which nodes are labelled, shape ``(n,)`` (bool or 0/1).
      edge_weights: Ã, shape ``(n, n)``, non-negative (e.g. transition counts normalised to
        sum 1, see :func:`~dcnjax.graph.propagation_weights`).
      eta: weight η of the propagation loss (Table 1: 10).

    Returns:
      :class:`DCNLoss` ``(total, supervised, propagation)``.
    """
    n = logits.shape[0]
    if logits.ndim != 2 or logits.shape[1] < 2:
        raise ValueError(f"logits must have shape (n, classes >= 2), got {logits.shape}")
    validation.check_leading_shape("labels", labels, (n,), "one label per node")
    validation.check_leading_shape("label_mask", label_mask, (n,), "one flag per node")
    if edge_weights.shape != (n, n):
        raise ValueError(f"edge_weights must have shape ({n}, {n}), got {edge_weights.shape}")
    validation.check_nonnegative("edge_weights", edge_weights)
    validation.check_finite("labels", labels)
    if validation.is_concrete(eta) and not float(eta) >= 0:
        raise ValueError(f"eta must be >= 0, got {eta!r}")
    supervised = supervised_loss(logits, labels, label_mask)
    propagation = propagation_loss(jax.nn.softmax(logits, axis=-1), edge_weights)
    return DCNLoss(total=supervised + eta * propagation, supervised=supervised, propagation=propagation)
