"""A study's final policies on Gymnasium (dcnjax.studies.gymnasium_mujoco, experiments/evaluate_gymnasium.py):
configs and study flags read back from JSON; the mapped envs' observation layouts equal
Gymnasium's (and humanoid's do not); a tiny study's checkpointed policies restored exactly and
played on InvertedPendulum-v5; the refusals. One study is trained for the module."""

import dataclasses
import json
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium import spaces as gym_spaces

from dcnjax.studies import gymnasium_mujoco as gm
from dcnjax.rl import arms, trainer
from dcnjax.rl.config import PRESETS, from_dict, replace
from dcnjax.studies import mujoco as study

# ---- configs and flags from JSON ------------------------------------------------------------------

CONFIGS = {**PRESETS, "cpu_ppo": replace(PRESETS["cpu"], method="none")}


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_from_dict_inverts_asdict_through_json(name):
    config = CONFIGS[name]
    assert from_dict(json.loads(json.dumps(dataclasses.asdict(config)))) == config


def test_from_dict_refuses_a_key_that_is_no_field():
    with pytest.raises(ValueError, match="no field"):
        from_dict({**dataclasses.asdict(PRESETS["cpu"]), "momentum": 0.9})


# ---- the observation layouts ----------------------------------------------------------------------

@pytest.mark.parametrize("name", sorted(gm.COUNTERPARTS))
def test_mapped_envs_observe_as_gymnasium(name):
    counterpart = gm.COUNTERPARTS[name]
    assert gm.observation_difference(name, same_state=not counterpart.same_start) < 1e-5
    if not counterpart.same_start:  # ant: the same layout, another start state
        assert gm.observation_difference(name) > 0.1


@pytest.mark.parametrize("name", sorted(gm.COUNTERPARTS))
def test_mapped_envs_observe_as_gymnasium_in_moving_states(name):
    """At rest most entries are 0 (hopper's: 10 of 11, halfcheetah's: 17 of 17), so the layouts
    are compared again with both moved by the same random Δq and given random velocities."""
    same_state = not gm.COUNTERPARTS[name].same_start
    for seed in (0, 1):
        assert gm.observation_difference(name, same_state=same_state, moved=seed) < 1e-5


def test_a_moving_state_catches_a_layout_that_the_rest_state_misses(monkeypatch):
    """The negative control: two of hopper's velocity entries swapped (a layout bug) agree at
    rest, where every velocity is 0, and not in a moving state."""
    observe = gm.brax_observation

    def swapped(name, dq=None, dqd=None):
        obs, q, qd = observe(name, dq, dqd)
        obs = obs.copy()
        obs[[6, 7]] = obs[[7, 6]]
        return obs, q, qd

    monkeypatch.setattr(gm, "brax_observation", swapped)
    assert gm.observation_difference("hopper") < 1e-5
    assert gm.observation_difference("hopper", moved=0) > 1e-3


@pytest.mark.parametrize("name", ["humanoid", "inverted_double_pendulum"])
def test_unmapped_envs_observe_otherwise(name):
    """The negative control: the check fails where the layouts differ (here the sizes)."""
    assert name in gm.UNMAPPED and gm.observation_difference(name) == float("inf")


def test_actions_reach_gymnasium_scaled_only_where_brax_scales_them():
    box = gym_spaces.Box(-3.0, 3.0, (1,), np.float32)
    np.testing.assert_allclose(gm.gymnasium_action(np.array([1.0]), box, rescale=True), [3.0])
    np.testing.assert_allclose(gm.gymnasium_action(np.array([-0.5]), box, rescale=True), [-1.5])
    np.testing.assert_allclose(gm.gymnasium_action(np.array([0.5]), box, rescale=False), [0.5])
    np.testing.assert_allclose(gm.gymnasium_action(np.array([5.0]), box, rescale=False), [3.0])  # clipped
    assert gm.COUNTERPARTS["inverted_pendulum"].rescale_action and not gm.COUNTERPARTS["hopper"].rescale_action


# ---- a tiny study, restored and played ------------------------------------------------------------

#: Four iterations (the first a warm-up) of 8 envs × 16 steps on inverted_pendulum, checkpointed
#: every 2; episodes of at most 50 steps.
TINY = replace(PRESETS["cpu"], env="inverted_pendulum", episode_length=50, delay=5, num_envs=8, unroll_length=16,
               num_minibatches=4, update_epochs=2, total_steps=8 * 16 * 4, policy_hidden=(16,), value_hidden=(16,),
               dcn_every=2, shaping={"graph_nodes": 16, "dcn_steps": 2}, eval_envs=4)


