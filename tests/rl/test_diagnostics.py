"""Shaping diagnostics (dcnjax.rl.diagnostics) against scipy and numpy re-derivations."""

import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats as scipy_stats

from dcnjax.graph import average_ranks
from dcnjax.rl import diagnostics
from dcnjax.rl.advantages import gae


def test_average_ranks_and_spearman_match_scipy_with_ties_and_a_mask():
    rng = np.random.default_rng(0)
    x = rng.integers(0, 6, 40).astype(np.float32)  # many ties
    y = (x + rng.normal(0, 2.0, 40)).astype(np.float32)
    mask = rng.random(40) < 0.7
    ranks = np.asarray(average_ranks(jnp.asarray(x), jnp.asarray(mask)))
    np.testing.assert_allclose(ranks[mask], scipy_stats.rankdata(x[mask]) - 1)
    assert np.all(ranks[~mask] == 0)
    rho = float(diagnostics.spearman(jnp.asarray(x), jnp.asarray(y), jnp.asarray(mask)))
    assert rho == pytest.approx(scipy_stats.spearmanr(x[mask], y[mask]).statistic, abs=1e-5)
    # Unmasked entries do not count, whatever their values.
    x2 = np.where(mask, x, 1e6).astype(np.float32)
    assert float(diagnostics.spearman(jnp.asarray(x2), jnp.asarray(y), jnp.asarray(mask))) == pytest.approx(rho, abs=1e-6)
    # Negative control: an independent ordering correlates near zero.
    z = rng.permutation(y)
    assert abs(float(diagnostics.spearman(jnp.asarray(z), jnp.asarray(y), jnp.ones(40, bool)))) < 0.4


def test_pearson_and_std_ratio_match_numpy_and_are_nan_when_undefined():
    rng = np.random.default_rng(1)
    x, y = rng.normal(size=(2, 50)).astype(np.float32)
    y = y + 0.5 * x
    assert float(diagnostics.pearson(x, y)) == pytest.approx(np.corrcoef(x, y)[0, 1], abs=1e-5)
    assert float(diagnostics.std_ratio(x, y)) == pytest.approx(x.std() / y.std(), rel=1e-5)
    assert np.isnan(float(diagnostics.pearson(x, np.ones(50, np.float32))))
    assert np.isnan(float(diagnostics.std_ratio(x, np.zeros(50, np.float32))))
    assert np.isnan(float(diagnostics.spearman(np.ones(5, np.float32), np.arange(5, dtype=np.float32), np.ones(5, bool))))


def test_binary_entropy_and_label_entropy():
    p = np.array([0.0, 0.1, 0.5, 0.9, 1.0], np.float32)
    expected = [scipy_stats.entropy([q, 1 - q]) for q in p]
    np.testing.assert_allclose(diagnostics.binary_entropy(p), expected, atol=1e-6)
    mask = np.array([True, True, False, True, False])
    assert float(diagnostics.mean_label_entropy(p, mask)) == pytest.approx(np.mean(np.array(expected)[mask]), abs=1e-6)
    # Evenly spread labels (ranks) have mean entropy ≈ ½ nat, the floor of their cross-entropy.
    ranks = np.linspace(0, 1, 1001, dtype=np.float32)
    assert float(diagnostics.mean_label_entropy(ranks, np.ones(1001, bool))) == pytest.approx(0.5, abs=1e-3)


def test_shaping_advantage_share_is_the_shaping_part_of_the_shaped_gae():
    """GAE is linear in the rewards: GAE(r + F; V) − GAE(r; V) = GAE(F; 0) (cut at episode
    ends), the part whose std the share compares with the shaped advantage's."""
    rng = np.random.default_rng(2)
    T, E, gamma, lam = 10, 6, 0.95, 0.9
    r, F, v, v_next = rng.normal(size=(4, T, E)).astype(np.float32)
    term = rng.random((T, E)) < 0.05
    done = term | (rng.random((T, E)) < 0.05)
    shaped, _ = gae(r + F, v, v_next, term, done, gamma, lam)
    plain, _ = gae(r, v, v_next, term, done, gamma, lam)
    part = np.asarray(shaped) - np.asarray(plain)
    share = float(diagnostics.shaping_advantage_share(F, term, done, shaped, gamma, lam))
    assert share == pytest.approx(part.std() / np.asarray(shaped).std(), rel=1e-4)
    # Negative control: no shaping, no share.
    assert float(diagnostics.shaping_advantage_share(np.zeros_like(F), term, done, plain, gamma, lam)) == 0.0
