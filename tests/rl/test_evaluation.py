"""Evaluation of the policy (dcnjax.rl.evaluation): the returns it sums against a numpy
re-derivation, what happens after an episode ends, the schedule, and in the trainer: that it
changes no training and reports at the scheduled iterations only."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import Env, State
from brax.envs.wrappers.training import EpisodeWrapper

from dcnjax.envs import mujoco as envs
from dcnjax.rl import evaluation, trainer
from dcnjax.rl.config import replace
from dcnjax.rl.policy import Action, ActorCritic


class Lifetimes(Env):
    """Each episode lives ``L ~ U{1, …, 8}`` steps (drawn at reset); the reward of step t is
    ``t + 1 + a`` (a: the action), then NaN for ever once the episode has ended."""

    def reset(self, rng):
        life = jax.random.randint(rng, (), 1, 9).astype(jnp.float32)
        return State(pipeline_state=None, obs=jnp.array([0.0, life]), reward=jnp.zeros(()), done=jnp.zeros(()),
                     metrics={}, info={})

    def step(self, state, action):
        t, life = state.obs
        ended = t >= life
        reward = jnp.where(ended, jnp.nan, t + 1 + action[0])
        return state.replace(obs=jnp.array([t + 1, life]), reward=reward, done=(t + 1 >= life).astype(jnp.float32))

    @property
    def observation_size(self):
        return 2

    @property
    def action_size(self):
        return 1

    @property
    def backend(self):
        return "none"


def constant_actor(a: float) -> ActorCritic:
    return ActorCritic(init=None, act=None, evaluate=None, values=None,
                       deterministic=lambda params, normalizer, obs: jnp.full(obs.shape[:-1] + (1,), a))


def expected_returns(lives, a, limit):
    """Σ_{t<min(L, limit)} (t + 1 + a), per episode."""
    steps = np.minimum(lives, limit)
    return steps * (steps + 1) / 2 + a * steps


@pytest.mark.parametrize("limit", [100, 5])  # episodes end by termination / some by the time limit
def test_evaluate_sums_the_undelayed_return_of_one_episode_per_env(limit):
    env = envs.DelayedRewardWrapper(EpisodeWrapper(Lifetimes(), limit, action_repeat=1), delay=3)
    eval_env = envs.evaluation_env(env, 64)
    key = jax.random.PRNGKey(3)
    lives = np.asarray(jax.vmap(Lifetimes().reset)(jax.random.split(key, 64)).obs[:, 1])
    assert len(set(lives)) > 4  # the envs really differ
    mean, std = evaluation.evaluate(eval_env, constant_actor(0.5), None, None, key, max_steps=limit)
    want = expected_returns(lives, 0.5, limit)
    # The NaN rewards after each episode's end count for nothing (a negative control: summing
    # every step, or the delayed reward, would give NaN or a different number).
    np.testing.assert_allclose([mean, std], [want.mean(), want.std()], rtol=1e-6)


def test_evaluate_stops_at_max_steps_and_needs_a_deterministic_action():
    env = envs.evaluation_env(envs.DelayedRewardWrapper(EpisodeWrapper(Lifetimes(), 1000, action_repeat=1), 1), 4)
    mean, _ = evaluation.evaluate(env, constant_actor(0.0), None, None, jax.random.PRNGKey(0), max_steps=2)
    lives = np.asarray(jax.vmap(Lifetimes().reset)(jax.random.split(jax.random.PRNGKey(0), 4)).obs[:, 1])
    assert mean == pytest.approx(expected_returns(lives, 0.0, 2).mean())
    with pytest.raises(ValueError, match="deterministic action"):
        evaluation.evaluate(env, constant_actor(0.0)._replace(deterministic=None), None, None, jax.random.PRNGKey(0), 2)


def test_a_sampled_evaluation_acts_as_in_training():
    """``sampled``: the policy's own draws (a coin here: action 0 or 1 with equal odds, so each
    episode's return is its steps' sum plus a binomial count); the deterministic one always 0.5."""
    draws = lambda params, normalizer, obs, key: Action(
        action=jax.random.bernoulli(key, 0.5, obs.shape[:-1] + (1,)).astype(jnp.float32), raw_action=None, log_prob=None)
    actor = constant_actor(0.5)._replace(act=draws)
    env = envs.evaluation_env(envs.DelayedRewardWrapper(EpisodeWrapper(Lifetimes(), 100, action_repeat=1), 1), 512)
    key = jax.random.PRNGKey(7)
    lives = np.asarray(jax.vmap(Lifetimes().reset)(jax.random.split(jax.random.split(key)[1], 512)).obs[:, 1])
    sampled, _ = evaluation.evaluate(env, actor, None, None, key, max_steps=100, sampled=True)
    # E[return] = Σ (t + 1) + 0.5 · steps: the deterministic 0.5's mean, reached by draws of 0 and 1.
    want = expected_returns(lives, 0.5, 100).mean()
    assert float(sampled) == pytest.approx(want, abs=float(4 * np.sqrt(np.mean(lives) / 4 / 512)))
    again, _ = evaluation.evaluate(env, actor, None, None, key, max_steps=100, sampled=True)
    other, _ = evaluation.evaluate(env, actor, None, None, jax.random.PRNGKey(8), max_steps=100, sampled=True)
    assert again == sampled and other != sampled  # the key alone draws


@pytest.mark.parametrize("num_updates, every", [(1, 1), (9, 1), (10, 1), (25, 2), (100, 10), (103, 10)])
def test_schedule_evaluates_every_period_and_after_the_last_update(num_updates, every):
    warmup = 1
    n = warmup + num_updates
    assert evaluation.default_every(num_updates) == every
    due = np.asarray(evaluation.schedule(np.arange(n), warmup=warmup, num_iterations=n, every=every))
    assert not due[:warmup].any() and due[-1]  # never the warm-up; always the last update
    updates = np.flatnonzero(due) - warmup + 1
    assert set(updates[:-1]) <= set(range(every, num_updates + 1, every))
    assert due.sum() == num_updates // every + (num_updates % every != 0)
    assert due.sum() >= min(10, num_updates)


def test_evaluation_changes_no_training_and_reports_when_scheduled(fast_config):
    cfg = replace(fast_config, eval_envs=4, eval_every=2)
    none = replace(cfg, eval_envs=0)
    key = jax.random.PRNGKey(7)
    _, with_eval = jax.jit(trainer.make_train(cfg))(key)
    _, without = jax.jit(trainer.make_train(none))(key)
    for name in trainer.METRIC_NAMES:
        if name.startswith("eval_"):
            continue
        np.testing.assert_array_equal(with_eval[name], without[name], err_msg=name)  # bit-identical training
    due = np.asarray(evaluation.schedule(np.arange(cfg.num_iterations), warmup=cfg.warmup_batches,
                                         num_iterations=cfg.num_iterations, every=2))
    assert list(np.flatnonzero(due)) == [2, 4, 5]  # updates 2, 4 and the last (5 updates after the warm-up)
    returns = np.asarray(with_eval["eval_return"])
    assert np.isfinite(returns[due]).all() and np.isnan(returns[~due]).all()
    assert np.isnan(np.asarray(without["eval_return"])).all()
    assert (np.asarray(with_eval["eval_return_std"])[due] >= 0).all()
