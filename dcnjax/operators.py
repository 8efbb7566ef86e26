"""Graph convolution operators: the PageRank digraph operator M_d and the GCN operator M_u.

Both take a dense weighted adjacency ``A`` (``A[i, j]`` = weight of the directed edge i → j,
e.g. how often the transition i → j was seen) and return a dense symmetric ``(n, n)`` matrix
``M`` that the two-layer network of eq. 13 multiplies node features with. φ_DCN and φ_GCN
differ only in which of the two is passed (seed §5.4).
"""

from __future__ import annotations

from typing import Literal

import jax
import jax.numpy as jnp

from dcnjax import validation
from dcnjax.pagerank import PageRankOptions, PageRankResult, fill_dangling_rows, pagerank, pagerank_solve

DigraphVariant = Literal["self_loops", "teleport"]
DIGRAPH_VARIANTS: tuple[str, ...] = ("self_loops", "teleport")


def random_walk_with_self_loops(A: jax.Array) -> jax.Array:
    """P̃ = D̃⁻¹ (A + I), D̃ = diag(row sums of A + I) (docs/method.md §2, eq. 11's P̃).

    Every row has the self-loop's weight 1, so P̃ is row-stochastic with no dangling rows.
    """
    A_loop = A + jnp.eye(A.shape[0], dtype=A.dtype)
    return A_loop / jnp.sum(A_loop, axis=1, keepdims=True)


def random_walk(A: jax.Array) -> jax.Array:
    """P_rw = D⁻¹ A (seed §4.1); rows of nodes with no out-edge stay zero (dangling)."""
    degree = jnp.sum(A, axis=1, keepdims=True)
    return jnp.where(degree > 0, A / jnp.where(degree > 0, degree, 1.0), 0.0)


def teleport_matrix(P: jax.Array, mu) -> jax.Array:
    """P_pr = (1 − μ) P̂ + (μ/n) 11ᵀ, P̂ = P with dangling rows uniform (seed §4.1, eq. 10)."""
    return (1.0 - mu) * fill_dangling_rows(P) + mu / P.shape[0]


def symmetrized_operator(P: jax.Array, pi: jax.Array) -> jax.Array:
    """½ (Π^½ P Π^-½ + Π^-½ Pᵀ Π^½), Π = diag(ξ)/‖ξ‖₁ (docs/method.md §3, eqs. 10–11).

    Entry (i, j) of ``B = Π^½ P Π^-½`` is ``√ξ_i P_ij / √ξ_j``, and the second term is ``Bᵀ``,
    so the result is ``(B + Bᵀ)/2``: symmetric by construction. ξ must be strictly positive
    (PageRank's is, for μ > 0).
    """
    root = jnp.sqrt(pi / jnp.sum(pi))
    B = root[:, None] * P / root[None, :]
    return 0.5 * (B + B.T)


def digraph_operator_and_pagerank(
    A: jax.Array,
    options: PageRankOptions = PageRankOptions(),
    *,
    variant: DigraphVariant = "self_loops",
    init: jax.Array | None = None,
) -> tuple[jax.Array, PageRankResult]:
    """The PageRank digraph operator M_d and the PageRank result it was built from.

    ``variant="self_loops"`` (default, docs/method.md §3, eq. 11): P̃ = D̃⁻¹(A + I), ξ = PageRank of
    P̃ with teleport μ, and M_d = ½(Π^½ P̃ Π^-½ + Π^-½ P̃ᵀ Π^½). The teleport makes ξ unique and
    positive; the operator itself propagates along observed (and self-loop) edges only.

    ``variant="teleport"`` (eq. 10's exact form): P_pr = (1 − μ) D⁻¹A + (μ/n) 11ᵀ (dangling rows
    uniform) and M_d = ½(Π^½ P_pr Π^-½ + Π^-½ P_prᵀ Π^½), whose Laplacian I − M_d is eq. 10. Here
    ξ is exactly stationary for the propagated matrix, so M_d √ξ = √ξ; the operator is dense.

    ``options`` (:class:`~dcnjax.pagerank.PageRankOptions`) sets μ and the solver:
    :func:`~dcnjax.pagerank` (power iteration, warm-started from ``init``) or
    :func:`~dcnjax.pagerank_solve` (direct, O(n³)).

    Returns:
      ``(M_d, pagerank_result)``; no gradient flows through either (the operator is a function
      of the graph, not of network parameters).
    """
    validation.check_adjacency("A", A)
    if not isinstance(options, PageRankOptions):
        raise ValueError(f"options must be a PageRankOptions (e.g. PageRankOptions(mu={options!r})), got {options!r}")
    validation.check_choice("variant", variant, DIGRAPH_VARIANTS)
    A = jax.lax.stop_gradient(jnp.asarray(A, jnp.result_type(A, jnp.float32)))
    if variant == "self_loops":
        P = random_walk_with_self_loops(A)
    else:
        P = random_walk(A)
    mu = options.mu
    if options.solver == "power":
        result = pagerank(P, mu, tol=options.tol, max_iters=options.max_iters, init=init, check_every=options.check_every)
    else:
        result = pagerank_solve(P, mu)
    propagated = P if variant == "self_loops" else teleport_matrix(P, mu)
    return symmetrized_operator(propagated, result.pi), result


def digraph_operator(A: jax.Array, options: PageRankOptions = PageRankOptions(), **kwargs) -> jax.Array:
    """Dense PageRank digraph operator M_d of eq. 11 (docs/method.md §3).

    M_d = ½ (Π^½ P̃ Π^-½ + Π^-½ P̃ᵀ Π^½), P̃ = D̃⁻¹(A + I), Π = diag(ξ)/‖ξ‖₁ with ξ the PageRank
    of P̃ (teleport μ). Symmetric. The arguments are :func:`digraph_operator_and_pagerank`'s
    (which also gives ``variant="teleport"``, eq. 10's teleport-inside form).
    """
    return digraph_operator_and_pagerank(A, options, **kwargs)[0]


def gcn_operator(A: jax.Array) -> jax.Array:
    """Dense undirected GCN operator M_u = D^-½ (A + Aᵀ + I) D^-½ (docs/method.md §4, Kipf & Welling).

    D = diag(row sums of A + Aᵀ + I). Direction is discarded by the symmetrisation; this is
    the φ_GCN baseline's operator.
    """
    validation.check_adjacency("A", A)
    A = jax.lax.stop_gradient(jnp.asarray(A, jnp.result_type(A, jnp.float32)))
    S = A + A.T + jnp.eye(A.shape[0], dtype=A.dtype)
    inv_root = 1.0 / jnp.sqrt(jnp.sum(S, axis=1))
    return inv_root[:, None] * S * inv_root[None, :]
