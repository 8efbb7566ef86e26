"""The eq.-13 network and the eqs.-14–16 loss against numpy re-computations."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dcnjax
from conftest import float64, random_weighted


def softmax(z):
    e = np.exp(z - z.max(axis=-1, keepdims=True))
    return e / e.sum(axis=-1, keepdims=True)


@pytest.mark.parametrize("features", [3, 200])  # narrower and wider than the hidden layer
def test_dcn_forward_is_eq_13(features):
    rng = np.random.default_rng(0)
    n = 12
    M = np.asarray(dcnjax.gcn_operator(jnp.asarray(random_weighted(n))), np.float64)
    X = rng.normal(size=(n, features))
    with float64():
        model = dcnjax.DCN()
        params = model.init(jax.random.key(0), jnp.asarray(M), jnp.asarray(X))
        W0 = np.asarray(params["params"]["layer_0"]["kernel"])
        W1 = np.asarray(params["params"]["layer_1"]["kernel"])
        assert W0.shape == (features, 64) and W1.shape == (64, 2)
        logits = np.asarray(model.apply(params, jnp.asarray(M), jnp.asarray(X)))
    expected = softmax(M @ np.maximum(M @ X @ W0, 0.0) @ W1)
    np.testing.assert_allclose(softmax(logits), expected, atol=1e-12)


def test_same_parameters_serve_both_operators():
    A = jnp.asarray(random_weighted(10), jnp.float32)
    X = jnp.ones((10, 4))
    model = dcnjax.DCN(hidden=8)
    params = model.init(jax.random.key(1), dcnjax.gcn_operator(A), X)
    out_u = model.apply(params, dcnjax.gcn_operator(A), X)
    out_d = model.apply(params, dcnjax.digraph_operator(A), X)
    assert out_u.shape == out_d.shape == (10, 2)
    assert not np.allclose(out_u, out_d)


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


def test_graph_loss_gradients_are_finite_and_nonzero():
    n, d = 16, 5
    rng = np.random.default_rng(2)
    g = dcnjax.create_graph(n, d, key=jax.random.key(0))
    s = jnp.asarray(rng.normal(size=(64, d)), jnp.float32)
    s2 = jnp.asarray(rng.normal(size=(64, d)), jnp.float32)
    r = jnp.asarray(rng.random(64) * (rng.random(64) < 0.3), jnp.float32)
    g = dcnjax.add_transitions(g, s, s2, r, jnp.zeros(64, bool))
    for operator in ("dcn", "gcn"):
        config = dcnjax.ShapingConfig(operator=operator)
        params = dcnjax.init_params(jax.random.key(3), g, config)
        M, _ = dcnjax.graph_operator(g, config)
        (total, parts), grads = jax.value_and_grad(
            lambda p: (lambda l: (l.total, l))(dcnjax.graph_loss(p, g, M, config)), has_aux=True
        )(params)
        leaves = jax.tree.leaves(grads)
        assert all(np.all(np.isfinite(x)) for x in leaves)
        assert any(np.abs(x).max() > 0 for x in leaves)
        assert float(parts.supervised) > 0 and float(parts.propagation) > 0
