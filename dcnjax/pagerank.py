"""PageRank: the stationary distribution of the teleporting random walk (docs/method.md §2, seed §4.1).

For a row-stochastic ``P`` (n×n) and teleport probability ``μ`` the PageRank chain is

    P_pr = (1 − μ) P + (μ / n) 1 1ᵀ,

and ξ is its stationary *row* vector: ξ = ξ P_pr, ξ > 0, Σ ξ = 1. A dangling row of ``P`` (one
that sums to 0, a node with no out-edge) is treated as teleporting uniformly, as networkx does,
so no probability mass leaks out of the chain.

Two solvers share one result type:

* :func:`pagerank` — power iteration ``ξ ← (1 − μ) ξ P + (1 − (1 − μ) ξ P 1) / n`` inside a
  bounded ``lax.while_loop``; the added term is the teleport *and* the dangling mass, so the
  iterate stays on the simplex. The error contracts by at least ``1 − μ`` per step.
  Warm-startable from a previous ξ. ``P`` may be dense or a ``jax.experimental.sparse.BCOO``
  edge list (the sparse path: O(edges) per step instead of O(n²)).
* :func:`pagerank_solve` — the direct linear solve ``(I − (1 − μ) P̂ᵀ) ξᵀ = (μ / n) 1``
  (``P̂`` = ``P`` with dangling rows made uniform), O(n³) but exact in one shot.
"""

from __future__ import annotations

import dataclasses
from typing import Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import sparse

from dcnjax import validation

_HIGHEST = jax.lax.Precision.HIGHEST

PageRankSolver = Literal["power", "solve"]
PAGERANK_SOLVERS: tuple[str, ...] = ("power", "solve")


@dataclasses.dataclass(frozen=True)
class PageRankOptions:
    """How the PageRank ξ of an operator is computed (hashable; validated on construction)."""

    mu: float = 0.01
    """Teleport probability μ in (0, 1) (seed Table 1: 0.01)."""
    solver: PageRankSolver = "power"
    """"power": power iteration (warm-startable); "solve": direct linear solve, O(n³)."""
    tol: float = 1e-6
    """Power iteration: L1 tolerance between iterates."""
    max_iters: int = 10_000
    """Power iteration: step cap."""
    check_every: int = 8
    """Power iteration: steps per convergence test."""

    def __post_init__(self):
        if validation.is_deferred():
            return
        validation.check_open_unit_interval("mu", self.mu)
        validation.check_choice("solver", self.solver, PAGERANK_SOLVERS)
        validation.check_positive_int("max_iters", self.max_iters)
        validation.check_positive_int("check_every", self.check_every)
        if not (isinstance(self.tol, (int, float)) and 0 < self.tol < float("inf")):
            raise ValueError(f"tol must be a finite number > 0, got {self.tol!r}")


class PageRankResult(NamedTuple):
    """Result of a PageRank computation.

    Attributes:
      pi: the stationary row vector ξ, shape ``(n,)``, positive and summing to 1.
      iterations: number of power iterations run (0 for the direct solve), int32 scalar.
      residual: ``‖ξ_k − ξ_{k−1}‖₁`` of the last power step (for the solve, ``‖ξ P_pr − ξ‖₁``).
    """

    pi: jax.Array
    iterations: jax.Array
    residual: jax.Array


def _validate(P, mu, init) -> None:
    if isinstance(P, sparse.BCOO):
        _validate_sparse(P)
    else:
        validation.check_row_stochastic("P", P)
    validation.check_open_unit_interval("mu", mu)
    if init is not None:
        if jnp.shape(init) != (jnp.shape(P)[0],):
            raise ValueError(f"init must have shape ({jnp.shape(P)[0]},), got {jnp.shape(init)}")
        validation.check_nonnegative("init", init)