@pytest.fixture(scope="module")
def tiny_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    args = study.StudyArgs(envs=("inverted_pendulum",), methods=("none", "dcn"), seeds=2, share_programs=True,
                           progress=False, out=out, checkpoint_every=2, config=TINY)
    study.main(args)
    return args, out


def test_load_args_rebuilds_the_study(tiny_study):
    args, out = tiny_study
    loaded, seeds = study.load_args(out)
    assert seeds == [100, 101] and loaded.identity() == args.identity() and loaded.config == TINY


def test_restored_policies_are_the_trained_ones(tiny_study):
    args, out = tiny_study
    policies = gm.load_policies(out)
    assert [(p.env, p.method, p.delay, p.seed) for p in policies] == [
        ("inverted_pendulum", m, 5, s) for m in ("none", "dcn") for s in (100, 101)]
    records = {(r["method"], r["seed"]): r for r in map(json.loads, (out / "results.jsonl").read_text().splitlines())}
    for p in policies:
        assert p.config == args.run_config(p.env, p.method) and p.mjx_return == records[p.method, p.seed]["final_return"]
    # The reference: the same runs trained outside the study, by the programs it compiles (the
    # runs' shared template, each row its own arm; init, then chunks of checkpoint_every
    # iterations): equal to the last bit. Other programs of the same runs differ in the last
    # bits (measured: 1.2e-5 relative at most for one uninterrupted train of the template,
    # 1.8e-5 for φ_DCN's seeds in a program of their own).
    configs = [args.run_config("inverted_pendulum", m) for m in ("none", "dcn")]
    template = arms.template(configs)
    parts = trainer.make_trainer(template, operators=arms.operators(configs))
    rows = arms.stack([arms.arm_of(c, template) for c in configs for _ in (100, 101)])
    reference = jax.jit(jax.vmap(parts.init))(trainer.seed_keys([100, 101] * 2), rows)
    chunk = jax.jit(jax.vmap(parts.run, in_axes=(0, None, None)), static_argnums=2)
    for start in range(0, template.num_iterations, args.checkpoint_every):
        reference, _ = chunk(reference, jnp.asarray(start, jnp.int32), args.checkpoint_every)
    for row, p in enumerate(policies):  # run-major, seeds within
        theirs = jax.tree.map(lambda x: x[row], (reference.params, reference.normalizer))
        jax.tree.map(np.testing.assert_array_equal, (p.params, p.normalizer), theirs)
    # The negative control: another seed's policy is another.
    assert max(float(np.max(np.abs(a - b))) for a, b in zip(jax.tree.leaves(policies[2].params),
                                                            jax.tree.leaves(policies[3].params))) > 1e-3


def test_evaluation_writes_records_and_table(tiny_study):
    _, out = tiny_study
    gm.main(gm.EvaluateArgs(study=out, episodes=3, progress=False))
    records = [json.loads(line) for line in (out / "gymnasium.jsonl").read_text().splitlines()]
    assert sorted((r["method"], r["seed"]) for r in records) == [(m, s) for m in ("dcn", "none") for s in (100, 101)]
    for r in records:
        assert r["gymnasium_id"] == "InvertedPendulum-v5" and r["episodes"] == 3 and len(r["returns"]) == 3
        assert r["versions"]["gymnasium"] and np.isfinite(r["mjx_return"])
        lengths, terminated = np.array(r["lengths"]), np.array(r["terminated"])
        assert np.all((1 <= lengths) & (lengths <= TINY.episode_length))
        # v5's reward: 1 a step while the pole stands, 0 on the step that ends it.
        np.testing.assert_array_equal(r["returns"], lengths - terminated)
        assert np.all(terminated.astype(bool) | (lengths == TINY.episode_length))
    table = (out / "gymnasium.md").read_text()
    for words in ("MJX mean", "MJX IQM", "Gymnasium mean", "Gymnasium IQM", "| inverted_pendulum | PPO |",
                  "| inverted_pendulum | φ_DCN |"):
        assert words in table


def test_refusals(tiny_study, tmp_path):
    _, out = tiny_study
    with pytest.raises(SystemExit, match="no study.json"):
        gm.load_policies(tmp_path)
    with pytest.raises(SystemExit, match="not in the study"):
        gm.main(gm.EvaluateArgs(study=out, envs=("hopper",), progress=False))
    # An unfinished run: the newest checkpoint gone, the one before it (iteration 2 of 4) left.
    copy = tmp_path / "unfinished"
    shutil.copytree(out, copy)
    program = copy / "checkpoints" / "inverted_pendulum-none+dcn"
    shutil.rmtree(program / str(TINY.num_iterations))
    with pytest.raises(SystemExit, match="iteration 2 of 4"):
        gm.load_policies(copy)
