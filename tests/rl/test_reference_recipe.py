"""The φ_GCN reference's protocol in the trainer: the ``reference`` preset, its shaping recipe
end to end (one fit per finished episode, Φ in (0, 1), the constant-Φ control), the time-limit
switch, and the recipe's refusals."""

import jax
import numpy as np
import pytest

from dcnjax.rl import arms, trainer
from dcnjax.rl.config import ALPHA_SOURCES, preset, replace, with_reference_recipe
from dcnjax.shaping import ShapingConfig, reference_recipe


def test_reference_preset_is_the_reference_command():
    """github:mklissa/phi_gcn's README command with its defaults (docs/method.md §14)."""
    c = preset("reference")
    assert (c.num_envs, c.unroll_length, c.num_minibatches, c.update_epochs) == (1, 2048, 32, 10)
    assert (c.learning_rate, c.learning_rate_schedule, c.clip_eps, c.entropy_coef) == (3e-4, "constant", 0.1, 0.0)
    assert (c.gamma, c.gae_lambda, c.max_grad_norm, c.grad_clip, c.adam_eps) == (0.99, 0.95, 0.5, "global", 1e-5)
    assert (c.normalize_observations, c.observation_clip, c.normalize_rewards) == (True, 5.0, False)
    assert (c.policy_hidden, c.value_hidden, c.activation, c.policy_distribution) == ((64, 64), (64, 64), "tanh", "gaussian")
    assert c.time_limit_as_termination and c.total_steps == 3_000_000 and c.num_iterations == 1464
    assert c.value_coef == 1.0  # our loss's ½ · 1.0 = its 0.5 · MSE
    s = c.shaping
    assert s.recipe == "reference" and c.delta == ALPHA_SOURCES["intended"] == 0.6
    assert (s.graph_mode, s.graph_features, s.label_mode, s.propagation, s.eta) == ("episode", "embedding", "payout", "laplacian", 10.0)
    assert (s.hidden, s.network_bias, s.network_init, s.fit_schedule, s.dcn_learning_rate) == (64, True, "uniform", "episode", 1e-3)
    assert (s.potential_operator, c.shaped_advantage, c.shaped_critic) == ("identity", "monte_carlo", False)
    assert s == reference_recipe()  # the method's part; how PPO uses F is the trainer's
    assert with_reference_recipe(preset("paper")).shaping == s
    released = with_reference_recipe(preset("paper", method="gcn", shaped_critic=True), "released")
    assert (released.delta, released.shaped_advantage, released.shaped_critic, released.method) == (1.0, "monte_carlo", False, "gcn")


def test_recipe_options_refuse_what_they_cannot_do():
    with pytest.raises(ValueError, match="go together"):
        ShapingConfig(graph_mode="episode")  # the abstract graph's labels and fits
    with pytest.raises(ValueError, match="go together"):
        ShapingConfig(label_mode="payout")
    with pytest.raises(ValueError, match="'constant'"):
        reference_recipe(potential_control="shuffled")
    with pytest.raises(ValueError, match="alpha_source"):
        with_reference_recipe(preset("reference"), "published")
    # the recipe's graph learned from with our GAE A_Φ: refused, naming the setting (no silent mix)
    with pytest.raises(ValueError, match="shaped_advantage='monte_carlo'"):
        replace(preset("paper"), shaping=reference_recipe())
    # the actor's hidden features need the Gaussian actor-critic
    cfg = replace(preset("reference"), env="fast", episode_length=40, delay=5, total_steps=4096, policy_distribution="tanh_normal")
    with pytest.raises(ValueError, match="gaussian"):
        trainer.make_trainer(cfg)


@pytest.fixture(scope="module")
def runs(fast_config):
    """φ_DCN-ref and its constant-Φ control on the fast env, 2 seeds, every end a termination."""
    cfg = with_reference_recipe(replace(fast_config, policy_distribution="gaussian", time_limit_as_termination=True,
                                        activation="tanh"))
    out = {}
    for name, changes in {"dcn": {}, "constant": {"potential_control": "constant"}}.items():
        c = replace(cfg, shaping=changes)
        _, m = jax.jit(jax.vmap(trainer.make_train(c)))(trainer.seed_keys([0, 1]))
        out[name] = (c, {k: np.asarray(v) for k, v in m.items()})
    return out


