"""PageRank (SPEC item 2) against an eigenvector reference, the linear solve and networkx."""

import math

import jax
import jax.numpy as jnp
import networkx as nx
import numpy as np
import pytest

import dcnjax
from conftest import float64, random_weighted, row_normalise, stationary_by_eigenvector

MUS = (0.01, 0.15)


def networkx_pagerank(P, mu):
    G = nx.DiGraph()
    G.add_nodes_from(range(P.shape[0]))
    for i, j in zip(*np.nonzero(P)):
        G.add_edge(int(i), int(j), weight=float(P[i, j]))
    pr = nx.pagerank(G, alpha=1.0 - mu, tol=1e-14, max_iter=100_000, weight="weight")
    return np.array([pr[i] for i in range(P.shape[0])])


def walks(A):
    """Both row-stochastic forms the library feeds PageRank: D⁻¹A (dangling rows) and P̃."""
    n = A.shape[0]
    return {"rw": row_normalise(A), "self_loops": row_normalise(A + np.eye(n))}


@pytest.mark.parametrize("mu", MUS)
def test_power_iteration_matches_references(adjacency_matrix, mu):
    with float64():
        for P in walks(adjacency_matrix).values():
            ref = stationary_by_eigenvector(P, mu)
            result = dcnjax.pagerank(jnp.asarray(P), mu, tol=1e-13, max_iters=20_000)
            solved = dcnjax.pagerank_solve(jnp.asarray(P), mu)
            np.testing.assert_allclose(result.pi, ref, atol=1e-10, rtol=0)
            np.testing.assert_allclose(solved.pi, ref, atol=1e-12, rtol=0)
            np.testing.assert_allclose(result.pi, networkx_pagerank(P, mu), atol=1e-10, rtol=0)
            assert float(result.residual) <= 1e-13
            assert float(solved.residual) <= 1e-12
            assert int(solved.iterations) == 0


@pytest.mark.parametrize("mu", MUS)
def test_distribution_is_positive_and_sums_to_one(adjacency_matrix, mu):
    for P in walks(adjacency_matrix).values():
        for result in (dcnjax.pagerank(jnp.asarray(P, jnp.float32), mu),
                       dcnjax.pagerank_solve(jnp.asarray(P, jnp.float32), mu)):
            pi = np.asarray(result.pi)
            assert pi.dtype == np.float32
            assert np.all(pi > 0)
            assert abs(pi.sum() - 1.0) < 1e-5


@pytest.mark.parametrize("mu", MUS)
def test_float32_error_within_contraction_bound(adjacency_matrix, mu):
    """‖ξ_k − ξ‖₁ ≤ residual · (1 − μ)/μ, plus float32 round-off."""
    tol = 1e-6
    for P in walks(adjacency_matrix).values():
        result = dcnjax.pagerank(jnp.asarray(P, jnp.float32), mu, tol=tol)
        err = np.abs(np.asarray(result.pi, np.float64) - stationary_by_eigenvector(P, mu)).sum()
        assert err <= tol * (1 - mu) / mu + 1e-5


@pytest.mark.parametrize("mu", MUS)
def test_iterations_within_contraction_bound(adjacency_matrix, mu):
    """The L1 step shrinks by (1 − μ) per iteration, starting from at most 2."""
    tol = 1e-10
    bound = math.ceil(math.log(tol / 2.0) / math.log(1.0 - mu)) + 1
    with float64():
        for P in walks(adjacency_matrix).values():
            result = dcnjax.pagerank(jnp.asarray(P), mu, tol=tol, max_iters=100_000)
            assert 1 <= int(result.iterations) <= bound
            assert float(result.residual) <= tol


def test_iteration_cap_is_respected():
    P = row_normalise(np.eye(30, k=1) + np.eye(30, k=-1))  # slowly mixing path
    result = dcnjax.pagerank(jnp.asarray(P, jnp.float32), 0.01, tol=1e-12, max_iters=7)
    assert int(result.iterations) == 7
    assert float(result.residual) > 1e-12


@pytest.mark.parametrize("mu", MUS)
def test_warm_start_converges_in_fewer_iterations(mu):
    A = random_weighted(40, density=0.2, seed=5)
    A_next = A.copy()
    A_next[3, 7] += 1.0  # the graph after a few more transitions
    A_next[11, 2] += 1.0
    with float64():
        old = dcnjax.pagerank(jnp.asarray(row_normalise(A + np.eye(40))), mu, tol=1e-12)
        P_next = jnp.asarray(row_normalise(A_next + np.eye(40)))
        cold = dcnjax.pagerank(P_next, mu, tol=1e-12)
        warm = dcnjax.pagerank(P_next, mu, tol=1e-12, init=old.pi)
        assert int(warm.iterations) < int(cold.iterations)
        np.testing.assert_allclose(warm.pi, cold.pi, atol=1e-10)
        # Warm-starting from the exact answer stops at once.
        exact = dcnjax.pagerank(P_next, mu, tol=1e-12, init=cold.pi)
        assert int(exact.iterations) <= 2


def test_dangling_rows_do_not_leak_mass():
    P = np.zeros((5, 5))
    P[0, 1] = 1.0  # every other row is dangling
    for result in (dcnjax.pagerank(jnp.asarray(P, jnp.float32), 0.01, tol=1e-8),
                   dcnjax.pagerank_solve(jnp.asarray(P, jnp.float32), 0.01)):
        assert abs(float(jnp.sum(result.pi)) - 1.0) < 1e-6
    # All-dangling: the uniform distribution, after one step.
    result = dcnjax.pagerank(jnp.zeros((4, 4)), 0.01)
    np.testing.assert_allclose(result.pi, np.full(4, 0.25), atol=1e-7)


def test_jit_and_vmap_over_a_batch_of_graphs():
    Ps = np.stack([row_normalise(random_weighted(10, seed=s) + np.eye(10)) for s in range(4)])
    batched = jax.jit(jax.vmap(lambda P: dcnjax.pagerank(P, 0.15, tol=1e-7)))(jnp.asarray(Ps, jnp.float32))
    for P, pi in zip(Ps, batched.pi):
        np.testing.assert_allclose(pi, stationary_by_eigenvector(P, 0.15), atol=1e-5)
    assert batched.iterations.shape == (4,)


def test_traced_mu():
    P = jnp.asarray(row_normalise(random_weighted(10) + np.eye(10)), jnp.float32)
    f = jax.jit(lambda mu: dcnjax.pagerank(P, mu, tol=1e-7).pi)
    np.testing.assert_allclose(f(0.15), stationary_by_eigenvector(np.asarray(P, np.float64), 0.15), atol=1e-5)
