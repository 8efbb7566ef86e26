"""The shaping step as one object (dcnjax.shaper): one update against numpy re-derivations of
its parts (the graph's counts, Φ at the nodes, F), the fit schedule, both recipes, the controls,
and jit/vmap with fixed shapes."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dcnjax import graph as graph_lib, shaper as shaper_lib, shaping
from dcnjax.shaper import Transitions, Variant, make_shaper

T, E, D = 8, 3, 4
CONFIG = shaping.ShapingConfig(graph_nodes=16, dcn_steps=3)


def batch(seed=0, returns=True):
    rng = np.random.default_rng(seed)
    s = rng.normal(size=(T, E, D)).astype(np.float32)
    s_next = np.concatenate([s[1:], rng.normal(size=(1, E, D)).astype(np.float32)])
    done = np.zeros((T, E), bool)
    done[3, 0] = done[5, 2] = True
    terminated = done.copy()
    terminated[5, 2] = False  # a truncation: Φ(s') is kept
    reward = rng.normal(size=(T, E)).astype(np.float32)
    return Transitions(jnp.asarray(s), jnp.asarray(s_next), jnp.asarray(reward), jnp.asarray(done),
                       jnp.asarray(terminated, jnp.float32), jnp.asarray(reward) if returns else None)


def fresh(config=CONFIG, **kwargs):
    shaper = make_shaper(config, gamma=0.9, **kwargs)
    k_graph, k_dcn = jax.random.split(jax.random.PRNGKey(0))
    return shaper, shaper.init(k_graph, k_dcn, None, D)


def test_one_update_adds_the_batch_fits_and_shapes_with_gamma_phi_next_minus_phi():
    shaper, state = fresh()
    b = batch()
    step = jax.jit(shaper.update)(state, b, 0)
    graph = step.state.graph
    assert int(graph.num_transitions) == T * E
    # F re-derived in numpy from the new Φ at each state's node: γΦ(s') − Φ(s), Φ(s') = 0 at a termination only.
    phi = np.asarray(step.state.node_phi)
    n, n_next = np.asarray(graph_lib.assign_nodes(graph, b.s)), np.asarray(graph_lib.assign_nodes(graph, b.s_next))
    expected = 0.9 * np.where(np.asarray(b.terminated) > 0, 0.0, phi[n_next]) - phi[n]
    np.testing.assert_allclose(step.F, CONFIG.scale * expected, rtol=1e-6, atol=1e-7)
    assert float(np.asarray(step.F)[5, 2]) != pytest.approx(-float(phi[n[5, 2]]))  # the truncation kept Φ(s')
    # Φ is the network's class-1 probability on the new graph (the library's own entry point).
    np.testing.assert_allclose(phi, shaping.node_potentials(step.state.params, graph, CONFIG), rtol=1e-5, atol=1e-6)
    assert all(bool(v) for v in step.ok.values())
    assert {"dcn_loss", "potential_return_spearman", "visited_node_fraction", "labelled_node_fraction"} <= set(step.stats)
    # Negative control: the network moved, and the state's shapes did not.
    moved = [not np.array_equal(a, b) for a, b in zip(jax.tree.leaves(state.params), jax.tree.leaves(step.state.params))]
    assert any(moved)
    assert jax.tree.map(jnp.shape, state) == jax.tree.map(jnp.shape, step.state)


def test_between_fits_the_network_is_kept_and_its_loss_on_the_new_graph_reported():
    shaper, state = fresh(fit_due=lambda iteration: iteration % 2 == 0)
    step = jax.jit(shaper.update)(state, batch(), 1)
    for a, b in zip(jax.tree.leaves(state.params), jax.tree.leaves(step.state.params)):
        np.testing.assert_array_equal(a, b)
    loss = shaping.graph_loss(state.params, step.state.graph, shaping.graph_operator(step.state.graph, CONFIG)[0], CONFIG)
    np.testing.assert_allclose(step.stats["dcn_loss"], loss.total, rtol=1e-5)


def test_a_constant_variant_shapes_with_one_level_and_a_shuffled_control_permutes_the_nodes():
    config = shaping.ShapingConfig(graph_nodes=16, dcn_steps=3, potential_control="constant")
    shaper, state = fresh(config)
    own = jax.jit(shaper.update)(state, batch(), 0, Variant(constant_potential=False))
    constant = jax.jit(shaper.update)(state, batch(), 0, Variant(constant_potential=jnp.asarray(True)))
    assert float(np.std(own.state.node_phi)) > 0
    np.testing.assert_allclose(constant.state.node_phi, np.mean(own.state.node_phi), rtol=1e-6)
    # A program of one method (the wrappers') follows its config: constant unless the run says not.
    default = jax.jit(shaper.update)(state, batch(), 0)
    np.testing.assert_allclose(default.state.node_phi, np.mean(own.state.node_phi), rtol=1e-6)
    shuffled_config = shaping.ShapingConfig(graph_nodes=16, dcn_steps=3, potential_control="shuffled")
    shaper, state = fresh(shuffled_config)
    step = shaper.update(state, batch(), 0)
    beta = shaping.node_potentials(step.state.params, step.state.graph, shuffled_config)
    np.testing.assert_allclose(step.state.node_phi, np.asarray(beta)[np.asarray(state.phi_permutation)], rtol=1e-5)


def test_the_episode_recipe_fits_once_per_episode_that_ends():
    config = shaping.reference_recipe()
    shaper = make_shaper(config, gamma=0.99, num_envs=E, episode_length=T)
    state = shaper.init(jax.random.PRNGKey(1), jax.random.PRNGKey(2), None, D)
    b = batch(returns=False)
    step = jax.jit(shaper.update)(state, b, None)
    assert float(step.stats["episode_fits"]) == int(np.sum(np.asarray(b.done)))
    np.testing.assert_array_equal(step.state.graph.length, [T - 4, T, T - 6])  # the episodes still running
    assert all(bool(v) for v in step.ok.values())


def test_update_vmaps_over_runs_as_each_run_alone():
    shaper = make_shaper(CONFIG, gamma=0.9)
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    states = jax.vmap(lambda k: shaper.init(k, k, None, D))(keys)
    batches = jax.tree.map(lambda *x: jnp.stack(x), batch(0), batch(1))
    together = jax.jit(jax.vmap(shaper.update, in_axes=(0, 0, None)))(states, batches, 0)
    for i in range(2):
        alone = shaper.update(jax.tree.map(lambda x: x[i], states), jax.tree.map(lambda x: x[i], batches), 0)
        np.testing.assert_allclose(together.F[i], alone.F, rtol=1e-5, atol=1e-6)
    assert not np.allclose(together.F[0], together.F[1])


def test_a_shaper_refuses_an_unknown_operator():
    with pytest.raises(ValueError, match="operators must name"):
        make_shaper(CONFIG, gamma=0.9, operators=("pagerank",))


def test_the_method_layer_imports_nothing_above_it():
    import ast
    import inspect
    tree = ast.parse(inspect.getsource(shaper_lib))
    imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    assert not {m for m in imported if m.startswith(("dcnjax.rl", "dcnjax.studies", "dcnjax.envs", "dcnjax.gymnasium"))}
