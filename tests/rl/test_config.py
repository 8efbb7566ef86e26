"""The config tree (dcnjax.rl.config): validation with one-line messages, presets, ``replace``
through the nested configs, ``with_method``, and a property test over field values."""

import dataclasses
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dcnjax.pagerank import PageRankOptions
from dcnjax.rl import config
from dcnjax.rl.config import PRESETS, TrainConfig, preset, replace
from dcnjax.shaping import ShapingConfig

# ---- validation -------------------------------------------------------------------------------


@pytest.mark.parametrize("bad, message", [
    (dict(total_steps=10), "less than one iteration"),
    (dict(num_minibatches=3), "divisible by num_minibatches"),
    (dict(num_envs=0), "num_envs must be an integer >= 1"),
    (dict(gamma=1.5), "gamma must lie in"),
    (dict(delta=-0.1), "delta must lie in"),
    (dict(dcn_every=0), "dcn_every must be an integer >= 1"),
    (dict(shaped_advantage="td"), "shaped_advantage must be one of"),
    (dict(shaping=dict(eta=-1.0)), "eta must be >= 0"),
    (dict(shaping=dict(pagerank=dict(mu=0.0))), "mu must lie in the open interval"),
    (dict(shaping=dict(pagerank=dict(solver="lu"))), r"solver must be one of \('power', 'solve'\)"),
    (dict(env="pongo"), "unknown environment 'pongo'"),
    (dict(method="rnd"), "method must be one of"),
    (dict(shaping="rnd"), "shaping must be a ShapingConfig or None"),
    (dict(shaping=dict(graph_nodes=100)), "power of two"),
    (dict(shaping=dict(graph_mode="trajectory", graph_nodes=64)), "graph_nodes >= the batch size"),
    (dict(learning_rate=-1.0), "learning_rate must be a positive number"),
    (dict(policy_hidden=()), "policy_hidden must be a non-empty tuple"),
    (dict(on_nonfinite="warn"), "on_nonfinite must be one of"),
    (dict(unrolls_per_batch=0), "unrolls_per_batch must be an integer >= 1"),
    (dict(unrolls_per_batch=3, num_minibatches=5), "num_envs × unroll_length × unrolls_per_batch = 384 must be divisible"),
    (dict(eval_envs=-1), "eval_envs must be an integer >= 0"),
    (dict(eval_every=1.5), "eval_every must be an integer >= 0"),
    (dict(activation="relu"), "activation must be one of"),
    (dict(learning_rate_schedule="cosine"), "learning_rate_schedule must be one of"),
    (dict(max_grad_norm=0.0), r"max_grad_norm must be a positive number \(inf for none\)"),
    (dict(grad_clip="layer"), "grad_clip must be one of"),
    (dict(adam_eps=0.0), "adam_eps must be a positive number"),
    (dict(advantage_normalization="epoch"), "advantage_normalization must be one of"),
])
def test_config_validation(fast_config, bad, message):
    with pytest.raises(ValueError, match=message) as info:
        replace(fast_config, **bad)
    assert "\n" not in str(info.value)


def test_batch_and_evaluation_period(fast_config):
    cfg = replace(fast_config, unrolls_per_batch=2, max_grad_norm=float("inf"), total_steps=8 * 16 * 2 * 26)
    assert cfg.batch_size == 8 * 16 * 2 and cfg.num_iterations == 26 and cfg.num_updates == 25
    assert cfg.evaluation_period == 2  # a tenth of the updates: at least 10 evaluations
    assert replace(cfg, eval_every=7).evaluation_period == 7
    assert replace(cfg, total_steps=8 * 16 * 2 * 5).evaluation_period == 1


def test_shaping_settings_are_validated_even_for_plain_ppo(fast_config):
    """Plain PPO drops the shaping config, but not before it has checked its own fields: a bad
    shaping flag is an error for every method, not silently ignored for one."""
    with pytest.raises(ValueError, match="power of two"):
        replace(fast_config, method="none", shaping={"graph_nodes": 100})
    with pytest.raises(ValueError, match="mu must lie in the open interval"):
        replace(fast_config, method="none", shaping={"pagerank": {"mu": 1.5}})
    assert replace(fast_config, method="none", shaping={"graph_nodes": 64}).shaping is None  # the valid case


