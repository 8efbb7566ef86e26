"""Potential-based shaping (eqs. 7–9): telescoping, termination, policy invariance, and the
config's route to the operator and the DCN loss."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import dcnjax

S, A_, GAMMA = 7, 3, 0.9
TERMINAL = S - 1


def tabular_graph(seed=0, config=dcnjax.ShapingConfig()):
    """A graph whose nodes are the states of a small MDP (one-hot centroids), with trained-ish params."""
    rng = np.random.default_rng(seed)
    onehot = np.eye(S, dtype=np.float32)
    g = dcnjax.create_graph(S, S, assignment="centroids", centroids=onehot)
    s = rng.integers(0, S, 300)
    s2 = (s + rng.integers(0, 3, 300)) % S
    r = (s2 == TERMINAL).astype(np.float32)
    returns = (s2 / S + r).astype(np.float32)  # a return-to-go that grows towards the terminal state
    g = dcnjax.add_transitions(g, onehot[s], onehot[s2], r, s2 == TERMINAL, returns)
    params = dcnjax.init_params(jax.random.key(seed), g, config)
    return g, params, onehot


@pytest.mark.parametrize("operator", ["dcn", "gcn"])
@pytest.mark.parametrize("kind", ["beta", "alpha_beta"])
def test_telescoping_sum(operator, kind):
    config = dcnjax.ShapingConfig(operator=operator, potential=kind)
    g, params, onehot = tabular_graph(1, config)
    rng = np.random.default_rng(2)
    states = onehot[rng.integers(0, S, 25)]  # s_0 .. s_T, T = 24
    F = dcnjax.shape(params, g, states[:-1], states[1:], gamma=GAMMA, config=config)
    phi = dcnjax.potential(params, g, states, config=config)
    discounts = GAMMA ** np.arange(24)
    T = 24
    np.testing.assert_allclose((discounts * F).sum(), GAMMA**T * phi[-1] - phi[0], atol=1e-5)
    # Ending in a true termination: the tail potential vanishes.
    terminated = np.zeros(24, bool)
    terminated[-1] = True
    F_term = dcnjax.shape(params, g, states[:-1], states[1:], gamma=GAMMA, terminated=terminated, config=config)
    np.testing.assert_allclose((discounts * F_term).sum(), -phi[0], atol=1e-5)
    assert np.all(np.asarray(phi) > 0) and np.all(np.asarray(phi) < 1)


def test_termination_zeroes_the_next_potential_but_truncation_does_not():
    g, params, onehot = tabular_graph(3)
    s, s2 = onehot[[0, 1, 2]], onehot[[1, 2, 3]]
    phi_s, phi_2 = dcnjax.potential(params, g, s), dcnjax.potential(params, g, s2)
    terminated = np.array([False, True, False])  # step 2 is a truncation: not terminated
    F = dcnjax.shape(params, g, s, s2, gamma=GAMMA, terminated=terminated)
    np.testing.assert_allclose(F, [GAMMA * phi_2[0] - phi_s[0], -phi_s[1], GAMMA * phi_2[2] - phi_s[2]], atol=1e-7)


def test_precomputed_node_potentials_and_jit_agree():
    g, params, onehot = tabular_graph(4)
    node_phi = dcnjax.node_potentials(params, g)
    eager = dcnjax.shape(params, g, onehot[:3], onehot[1:4])
    cached = dcnjax.shape(params, g, onehot[:3], onehot[1:4], node_phi=node_phi)
    jitted = jax.jit(dcnjax.shape)(params, g, onehot[:3], onehot[1:4])
    np.testing.assert_allclose(cached, eager, atol=1e-6)
    np.testing.assert_allclose(jitted, eager, atol=1e-6)
    batched = dcnjax.shape(params, g, onehot[None, :3].repeat(2, 0), onehot[None, 1:4].repeat(2, 0))
    assert batched.shape == (2, 3)


def test_fit_network_is_the_optimizer_loop_and_lowers_the_loss():
    g, params, _ = tabular_graph(5)
    M, _ = dcnjax.graph_operator(g)
    optimizer = optax.adam(1e-2)
    fitted, _, last = jax.jit(dcnjax.fit_network, static_argnums=(2, 5))(params, optimizer.init(params), optimizer, g, M, 20)
    # The same 20 steps written out one by one in Python.
    loss = lambda p: dcnjax.graph_loss(p, g, M).total
    p, opt = params, optimizer.init(params)
    for _ in range(20):
        before = p
        updates, opt = optimizer.update(jax.grad(loss)(p), opt, p)
        p = optax.apply_updates(p, updates)
    for a, b in zip(jax.tree.leaves(fitted), jax.tree.leaves(p)):
        np.testing.assert_allclose(a, b, atol=1e-5)
    assert float(last.total) == pytest.approx(float(loss(before)), abs=1e-5)  # parts of the last step
    assert float(loss(fitted)) < float(loss(params)) - 0.01  # it learns (the negative control: no steps)


def random_mdp(seed):
    rng = np.random.default_rng(seed)
    P = rng.random((S, A_, S)) ** 3
    P[TERMINAL] = 0.0
    P[TERMINAL, :, TERMINAL] = 1.0  # absorbing; its value is 0 by the terminal convention
    P /= P.sum(-1, keepdims=True)
    R = rng.random((S, A_, S)) * 0.2
    return P, R


def value_iteration(P, R, iters=2000):
    """Q(s, a) = Σ_s' P(s'|s,a) [R(s,a,s') + γ·[s' non-terminal]·max_a' Q(s', a')], numpy float64."""
    Q = np.zeros((S, A_))
    alive = np.ones(S)
    alive[TERMINAL] = 0.0
    for _ in range(iters):
        Q = np.einsum("sap,sap->sa", P, R + GAMMA * (alive * Q.max(1))[None, None, :])
        Q[TERMINAL] = 0.0
    return Q


def shaping_table(params, g, onehot, config):
    s = np.repeat(np.arange(S), S)
    s2 = np.tile(np.arange(S), S)
    F = dcnjax.shape(params, g, onehot[s], onehot[s2], gamma=GAMMA, terminated=s2 == TERMINAL, config=config)
    return np.asarray(F, np.float64).reshape(S, S)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("operator", ["dcn", "gcn"])
def test_policy_invariance_on_a_tabular_mdp(seed, operator):
    """Ng et al. (1999): Q'(s, a) = Q(s, a) − Φ(s), so the greedy policy is unchanged."""
    config = dcnjax.ShapingConfig(operator=operator)
    g, params, onehot = tabular_graph(seed, config)
    P, R = random_mdp(seed)
    F = shaping_table(params, g, onehot, config)
    phi = np.asarray(dcnjax.potential(params, g, onehot, config=config), np.float64)
    Q = value_iteration(P, R)
    Q_shaped = value_iteration(P, R + F[:, None, :])
    live = np.arange(S) != TERMINAL
    np.testing.assert_allclose(Q_shaped[live], (Q - phi[:, None])[live], atol=1e-5)
    np.testing.assert_array_equal(Q_shaped[live].argmax(1), Q[live].argmax(1))
    assert np.abs(F).max() > 1e-2  # the shaping is not trivially zero

    # Negative control: a bonus that is not a potential difference, of the size of the shaping,
    # on an action the optimal policy does not take in state 0. The same checks must fail.
    worst = int(Q[0].argmin())
    bonus = np.zeros((S, A_, S))
    bonus[0, worst, :] = (Q[0].max() - Q[0, worst]) + 2 * np.abs(F).max()
    Q_bonus = value_iteration(P, R + bonus)
    assert Q_bonus[0].argmax() != Q[0].argmax()
    assert not np.allclose(Q_bonus[live], (Q - phi[:, None])[live], atol=1e-5)


def test_potential_is_class_one_probability():
    g, params, onehot = tabular_graph(5)
    M, _ = dcnjax.graph_operator(g)
    logits = dcnjax.node_logits(params, g, M)
    np.testing.assert_allclose(dcnjax.node_potentials(params, g), jax.nn.softmax(logits)[:, 1], atol=1e-7)
    config = dcnjax.ShapingConfig(potential="alpha_beta")
    pi = dcnjax.graph_operator(g, config)[1].pi
    np.testing.assert_allclose(
        dcnjax.node_potentials(params, g, config), jax.nn.softmax(logits)[:, 1] * pi / pi.max(), atol=1e-6
    )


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


@pytest.mark.parametrize("variant", ["self_loops", "teleport"])
@pytest.mark.parametrize("binary_edges", [False, True])
def test_graph_operator_uses_the_configured_pagerank_options(variant, binary_edges):
    """graph_operator is digraph_operator_and_pagerank on the graph's (binary) adjacency with
    the config's variant and PageRankOptions, and gcn_operator for φ_GCN."""
    # A directed graph whose edge pattern is irregular too (the tabular one's binary walk is
    # close to regular, with a near-uniform ξ): a cycle with shortcuts, counts 1 to 4.
    onehot = np.eye(S, dtype=np.float32)
    g = dcnjax.create_graph(S, S, assignment="centroids", centroids=onehot)
    edges = [(0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (5, 6), (6, 0), (0, 3), (0, 5), (2, 5), (1, 0)]
    src = np.array([i for k, (i, j) in enumerate(edges) for _ in range(1 + k % 4)])
    dst = np.array([j for k, (i, j) in enumerate(edges) for _ in range(1 + k % 4)])
    g = dcnjax.add_transitions(g, onehot[src], onehot[dst], np.zeros(len(src), np.float32), np.zeros(len(src), bool))
    options = dcnjax.PageRankOptions(mu=0.15, solver="solve")
    config = dcnjax.ShapingConfig(pagerank=options, variant=variant, binary_edges=binary_edges)
    A = dcnjax.adjacency(g, binary=binary_edges)
    M, result = dcnjax.graph_operator(g, config)
    M_ref, result_ref = dcnjax.digraph_operator_and_pagerank(A, options, variant=variant)
    np.testing.assert_allclose(M, M_ref, atol=1e-6)
    np.testing.assert_allclose(result.pi, result_ref.pi, atol=1e-6)
    assert int(result.iterations) == 0  # the direct solve, as configured
    # The power iteration's settings reach it too (a cap of 3 steps, checked every step).
    capped = dcnjax.ShapingConfig(pagerank=dcnjax.PageRankOptions(mu=0.15, max_iters=3, check_every=1),
                                  variant=variant, binary_edges=binary_edges)
    assert int(dcnjax.graph_operator(g, capped)[1].iterations) == 3
    # Negative control: the default μ = 0.01 gives another ξ.
    default = dcnjax.graph_operator(g, dcnjax.ShapingConfig(variant=variant, binary_edges=binary_edges))[1]
    assert np.abs(np.asarray(default.pi) - np.asarray(result.pi)).sum() > 1e-3
    # φ_GCN ignores the PageRank options: M_u of the same adjacency.
    gcn = dcnjax.ShapingConfig(operator="gcn", pagerank=options, binary_edges=binary_edges)
    np.testing.assert_allclose(dcnjax.graph_operator(g, gcn)[0], dcnjax.gcn_operator(A), atol=1e-7)
