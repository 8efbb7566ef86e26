"""Gymnasium's MuJoCo v5 tasks in the trainer (a host env of state vectors, dcnjax.envs.native_mujoco):
no batch row is EnvPool's auto-reset step, a run is reproducible from its key, the in-program
rollout and the host loop train the same runs, the evaluation is fresh undelayed episodes
played deterministically, and a run restored in a new pool restarts its episodes and trains on.
The host side alone: tests/envs/test_native_mujoco.py."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dcnjax.envs import host as host_envs, native_mujoco
from dcnjax.rl import config as config_lib, evaluation, host_loop, host_rollout, trainer
from dcnjax.studies import compilation, runs as runs_lib

#: Short episodes (a time limit of 25 steps) so that a small batch holds ends of both kinds.
CONFIG = config_lib.preset(
    "cpu", env="Hopper-v5", method="dcn", num_envs=4, unroll_length=16, num_minibatches=2, update_epochs=1,
    total_steps=4 * 16 * 3, episode_length=25, eval_envs=0, shaping={"graph_nodes": 64},
)


class Recording(native_mujoco.NativeMujocoVector):
    """Records EnvPool's elapsed-step counter of every step the trainer takes."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.elapsed = []

    def recv(self):
        out = super().recv()
        self.elapsed.append(self.info["elapsed_step"].copy())
        return out


class PlainEnvPool(Recording):
    """A negative control: EnvPool stepped plainly, its auto-reset steps left in."""

    def recv(self):
        obs, reward, terminated, truncated, info = self.env.recv()
        self.info = {"elapsed_step": np.asarray(info["elapsed_step"])}
        self.elapsed.append(self.info["elapsed_step"].copy())
        obs, reward = np.asarray(obs, np.float32), np.asarray(reward, np.float32)
        ended = np.asarray(terminated) | np.asarray(truncated)
        return host_envs.HostStep(obs, obs, self.delayed(reward, ended), reward, np.asarray(terminated),
                                  np.asarray(truncated) & ~np.asarray(terminated), ended)


def recorded_env(vector=Recording):
    return native_mujoco.host_env(CONFIG.env, CONFIG.num_envs, delay=CONFIG.delay,
                                  episode_length=CONFIG.episode_length, vector=vector)


@pytest.fixture(scope="module")
def trained():
    env = recorded_env()
    tr = trainer.make_trainer(CONFIG, env=env)
    train = jax.jit(jax.vmap(tr.train))
    keys = trainer.seed_keys([0, 1])
    state, metrics = train(keys)
    again, repeated = train(keys)  # new envs in new slots, seeded by the same keys
    return env, tr, state, {k: np.asarray(v) for k, v in metrics.items()}, {k: np.asarray(v) for k, v in repeated.items()}


def test_no_batch_row_is_envpools_auto_reset_step(trained):
    """Every step the pool took is one row of the batch (the counts agree) and a real
    transition (EnvPool's elapsed-step counter ≥ 1; its auto-reset step has 0). Negative control:
    EnvPool stepped plainly puts its auto-reset steps into the batch, and the same check sees them."""
    env, tr, state, metrics, _ = trained
    per_seed = tr.num_iterations * CONFIG.unroll_length
    assert env.pool.steps[:2] == [per_seed, per_seed]
    np.testing.assert_array_equal(state.env_steps, [tr.num_iterations * CONFIG.batch_size] * 2)
    elapsed = np.stack(env.pool.envs[0].shared.env.elapsed)  # both seeds' envs: one EnvPool pool, in blocks
    assert elapsed.shape == (per_seed, 2 * CONFIG.num_envs) and (elapsed >= 1).all()
    assert metrics["episodes"].sum() >= 8  # ends of episodes were in the batches
    plain = recorded_env(PlainEnvPool)
    plain_trainer = trainer.make_trainer(CONFIG, env=plain)
    collect = jax.jit(lambda st, k: host_rollout.collect(
        plain, plain_trainer.actor, st.params, st.normalizer, st.env_state, st.episode_returns, k, 100))
    collect(plain_trainer.init(jax.random.PRNGKey(0)), jax.random.PRNGKey(1))
    assert (np.stack(plain.pool.envs[0].shared.env.elapsed) == 0).sum() >= 2


def test_the_rollout_is_continuous_and_restarts_only_at_ends(trained):
    """Within an env the next row acts on the last row's successor, except after an end, where
    it acts on a new episode's first state; truncations (the 25-step limit) are not terminations."""
    env, tr, _, _, _ = trained
    collect = jax.jit(lambda st, k: host_rollout.collect(
        env, tr.actor, st.params, st.normalizer, st.env_state, st.episode_returns, k, 120))
    _, _, finished, traj = collect(tr.init(jax.random.PRNGKey(5)), jax.random.PRNGKey(6))
    obs, next_obs, done = np.asarray(traj.obs), np.asarray(traj.next_obs), np.asarray(traj.done) > 0
    terminated = np.asarray(traj.terminated) > 0
    same = np.all(obs[1:] == next_obs[:-1], axis=-1)
    np.testing.assert_array_equal(same, ~done[:-1])
    assert (done & ~terminated).sum() >= 4 and terminated.sum() >= 1  # both kinds of end
    assert float(finished.count) == done.sum()


def test_a_run_is_reproducible_from_its_key_and_seeds_differ(trained):
    _, _, _, metrics, repeated = trained
    for name in ("true_return_sum", "policy_loss", "value_loss", "dcn_loss", "shaping_std"):
        np.testing.assert_array_equal(repeated[name], metrics[name], err_msg=name)
    assert not np.allclose(metrics["policy_loss"][0], metrics["policy_loss"][1])