def test_configs_are_hashable_values(fast_config):
    """The trainer closes over its config and jit may take it as a static argument."""
    same = replace(fast_config, shaping={"pagerank": {"mu": 0.01}})
    assert same == fast_config and hash(same) == hash(fast_config)
    other = replace(fast_config, shaping={"pagerank": {"mu": 0.02}})
    assert other != fast_config
    assert hash(fast_config.with_method("none")) == hash(fast_config.with_method("none"))


# ---- presets ------------------------------------------------------------------------------------

def test_presets():
    for name in PRESETS:
        s = preset(name).shaping
        assert (s.pagerank.mu, s.eta) == (0.01, 10.0) and preset(name).method == "dcn"
    for name in ("brax", "cpu"):
        cfg = preset(name)
        assert (cfg.delta, cfg.clip_eps, cfg.entropy_coef, cfg.gamma) == (0.9, 0.1, 0.01, 0.99)
    # The φ_GCN reference's MuJoCo PPO command (the seed's MuJoCo setting).
    paper = preset("paper")
    assert paper.batch_size == 2048 and paper.batch_size // paper.num_minibatches == 64
    assert (paper.update_epochs, paper.learning_rate, paper.learning_rate_schedule, paper.entropy_coef) == (10, 3e-4, "linear", 0.0)
    assert (paper.clip_eps, paper.max_grad_norm, paper.gamma, paper.gae_lambda, paper.total_steps) == (0.2, 0.5, 0.99, 0.95, 3_000_000)
    assert (paper.policy_hidden, paper.value_hidden, paper.activation, paper.normalize_rewards) == ((64, 64), (64, 64), "tanh", True)
    # The seed's Table 1 Atari PPO (that of the PPO paper and CleanRL): 8 envs × 128 steps, 4
    # minibatches × 4 epochs, clipped rewards, no normalisation, no delay, pooled-frame graph.
    a = preset("atari")
    assert (a.num_envs, a.unroll_length, a.num_minibatches, a.update_epochs) == (8, 128, 4, 4)
    assert (a.learning_rate, a.learning_rate_schedule, a.clip_eps, a.entropy_coef, a.gamma) == (2.5e-4, "linear", 0.1, 0.01, 0.99)
    assert (a.delay, a.normalize_observations, a.normalize_rewards, a.eval_envs, a.total_steps) == (1, False, False, 0, 10_000_000)
    assert a.shaping.graph_features == "frame" and preset("atari_cpu").batch_size == 256
    # CleanRL's optimiser on Atari; every MuJoCo preset keeps ours (their recorded runs unchanged).
    assert (a.adam_eps, a.grad_clip, a.advantage_normalization, a.max_grad_norm) == (1e-5, "global", "minibatch", 0.5)
    assert preset("atari_cpu").grad_clip == "global"
    for name in ("brax", "brax_halfcheetah", "brax_ant", "brax_humanoid", "paper", "cpu", "control"):
        assert (preset(name).adam_eps, preset(name).grad_clip, preset(name).advantage_normalization) == (
            1e-8, "per_network", "batch"), name
    with pytest.raises(ValueError, match="unknown environment 'no_such_game'.*Atari game"):
        preset("atari", env="no_such_game")
    with pytest.raises(ValueError, match="graph_frame_size"):
        preset("atari", shaping={"graph_frame_size": 0})
    # Brax's published PPO settings: 327,680 env steps per update, minibatches of Brax's
    # batch_size × unroll_length, its discount, entropy cost, epochs and reward scaling.
    brax_settings = {  # env: (num_envs, unroll_length, Brax's batch_size, epochs, discount, entropy, reward scaling)
        "halfcheetah": (2048, 20, 512, 8, 0.95, 1e-3, 1.0),
        "ant": (4096, 5, 2048, 4, 0.97, 1e-2, 10.0),
        "humanoid": (2048, 10, 1024, 8, 0.97, 1e-3, 0.1),
    }
    for env, (envs, unroll, brax_batch, epochs, gamma, entropy, scale) in brax_settings.items():
        cfg = preset(f"brax_{env}")
        assert cfg.batch_size == brax_batch * 32 * unroll == 327_680 and cfg.num_minibatches == 32
        assert cfg.batch_size // cfg.num_minibatches == brax_batch * unroll
        assert (cfg.num_envs, cfg.unroll_length, cfg.update_epochs, cfg.gamma, cfg.entropy_coef, cfg.reward_scale) == (
            envs, unroll, epochs, gamma, entropy, scale)
        assert (cfg.clip_eps, cfg.max_grad_norm, cfg.normalize_rewards) == (0.3, float("inf"), False)
        assert (cfg.policy_hidden, cfg.value_hidden, cfg.total_steps) == ((32,) * 4, (256,) * 5, 50_000_000)
    control = preset("control")
    assert control.env == "corridor" and control.delta == 0.5 and not control.shaped_critic
    assert (control.shaping.graph_nodes, control.shaping.graph_assignment) == (64, "centroids")
    assert preset("cpu").shaping.graph_nodes == 128
    names = "brax, brax_halfcheetah, brax_ant, brax_humanoid, paper, reference, atari, atari_cpu, minatar, minatar_cpu, cpu, control"
    assert ", ".join(PRESETS) == names
    for name in ("gpu", "seed"):  # "seed" is now "paper"
        with pytest.raises(ValueError, match=f"unknown preset '{name}'; valid presets: {names}"):
            preset(name)


