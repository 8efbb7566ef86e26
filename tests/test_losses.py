"""The eqs.-14–16 loss (dcnjax.losses) against numpy re-computations."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dcnjax
from tests.conftest import random_weighted


def softmax(z):
    e = np.exp(z - z.max(axis=-1, keepdims=True))
    return e / e.sum(axis=-1, keepdims=True)


def numpy_loss(logits, labels, mask, W, eta):
    p = softmax(logits)
    ce = -(labels * np.log(p[:, 1]) + (1 - labels) * np.log(p[:, 0]))
    sup = (ce * mask).sum() / max(mask.sum(), 1)
    diff = p[:, None, :] - p[None, :, :]
    prop = (W * (diff**2).sum(-1)).sum()
    return sup + eta * prop, sup, prop


@pytest.mark.parametrize("classes", [2, 3])
def test_loss_parts_match_numpy(classes):
    rng = np.random.default_rng(1)
    n = 15
    logits = rng.normal(size=(n, classes)) * 2
    labels = rng.random(n)
    mask = rng.random(n) < 0.4
    W = random_weighted(n, seed=4)
    W /= W.sum()
    loss = dcnjax.dcn_loss(jnp.asarray(logits, jnp.float32), jnp.asarray(labels, jnp.float32),
                           jnp.asarray(mask), jnp.asarray(W, jnp.float32), 10.0)
    if classes == 2:
        total, sup, prop = numpy_loss(logits, labels, mask, W, 10.0)
    else:  # classes other than 1 pool into "not optimal"
        p = softmax(logits)
        ce = -(labels * np.log(p[:, 1]) + (1 - labels) * np.log(1 - p[:, 1]))
        sup = (ce * mask).sum() / mask.sum()
        prop = (W * ((p[:, None] - p[None]) ** 2).sum(-1)).sum()
        total = sup + 10 * prop
    np.testing.assert_allclose([loss.total, loss.supervised, loss.propagation], [total, sup, prop], rtol=2e-5, atol=1e-6)


def test_no_labels_gives_zero_supervised_loss():
    loss = dcnjax.dcn_loss(jnp.zeros((4, 2)), jnp.zeros(4), jnp.zeros(4, bool), jnp.zeros((4, 4)))
    assert float(loss.supervised) == 0.0 and float(loss.total) == 0.0


def unshifted_propagation_loss(probs, W):
    """The expansion of eq. 16 on φ itself (dcnjax's before 2026-12-25): the negative control."""
    sq = jnp.sum(probs * probs, axis=-1)
    return jnp.dot(W.sum(1), sq) + jnp.dot(W.sum(0), sq) - 2.0 * jnp.sum(probs * jnp.dot(W, probs))


def test_the_propagation_loss_is_accurate_when_the_potentials_are_nearly_equal():
    """An untrained network's φ's differ by about 1e-3: eq. 16 is then below 1e-6, and an
    expansion of the square on φ itself loses it to rounding (a difference of sums of order 1).
    In float32, against a float64 double sum, the shifted expansion keeps the value and the
    gradient to 1e-4; the unshifted one (the control) misses the value by more than 1%."""
    rng = np.random.default_rng(7)
    n = 256
    probs = softmax(rng.normal(scale=1e-3, size=(n, 2)))
    W = random_weighted(n, seed=3)
    W /= W.sum()
    exact = (W * ((probs[:, None] - probs[None]) ** 2).sum(-1)).sum()
    exact_grad = 2.0 * ((W + W.T).sum(1)[:, None] * probs - (W + W.T) @ probs)
    p32, W32 = jnp.asarray(probs, jnp.float32), jnp.asarray(W, jnp.float32)
    ours = float(dcnjax.propagation_loss(p32, W32))
    grad = np.asarray(jax.grad(dcnjax.propagation_loss)(p32, W32), np.float64)
    control = float(unshifted_propagation_loss(p32, W32))
    assert exact < 1e-6
    assert abs(ours - exact) / exact < 1e-4
    assert np.linalg.norm(grad - exact_grad) / np.linalg.norm(exact_grad) < 1e-4
    assert abs(control - exact) / exact > 1e-2