def test_the_in_program_rollout_and_the_host_loop_train_the_same_runs(trained):
    _, _, state, metrics, _ = trained
    loop = host_loop.HostLoop(trainer.make_trainer, CONFIG, recorded_env())
    loop_state, loop_metrics = loop.train(trainer.seed_keys([0, 1]))
    for name in ("true_return_sum", "episodes", "reward_mean", "policy_loss", "value_loss", "dcn_loss", "shaping_std"):
        np.testing.assert_allclose(loop_metrics[name], metrics[name], rtol=1e-4, atol=1e-6, err_msg=name)
    for a, b in zip(jax.tree.leaves(loop_state.params), jax.tree.leaves(state.params)):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)


def test_the_evaluation_plays_fresh_undelayed_episodes_deterministically(trained):
    """evaluate() on the host env's evaluation envs equals a replay on the host: fresh envs
    seeded by the evaluation's key, the deterministic action, the undelayed return of each
    env's first episode (the training envs delay their reward by 20)."""
    env, tr, state, _, _ = trained
    params, normalizer = jax.tree.map(lambda x: x[0], (state.params, state.normalizer))
    eval_env, key = env.evaluation_env(3), jax.random.PRNGKey(11)
    mean, std = jax.jit(lambda p, n, k: evaluation.evaluate(eval_env, tr.actor, p, n, k, 25))(params, normalizer, key)
    replay = native_mujoco.NativeMujocoVector("Hopper-v5", 3, delay=1, episode_length=25,
                                              seed=host_envs.seed_of(np.asarray(key)))
    act = jax.jit(tr.actor.deterministic)
    obs, returns, active = replay.reset(), np.zeros(3), np.ones(3, bool)
    while active.any():
        out = replay.step(np.asarray(act(params, normalizer, obs)))
        returns += np.where(active, out.true_reward, 0.0)
        active &= ~out.episode_over
        obs = out.obs
    np.testing.assert_allclose([float(mean), float(std)], [returns.mean(), returns.std()], rtol=1e-5)
    assert returns.std() > 0  # three different episodes


def test_a_run_restored_in_a_new_pool_restarts_its_episodes_and_trains_on(tmp_path):
    """The trainer makes the Gymnasium task's envs itself (no env passed) and the run restarts
    them by default: a checkpoint after 2 of 4 iterations, restored by a run whose pool never
    made those envs, takes exactly the remaining 2 iterations' steps in new envs."""
    cfg = config_lib.replace(CONFIG, total_steps=4 * 16 * 4)
    run = runs_lib.ResumableRun(cfg, [0], tmp_path, 2)
    programs = compilation.compile_all(run.lower(), workers=1)
    state, metrics = programs["run"].executable(programs["init"].executable(run.keys, run.arms), jnp.asarray(0, jnp.int32))
    run.checkpointer.save(2, state, {k: np.asarray(v) for k, v in metrics.items()}, {"run_s": 0.0})
    run.close()
    assert run.trainer.env.pool.envs == [None]  # closed with the run that made it
    resumed = runs_lib.ResumableRun(cfg, [0], tmp_path, 2)
    state, history = resumed.execute()
    assert resumed.trainer.env.pool.steps == [2 * cfg.unroll_length]
    assert history["iteration"].shape == (1, 4) and np.isfinite(history["policy_loss"]).all()
    np.testing.assert_array_equal(state.env_steps, [4 * cfg.batch_size])
    resumed.close()


def test_a_restored_run_in_the_reference_recipe_starts_no_episode_on_a_lost_one(tmp_path):
    """With graph_mode="episode" the restart also empties the episode buffers, so that a new
    episode is not chained onto the nodes of the one lost with the old envs; the rest of the state
    is kept. Negative control: the envs' restart alone leaves the lengths as they were."""
    cfg = config_lib.with_reference_recipe(config_lib.replace(CONFIG, policy_distribution="gaussian", activation="tanh"))
    run = runs_lib.ResumableRun(cfg, [0, 1], tmp_path, 2)
    state = jax.jit(jax.vmap(run.trainer.init))(run.keys, run.arms)
    buffer = state.shaping.graph
    lengths = jnp.full(buffer.length.shape, 7, jnp.int32)
    state = state.replace(shaping=state.shaping.replace(graph=buffer.replace(length=lengths)))
    restarted = run.restart(state)
    np.testing.assert_array_equal(restarted.shaping.graph.length, 0)
    jax.tree.map(np.testing.assert_array_equal, (restarted.shaping.params, restarted.shaping.graph.features, restarted.params),
                 (state.shaping.params, state.shaping.graph.features, state.params))
    assert not np.array_equal(restarted.env_state.slot, state.env_state.slot)  # new envs
    fresh_envs = jax.jit(jax.vmap(run.trainer.env.restart))(state.key)  # the envs' restart alone: new slots
    assert not np.array_equal(fresh_envs.slot, state.env_state.slot)
    np.testing.assert_array_equal(state.replace(env_state=fresh_envs).shaping.graph.length, lengths)
    run.close()
    # our recipe's shaping state holds no episode buffer: nothing to empty
    ours = jax.vmap(trainer.make_trainer(CONFIG, env=recorded_env()).init)(run.keys)
    assert trainer.without_episodes_in_flight(ours) is ours
