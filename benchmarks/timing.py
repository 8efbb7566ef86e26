"""Timing helpers shared by the benchmarks: a warmed-up median and the device's bandwidth."""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np


def timed(fn, *args, repeats: int):
    """Median wall time in ms of ``fn(*args)`` (compiled and warmed up first), and its result."""
    out = jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times)), out


def bandwidths(repeats: int) -> tuple[float, float]:
    """Bytes per second moved by an elementwise copy (read + write) and by a read-only sum, each
    over 1 GiB (large enough that dispatch overhead does not count)."""
    x = jnp.ones((256 * 2**20,), jnp.float32)
    copy_ms, _ = timed(jax.jit(lambda v: v * 1.0001 + 1.0), x, repeats=repeats)
    read_ms, _ = timed(jax.jit(jnp.sum), x, repeats=repeats)
    return 2 * x.nbytes / (copy_ms / 1e3), x.nbytes / (read_ms / 1e3)
