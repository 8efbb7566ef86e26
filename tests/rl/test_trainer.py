"""The fused training program (dcnjax.rl.trainer): learning, shaping end to end, vmap,
determinism, tracing."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dcnjax.rl import arms, rollout, trainer
from dcnjax.rl.config import preset, replace
from dcnjax.rl.rollout import RunningReturns


def leaves_close(a, b, **tol):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_allclose(np.asarray(x, np.float64), np.asarray(y, np.float64), **tol)


def test_same_seed_is_bit_identical_and_train_traces_once(fast_config):
    traces = []
    train_fn = trainer.make_train(fast_config)

    def counted(key):
        traces.append(1)
        return train_fn(key)

    train = jax.jit(counted)
    first = train(jax.random.PRNGKey(1))
    other = train(jax.random.PRNGKey(2))
    again = train(jax.random.PRNGKey(1))
    assert len(traces) == 1
    for x, y in zip(jax.tree.leaves(first), jax.tree.leaves(again)):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(first[0].params["policy"]["params"]["hidden_0"]["kernel"],
                              other[0].params["policy"]["params"]["hidden_0"]["kernel"])
    # Each env's running returns are carried in the state, one entry per env.
    returns = first[0].episode_returns
    assert isinstance(returns, RunningReturns)
    assert returns.true.shape == returns.delayed.shape == (fast_config.num_envs,)


@pytest.mark.parametrize("method", ["none", "dcn"])
def test_vmapped_seeds_equal_seeds_trained_one_at_a_time(fast_config, method):
    train = trainer.make_train(fast_config.with_method(method))
    keys = trainer.seed_keys([3, 4])
    np.testing.assert_array_equal(keys, jnp.stack([jax.random.PRNGKey(s) for s in (3, 4)]))
    batched = jax.jit(jax.vmap(train))(keys)
    single = jax.jit(train)
    for i in range(2):
        one = single(keys[i])
        leaves_close(jax.tree.map(lambda x: x[i], batched[1]), one[1], rtol=1e-4, atol=1e-5)
        leaves_close(jax.tree.map(lambda x: x[i], batched[0].params), one[0].params, rtol=1e-4, atol=1e-6)


def test_no_shaping_equals_dcn_with_the_shaped_advantage_weighted_zero(fast_config):
    """Plain PPO builds no graph; dcn with δ = 1 (and one critic) must update PPO identically,
    so nothing in the shaping path perturbs the PPO path (RNG streams, batches, losses)."""
    key = jax.random.PRNGKey(5)
    plain_state, plain = jax.jit(trainer.make_train(fast_config.with_method("none")))(key)
    assert plain_state.shaping is None
    mixed_cfg = replace(fast_config, method="dcn", delta=1.0, shaped_critic=False)
    mixed_state, mixed = jax.jit(trainer.make_train(mixed_cfg))(key)
    assert float(np.abs(mixed["shaping_std"]).max()) > 0  # the shaping really ran
    leaves_close(plain_state.params["policy"], mixed_state.params["policy"], rtol=1e-5, atol=1e-6)
    leaves_close(plain_state.params["value"], mixed_state.params["value"], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(plain["true_return"], mixed["true_return"], rtol=1e-5)
    # A negative control: δ < 1 must change the policy.
    changed_state, _ = jax.jit(trainer.make_train(replace(mixed_cfg, delta=0.5)))(key)
    assert not np.allclose(plain_state.params["policy"]["params"]["hidden_0"]["kernel"],
                           changed_state.params["policy"]["params"]["hidden_0"]["kernel"], atol=1e-6)


def test_plain_ppo_learns_inverted_pendulum():
    """Random play scores about 7; PPO must balance the pole several times longer within 100k steps."""
    cfg = preset("cpu", env="inverted_pendulum", method="none", delay=1, total_steps=100_352,
                 num_envs=32, unroll_length=32)
    _, metrics = jax.jit(jax.vmap(trainer.make_train(cfg)))(trainer.seed_keys([0, 1]))
    returns = np.asarray(metrics["true_return"])
    assert returns.shape == (2, cfg.num_iterations)
    assert np.all(returns[:, :3] < 30)  # starts near random play
    assert np.all(returns[:, -5:].mean(axis=1) > 40), returns[:, -5:]


@pytest.mark.parametrize("method", ["gcn", "dcn"])
def test_shaping_runs_end_to_end_on_mjx(method):
    cfg = preset("cpu", env="inverted_pendulum", method=method, total_steps=32 * 32 * 6,
                 num_envs=32, unroll_length=32, shaping={"graph_nodes": 64})
    state, m = jax.jit(trainer.make_train(cfg))(jax.random.PRNGKey(0))
    learning = slice(cfg.warmup_batches, None)
    for name in trainer.METRIC_NAMES:
        # Evaluations: after every update here (5 updates: at most a tenth apart), none in the warm-up.
        values = m[name][learning] if name.startswith("eval_") else m[name]
        assert np.all(np.isfinite(values)), name
    assert np.all(np.isnan(m["eval_return"][: cfg.warmup_batches]))
    assert np.all(m["dcn_loss"][learning] > 0) and np.all(m["shaping_std"][learning] > 0)
    assert np.all(m["dcn_loss"][: cfg.warmup_batches] == 0)
    assert np.all(m["env_steps"] == 32 * 32 * np.arange(1, 7))  # the first batch is the warm-up
    if method == "dcn":
        assert np.all(m["pagerank_iterations"][learning] >= 1)
        assert np.all(m["pagerank_residual"][learning] <= cfg.shaping.pagerank.tol)
    else:
        assert np.all(m["pagerank_iterations"] == 0)
    graph = state.shaping.graph
    assert float(graph.counts.sum()) == cfg.total_steps - cfg.batch_size  # every learning transition


def test_progress_callback_streams_every_iteration(fast_config):
    seen = []
    train = jax.jit(trainer.make_train(fast_config, progress=lambda m: seen.append(int(m["iteration"]))))
    jax.block_until_ready(train(jax.random.PRNGKey(0)))
    assert sorted(seen) == list(range(fast_config.num_iterations))


def test_the_rollout_is_an_argument(fast_config):
    """``collect`` replaces dcnjax.rl.rollout.collect: the trainer steps the env only through it,
    with the documented arguments (traced, not compiled: eval_shape)."""
    calls = []

    def collect(env, actor, params, normalizer, env_state, running, key, unroll_length, split):
        calls.append(unroll_length)
        assert isinstance(running, RunningReturns) and running.true.shape == (fast_config.num_envs,)
        return rollout.collect(env, actor, params, normalizer, env_state, running, key, unroll_length, split)

    custom = jax.eval_shape(trainer.make_train(fast_config, collect=collect), jax.random.PRNGKey(0))
    assert calls and set(calls) == {fast_config.unroll_length}
    default = jax.eval_shape(trainer.make_train(fast_config), jax.random.PRNGKey(0))
    assert jax.tree.structure(custom) == jax.tree.structure(default)


#: Correlations and ratios that are NaN when one side is constant: on the 16-node graph of the
#: `fast` env, fewer than two nodes may be visited often enough to rank.
UNDEFINED_ON_TINY_GRAPHS = ("potential_return_spearman", "advantage_correlation", "shaping_to_reward_std")


@pytest.mark.parametrize("shaping", [
    dict(graph_mode="trajectory", graph_nodes=8 * 16, potential="alpha_beta", label_mode="positive"),
    dict(variant="teleport", binary_edges=True, graph_assignment="centroids", graph_nodes=12,
         graph_decay=0.9, pagerank=dict(solver="solve")),
])
def test_graph_and_operator_options_run_end_to_end(fast_config, shaping):
    cfg = replace(fast_config, shaping=shaping)
    state, m = jax.jit(trainer.make_train(cfg))(jax.random.PRNGKey(0))
    for name in trainer.METRIC_NAMES:
        if name in ("true_return", "delayed_return", "recent_return"):  # NaN until an episode ends
            continue
        if name.startswith("eval_"):  # NaN between evaluations (tests/rl/test_evaluation.py)
            assert np.all(np.isfinite(m[name][-1])), name
            continue
        if name in UNDEFINED_ON_TINY_GRAPHS:  # NaN where undefined, never inf
            assert not np.any(np.isinf(m[name])), name
        else:
            assert np.all(np.isfinite(m[name])), name
    iterations = m["pagerank_iterations"][cfg.warmup_batches:]
    if cfg.shaping.pagerank.solver == "power":
        assert np.all(iterations >= 1)
    else:  # the direct solve runs no power steps
        assert np.all(iterations == 0)
    assert state.shaping.node_phi.shape == (cfg.shaping.graph_nodes,)


def test_first_update_starts_from_ratio_one(fast_config):
    """PPO's importance ratio is 1 before the first step: the update uses the rollout's normaliser."""
    cfg = replace(fast_config, method="none", update_epochs=1, num_minibatches=1, learning_rate=1e-12)
    _, m = jax.jit(trainer.make_train(cfg))(jax.random.PRNGKey(0))
    np.testing.assert_allclose(m["approx_kl"], 0.0, atol=1e-6)


def test_six_arms_in_one_program_train_as_each_in_its_own(fast_config):
    """dcnjax.rl.arms: plain PPO, φ_GCN, φ_DCN, undelayed PPO, φ_DCN's constant-Φ control and PPO
    with GAE λ = 1 vmapped in one program (built from their template, each run reading its Arm)
    train as each does in its own program; PPO runs report no shaping, and the arms really
    differ (negative controls)."""
    configs = [fast_config.with_method("none"), fast_config.with_method("gcn"), fast_config,
               replace(fast_config, method="none", delay=1), replace(fast_config, shaping={"potential_control": "constant"}),
               replace(fast_config, method="none", gae_lambda=1.0)]
    template = arms.template(configs)
    # The first shaping run's shaping, its potential control "constant": each run's arm says.
    assert template.delay == fast_config.delay and template.shaping == dataclasses.replace(configs[1].shaping, potential_control="constant")
    shared = trainer.make_train(template, operators=arms.operators(configs))
    keys = trainer.seed_keys([7] * len(configs))
    state, metrics = jax.jit(jax.vmap(shared))(keys, arms.stack([arms.arm_of(c, template) for c in configs]))
    metrics = {k: np.asarray(v) for k, v in metrics.items()}
    row = lambda tree, i: jax.tree.map(lambda x: x[i], tree)
    for i, cfg in enumerate(configs):
        own_state, own = jax.jit(trainer.make_train(cfg))(keys[i])
        for name in trainer.METRIC_NAMES:
            np.testing.assert_allclose(metrics[name][i], own[name], rtol=1e-4, atol=1e-5, err_msg=f"{cfg.method} {name}")
        leaves_close(row(state.params, i)["policy"], own_state.params["policy"], rtol=1e-4, atol=1e-6)
        leaves_close(row(state.params, i)["value"], own_state.params["value"], rtol=1e-4, atol=1e-6)
    assert np.all(metrics["skipped_updates"] == 0)
    assert np.abs(metrics["shaping_std"][1:3]).max() > 0 and np.all(metrics["shaping_std"][[0, 3, 5]] == 0)
    kernel = lambda i: state.params["policy"]["params"]["hidden_0"]["kernel"][i]
    assert not np.allclose(kernel(0), kernel(3), atol=1e-6)  # the undelayed reward changed the update
    assert not np.allclose(kernel(1), kernel(2), atol=1e-6)  # so did the operator
    assert not np.allclose(kernel(0), kernel(5), atol=1e-6)  # and λ
    # The constant control shapes with one Φ at every node (the mean of its own network's), φ_DCN with its own.
    node_phi = np.asarray(state.shaping.node_phi)
    assert np.ptp(node_phi[4]) == 0 and np.ptp(node_phi[2]) > 1e-4
    assert not np.allclose(kernel(2), kernel(4), atol=1e-6)
    assert not np.allclose(metrics["reward_mean"][0], metrics["reward_mean"][3])


def test_ppo_and_dcn_train_on_a_minatar_game_inside_the_program():
    """MinAtar's Breakout in the compiled program (no callback): PPO at the minatar preset's
    settings, reduced, learns (its last-100 return rises from a random policy's ~0.4); φ_DCN's
    graph reads the flattened grids (nodes visited, F non-zero); the plain run shapes nothing."""
    pytest.importorskip("pgx")
    small = dict(num_envs=16, total_steps=16 * 32 * 12, unroll_length=32, num_minibatches=4, eval_envs=8, eval_every=11)
    runs = {}
    for method in ("none", "dcn"):
        cfg = preset("minatar_cpu", method=method, **small)
        _, m = jax.jit(trainer.make_train(cfg))(jax.random.PRNGKey(0))
        runs[method] = {k: np.asarray(v) for k, v in m.items()}
    ppo_run, dcn = runs["none"], runs["dcn"]
    assert ppo_run["recent_return"][-1] > 1.5 * ppo_run["recent_return"][1]
    assert np.isfinite(ppo_run["eval_return"][-1]) and ppo_run["nonfinite"].sum() == 0
    assert dcn["visited_node_fraction"][-1] > 0.2 and dcn["shaping_std"][-1] > 0
    assert ppo_run["shaping_std"].max() == 0
