"""Bad input gets a clear ValueError at call time, before any compiled work runs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dcnjax

P_OK = jnp.full((3, 3), 1.0 / 3)
A_OK = jnp.ones((3, 3))


@pytest.mark.parametrize("mu", [0.0, 1.0, -0.1, 1.5, float("nan")])
def test_mu_outside_open_unit_interval(mu):
    # The operator and the shaping config take μ inside PageRankOptions, which checks it when built.
    for call in (lambda: dcnjax.pagerank(P_OK, mu), lambda: dcnjax.pagerank_solve(P_OK, mu),
                 lambda: dcnjax.PageRankOptions(mu=mu),
                 lambda: dcnjax.digraph_operator(A_OK, dcnjax.PageRankOptions(mu=mu)),
                 lambda: dcnjax.ShapingConfig(pagerank=dcnjax.PageRankOptions(mu=mu))):
        with pytest.raises(ValueError, match="mu must lie in the open interval"):
            call()
    # Negative control: an admissible μ goes through every one of them.
    dcnjax.pagerank(P_OK, 0.5)
    dcnjax.pagerank_solve(P_OK, 0.5)
    dcnjax.digraph_operator(A_OK, dcnjax.PageRankOptions(mu=0.5))
    dcnjax.ShapingConfig(pagerank=dcnjax.PageRankOptions(mu=0.5))


@pytest.mark.parametrize(
    "bad, message",
    [
        (dict(solver="lu"), r"solver must be one of \('power', 'solve'\)"),
        (dict(tol=0.0), "tol must be a finite number > 0"),
        (dict(tol=float("nan")), "tol must be a finite number > 0"),
        (dict(tol=float("inf")), "tol must be a finite number > 0"),
        (dict(tol="1e-6"), "tol must be a finite number > 0"),
        (dict(max_iters=0), "max_iters must be an integer >= 1"),
        (dict(max_iters=2.5), "max_iters must be an integer >= 1"),
        (dict(check_every=0), "check_every must be an integer >= 1"),
        (dict(mu="0.1"), "mu must be a number"),
    ],
)
def test_bad_pagerank_options(bad, message):
    with pytest.raises(ValueError, match=message):
        dcnjax.PageRankOptions(**bad)


def test_a_bare_mu_where_the_options_go_is_refused_clearly():
    with pytest.raises(ValueError, match=r"options must be a PageRankOptions \(e.g. PageRankOptions\(mu=0.01\)\)"):
        dcnjax.digraph_operator(A_OK, 0.01)


@pytest.mark.parametrize("fn", [dcnjax.digraph_operator, dcnjax.gcn_operator])
def test_bad_adjacency(fn):
    with pytest.raises(ValueError, match="square"):
        fn(jnp.ones((3, 4)))
    with pytest.raises(ValueError, match="square"):
        fn(jnp.ones(3))
    with pytest.raises(ValueError, match="non-negative"):
        fn(jnp.array([[0.0, -1.0], [1.0, 0.0]]))
    with pytest.raises(ValueError, match="NaN or inf"):
        fn(jnp.array([[0.0, jnp.nan], [1.0, 0.0]]))
    with pytest.raises(ValueError, match="NaN or inf"):
        fn(jnp.array([[0.0, jnp.inf], [1.0, 0.0]]))


def test_bad_transition_matrix():
    with pytest.raises(ValueError, match="row-stochastic"):
        dcnjax.pagerank(jnp.ones((3, 3)), 0.1)
    with pytest.raises(ValueError, match="init must have shape"):
        dcnjax.pagerank(P_OK, 0.1, init=jnp.ones(4))
    with pytest.raises(ValueError, match="max_iters"):
        dcnjax.pagerank(P_OK, 0.1, max_iters=0)


def test_shape_errors_raise_at_trace_time_under_jit():
    with pytest.raises(ValueError, match="square"):
        jax.jit(dcnjax.gcn_operator)(jnp.ones((2, 3)))
    g = dcnjax.create_graph(4, 3)
    params = dcnjax.init_params(jax.random.key(0), g)
    with pytest.raises(ValueError, match="same shape"):
        jax.jit(dcnjax.shape)(params, g, jnp.zeros((5, 3)), jnp.zeros((4, 3)))


def test_bad_graph_construction():
    with pytest.raises(ValueError, match="capacity"):
        dcnjax.create_graph(0, 3)
    with pytest.raises(ValueError, match="obs_dim"):
        dcnjax.create_graph(4, 0)
    with pytest.raises(ValueError, match="power of two"):
        dcnjax.create_graph(6, 3)
    with pytest.raises(ValueError, match="mode must be one of"):
        dcnjax.create_graph(4, 3, mode="tree")
    with pytest.raises(ValueError, match="decay"):
        dcnjax.create_graph(4, 3, decay=0.0)
    with pytest.raises(ValueError, match="centroids must have shape"):
        dcnjax.create_graph(4, 3, assignment="centroids", centroids=np.zeros((4, 2)))
    with pytest.raises(ValueError, match="NaN"):
        dcnjax.create_graph(2, 1, assignment="centroids", centroids=np.array([[0.0], [np.nan]]))


def test_bad_transitions():
    g = dcnjax.create_graph(4, 3)
    s = np.zeros((5, 3))
    with pytest.raises(ValueError, match=r"obs must have shape \(\.\.\., 3\)"):
        dcnjax.add_transitions(g, np.zeros((5, 2)), np.zeros((5, 2)), np.zeros(5), np.zeros(5, bool))
    with pytest.raises(ValueError, match="next_obs must have the shape"):
        dcnjax.add_transitions(g, s, np.zeros((4, 3)), np.zeros(5), np.zeros(5, bool))
    with pytest.raises(ValueError, match="reward must have shape"):
        dcnjax.add_transitions(g, s, s, np.zeros(4), np.zeros(5, bool))
    with pytest.raises(ValueError, match="done must have shape"):
        dcnjax.add_transitions(g, s, s, np.zeros(5), np.zeros((5, 1), bool))
    with pytest.raises(ValueError, match="obs contains NaN"):
        dcnjax.add_transitions(g, np.full((5, 3), np.nan), s, np.zeros(5), np.zeros(5, bool))
    with pytest.raises(ValueError, match="reward contains NaN"):
        dcnjax.add_transitions(g, s, s, np.full(5, np.inf), np.zeros(5, bool))


def test_bad_shaping_calls():
    g = dcnjax.create_graph(4, 3)
    params = dcnjax.init_params(jax.random.key(0), g)
    s = jnp.zeros((5, 3))
    with pytest.raises(ValueError, match="terminated must have shape"):
        dcnjax.shape(params, g, s, s, terminated=jnp.zeros(4, bool))
    with pytest.raises(ValueError, match="gamma must lie in"):
        dcnjax.shape(params, g, s, s, gamma=1.5)
    with pytest.raises(ValueError, match="node_phi must have shape"):
        dcnjax.potential(params, g, s, node_phi=jnp.zeros(3))
    with pytest.raises(ValueError, match=r"obs must have shape \(\.\.\., 3\)"):
        dcnjax.potential(params, g, jnp.zeros((5, 2)))


@pytest.mark.parametrize(
    "bad, message",
    [
        (dict(operator="sparse"), "operator must be one of"),
        (dict(variant="x"), "variant must be one of"),
        (dict(potential="alpha"), "potential must be one of"),
        (dict(classes=1), "classes must be an integer >= 2"),
        (dict(hidden=0), "hidden must be an integer >= 1"),
        (dict(eta=-1.0), "eta must be >= 0"),
        # The PageRank settings are a PageRankOptions, not a bare μ.
        (dict(pagerank=0.01), "pagerank must be a PageRankOptions"),
        # The fields the trainer's shaping stages read.
        (dict(label_source="value"), "label_source must be one of"),
        (dict(label_mode="sigmoid"), "label_mode must be one of"),
        (dict(label_prior=-1.0), "label_prior must be a finite number >= 0"),
        (dict(label_min_visits=float("inf")), "label_min_visits must be a finite number >= 0"),
        (dict(graph_nodes=0), "graph_nodes must be an integer >= 1"),
        (dict(graph_nodes=6), "needs graph_nodes to be a power of two"),
        (dict(graph_mode="tree"), "graph_mode must be one of"),
        (dict(graph_assignment="kmeans"), "graph_assignment must be one of"),
        (dict(graph_decay=0.0), r"graph_decay must lie in \(0, 1\]"),
        (dict(graph_statistics="live"), "graph_statistics must be one of"),
        (dict(graph_freeze_iteration=-1), "graph_freeze_iteration must be an integer >= 0"),
        (dict(dcn_steps=0), "dcn_steps must be an integer >= 1"),
        (dict(dcn_learning_rate=0.0), "dcn_learning_rate must be a positive number"),
        (dict(label_lambda=1.5), r"label_lambda must lie in \[0, 1\]"),
        (dict(scale=-1.0), "scale must be >= 0"),
        (dict(potential_control="random"), "potential_control must be one of"),
    ],
)
def test_bad_shaping_config(bad, message):
    with pytest.raises(ValueError, match=message):
        dcnjax.ShapingConfig(**bad)


def test_shaping_config_accepts_its_edge_values():
    """Negative control for the rejections above: the boundary values that are allowed."""
    dcnjax.ShapingConfig(
        label_lambda=1.0, graph_decay=1.0, scale=0.0, eta=0.0, label_prior=0.0,
        graph_freeze_iteration=0, graph_nodes=1,
    )
    # Any capacity is fine when simhash does not split the space.
    dcnjax.ShapingConfig(graph_nodes=6, graph_assignment="centroids")
    dcnjax.ShapingConfig(graph_nodes=6, graph_mode="trajectory")


def test_bad_loss_inputs():
    logits = jnp.zeros((4, 2))
    with pytest.raises(ValueError, match="labels must have leading shape"):
        dcnjax.dcn_loss(logits, jnp.zeros(3), jnp.zeros(4, bool), jnp.zeros((4, 4)))
    with pytest.raises(ValueError, match="edge_weights must have shape"):
        dcnjax.dcn_loss(logits, jnp.zeros(4), jnp.zeros(4, bool), jnp.zeros((4, 3)))
    with pytest.raises(ValueError, match="edge_weights must be non-negative"):
        dcnjax.dcn_loss(logits, jnp.zeros(4), jnp.zeros(4, bool), -jnp.ones((4, 4)))
    with pytest.raises(ValueError, match="logits must have shape"):
        dcnjax.dcn_loss(jnp.zeros((4, 1)), jnp.zeros(4), jnp.zeros(4, bool), jnp.zeros((4, 4)))
    with pytest.raises(ValueError, match="features must have shape"):
        dcnjax.DCN().init(jax.random.key(0), jnp.eye(4), jnp.zeros((3, 2)))
