"""The transition-graph pytree: assignment, accumulation, trajectory mode, labels, jit/vmap."""

import jax
import numpy as np
import pytest
from scipy import stats as scipy_stats

import dcnjax


def batch(seed, size, d=4, reward_rate=0.3):
    rng = np.random.default_rng(seed)
    s = rng.normal(size=(size, d)).astype(np.float32)
    s2 = rng.normal(size=(size, d)).astype(np.float32)
    r = (rng.normal(size=size) * (rng.random(size) < reward_rate)).astype(np.float32)
    done = rng.random(size) < 0.1
    return s, s2, r, done


def numpy_simhash(obs, W):
    return ((obs @ W) > 0).astype(int) @ (2 ** np.arange(W.shape[1]))


def assert_graphs_equal(a, b, **tol):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_allclose(x, y, **tol)


@pytest.mark.parametrize("assignment", ["simhash", "centroids"])
def test_counts_match_numpy_rederivation(assignment):
    g = dcnjax.create_graph(16, 4, key=jax.random.key(7), assignment=assignment)
    s, s2, r, done = batch(0, 200)
    W = np.asarray(g.anchors, np.float64)
    if assignment == "simhash":
        i, j = numpy_simhash(s, W), numpy_simhash(s2, W)
    else:
        i = np.argmin(((s[:, None] - W[None]) ** 2).sum(-1), axis=1)
        j = np.argmin(((s2[:, None] - W[None]) ** 2).sum(-1), axis=1)
    np.testing.assert_array_equal(dcnjax.assign_nodes(g, s), i)
    g = dcnjax.add_transitions(g, s, s2, r, done)
    counts = np.zeros((16, 16))
    np.add.at(counts, (i, j), 1.0)
    np.testing.assert_array_equal(g.counts, counts)
    visits = np.bincount(i, minlength=16)
    np.testing.assert_array_equal(g.visits, visits)
    feat = np.zeros((16, 4))
    np.add.at(feat, i, s)
    np.testing.assert_allclose(dcnjax.node_features(g), feat / np.maximum(visits, 1)[:, None], atol=1e-5)
    rsum = np.bincount(i, weights=r, minlength=16)
    np.testing.assert_allclose(dcnjax.mean_rewards(g), rsum / np.maximum(visits, 1), atol=1e-6)
    np.testing.assert_array_equal(g.reward_events, np.bincount(i, weights=r != 0, minlength=16))


def test_counts_conserve_the_number_of_transitions():
    g = dcnjax.create_graph(32, 4)
    total = 0
    for seed, size in ((0, 50), (1, 7), (2, 128)):
        g = dcnjax.add_transitions(g, *batch(seed, size))
        total += size
        assert float(g.counts.sum()) == total == float(g.num_transitions) == float(g.visits.sum())


def test_two_batches_equal_their_concatenation():
    a, b = batch(0, 40), batch(1, 24)
    g0 = dcnjax.create_graph(16, 4, assignment="centroids")
    two = dcnjax.add_transitions(dcnjax.add_transitions(g0, *a), *b)
    one = dcnjax.add_transitions(g0, *(np.concatenate([x, y]) for x, y in zip(a, b)))
    assert_graphs_equal(two, one, atol=1e-5)


@pytest.mark.parametrize("assignment", ["simhash", "centroids"])
def test_zero_weight_rows_leave_the_graph_as_if_never_added(assignment):
    s, s2, r, done = batch(4, 60)
    returns = np.random.default_rng(5).normal(size=60).astype(np.float32)
    keep = np.random.default_rng(6).random(60) < 0.6
    g0 = dcnjax.create_graph(16, 4, assignment=assignment)
    weighted = dcnjax.add_transitions(g0, s, s2, r, done, returns, weight=keep.astype(np.float32))
    kept = dcnjax.add_transitions(g0, s[keep], s2[keep], r[keep], done[keep], returns[keep])
    assert_graphs_equal(weighted, kept, atol=1e-5)
    # negative control: the unweighted batch is another graph
    assert float(dcnjax.add_transitions(g0, s, s2, r, done).num_transitions) == 60 != float(weighted.num_transitions)


