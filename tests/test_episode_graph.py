"""The reference recipe's graph (dcnjax.episode_graph) against independent re-derivations:
networkx's PageRank and adjacency, numpy's eigen-solve and the reference's formulas written out
in numpy; and the per-episode fits against hand-built single steps, with negative controls."""

import jax
import jax.numpy as jnp
import networkx as nx
import numpy as np
import optax
import pytest

from dcnjax import episode_graph as eg
from dcnjax.model import DCN


def undirected_chain(length: int) -> np.ndarray:
    return nx.to_numpy_array(nx.path_graph(length), nodelist=range(length))


@pytest.mark.parametrize("length", [1, 2, 3, 7])
def test_gcn_operator_is_the_row_normalised_chain_with_self_loops(length):
    n = 9
    A = undirected_chain(length) + np.eye(length)
    expected = np.zeros((n, n))
    expected[:length, :length] = A / A.sum(axis=1, keepdims=True)  # pygcn's normalize(adj + I)
    np.testing.assert_allclose(eg.chain_gcn_operator(length, n).dense(), expected, atol=1e-7)


@pytest.mark.parametrize("length", [1, 2, 5, 40])
@pytest.mark.parametrize("mu", [0.01, 0.15])
def test_chain_pagerank_matches_networkx(length, mu):
    G = nx.DiGraph()
    G.add_nodes_from(range(length))
    G.add_weighted_edges_from([(t, t, 1.0) for t in range(length)] + [(t, t + 1, 1.0) for t in range(length - 1)])
    expected = nx.pagerank(G, alpha=1 - mu, tol=1e-13, max_iter=10_000)
    xi = np.asarray(eg.chain_pagerank(length, length + 3, mu))
    np.testing.assert_allclose(xi[:length], [expected[t] for t in range(length)], rtol=1e-4)
    assert np.all(xi[length:] == 0) and abs(xi.sum() - 1) < 1e-5


@pytest.mark.parametrize("length", [2, 6, 30])
def test_digraph_operator_matches_eq11_in_numpy(length):
    mu, n = 0.01, length + 4
    A = np.zeros((length, length))
    A[np.arange(length - 1), np.arange(1, length)] = 1.0  # the directed chain t -> t+1
    P = (A + np.eye(length)) / (A + np.eye(length)).sum(axis=1, keepdims=True)
    P_pr = (1 - mu) * P + mu / length
    w, v = np.linalg.eig(P_pr.T)
    xi = np.real(v[:, np.argmax(np.real(w))])
    xi = xi / xi.sum()
    B = np.sqrt(xi)[:, None] * P / np.sqrt(xi)[None, :]
    expected = np.zeros((n, n))
    expected[:length, :length] = 0.5 * (B + B.T)
    got = np.asarray(eg.chain_digraph_operator(length, n, mu).dense())
    np.testing.assert_allclose(got, expected, atol=1e-5)
    # negative control: the undirected operator is another matrix
    assert not np.allclose(np.asarray(eg.chain_gcn_operator(length, n).dense()), expected, atol=1e-3)


def test_tridiagonal_product_is_the_dense_product():
    rng = np.random.default_rng(0)
    op = eg.Tridiagonal(*(jnp.asarray(rng.normal(size=6)) for _ in range(3)))
    x = jnp.asarray(rng.normal(size=(6, 3)))
    np.testing.assert_allclose(op @ x, op.dense() @ x, atol=1e-6)
    np.testing.assert_allclose(eg.identity(6) @ x, x)


def test_payout_labels_follow_the_reference():
    r = np.zeros(10, np.float32)
    r[[2, 4, 6]] = [5.0, 9.0, 8.31777]
    labels, weights = eg.payout_labels(jnp.asarray(r), 8, eg.SIGMOID_THRESHOLD)
    # node 0: class 0; paying nodes 2 (5 < 8.32), 4, 6 (≥ threshold); the last node 7 (r = 0): class 0
    np.testing.assert_array_equal(weights, [1, 0, 1, 0, 1, 0, 1, 1, 0, 0])
    np.testing.assert_array_equal(labels, [0, 0, 0, 0, 1, 0, 1, 0, 0, 0])
    # the threshold is where float32 sigmoid(2r) rounds to 1.0 (torch's long() truncates the rest)
    sigmoid = lambda x: np.float32(1) / (np.float32(1) + np.exp(-np.float32(2) * np.float32(x)))
    assert sigmoid(8.31777) == 1.0 and sigmoid(8.31776) < 1.0
    # node 0 paying (an undelayed reward) takes its payout's label and counts twice
    r0 = np.zeros(4, np.float32)
    r0[0] = 20.0
    labels, weights = eg.payout_labels(jnp.asarray(r0), 3)
    np.testing.assert_array_equal(weights, [2, 0, 1, 0])
    np.testing.assert_array_equal(labels, [1, 0, 0, 0])
    # a one-node episode: node 0, class 0, once
    labels, weights = eg.payout_labels(jnp.asarray(r0), 1)
    np.testing.assert_array_equal(weights, [1, 0, 0, 0])
    np.testing.assert_array_equal(labels, [0, 0, 0, 0])
    # another threshold moves the cut
    labels, _ = eg.payout_labels(jnp.asarray(r), 8, 4.0)
    assert labels[2] == 1