def test_one_fit_per_finished_episode_and_a_potential_in_the_unit_interval(runs):
    cfg, m = runs["dcn"]
    learning = slice(cfg.warmup_batches, None)
    np.testing.assert_array_equal(m["episode_fits"][:, learning], m["episodes"][:, learning])
    assert m["episode_fits"][:, learning].sum() > 0 and np.all(m["nonfinite"] == 0)
    assert np.all((m["potential_mean"][:, learning] > 0) & (m["potential_mean"][:, learning] < 1))
    assert np.all(m["potential_std"][:, learning] > 0)  # a real potential varies over states
    assert np.all((m["class1_share"][:, learning] >= 0) & (m["class1_share"][:, learning] <= 1))
    assert np.all(np.isfinite(m["recent_return"][:, -1]))  # NaN only until the first episode ends


def test_constant_potential_and_time_limits_as_terminations(runs):
    """With Φ ≡ c, F = γc(1 − term) − c; every episode end a termination (the fast env only
    truncates), so mean F = c (γ (1 − ends / batch) − 1) exactly; its potential_std is that of
    the network's own Φ, not 0, and the shaping's share of A_comb is 0 (a constant shift)."""
    cfg, m = runs["constant"]
    learning = slice(cfg.warmup_batches, None)
    c = m["potential_mean"][:, learning]
    ends = m["episodes"][:, learning] / cfg.batch_size
    np.testing.assert_allclose(m["shaping_mean"][:, learning], c * (cfg.gamma * (1 - ends) - 1), rtol=1e-4)
    assert np.all(ends.sum(axis=1) > 0)
    np.testing.assert_allclose(m["shaping_advantage_share"][:, learning], 0.0, atol=1e-5)
    # negative control: the real potential's share is not 0
    assert np.all(runs["dcn"][1]["shaping_advantage_share"][:, learning] > 1e-4)


def test_the_recipe_its_constant_control_and_ppo_with_lambda_1_share_one_program(runs):
    """Issue 41's reference block in one program: φ_DCN-ref, its constant-Φ control (the
    Monte-Carlo mix with a constant Φ) and plain PPO with GAE λ = 1, each run reading its Arm,
    train as each does in its own program (the fixture's, and a λ = 1 PPO's here)."""
    (cfg, dcn), (constant_cfg, constant) = runs["dcn"], runs["constant"]
    lambda1 = replace(cfg, method="none", gae_lambda=1.0)
    _, own_lambda1 = jax.jit(jax.vmap(trainer.make_train(lambda1)))(trainer.seed_keys([0, 1]))
    configs = [cfg, constant_cfg, lambda1]
    assert arms.groups(dict(enumerate(configs))) == [[0, 1, 2]]
    template = arms.template(configs)
    shared = trainer.make_train(template, operators=arms.operators(configs))
    rows = arms.stack([arms.arm_of(c, template) for c in configs for _ in (0, 1)])
    _, m = jax.jit(jax.vmap(shared))(trainer.seed_keys([0, 1] * 3), rows)
    for i, own in enumerate([dcn, constant, {k: np.asarray(v) for k, v in own_lambda1.items()}]):
        for name in trainer.METRIC_NAMES:
            # Equal up to floating-point order (the shared program selects each run's Φ); a rank
            # correlation moves by a step where that order swaps two near-tied values.
            atol = 1e-3 if name == "potential_return_spearman" else 1e-5
            np.testing.assert_allclose(np.asarray(m[name])[2 * i:2 * i + 2], own[name], rtol=1e-4, atol=atol,
                                       err_msg=f"{configs[i].method} {i} {name}")
    # Negative controls: the three arms learn differently.
    assert not np.allclose(dcn["shaping_advantage_share"], constant["shaping_advantage_share"])
    assert not np.allclose(np.asarray(m["value_loss"])[4:], np.asarray(m["value_loss"])[:2])
