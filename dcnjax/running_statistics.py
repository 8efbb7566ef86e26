"""Running mean and standard deviation of a stream of batches (Welford's algorithm, batched).

The Gymnasium wrappers normalise the graph's states by these statistics
(``(s − mean) / std``, clipped), without Brax: this module is the part of Brax's
``brax.training.acme.running_statistics`` (from DeepMind's Acme; Apache-2.0) that dcnjax uses,
written out so that the method and the wrappers install without Brax. It computes exactly what
Brax's does: the same operations in the same order (so the same lowered program), on a state of
the same pytree (a 64-bit count in two uint32 words, the mean, the summed variance, the std), so
either module's state goes through the other's functions; ``tests/test_running_statistics.py``
checks both against Brax. Only Brax's default Welford mode, without ``pmap``.

    state = init_state(Array((d,), jnp.float32))    # mean 0, std 1, count 0
    state = update(state, batch)                      # batch (..., d); weights= per row
    x = normalize(batch, state, max_abs_value=10.0)   # (x − mean) / std, clipped to ±10
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct


@dataclasses.dataclass(frozen=True)
class Array:
    """The shape and dtype a state is initialised for (Brax's ``specs.Array``)."""

    shape: tuple[int, ...]
    dtype: Any


@struct.dataclass
class UInt64:
    """An unsigned 64-bit count as two uint32 words (JAX has no uint64 without x64): Brax's ``UInt64``."""

    hi: Any
    lo: Any

    def __post_init__(self):
        for name in ("hi", "lo"):  # values only (not the placeholders of a tree's unflattening)
            if isinstance(value := getattr(self, name), (int, np.integer, np.ndarray, jax.Array)):
                object.__setattr__(self, name, jnp.uint32(value))

    def __add__(self, other: Any) -> "UInt64":
        if isinstance(other, (int, np.ndarray, jax.Array)):
            other_lo = other & jnp.array(0xFFFFFFFF, dtype=jnp.uint32)
            other = UInt64(hi=jnp.array(other >> 32, dtype=jnp.uint32), lo=jnp.array(other_lo, dtype=jnp.uint32))
        elif not isinstance(other, UInt64):
            raise TypeError(f"cannot add {type(other).__name__} to UInt64")
        lo = self.lo + other.lo
        carry = ((self.lo & other.lo) | ((self.lo | other.lo) & (~lo))) >> 31
        return UInt64(hi=self.hi + other.hi + carry, lo=lo)

    def __int__(self) -> int:
        return (int(self.hi) << 32) | int(self.lo)


@struct.dataclass
class RunningStatisticsState:
    """The statistics of every row seen so far: ``mean``, ``std`` (what :func:`normalize`
    reads), the ``count`` of rows (weighted) and the ``summed_variance``, Σ (x − mean_old)(x − mean_new)."""

    mean: Any
    std: Any
    count: UInt64
    summed_variance: Any
    std_eps: float = 0.0
    mode: int = struct.field(pytree_node=False, default=0)  # Brax's NormalizationMode.WELFORD


def init_state(nest: Any, std_eps: float = 0.0) -> RunningStatisticsState:
    """Statistics of nothing yet for arrays shaped like ``nest`` (an :class:`Array`, or a pytree
    of anything with a ``.shape``): mean 0, std 1, count 0."""
    dtype = jnp.float64 if jax.config.jax_enable_x64 else jnp.float32
    zeros = jax.tree.map(lambda x: jnp.zeros(x.shape, dtype), nest)
    return RunningStatisticsState(
        count=UInt64(hi=0, lo=0), mean=zeros, summed_variance=jax.tree.map(lambda x: jnp.zeros(x.shape, dtype), nest),
        std=jax.tree.map(lambda x: jnp.ones(x.shape, dtype), nest), std_eps=std_eps, mode=0,
    )


def update(state: RunningStatisticsState, batch: Any, *, weights: jax.Array | None = None,
           std_min_value: float = 1e-6, std_max_value: float = 1e6) -> RunningStatisticsState:
    """The statistics after ``batch`` too: rows along its leading dimensions (those before the
    state's own), each of weight ``weights[row]`` (default 1; a weight of 2 counts a row twice).
    The std is clipped to [``std_min_value``, ``std_max_value``]."""
    if jax.tree.structure(batch) != jax.tree.structure(state.mean):
        raise ValueError("the batch and the statistics are not the same tree")
    leaves = jax.tree.leaves(batch)
    if not leaves:
        return state
    batch_dims = leaves[0].shape[: leaves[0].ndim - jax.tree.leaves(state.mean)[0].ndim]
    batch_axis = range(len(batch_dims))
    if weights is None:
        step_increment = jnp.prod(jnp.array(batch_dims)).astype(jnp.int32)
    else:
        step_increment = jnp.sum(weights).astype(jnp.int32)
    count = state.count + step_increment
    count_float = jnp.float32(count.hi) * jnp.float32(2.0**32) + jnp.float32(count.lo)
    if weights is not None and weights.shape != batch_dims:
        raise ValueError(f"{weights.shape} != {batch_dims}")
    for mean, x in zip(jax.tree.leaves(state.mean), leaves):
        if x.shape != batch_dims + mean.shape:
            raise ValueError(f"{x.shape} != {batch_dims + mean.shape}")

    def moments(mean, summed_variance, x):
        diff_to_old_mean = x - mean
        if weights is not None:
            diff_to_old_mean = diff_to_old_mean * jnp.reshape(weights, list(weights.shape) + [1] * (x.ndim - weights.ndim))
        mean = mean + jnp.sum(diff_to_old_mean, axis=batch_axis) / count_float
        summed_variance = summed_variance + jnp.sum(diff_to_old_mean * (x - mean), axis=batch_axis)
        return mean, summed_variance

    updated = jax.tree.map(moments, state.mean, state.summed_variance, batch)
    mean = jax.tree.map(lambda _, m: m[0], state.mean, updated)
    summed_variance = jax.tree.map(lambda _, m: m[1], state.mean, updated)

    def std(summed_variance, _):
        summed_variance = jnp.maximum(summed_variance, 0)  # rounding can make it negative
        return jnp.clip(jnp.sqrt(summed_variance / count_float + state.std_eps), std_min_value, std_max_value)

    return RunningStatisticsState(count=count, mean=mean, summed_variance=summed_variance,
                                  std=jax.tree.map(std, summed_variance, state.std), std_eps=state.std_eps,
                                  mode=state.mode)


def normalize(batch: Any, mean_std: Any, max_abs_value: float | None = None) -> Any:
    """``(batch − mean) / std`` (floating leaves only), clipped to ±``max_abs_value`` if given;
    ``mean_std``: a :class:`RunningStatisticsState` (or anything with ``mean`` and ``std``)."""

    def leaf(x, mean, std):
        if not jnp.issubdtype(x.dtype, jnp.inexact):
            return x
        x = (x - mean) / std
        return x if max_abs_value is None else jnp.clip(x, -max_abs_value, +max_abs_value)

    return jax.tree.map(leaf, batch, mean_std.mean, mean_std.std)