def numpy_episode_loss(logits, labels, weights, length, eta):
    logp = logits - np.log(np.exp(logits).sum(axis=1, keepdims=True))
    nll = -np.where(labels > 0, logp[:, 1], logp[:, 0])
    p = np.exp(logp[:length, 1])
    L = np.diag(undirected_chain(length).sum(axis=1)) - undirected_chain(length)
    return (weights * nll).sum() / weights.sum() + eta * p @ L @ p


def test_episode_loss_is_nll_plus_unnormalised_laplacian():
    rng = np.random.default_rng(1)
    logits = rng.normal(size=(12, 2)).astype(np.float32)
    r = np.zeros(12, np.float32)
    r[[3, 7]] = [10.0, 2.0]
    labels, weights = (np.asarray(x) for x in eg.payout_labels(jnp.asarray(r), 9))
    got = eg.episode_loss(jnp.asarray(logits), jnp.asarray(r), 9, eta=10.0)
    np.testing.assert_allclose(got.total, numpy_episode_loss(logits.astype(np.float64), labels, weights, 9, 10.0),
                               rtol=1e-5)
    # the regulariser is a sum over edges: it doubles when the same differences appear twice as often
    p = jnp.asarray([0.0, 1.0] * 6)
    assert float(eg.chain_laplacian_quadratic(p, 12)) == 11.0
    assert float(eg.chain_laplacian_quadratic(p, 6)) == 5.0


# ---- the fits --------------------------------------------------------------------------------
F, C = 4, 8
MODEL = DCN(hidden=6, classes=2, use_bias=True, weight_init="uniform")
OPTIMIZER = optax.adam(1e-2)


def gcn_chain(length, n):
    return eg.chain_gcn_operator(length, n)


def one_step(params, opt_state, x, r):
    """One Adam step on one whole episode with a dense operator (the reference's update_graph)."""
    length = x.shape[0]
    A = undirected_chain(length) + np.eye(length)
    op = jnp.asarray(A / A.sum(axis=1, keepdims=True), jnp.float32)

    def loss(p):
        logits = MODEL.apply(p, op, jnp.asarray(x))
        labels, weights = eg.payout_labels(jnp.asarray(r), length)
        logp = jax.nn.log_softmax(logits)
        nll = -jnp.where(labels > 0, logp[:, 1], logp[:, 0])
        probs = jnp.exp(logp[:, 1])
        lap = jnp.asarray(np.diag(A.sum(1) - 1) - (A - np.eye(length)), jnp.float32)
        return jnp.sum(weights * nll) / jnp.sum(weights) + 10.0 * probs @ lap @ probs

    grads = jax.grad(loss)(params)
    updates, opt_state = OPTIMIZER.update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state


def test_fits_one_step_per_finished_episode_on_its_own_chain_across_batches():
    rng = np.random.default_rng(2)
    params = MODEL.init(jax.random.key(0), eg.identity(C), jnp.zeros((C, F)))
    opt = OPTIMIZER.init(params)
    # one env; batch 1: an episode of 3 steps, then 4 steps of the next; batch 2: 2 more steps of it
    # (it ends there, 6 steps long), then 3 steps of a third that stays unfinished
    x = rng.normal(size=(12, F)).astype(np.float32)
    r = np.where(rng.random(12) < 0.4, 9.0, 0.0).astype(np.float32)
    done = np.zeros(12, bool)
    done[[2, 8]] = True
    buffer = eg.empty_buffer(1, C, F)
    p, o, buffer, fits1 = eg.fit_episodes(params, opt, OPTIMIZER, MODEL.apply, buffer, jnp.asarray(x[:7, None]),
                                          jnp.asarray(r[:7, None]), jnp.asarray(done[:7, None]), gcn_chain, 10.0)
    assert int(fits1.count) == 1 and int(buffer.length[0]) == 4
    p, o, buffer, fits2 = eg.fit_episodes(p, o, OPTIMIZER, MODEL.apply, buffer, jnp.asarray(x[7:, None]),
                                          jnp.asarray(r[7:, None]), jnp.asarray(done[7:, None]), gcn_chain, 10.0)
    assert int(fits2.count) == 1 and int(buffer.length[0]) == 3
    np.testing.assert_array_equal(buffer.features[0, -3:], x[9:])
    # the same two steps by hand, each on its episode alone
    q, qo = one_step(params, opt, x[:3], r[:3])
    q, qo = one_step(q, qo, x[3:9], r[3:9])
    for a, b in zip(jax.tree.leaves(p), jax.tree.leaves(q)):
        np.testing.assert_allclose(a, b, rtol=2e-4, atol=1e-6)
    # negative control: cutting the second episode at the batch boundary is another update
    c, co = one_step(params, opt, x[:3], r[:3])
    c, co = one_step(c, co, x[7:9], r[7:9])
    assert not all(np.allclose(a, b, atol=1e-5) for a, b in zip(jax.tree.leaves(p), jax.tree.leaves(c)))