def test_a_weight_scales_every_statistic():
    s, s2, r, done = batch(7, 40)
    g0 = dcnjax.create_graph(8, 4)
    once = dcnjax.add_transitions(g0, s, s2, r, done)
    half = dcnjax.add_transitions(g0, s, s2, r, done, weight=np.full(40, 0.5, np.float32))
    for name in ("counts", "visits", "feature_sum", "reward_sum", "reward_events", "num_transitions"):
        np.testing.assert_allclose(getattr(half, name), 0.5 * getattr(once, name), atol=1e-6)
    np.testing.assert_allclose(dcnjax.node_features(half), dcnjax.node_features(once), atol=1e-5)


def test_leading_batch_axes_are_flattened():
    s, s2, r, done = batch(3, 48)
    g0 = dcnjax.create_graph(8, 4)
    flat = dcnjax.add_transitions(g0, s, s2, r, done)
    shaped = dcnjax.add_transitions(g0, s.reshape(6, 8, 4), s2.reshape(6, 8, 4), r.reshape(6, 8), done.reshape(6, 8))
    assert_graphs_equal(flat, shaped, atol=1e-5)


def test_decay_weights_older_batches():
    a, b = batch(0, 30), batch(1, 30)
    plain = dcnjax.create_graph(8, 4)
    decayed = dcnjax.create_graph(8, 4, decay=0.5)
    ga = dcnjax.add_transitions(plain, *a)
    gb = dcnjax.add_transitions(plain, *b)
    g = dcnjax.add_transitions(dcnjax.add_transitions(decayed, *a), *b)
    np.testing.assert_allclose(g.counts, 0.5 * ga.counts + gb.counts)
    np.testing.assert_allclose(g.reward_sum, 0.5 * ga.reward_sum + gb.reward_sum, atol=1e-6)
    assert float(g.num_transitions) == pytest.approx(45.0)


def test_jitted_add_traces_once_and_vmaps():
    traces = []

    @jax.jit
    def add(g, s, s2, r, d):
        traces.append(1)
        return dcnjax.add_transitions(g, s, s2, r, d)

    g = dcnjax.create_graph(16, 4)
    for seed in range(4):
        g = add(g, *batch(seed, 32))
    assert len(traces) == 1

    # vmap over a batch of graphs (one per seed) equals adding to each separately.
    keys = jax.random.split(jax.random.key(0), 3)
    graphs = jax.vmap(lambda k: dcnjax.create_graph(16, 4, key=k))(keys)
    batches = [batch(10 + i, 32) for i in range(3)]
    stacked = [np.stack(x) for x in zip(*batches)]
    vmapped = jax.jit(jax.vmap(dcnjax.add_transitions))(graphs, *stacked)
    for i in range(3):
        single = dcnjax.add_transitions(dcnjax.create_graph(16, 4, key=keys[i]), *batches[i])
        assert_graphs_equal(jax.tree.map(lambda x: x[i], vmapped), single, atol=1e-5)


