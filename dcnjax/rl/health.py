"""Numerical health of a training run, checked inside the compiled program.

Every iteration of the trainer tests the quantities below for NaN/inf (and PageRank for
convergence) with plain array reductions — no host synchronisation — and records which failed
as a bit mask, the metric ``nonfinite``. What happens to the bad update is the config's
``on_nonfinite``:

* ``"skip"``: the update that produced the bad values is discarded (the PPO parameters and
  optimiser state, the shaping state — graph, DCN, ξ, Φ — or the observation statistics keep
  their previous values; a bad shaping update also zeroes that iteration's shaping reward) and
  counted in the metric ``skipped_updates``; training goes on.
* ``"stop"``: the same, and every later iteration is a no-op (the state stays the last good
  one); the host then raises :class:`NumericalError` naming the quantity and the iteration
  (:func:`raise_if_stopped`).
"""

from __future__ import annotations

from typing import Any, Mapping

import jax
import jax.numpy as jnp
import numpy as np

from dcnjax.validation import all_finite  # noqa: F401 (the in-program check, re-exported)

#: Checked quantities, in the order of their bits in the ``nonfinite`` mask — also the order
#: in which a bad value propagates through an iteration, so the first set bit is the cause.
QUANTITIES: tuple[str, ...] = (
    "observation",
    "reward",
    "PageRank residual",
    "DCN loss",
    "DCN parameters",
    "potentials",
    "PPO loss",
    "PPO gradients",
)
BITS: dict[str, int] = {name: 1 << i for i, name in enumerate(QUANTITIES)}
POLICIES: tuple[str, ...] = ("skip", "stop")


class NumericalError(FloatingPointError):
    """A run stopped on a non-finite quantity (``on_nonfinite="stop"``)."""


def mask(ok: Mapping[str, jax.Array]) -> jax.Array:
    """The ``nonfinite`` bit mask (int32) of the quantities (names of :data:`QUANTITIES`) whose
    ``ok`` flag is false."""
    code = jnp.zeros((), jnp.int32)
    for name, flag in ok.items():
        code = code | jnp.where(flag, 0, BITS[name])
    return code


def all_ok(ok: Mapping[str, jax.Array], names) -> jax.Array:
    """True where every flag of ``names`` in ``ok`` is."""
    return jnp.all(jnp.stack([ok[name] for name in names]))


def select(ok: jax.Array, new: Any, old: Any) -> Any:
    """``new`` where ``ok`` else ``old``, leaf by leaf (the skipped-update rule)."""
    return jax.tree.map(lambda a, b: jnp.where(ok, a, b), new, old)


def describe(code: int) -> list[str]:
    """The names of the quantities set in a ``nonfinite`` mask."""
    return [name for name in QUANTITIES if int(code) & BITS[name]]


def first_failure(nonfinite: np.ndarray) -> tuple[int, list[str]] | None:
    """``(iteration, quantities)`` of the first non-zero entry of a ``(..., iterations)``
    ``nonfinite`` metric (any seed), or ``None`` if every iteration was healthy."""
    codes = np.asarray(nonfinite).astype(np.int64).reshape(-1, np.shape(nonfinite)[-1])
    bad = np.flatnonzero(codes.any(axis=0))
    if bad.size == 0:
        return None
    i = int(bad[0])
    return i, describe(np.bitwise_or.reduce(codes[:, i]))


def raise_if_stopped(metrics: dict[str, Any], *, offset: int = 0) -> None:
    """Raise :class:`NumericalError` if ``metrics['nonfinite']`` flags any iteration.

    ``offset`` is the index of the first iteration in ``metrics`` (for a run in chunks)."""
    failure = first_failure(metrics["nonfinite"])
    if failure is not None:
        raise NumericalError(failure_message(*failure, offset=offset))


def failure_message(iteration: int, names: list[str], *, offset: int = 0) -> str:
    """One line naming the first failed quantity (the cause; later ones are its consequences)."""
    cause, *rest = names
    head = ("PageRank did not converge (residual above tolerance, or non-finite)"
            if cause == "PageRank residual" else f"non-finite {cause}")
    then = f" (then also: {', '.join(rest)})" if rest else ""
    return (f"{head} at iteration {iteration + offset}{then}; the run stopped (on_nonfinite='stop') "
            f"and its state is the last good one")
