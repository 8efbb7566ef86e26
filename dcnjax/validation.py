"""Input validation that runs in Python, before any compiled work.

Shape and dtype checks always run (shapes are static, even under ``jit``). Value checks
(negative entries, NaN/inf, row sums) need concrete numbers, so they run only when the
argument is a concrete array or Python scalar, i.e. when a function is called eagerly; under
``jit``/``vmap`` tracing they are skipped and the caller's own validation is what protects it.
"""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np


_DEFERRED: contextvars.ContextVar[bool] = contextvars.ContextVar("dcnjax_validation_deferred", default=False)


@contextlib.contextmanager
def deferred():
    """Inside this block, config dataclasses skip their checks on construction (see
    :func:`validate_tree`): a command-line parser can build a config tree and have it checked
    afterwards, so that the first bad field raises its own ``ValueError``."""
    token = _DEFERRED.set(True)
    try:
        yield
    finally:
        _DEFERRED.reset(token)


def is_deferred() -> bool:
    """True inside :func:`deferred`."""
    return _DEFERRED.get()


def validate_tree(x: Any) -> None:
    """Run the construction checks of every dataclass in ``x``, the innermost first: each is
    rebuilt with :func:`dataclasses.replace`, which calls its ``__post_init__``."""
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        for field in dataclasses.fields(x):
            validate_tree(getattr(x, field.name))
        dataclasses.replace(x)


def is_concrete(x: Any) -> bool:
    """True when ``x`` holds concrete values (not a tracer inside ``jit``/``vmap``/``grad``)."""
    return not isinstance(x, jax.core.Tracer)


def _real_scalar(name: str, value: Any) -> float:
    if isinstance(value, (bool, np.bool_)) or not np.issubdtype(np.asarray(value).dtype, np.number):
        raise ValueError(f"{name} must be a number, got {value!r}")
    if np.shape(value) != ():
        raise ValueError(f"{name} must be a scalar, got shape {np.shape(value)}")
    return float(value)


def check_open_unit_interval(name: str, value: Any) -> None:
    """Raise ``ValueError`` unless ``0 < value < 1`` (skipped for traced values)."""
    if not is_concrete(value):
        return
    v = _real_scalar(name, value)
    if not (np.isfinite(v) and 0.0 < v < 1.0):
        raise ValueError(f"{name} must lie in the open interval (0, 1), got {v!r}")


def check_unit_interval(name: str, value: Any, *, closed_low: bool = True) -> None:
    """Raise ``ValueError`` unless ``value`` is in [0, 1] (or (0, 1] with ``closed_low=False``)."""
    if not is_concrete(value):
        return
    v = _real_scalar(name, value)
    low_ok = v >= 0.0 if closed_low else v > 0.0
    if not (np.isfinite(v) and low_ok and v <= 1.0):
        interval = "[0, 1]" if closed_low else "(0, 1]"
        raise ValueError(f"{name} must lie in {interval}, got {v!r}")


def check_positive_int(name: str, value: Any) -> None:
    """Raise ``ValueError`` unless ``value`` is a Python/NumPy integer >= 1."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}")


def check_choice(name: str, value: Any, choices: tuple[str, ...]) -> None:
    """Raise ``ValueError`` unless ``value`` is one of ``choices``."""
    if value not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {value!r}")


def check_square_matrix(name: str, matrix: Any) -> None:
    """Raise ``ValueError`` unless ``matrix`` is 2-D and square."""
    shape = np.shape(matrix)
    if len(shape) != 2 or shape[0] != shape[1]:
        raise ValueError(f"{name} must be a square (n, n) matrix, got shape {shape}")
    if shape[0] < 1:
        raise ValueError(f"{name} must have at least one node, got shape {shape}")


def check_finite(name: str, x: Any) -> None:
    """Raise ``ValueError`` if a concrete ``x`` contains NaN or inf."""
    if is_concrete(x) and not np.all(np.isfinite(np.asarray(x))):
        raise ValueError(f"{name} contains NaN or inf")


def check_nonnegative(name: str, x: Any) -> None:
    """Raise ``ValueError`` if a concrete ``x`` has a negative entry (NaN/inf checked first)."""
    check_finite(name, x)
    if is_concrete(x) and np.any(np.asarray(x) < 0):
        raise ValueError(f"{name} must be non-negative; its smallest entry is {np.min(x)!r}")


def check_adjacency(name: str, matrix: Any) -> None:
    """A weighted adjacency matrix: square, finite, non-negative."""
    check_square_matrix(name, matrix)
    check_nonnegative(name, matrix)


def check_row_stochastic(name: str, matrix: Any, *, atol: float = 1e-4) -> None:
    """Square, non-negative, each row summing to 1 (or 0 for a dangling row)."""
    check_adjacency(name, matrix)
    if is_concrete(matrix):
        check_row_sums(name, np.asarray(matrix, dtype=np.float64).sum(axis=1), atol=atol)


def check_row_sums(name: str, sums: Any, *, atol: float = 1e-4) -> None:
    """Raise ``ValueError`` unless every concrete row sum is 1 (or 0 for a dangling row)."""
    if not is_concrete(sums):
        return
    sums = np.asarray(sums, dtype=np.float64)
    bad = ~(np.isclose(sums, 1.0, atol=atol) | np.isclose(sums, 0.0, atol=atol))
    if np.any(bad):
        row = int(np.argmax(bad))
        raise ValueError(
            f"{name} must be row-stochastic (rows sum to 1, or 0 for dangling nodes); "
            f"row {row} sums to {sums[row]!r}"
        )


def check_leading_shape(name: str, x: Any, expected: tuple[int, ...], what: str) -> None:
    """Raise ``ValueError`` unless ``x.shape[:len(expected)] == expected``."""
    shape = tuple(np.shape(x))
    if shape[: len(expected)] != tuple(expected):
        raise ValueError(f"{name} must have leading shape {tuple(expected)} ({what}), got {shape}")


def all_finite(*trees: Any) -> jax.Array:
    """True (a scalar bool array) when every inexact leaf of ``trees`` is finite: the in-program
    check of a value computed under ``jit`` (the checks above are of concrete inputs)."""
    leaves = [x for t in trees for x in jax.tree.leaves(t) if jnp.issubdtype(jnp.result_type(x), jnp.inexact)]
    if not leaves:
        return jnp.asarray(True)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))