def test_the_minatar_preset_is_pgxs_minatar_ppo():
    """pgx's examples/minatar-ppo/train.py at its defaults (experiments/results/minatar_anchor):
    4096 envs × 128 steps, 3 epochs of minibatches of 4,096, lr 3e-4, Adam ε 1e-5, global norm
    0.5, clip 0.2 for the policy and the critic, entropy 0.01, value 0.5, γ 0.99, λ 0.95, 38
    updates over 20M steps, 100 sampled evaluation episodes after each."""
    m = preset("minatar")
    assert (m.env, m.delay, m.num_envs, m.unroll_length, m.update_epochs) == ("minatar-breakout", 1, 4096, 128, 3)
    assert m.batch_size // m.num_minibatches == 4096 and m.num_iterations == 38 == 20_000_000 // 4096 // 128
    assert (m.learning_rate, m.learning_rate_schedule, m.adam_eps, m.max_grad_norm, m.grad_clip) == (
        3e-4, "constant", 1e-5, 0.5, "global")
    assert (m.clip_eps, m.value_clip, m.entropy_coef, m.value_coef, m.gamma, m.gae_lambda) == (
        0.2, True, 0.01, 0.5, 0.99, 0.95)
    assert (m.normalize_observations, m.normalize_rewards, m.advantage_normalization) == (False, False, "minibatch")
    assert (m.eval_envs, m.eval_every, m.eval_policy, m.shaping.graph_features) == (100, 1, "sampled", "flattened")
    cpu = preset("minatar_cpu")
    assert (cpu.num_envs, cpu.batch_size // cpu.num_minibatches, cpu.num_iterations) == (64, 1024, 40)
    assert dataclasses.replace(cpu, num_envs=4096, total_steps=m.total_steps, num_minibatches=m.num_minibatches,
                               eval_envs=100, eval_every=1) == m  # nothing else differs
    assert preset("minatar", env="minatar-seaquest").env == "minatar-seaquest"
    with pytest.raises(ValueError, match="a MinAtar game"):
        preset("minatar", env="minatar-pong")


def test_preset_takes_replace_arguments():
    cfg = preset("control", method="none", total_steps=16 * 32 * 10, num_envs=32)
    assert cfg.method == "none" and cfg.shaping is None and cfg.total_steps == 16 * 32 * 10 and cfg.num_envs == 32
    assert cfg.env == "corridor"  # the rest is the preset's
    tuned = preset("control", delta=0.3, shaping={"eta": 5.0, "pagerank": {"solver": "solve"}})
    assert tuned.delta == 0.3 and tuned.shaping.eta == 5.0 and tuned.shaping.pagerank.solver == "solve"
    assert tuned.shaping.graph_assignment == "centroids" and tuned.shaping.pagerank.mu == 0.01
    assert PRESETS["control"].delta == 0.5 and PRESETS["control"].shaping.eta == 10.0  # the preset is unchanged
    with pytest.raises(ValueError, match="delta must lie in"):
        preset("control", delta=2.0)
    with pytest.raises(TypeError, match="delta"):  # no field of the shaping's since 2026-12-25
        preset("control", shaping={"delta": 0.3})


# ---- replace and with_method ------------------------------------------------------------------

def test_replace_changes_the_named_fields_through_the_tree_and_keeps_the_rest():
    base = PRESETS["cpu"]
    cfg = replace(base, total_steps=2 * base.total_steps, shaping={"eta": 5.0, "pagerank": {"mu": 0.05}})
    assert cfg.total_steps == 2 * base.total_steps and cfg.shaping.eta == 5.0 and cfg.shaping.pagerank.mu == 0.05
    assert cfg.shaping == dataclasses.replace(
        base.shaping, eta=5.0, pagerank=dataclasses.replace(base.shaping.pagerank, mu=0.05))
    assert cfg.shaping.graph_nodes == 128 and cfg.num_envs == base.num_envs  # untouched fields kept
    assert replace(base) == base
    # Whole nested configs (or None) are taken as they are.
    options = PageRankOptions(mu=0.2, solver="solve")
    assert replace(base, shaping={"pagerank": options}).shaping.pagerank is options
    shaping = ShapingConfig(operator="gcn", hidden=8)
    assert replace(base, shaping=shaping).shaping is shaping
    assert replace(base, shaping=None).method == "none"
    # A shaping dict on plain PPO starts from the default shaping settings.
    plain = base.with_method("none")
    assert replace(plain, shaping={"eta": 5.0}).shaping == ShapingConfig(eta=5.0)
    # Unknown fields are refused at any depth.
    for bad in (dict(momentum=0.9), dict(shaping={"momentum": 0.9}), dict(shaping={"pagerank": {"momentum": 0.9}})):
        with pytest.raises(TypeError, match="momentum"):
            replace(base, **bad)


def test_replace_sets_the_method_after_the_other_changes():
    base = PRESETS["cpu"]
    gcn = replace(base, method="gcn", shaping={"eta": 5.0})
    assert gcn.method == "gcn" and gcn.shaping.operator == "gcn" and gcn.shaping.eta == 5.0
    plain = replace(base, method="none", total_steps=base.total_steps // 2)
    assert plain.method == "none" and plain.shaping is None and plain.total_steps == base.total_steps // 2


def test_replace_leaves_its_arguments_unchanged():
    changes = {"eta": 5.0, "pagerank": {"mu": 0.05}}
    replace(PRESETS["cpu"], shaping=changes)
    assert changes == {"eta": 5.0, "pagerank": {"mu": 0.05}}


def test_with_method_and_method():
    cfg = replace(PRESETS["cpu"], delta=0.5, shaping={"eta": 5.0, "graph_nodes": 64})
    assert cfg.method == "dcn"
    gcn = cfg.with_method("gcn")
    assert gcn.method == "gcn" and gcn.shaping == dataclasses.replace(cfg.shaping, operator="gcn")
    plain = cfg.with_method("none")
    assert plain.method == "none" and plain.shaping is None
    assert dataclasses.replace(plain, shaping=cfg.shaping) == cfg  # nothing else changed
    # From plain PPO, a shaping method starts from the default shaping settings.
    assert plain.with_method("dcn").shaping == ShapingConfig()
    assert plain.with_method("gcn").shaping == ShapingConfig(operator="gcn")
    assert gcn.with_method("dcn") == cfg
    with pytest.raises(ValueError, match="method must be one of"):
        cfg.with_method("ppo")
    assert config.METHODS == ("none", "gcn", "dcn")


def test_batch_properties(fast_config):
    assert fast_config.batch_size == 8 * 16 and fast_config.num_iterations == 6 and fast_config.warmup_batches == 1
    assert replace(fast_config, normalize_observations=False).warmup_batches == 0


# ---- a property over field values --------------------------------------------------------------

#: (low, high, low closed, high closed) of the fields the property test draws or checks.
LIMITS = {"mu": (0, 1, False, False), "delta": (0, 1, True, True), "gamma": (0, 1, False, True),
          "gae_lambda": (0, 1, True, True), "graph_decay": (0, 1, False, True)}


def in_limits(name, v):
    lo, hi, lo_closed, hi_closed = LIMITS[name]
    return (v >= lo if lo_closed else v > lo) and (v <= hi if hi_closed else v < hi)


def mostly_valid(valid, anything):
    """A field's values: seven times in eight from its valid range, else from a wider one.
    (Uniform draws over the wide ranges almost never give a config valid in every field, and
    the invariants below would go unchecked.)"""
    return st.integers(0, 7).flatmap(lambda i: anything if i == 0 else valid)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    num_envs=mostly_valid(st.integers(1, 64), st.integers(-2, 64)),
    unroll_length=mostly_valid(st.integers(1, 40), st.integers(-1, 40)),
    num_minibatches=mostly_valid(st.sampled_from([1, 2, 4]), st.integers(0, 16)),
    total_steps=mostly_valid(st.integers(6000, 200_000), st.integers(-10, 5000)),
    graph_nodes=mostly_valid(st.sampled_from([1, 2, 4, 8, 16, 32, 64]), st.integers(0, 70)),
    mu=mostly_valid(st.floats(0.001, 0.999), st.floats(-0.5, 1.5)),
    delta=mostly_valid(st.floats(0.0, 1.0), st.floats(-0.5, 1.5)),
    gamma=mostly_valid(st.floats(0.5, 1.0), st.floats(-0.5, 1.5) | st.just(float("nan"))),
    learning_rate=mostly_valid(st.floats(1e-5, 1e-2), st.floats(-1e-3, 1e-2) | st.sampled_from([float("inf"), 0.0])),
    method=mostly_valid(st.sampled_from(["none", "gcn", "dcn"]), st.just("dqn")),
    on_nonfinite=mostly_valid(st.sampled_from(["skip", "stop"]), st.just("warn")),
    graph_mode=st.sampled_from(["abstract", "trajectory"]),
)
def test_config_validation_property(**fields):
    """Any field values either build a config that satisfies every invariant the trainer
    relies on, or raise a one-line ValueError that names an offending field."""
    top = {k: fields[k] for k in ("num_envs", "unroll_length", "num_minibatches", "total_steps", "gamma",
                                  "learning_rate", "on_nonfinite", "delta")}
    shaping = dict(graph_nodes=fields["graph_nodes"], graph_mode=fields["graph_mode"], pagerank=dict(mu=fields["mu"]))
    try:
        cfg = replace(TrainConfig(env="fast"), method=fields["method"], shaping=shaping, **top)
    except ValueError as e:
        message = str(e)
        assert "\n" not in message
        assert any(re.search(rf"\b{name}\b", message) for name in fields), message  # a word, not 'mu' in 'must'
        return
    assert cfg.num_envs >= 1 and cfg.unroll_length >= 1 and cfg.num_minibatches >= 1
    assert cfg.batch_size % cfg.num_minibatches == 0 and cfg.num_iterations > cfg.warmup_batches
    assert cfg.learning_rate > 0 and np.isfinite(cfg.learning_rate)
    assert cfg.method == fields["method"] and cfg.on_nonfinite in ("skip", "stop")
    for name in ("gamma", "gae_lambda", "delta"):
        assert in_limits(name, getattr(cfg, name)), (name, getattr(cfg, name))
    # The shaping fields were accepted (checked even where plain PPO then drops them).
    assert in_limits("mu", fields["mu"]), fields["mu"]
    assert fields["graph_nodes"] >= 1
    if fields["graph_mode"] == "abstract":
        assert fields["graph_nodes"] & (fields["graph_nodes"] - 1) == 0  # simhash: a power of two
    if cfg.method == "none":
        assert cfg.shaping is None
    else:
        s = cfg.shaping
        assert s.operator == cfg.method and in_limits("graph_decay", s.graph_decay)
        assert (s.graph_nodes, cfg.delta, s.graph_mode, s.pagerank.mu) == (
            fields["graph_nodes"], fields["delta"], fields["graph_mode"], fields["mu"])
        if s.graph_mode == "trajectory":
            assert s.graph_nodes >= cfg.batch_size