def test_trajectory_mode_links_time_steps_and_cuts_at_done():
    T, E, d = 4, 2, 3
    obs = np.arange(T * E * d, dtype=np.float32).reshape(T, E, d)
    done = np.zeros((T, E), bool)
    done[1, 0] = True  # env 0's episode ends after step 1
    reward = np.zeros((T, E), np.float32)
    reward[3, 1] = 2.0
    g = dcnjax.create_graph(10, d, mode="trajectory")
    g = dcnjax.add_transitions(g, obs, obs + 1, reward, done)
    slot = lambda t, e: t * E + e
    expected = np.zeros((10, 10))
    for t in range(T - 1):
        for e in range(E):
            if not done[t, e]:
                expected[slot(t, e), slot(t + 1, e)] = 1.0
    np.testing.assert_array_equal(g.counts, expected)
    # A state of the window is read at its own node.
    np.testing.assert_array_equal(dcnjax.assign_nodes(g, obs), np.arange(T * E).reshape(T, E))
    labels, mask = dcnjax.node_labels(g, "minmax", source="reward", prior=0, min_visits=0)
    assert np.flatnonzero(mask).tolist() == [slot(3, 1)]
    # The ring buffer wraps: a second window overwrites the oldest slots and their edges.
    g = dcnjax.add_transitions(g, obs[:2] + 100, obs[:2], np.zeros((2, E), np.float32), np.zeros((2, E), bool))
    assert int(g.cursor) == (T * E + 2 * E) % 10
    new = np.array([[8, 9], [0, 1]])  # slots (t, e) of the second window
    expected[new.ravel(), :] = 0.0
    expected[:, new.ravel()] = 0.0
    expected[new[0], new[1]] = 1.0
    np.testing.assert_array_equal(g.counts, expected)
    np.testing.assert_array_equal(dcnjax.assign_nodes(g, obs[:2] + 100), new)


def test_a_zero_weight_trajectory_row_is_no_node_and_cuts_its_links():
    T, E, d = 4, 1, 2
    obs = np.arange(T * d, dtype=np.float32).reshape(T, E, d)
    weight = np.array([[1.0], [0.0], [1.0], [1.0]], np.float32)
    g = dcnjax.create_graph(8, d, mode="trajectory")
    g = dcnjax.add_transitions(g, obs, obs + 1, np.zeros((T, E), np.float32), np.zeros((T, E), bool), weight=weight)
    expected = np.zeros((8, 8))
    expected[2, 3] = 1.0  # 0 -> 1 and 1 -> 2 are cut by the left-out step 1
    np.testing.assert_array_equal(g.counts, expected)
    np.testing.assert_array_equal(g.visits[:4], [1, 0, 1, 1])
    assert float(g.num_transitions) == 3
    assert int(dcnjax.assign_nodes(g, obs[1, 0])) != 1  # the left-out state is read at a neighbour


def test_trajectory_batch_larger_than_capacity_is_refused():
    g = dcnjax.create_graph(5, 2, mode="trajectory")
    with pytest.raises(ValueError, match="does not fit"):
        dcnjax.add_transitions(g, np.zeros((3, 2, 2)), np.zeros((3, 2, 2)), np.zeros((3, 2)), np.zeros((3, 2), bool))


REWARD_LABELS = dict(source="reward", prior=0, min_visits=0)  # the first releases' labels


def test_minmax_labels_on_rewarding_nodes():
    centroids = np.eye(4, dtype=np.float32)
    g = dcnjax.create_graph(4, 4, assignment="centroids", centroids=centroids)
    s = centroids[[0, 0, 1, 2, 2]]
    r = np.array([1.0, 0.0, 0.0, 3.0, 3.0], np.float32)  # node 0: mean 0.5; node 2: mean 3; node 1: none
    g = dcnjax.add_transitions(g, s, centroids[[1, 1, 2, 3, 3]], r, np.zeros(5, bool))
    labels, mask = dcnjax.node_labels(g, "minmax", **REWARD_LABELS)
    np.testing.assert_array_equal(mask, [True, False, True, False])
    np.testing.assert_allclose(labels, [0.0, 0.0, 1.0, 0.0])
    labels, _ = dcnjax.node_labels(g, "positive", **REWARD_LABELS)
    np.testing.assert_allclose(labels, [1.0, 0.0, 1.0, 0.0])
    # One rewarding value only: its sign decides.
    g1 = dcnjax.add_transitions(dcnjax.create_graph(4, 4, assignment="centroids", centroids=centroids),
                                s[:1], s[:1], np.array([-2.0], np.float32), np.zeros(1, bool))
    labels, mask = dcnjax.node_labels(g1, "minmax", **REWARD_LABELS)
    assert mask.tolist() == [True, False, False, False] and float(labels[0]) == 0.0


