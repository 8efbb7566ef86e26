"""Host environments in the trainer (dcnjax.rl.host_rollout, dcnjax.rl.host_loop): the in-program
rollout (a callback per step) and the host loop train the same runs (to float tolerance); the pool
steps exactly the trainer's steps; games' scores are bookkept apart from learning episodes; pixels'
graph features. The pool alone: tests/envs/test_host.py."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dcnjax.envs import atari, host as host_envs
from dcnjax.graph import pooled_frame
from dcnjax.rl import config as config_lib, host_loop, host_rollout, policy, trainer
from dcnjax.rl.rollout import FinishedEpisodes, RunningReturns
from dcnjax.studies import compilation, runs as runs_lib

SETTINGS = atari.AtariSettings(num_threads=1)
CONFIG = config_lib.preset(
    "atari_cpu", method="dcn", num_envs=4, unroll_length=16, num_minibatches=2, update_epochs=1,
    total_steps=4 * 16 * 3, shaping={"graph_nodes": 64, "graph_freeze_iteration": 1},
)


def in_program(keys):
    env = atari.host_env("breakout", CONFIG.num_envs, SETTINGS)
    tr = trainer.make_trainer(CONFIG, env=env)
    state, metrics = jax.jit(jax.vmap(tr.train))(keys)
    return env, state, {k: np.asarray(v) for k, v in metrics.items()}


@pytest.fixture(scope="module")
def runs():
    keys = trainer.seed_keys([0, 1])
    env, state, metrics = in_program(keys)
    loop_env = atari.host_env("breakout", CONFIG.num_envs, SETTINGS)
    loop = host_loop.HostLoop(trainer.make_trainer, CONFIG, loop_env)
    loop_state, loop_metrics = loop.train(keys)
    return (env, state, metrics), (loop_env, loop_state, loop_metrics)


def test_the_in_program_rollout_and_the_host_loop_train_the_same_runs(runs):
    (env, state, metrics), (loop_env, loop_state, loop_metrics) = runs
    assert metrics["iteration"].shape == (2, 3)
    # The two paths lower their updates in different programs, whose reductions XLA may order
    # differently (by CPU and fusion): the comparison is to a few float32 ulps, grown over three
    # iterations, which every quantity below keeps because each is well conditioned. Eq. 16's loss
    # was not until 2026-12-25: expanded on φ itself, it lost a loss of 2e-5 to the rounding of
    # sums of order 1, and one ulp of 1.0 (1.2e-7) between the programs made dcn_loss differ by
    # 0.6% on an AVX-512 AMD EPYC (dcnjax.losses.propagation_loss, tests/test_losses.py).
    for name in ("true_return_sum", "episodes", "reward_mean", "policy_loss", "value_loss", "dcn_loss",
                 "dcn_propagation", "shaping_std", "potential_std", "visited_node_fraction"):
        np.testing.assert_allclose(loop_metrics[name], metrics[name], rtol=1e-4, atol=1e-6, err_msg=name)
    for a, b in zip(jax.tree.leaves(loop_state.params), jax.tree.leaves(state.params)):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)
    # The shaping is alive on pixels: nodes visited, Φ spread, F the size of the reward's.
    assert np.all(metrics["visited_node_fraction"][:, -1] > 0.1)
    assert np.all(metrics["potential_std"][:, -1] > 0) and np.all(metrics["shaping_std"][:, -1] > 0)
    # The pooled frames' statistics followed iterations 0 and 1, then froze (T × N frames each).
    count = state.shaping.graph_statistics.count  # Brax's UInt64
    np.testing.assert_array_equal(count.lo, [2 * 16 * 4] * 2)
    np.testing.assert_array_equal(count.hi, [0, 0])
    # Negative control: the seeds' runs differ from each other.
    assert not np.allclose(metrics["policy_loss"][0], metrics["policy_loss"][1])
    # The host's batch is an input of the program beside the state, not part of it: the state's
    # envs are the same structure as the in-program run's (its pool slot and observations).
    assert jax.tree.structure(loop_state) == jax.tree.structure(state)
    assert type(loop_state.env_state) is type(state.env_state) is host_envs.HostEnvState


def test_the_pool_steps_each_seed_exactly_the_trainers_steps(runs):
    """The step callback is declared pure (the module says why): it must run once a step."""
    (env, state, _), (loop_env, loop_state, _) = runs
    per_seed = 3 * CONFIG.unroll_length
    assert env.pool.steps == [per_seed, per_seed] and loop_env.pool.steps == [per_seed, per_seed]
    np.testing.assert_array_equal(state.env_steps, [3 * CONFIG.batch_size] * 2)


def test_a_run_restored_mid_way_in_a_new_pool_restarts_its_games_and_trains_on(tmp_path):
    """A checkpoint after 2 of 4 iterations, restored by a run whose pool never made those envs:
    the restart makes new ones, which then take exactly the 2 remaining iterations' steps."""
    cfg = config_lib.replace(CONFIG, total_steps=4 * 16 * 4, shaping={"graph_nodes": 64})
    first = atari.host_env("breakout", cfg.num_envs, SETTINGS)
    run = runs_lib.ResumableRun(cfg, [0], tmp_path, 2, env=first)
    programs = compilation.compile_all(run.lower(), workers=1)
    state, metrics = programs["run"].executable(programs["init"].executable(run.keys, run.arms), jnp.asarray(0, jnp.int32))
    run.checkpointer.save(2, state, {k: np.asarray(v) for k, v in metrics.items()}, {"run_s": 0.0})
    run.close()
    second = atari.host_env("breakout", cfg.num_envs, SETTINGS)
    resumed = runs_lib.ResumableRun(cfg, [0], tmp_path, 2, env=second)
    state, history = resumed.execute()  # its own programs, which call its own pool
    resumed.close()
    assert second.pool.steps == [2 * cfg.unroll_length] and first.pool.steps == [2 * cfg.unroll_length]
    np.testing.assert_array_equal(history["iteration"][0], [0, 1, 2, 3])
    assert np.isfinite(history["policy_loss"]).all() and int(state.env_steps[0]) == 4 * cfg.batch_size