def _validate_sparse(P: sparse.BCOO) -> None:
    validation.check_square_matrix("P", P)
    if P.n_batch or P.n_dense:
        raise ValueError("a sparse P must be a plain 2-D BCOO (no batch or dense dimensions)")
    validation.check_nonnegative("P", P.data)
    if validation.is_concrete(P.data) and validation.is_concrete(P.indices):
        sums = np.zeros(P.shape[0])
        np.add.at(sums, np.asarray(P.indices[:, 0]), np.asarray(P.data, np.float64))
        validation.check_row_sums("P", sums)


def fill_dangling_rows(P: jax.Array) -> jax.Array:
    """P̂: ``P`` with every all-zero (dangling) row replaced by the uniform row 1ᵀ/n."""
    dangling = jnp.sum(P, axis=1, keepdims=True) <= 0
    return jnp.where(dangling, 1.0 / P.shape[0], P)


def walk(P: jax.Array | sparse.BCOO):
    """The map ``x ↦ x P`` of a row vector, prepared once for many applications.

    Dense ``P`` is transposed once, behind an optimisation barrier so that XLA keeps the
    transposed copy instead of folding the transpose back into the product: ``x P`` is then
    the matrix–vector product ``Pᵀ x``, whose outputs are reductions along contiguous rows,
    which reads P closer to the memory-bandwidth floor than XLA's vector–matrix kernel (measured
    by ``benchmarks/power_step.py``; figures in docs/performance.md). The copy costs one
    transpose per solve and doubles the dense matrix's memory while the solve runs. A ``BCOO``
    ``P`` is used as it is.
    """
    if isinstance(P, sparse.BCOO):
        return lambda x: x @ P
    PT = jax.lax.optimization_barrier(P.T)
    return lambda x: jnp.dot(PT, x, precision=_HIGHEST)


def _teleport(xP: jax.Array, mu) -> jax.Array:
    y = (1.0 - mu) * xP
    return y + (1.0 - jnp.sum(y)) / xP.shape[-1]


def teleport_step(x: jax.Array, P: jax.Array | sparse.BCOO, mu) -> jax.Array:
    """One application of P_pr to a row vector on the simplex (docs/method.md §2).

    ``x (1 − μ) P`` plus the mass that leaves through teleport and dangling rows, ``1 − Σ``,
    spread uniformly: exactly ``x P_pr`` with dangling rows uniform, for ``Σ x = 1``.
    ``P`` is dense or a 2-D ``BCOO``.
    """
    xP = x @ P if isinstance(P, sparse.BCOO) else jnp.dot(x, P, precision=_HIGHEST)
    return _teleport(xP, mu)  # one product: no transposed copy (see walk)


