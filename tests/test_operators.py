"""Operators M_d (eq. 11, eq. 10 variant) and M_u against numpy re-derivations."""

import jax.numpy as jnp
import numpy as np
import pytest

import dcnjax
from conftest import GRAPHS, float64, row_normalise, stationary_by_eigenvector


def numpy_digraph_operator(A, mu, variant="self_loops"):
    """Eq. 11 (or eq. 10's P_pr) written out with explicit diagonal matrices."""
    n = A.shape[0]
    if variant == "self_loops":
        D = np.diag((A + np.eye(n)).sum(axis=1))
        P = np.linalg.inv(D) @ (A + np.eye(n))
        xi = stationary_by_eigenvector(P, mu)
        prop = P
    else:
        P = row_normalise(A)
        xi = stationary_by_eigenvector(P, mu)
        P_hat = np.where(P.sum(axis=1, keepdims=True) > 0, P, 1.0 / n)
        prop = (1 - mu) * P_hat + mu / n
    Pi = np.diag(xi) / np.abs(xi).sum()
    root, inv_root = np.sqrt(Pi), np.linalg.inv(np.sqrt(Pi))
    return 0.5 * (root @ prop @ inv_root + inv_root @ prop.T @ root), xi


@pytest.mark.parametrize("variant", ["self_loops", "teleport"])
@pytest.mark.parametrize("solver", ["power", "solve"])
@pytest.mark.parametrize("mu", [0.01, 0.15])
def test_digraph_operator_matches_numpy(adjacency_matrix, variant, solver, mu):
    with float64():
        M, result = dcnjax.digraph_operator_and_pagerank(
            jnp.asarray(adjacency_matrix), mu, variant=variant, solver=solver, tol=1e-13
        )
        ref, xi = numpy_digraph_operator(adjacency_matrix, mu, variant)
        np.testing.assert_allclose(M, ref, atol=1e-9, rtol=0)
        np.testing.assert_allclose(result.pi, xi, atol=1e-10, rtol=0)
        np.testing.assert_array_equal(M, np.asarray(M).T)  # symmetric by construction
        M_only = dcnjax.digraph_operator(jnp.asarray(adjacency_matrix), mu, variant=variant, solver=solver, tol=1e-13)
        np.testing.assert_array_equal(M_only, M)


def test_teleport_variant_has_root_xi_as_unit_eigenvector(adjacency_matrix):
    """With P_pr inside, ξ is stationary for the propagated matrix: M_d √ξ = √ξ, spectrum in [−1, 1]."""
    with float64():
        M, result = dcnjax.digraph_operator_and_pagerank(
            jnp.asarray(adjacency_matrix), 0.15, variant="teleport", solver="solve"
        )
        root = np.sqrt(np.asarray(result.pi))
        np.testing.assert_allclose(np.asarray(M) @ root, root, atol=1e-12)
        eig = np.linalg.eigvalsh(np.asarray(M))
        assert eig.max() == pytest.approx(1.0, abs=1e-10)
        assert eig.min() >= -1.0 - 1e-10


def test_direction_matters_for_digraph_but_not_gcn():
    """Reversing every edge leaves M_u unchanged but changes M_d: the point of the method."""
    A = GRAPHS["random"]()
    np.testing.assert_allclose(dcnjax.gcn_operator(jnp.asarray(A)), dcnjax.gcn_operator(jnp.asarray(A.T)), atol=1e-6)
    M, M_rev = dcnjax.digraph_operator(jnp.asarray(A)), dcnjax.digraph_operator(jnp.asarray(A.T))
    assert np.abs(np.asarray(M) - np.asarray(M_rev)).max() > 1e-2


def test_gcn_operator_by_hand():
    A = np.array([[0.0, 2.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    # S = A + Aᵀ + I = [[1, 2, 0], [2, 1, 1], [0, 1, 1]], degrees (3, 4, 2).
    expected = np.array([
        [1 / 3, 2 / np.sqrt(12), 0.0],
        [2 / np.sqrt(12), 1 / 4, 1 / np.sqrt(8)],
        [0.0, 1 / np.sqrt(8), 1 / 2],
    ])
    np.testing.assert_allclose(dcnjax.gcn_operator(jnp.asarray(A)), expected, atol=1e-7)


def test_random_walk_with_self_loops_by_hand():
    A = np.array([[0.0, 3.0], [0.0, 0.0]])
    np.testing.assert_allclose(dcnjax.random_walk_with_self_loops(jnp.asarray(A)), [[0.25, 0.75], [0.0, 1.0]])
    np.testing.assert_allclose(dcnjax.random_walk(jnp.asarray(A)), [[0.0, 1.0], [0.0, 0.0]])