def test_games_are_scored_whole_and_learning_episodes_end_at_lost_lives():
    """record() against a hand-counted sequence of one env: a lost life ends the learning
    episode, not the game; the game's score is the sum of its raw scores, its clipped return
    the sum of their signs."""
    score = np.array([3.0, 0.0, 5.0, 1.0, 2.0], np.float32)
    lost_life = np.array([False, True, False, False, False])
    game_over = np.array([False, False, False, True, False])
    running, finished = RunningReturns(jnp.zeros(1), jnp.zeros(1)), FinishedEpisodes(*(jnp.zeros(()),) * 3)
    dones = []
    for t in range(5):
        out = host_envs.HostStep(
            obs=jnp.zeros((1, 1)), next_obs=jnp.zeros((1, 1)), reward=jnp.sign(jnp.array([score[t]])),
            true_reward=jnp.array([score[t]]), terminated=jnp.array([lost_life[t] | game_over[t]]),
            truncated=jnp.array([False]), episode_over=jnp.array([game_over[t]]),
        )
        running, finished, entry = host_rollout.record(running, finished, jnp.zeros((1, 1)), jnp.zeros(1, jnp.int32),
                                                    jnp.zeros(1), out)
        dones.append(float(entry.done[0]))
    assert dones == [0.0, 1.0, 0.0, 1.0, 0.0]
    assert float(finished.count) == 1 and float(finished.true_sum) == 9.0 and float(finished.delayed_sum) == 3.0
    np.testing.assert_allclose(running.true, [2.0])  # the next game's score so far


def test_pooled_frame_is_the_newest_frames_cell_means():
    frames = np.random.default_rng(0).integers(0, 256, size=(2, 3, 4, 84, 84), dtype=np.uint8)
    got = np.asarray(pooled_frame(jnp.asarray(frames), 12))
    want = frames[:, :, -1].reshape(2, 3, 12, 7, 12, 7).mean(axis=(3, 5)).reshape(2, 3, 144) / 255.0
    np.testing.assert_allclose(got, want, rtol=1e-5)
    assert not np.allclose(got, frames[:, :, 0].reshape(2, 3, 12, 7, 12, 7).mean(axis=(3, 5)).reshape(2, 3, 144) / 255.0)
    with pytest.raises(ValueError, match="must divide"):
        pooled_frame(jnp.asarray(frames), 10)


def test_graph_features_refuse_what_they_cannot_read():
    frames = jnp.asarray(np.random.default_rng(1).integers(0, 256, size=(3, 4, 84, 84), dtype=np.uint8))
    cnn = policy.cnn_actor_critic((4, 84, 84), 4)
    params = cnn.init(*jax.random.split(jax.random.key(0), 3))
    embedding = trainer.graph_features(config_lib.replace(CONFIG, shaping={"graph_features": "embedding"}).shaping,
                                       cnn, (4, 84, 84))
    np.testing.assert_array_equal(embedding(params, None, frames), cnn.features(params, None, frames))  # the trunk's 512
    assert embedding(params, None, frames).shape == (3, 512)
    mlp = policy.mlp_actor_critic(4, 2, policy_hidden=(8,), value_hidden=(8,))
    with pytest.raises(ValueError, match="needs an actor-critic with features"):
        trainer.graph_features(config_lib.replace(CONFIG, shaping={"graph_features": "embedding"}).shaping, mlp, (4,))
    with pytest.raises(ValueError, match="needs frame stacks"):
        trainer.graph_features(CONFIG.shaping, mlp, (4,))
    env = atari.host_env("breakout", CONFIG.num_envs, SETTINGS)
    observation = config_lib.replace(CONFIG, shaping={"graph_features": "observation"})
    with pytest.raises(ValueError, match="needs vector observations"):
        trainer.make_trainer(observation, env=env)
    with pytest.raises(ValueError, match="eval_envs must be 0"):
        trainer.make_trainer(config_lib.replace(CONFIG, eval_envs=4), env=env)
    with pytest.raises(ValueError, match="num_envs"):
        trainer.make_trainer(config_lib.replace(CONFIG, num_envs=8, total_steps=8 * 16 * 3), env=env)