def test_fits_take_episodes_in_the_order_they_end_over_envs():
    rng = np.random.default_rng(3)
    params = MODEL.init(jax.random.key(1), eg.identity(C), jnp.zeros((C, F)))
    opt = OPTIMIZER.init(params)
    x = rng.normal(size=(5, 2, F)).astype(np.float32)
    r = np.full((5, 2), 9.0, np.float32)
    done = np.zeros((5, 2), bool)
    done[3, 0] = done[1, 1] = done[4, 1] = True  # env 1 ends first (step 1), then env 0 (3), then env 1 (4)
    p, _, buffer, fits = eg.fit_episodes(params, opt, OPTIMIZER, MODEL.apply, eg.empty_buffer(2, C, F),
                                         jnp.asarray(x), jnp.asarray(r), jnp.asarray(done), gcn_chain, 10.0)
    assert int(fits.count) == 3 and list(np.asarray(buffer.length)) == [1, 0]
    q, qo = one_step(params, opt, x[:2, 1], r[:2, 1])
    q, qo = one_step(q, qo, x[:4, 0], r[:4, 0])
    q, qo = one_step(q, qo, x[2:5, 1], r[2:5, 1])
    for a, b in zip(jax.tree.leaves(p), jax.tree.leaves(q)):
        np.testing.assert_allclose(a, b, rtol=2e-4, atol=1e-6)


def test_fits_are_jittable_and_vmappable_with_different_episode_counts():
    params = MODEL.init(jax.random.key(0), eg.identity(C), jnp.zeros((C, F)))
    opt = OPTIMIZER.init(params)
    x = jnp.ones((6, 1, F))
    done = jnp.asarray([[[0], [1], [0], [0], [0], [1]], [[0], [0], [0], [0], [0], [0]]], bool)

    def run(d):
        return eg.fit_episodes(params, opt, OPTIMIZER, MODEL.apply, eg.empty_buffer(1, C, F), x, jnp.ones((6, 1)),
                               d, gcn_chain, 10.0)[3].count

    np.testing.assert_array_equal(jax.jit(jax.vmap(run))(done), [2, 0])


def test_potential_through_the_identity_is_the_network_as_an_mlp():
    """Φ(s) = exp(GCN(H, I))[:, 1] (control/storage.py:63,72-73): with I for the adjacency each
    layer is x W + b, so Φ is softmax(relu(h W0 + b0) W1 + b1)[1], re-derived in numpy."""
    rng = np.random.default_rng(6)
    h = rng.normal(size=(5, F)).astype(np.float32)
    params = MODEL.init(jax.random.key(3), eg.identity(5), jnp.zeros((5, F)))
    logits = MODEL.apply(params, eg.identity(5), jnp.asarray(h))
    p = jax.tree.map(np.asarray, params["params"])
    hidden = np.maximum(h @ p["layer_0"]["kernel"] + p["layer_0_bias"], 0)
    expected = hidden @ p["layer_1"]["kernel"] + p["layer_1_bias"]
    np.testing.assert_allclose(logits, expected, rtol=1e-5, atol=1e-6)
    # pygcn's initialisation: every weight and bias within ±1/√width of its layer
    assert np.abs(p["layer_0"]["kernel"]).max() <= 1 / np.sqrt(6) and np.abs(p["layer_1_bias"]).max() <= 1 / np.sqrt(2)
    # negative control: through the chain's operator the same network mixes neighbours
    assert not np.allclose(MODEL.apply(params, eg.chain_gcn_operator(5, 5), jnp.asarray(h)), expected, atol=1e-3)