def test_return_labels_rank_shrunk_means_of_the_nodes_visited_often_enough():
    """The default labels against a numpy re-derivation: per-node mean return-to-go, shrunk
    towards the overall mean by `prior` visits, ranked among the nodes with `min_visits`."""
    n, d = 8, 8
    centroids = np.eye(n, dtype=np.float32)
    rng = np.random.default_rng(0)
    nodes = rng.choice(n, size=300, p=[0.3, 0.2, 0.15, 0.1, 0.1, 0.08, 0.05, 0.02])
    returns = (nodes + rng.normal(0, 2.0, 300)).astype(np.float32)  # higher node, higher return
    g = dcnjax.create_graph(n, d, assignment="centroids", centroids=centroids)
    g = dcnjax.add_transitions(g, centroids[nodes], centroids[nodes], np.zeros(300, np.float32),
                               np.zeros(300, bool), returns)
    visits = np.bincount(nodes, minlength=n).astype(np.float64)
    sums = np.bincount(nodes, weights=returns, minlength=n)
    prior, min_visits = 10.0, 20.0
    shrunk = (sums + prior * sums.sum() / visits.sum()) / (visits + prior)
    np.testing.assert_allclose(dcnjax.graph.shrunk_means(g, "return", prior), shrunk, rtol=1e-5)
    np.testing.assert_allclose(dcnjax.mean_returns(g), sums / np.maximum(visits, 1), rtol=1e-5)
    labels, mask = dcnjax.node_labels(g, "rank", prior=prior, min_visits=min_visits)
    expected_mask = visits >= min_visits
    np.testing.assert_array_equal(mask, expected_mask)
    ranks = scipy_stats.rankdata(shrunk[expected_mask]) - 1
    np.testing.assert_allclose(np.asarray(labels)[expected_mask], ranks / (expected_mask.sum() - 1), atol=1e-6)
    assert np.all(np.asarray(labels)[~expected_mask] == 0)
    # Shrinkage: two wild returns at a rarely seen node (8 visits against a prior of 10) move
    # its plain mean far more than its shrunk one.
    g2 = dcnjax.add_transitions(g, centroids[[7, 7]], centroids[[7, 7]], np.zeros(2, np.float32),
                                np.zeros(2, bool), np.array([500.0, 500.0], np.float32))
    raw = np.asarray(dcnjax.mean_returns(g2))
    kept = np.asarray(dcnjax.graph.shrunk_means(g2, "return", prior))
    assert raw[7] == raw.max() and kept[7] < 0.6 * raw[7]
    # One labelled node gets ½; minmax maps the shrunk means linearly.
    one, one_mask = dcnjax.node_labels(g, "rank", prior=prior, min_visits=float(visits.max()))
    assert int(one_mask.sum()) == 1 and float(one[one_mask][0]) == 0.5
    mm, _ = dcnjax.node_labels(g, "minmax", prior=prior, min_visits=min_visits)
    s = shrunk[expected_mask]
    np.testing.assert_allclose(np.asarray(mm)[expected_mask], (s - s.min()) / (s.max() - s.min()), atol=1e-5)
    with pytest.raises(ValueError, match="label source"):
        dcnjax.node_labels(g, source="value")


def test_propagation_weights_sum_to_one():
    g = dcnjax.add_transitions(dcnjax.create_graph(8, 4), *batch(0, 40))
    assert float(dcnjax.propagation_weights(g).sum()) == pytest.approx(1.0)
    binary = dcnjax.adjacency(g, binary=True)
    assert set(np.unique(binary).tolist()) <= {0.0, 1.0}
    empty = dcnjax.create_graph(8, 4)
    assert float(dcnjax.propagation_weights(empty).sum()) == 0.0
