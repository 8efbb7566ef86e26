"""Shared fixtures: small graphs of the families the PageRank tests sweep, and a float64 switch."""

import contextlib
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

# The repository root, so that tests import the benchmarks' helpers as ``benchmarks.<name>``
# however pytest is started (``python -m pytest`` puts the working directory on the path,
# ``pytest`` does not).
ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


@contextlib.contextmanager
def float64():
    """Run a block with 64-bit JAX arrays (for comparisons at tight tolerance)."""
    if hasattr(jax, "enable_x64"):
        with jax.enable_x64(True):
            yield
    else:  # older JAX
        from jax.experimental import enable_x64

        with enable_x64():
            yield


def chain(n=12):
    A = np.zeros((n, n))
    A[np.arange(n - 1), np.arange(1, n)] = 1.0
    return A


def random_weighted(n=20, density=0.3, seed=0):
    rng = np.random.default_rng(seed)
    return rng.random((n, n)) * (rng.random((n, n)) < density) * 5.0


def bipartite(n_left=6, n_right=9, seed=1):
    rng = np.random.default_rng(seed)
    n = n_left + n_right
    A = np.zeros((n, n))
    A[:n_left, n_left:] = rng.random((n_left, n_right)) + 0.1
    A[n_left:, :n_left] = rng.random((n_right, n_left)) + 0.1
    return A


def dangling_heavy(n=16, seed=2):
    A = random_weighted(n, density=0.5, seed=seed)
    A[np.random.default_rng(seed).random(n) < 0.7] = 0.0  # most rows have no out-edge
    return A


def with_isolated(n=15, seed=3):
    A = random_weighted(n, density=0.4, seed=seed)
    for i in (0, 7, 14):
        A[i, :] = 0.0
        A[:, i] = 0.0
    return A


GRAPHS = {
    "chain": chain,
    "random": random_weighted,
    "bipartite": bipartite,
    "dangling_heavy": dangling_heavy,
    "isolated": with_isolated,
}


@pytest.fixture(params=sorted(GRAPHS))
def adjacency_matrix(request):
    return GRAPHS[request.param]()


def row_normalise(A):
    """D⁻¹A in numpy, dangling rows left at zero."""
    s = A.sum(axis=1, keepdims=True)
    return np.divide(A, s, out=np.zeros_like(A), where=s > 0)


def stationary_by_eigenvector(P, mu):
    """Reference ξ: the eigenvalue-1 left eigenvector of P_pr (dangling rows uniform), numpy."""
    n = P.shape[0]
    P_hat = np.where(P.sum(axis=1, keepdims=True) > 0, P, 1.0 / n)
    P_pr = (1 - mu) * P_hat + mu / n
    vals, vecs = np.linalg.eig(P_pr.T)
    v = np.real(vecs[:, np.argmin(np.abs(vals - 1.0))])
    return v / v.sum()
