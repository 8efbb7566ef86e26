"""PPO's update: the clipped surrogate loss and epochs of minibatch Adam steps (Algorithm 1, line 10).

Only PPO: the advantages arrive in the :class:`PPOBatch` (mixed with the shaped ones, or not,
by :mod:`dcnjax.rl.trainer`), and the policy is any :class:`~dcnjax.rl.policy.ActorCritic`.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import jax
import jax.numpy as jnp
import optax
from flax import struct

from dcnjax.rl.advantages import standardize
from dcnjax.rl.policy import NETWORKS, ActorCritic

#: What :func:`update` reports (means over every minibatch step).
METRICS: tuple[str, ...] = ("policy_loss", "value_loss", "entropy", "approx_kl")


@struct.dataclass
class PPOBatch:
    """One iteration's training data, flat ``(batch_size, ...)``."""

    obs: jax.Array
    raw_action: jax.Array
    log_prob: jax.Array  # of raw_action under the policy that acted
    advantage: jax.Array  # what the surrogate is weighted by (standardised, or the δ-mix)
    target: jax.Array  # the critic's value target (environment reward)
    shaped_target: jax.Array  # the second critic's (r + F), used only with a shaped critic
    value: jax.Array | None = None  # the critic's values when the batch was collected (value clipping only)


#: How ``max_grad_norm`` clips: each network's gradient on its own, or all parameters' together.
GRAD_CLIPS: tuple[str, ...] = ("per_network", "global")


def optimizer(
    learning_rate: float | optax.Schedule, max_grad_norm: float = float("inf"), *, eps: float = 1e-8,
    grad_clip: str = "per_network",
) -> optax.GradientTransformation:
    """Adam (``eps``: its ε, optax's 1e-8 by default; CleanRL's and the PPO papers' Atari code
    1e-5) on gradients clipped to the global norm ``max_grad_norm`` (no clip when it is inf):
    ``"per_network"``, each network's gradient on its own, so that the critics' value targets do
    not set the scale of the policy's step; ``"global"``, all parameters' together, one norm
    (CleanRL's ``clip_by_global_norm`` over the whole train state). ``learning_rate`` is a step
    size or an optax schedule over the optimiser's steps. Adam being elementwise, the two differ
    only in the clip."""
    clip = optax.identity() if math.isinf(max_grad_norm) else optax.clip_by_global_norm(max_grad_norm)
    if grad_clip == "global":
        return optax.chain(clip, optax.adam(learning_rate, eps=eps))
    if grad_clip != "per_network":
        raise ValueError(f"grad_clip must be one of {', '.join(GRAD_CLIPS)}, got {grad_clip!r}")
    per_network = optax.chain(clip, optax.adam(learning_rate, eps=eps))
    return optax.multi_transform({name: per_network for name in NETWORKS}, {name: name for name in NETWORKS})


def learning_rate(base: float, schedule: str, total_steps: int) -> float | optax.Schedule:
    """The step size: ``base`` (``"constant"``), or ``"linear"``: from ``base`` down to 0 over
    ``total_steps`` optimiser steps (the φ_GCN reference's --use-linear-lr-decay)."""
    if schedule == "constant":
        return base
    if schedule == "linear":
        return optax.linear_schedule(base, 0.0, total_steps)
    raise ValueError(f"learning_rate_schedule must be constant or linear, got {schedule!r}")


def loss(
    params, normalizer, batch: PPOBatch, key, *, actor: ActorCritic, clip_eps: float, value_coef: float,
    entropy_coef: float, shaped_critic: bool, minibatch_advantages: bool = False, value_clip: float | None = None,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """PPO's clipped surrogate − value loss − entropy bonus on one minibatch (Schulman et al. 2017):
    L = −E[min(ρ A, clip(ρ, 1 ± ε) A)] + c_v · ½E[(G − V)²] − c_e · H, ρ = π(a|s) / π_old(a|s).
    With ``minibatch_advantages`` the minibatch's A is standardised again, (A − mean) / (std +
    1e-8) over the minibatch, as CleanRL's PPO does. With ``value_clip`` (c) the critic's error
    is the larger of (G − V)² and (G − V_c)², V_c = V_old + clip(V − V_old, ±c) (PureJaxRL's,
    CleanRL's ``clip_vloss``; ``batch.value`` holds V_old)."""
    log_prob, entropy = actor.evaluate(params, normalizer, batch.obs, batch.raw_action, key)
    ratio = jnp.exp(log_prob - batch.log_prob)
    adv = standardize(batch.advantage) if minibatch_advantages else batch.advantage
    clipped = jnp.clip(ratio, 1.0 - clip_eps, 1.0 + clip_eps)
    policy_loss = -jnp.mean(jnp.minimum(ratio * adv, clipped * adv))
    v, v_shaped = actor.values(params, normalizer, batch.obs, shaped_critic)
    if value_clip is None:
        value_loss = 0.5 * jnp.mean((batch.target - v) ** 2)
    else:
        v_clipped = batch.value + jnp.clip(v - batch.value, -value_clip, value_clip)
        value_loss = 0.5 * jnp.mean(jnp.maximum((batch.target - v) ** 2, (batch.target - v_clipped) ** 2))
    if shaped_critic:
        value_loss = value_loss + 0.5 * jnp.mean((batch.shaped_target - v_shaped) ** 2)
    entropy = jnp.mean(entropy)
    total = policy_loss + value_coef * value_loss - entropy_coef * entropy
    approx_kl = jnp.mean(batch.log_prob - log_prob)
    return total, {"policy_loss": policy_loss, "value_loss": value_loss, "entropy": entropy, "approx_kl": approx_kl}


def update(
    params, opt_state, normalizer, batch: PPOBatch, key, *, optimizer: optax.GradientTransformation,
    loss_fn: Callable, update_epochs: int, num_minibatches: int, split: Callable[..., Any] = lambda tree, axis=0: tree,
):
    """``update_epochs`` passes over ``batch`` in shuffled minibatches, one optimiser step each.

    ``loss_fn(params, normalizer, minibatch, key) -> (loss, info)``; ``split`` places the
    minibatches on the env mesh. Returns the new parameters and optimiser state and the mean
    of ``info`` over every step.
    """
    batch_size = batch.obs.shape[0]
    minibatch = batch_size // num_minibatches

    def minibatch_step(carry, inputs):
        params, opt_state = carry
        mb, k = inputs
        grads, info = jax.grad(loss_fn, has_aux=True)(params, normalizer, mb, k)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        return (optax.apply_updates(params, updates), opt_state), info

    def epoch(carry, k):
        k_perm, k_loss = jax.random.split(k)
        perm = jax.random.permutation(k_perm, batch_size)
        shuffled = jax.tree.map(lambda x: x[perm].reshape((num_minibatches, minibatch) + x.shape[1:]), batch)
        shuffled = split(shuffled, axis=1)
        keys = jax.random.split(k_loss, num_minibatches)
        return jax.lax.scan(minibatch_step, carry, (shuffled, keys))

    (params, opt_state), info = jax.lax.scan(epoch, (params, opt_state), jax.random.split(key, update_epochs))
    return params, opt_state, jax.tree.map(jnp.mean, info)