def pagerank(
    P: jax.Array | sparse.BCOO,
    mu: float | jax.Array,
    *,
    tol: float = 1e-6,
    max_iters: int = 10_000,
    init: jax.Array | None = None,
    check_every: int = 8,
) -> PageRankResult:
    """PageRank ξ of ``P_pr = (1 − μ) P + (μ/n) 11ᵀ`` by power iteration (docs/method.md §2, seed §4.1).

    Iterates :func:`teleport_step` from ``init`` (normalised; uniform if ``None``) until
    ``‖ξ_k − ξ_{k−1}‖₁ ≤ tol`` or ``max_iters`` steps, inside a ``lax.while_loop`` so it runs
    under ``jit``/``vmap``. Since the step contracts the L1 distance by ``1 − μ``, a cold start
    needs at most ``log(tol / 2) / log(1 − μ)`` steps (about 1,400 for μ = 0.01, tol = 1e-6);
    a warm start from the previous ξ of a slowly changing graph needs far fewer.

    Each trip of the loop runs ``check_every`` steps and tests the stopping rule once, after
    the last of them: on a GPU the loop's condition costs a device-to-host round trip, which can
    exceed a step's cost, so testing every step would make the loop latency-bound.
    The result is then the first ``k`` in ``check_every, 2·check_every, …`` (or ``max_iters``)
    at which the rule holds: at most ``check_every − 1`` extra steps, each of which only
    shrinks the error. With ``check_every >= max_iters`` there is no loop at all: exactly
    ``max_iters`` steps in a fixed-length scan, with no device-to-host round trip (the residual
    still reports how far from ``tol`` the result is).

    Args:
      P: row-stochastic ``(n, n)`` matrix, dense or a 2-D
        ``jax.experimental.sparse.BCOO``; all-zero (dangling) rows teleport uniformly.
      mu: teleport probability, in (0, 1).
      tol: L1 stopping tolerance on successive iterates.
      max_iters: iteration cap (the loop is bounded; steps past it are masked out).
      init: optional non-negative warm start of shape ``(n,)``.
      check_every: power steps per convergence test (1 tests every step).

    Returns:
      :class:`PageRankResult` ``(pi, iterations, residual)``.

    Raises:
      ValueError: on a non-square, negative, non-finite or non-stochastic ``P``, μ outside
        (0, 1), a badly shaped ``init``, or ``max_iters``/``check_every`` < 1 (value checks run
        on concrete inputs only, i.e. outside ``jit``).
    """
    _validate(P, mu, init)
    validation.check_positive_int("max_iters", max_iters)
    validation.check_positive_int("check_every", check_every)
    n = P.shape[0]
    dtype = jnp.result_type(P.dtype, jnp.float32)
    P = P.astype(dtype)
    if init is None:
        x0 = jnp.full((n,), 1.0 / n, dtype)
    else:
        x0 = init.astype(dtype)
        total = jnp.sum(x0)
        x0 = jnp.where(total > 0, x0 / jnp.where(total > 0, total, 1.0), 1.0 / n)

    product = walk(P)

    def cond(carry):
        _, k, residual = carry
        return (residual > tol) & (k < max_iters)

    def step(carry, _):
        x, k, residual = carry
        active = k < max_iters
        x_new = _teleport(product(x), mu)
        return (
            jnp.where(active, x_new, x),
            k + active.astype(k.dtype),
            jnp.where(active, jnp.sum(jnp.abs(x_new - x)), residual),
        ), None

    def trip(carry):
        return jax.lax.scan(step, carry, length=min(check_every, max_iters), unroll=True)[0]

    carry = (x0, jnp.asarray(0, jnp.int32), jnp.asarray(jnp.inf, dtype))
    if check_every >= max_iters:  # one trip runs every step: no loop condition to test
        x, k, residual = trip(carry)
    else:
        x, k, residual = jax.lax.while_loop(cond, trip, carry)
    return PageRankResult(pi=x, iterations=k, residual=residual)


def pagerank_solve(P: jax.Array, mu: float | jax.Array) -> PageRankResult:
    """PageRank ξ by the direct linear solve ``(I − (1 − μ) P̂ᵀ) ξᵀ = (μ/n) 1`` (docs/method.md §2).

    ``P̂`` is ``P`` with dangling (all-zero) rows replaced by the uniform row, which makes the
    system the exact fixed point of :func:`teleport_step`. The matrix is a non-singular
    M-matrix for μ > 0, so the solve is well posed; ξ is renormalised to sum 1 and clipped at 0
    against round-off. Costs O(n³): use it for small graphs and as a reference.

    Returns:
      :class:`PageRankResult` with ``iterations = 0`` and ``residual = ‖ξ P_pr − ξ‖₁``.
    """
    _validate(P, mu, None)
    n = P.shape[0]
    dtype = jnp.result_type(P.dtype, jnp.float32)
    P = P.astype(dtype)
    system = jnp.eye(n, dtype=dtype) - (1.0 - mu) * fill_dangling_rows(P).T
    xi = jnp.linalg.solve(system, jnp.full((n,), mu / n, dtype))
    xi = jnp.clip(xi, 0.0)
    xi = xi / jnp.sum(xi)
    residual = jnp.sum(jnp.abs(teleport_step(xi, P, mu) - xi))
    return PageRankResult(pi=xi, iterations=jnp.asarray(0, jnp.int32), residual=residual)
