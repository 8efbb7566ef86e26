"""Experience collection (dcnjax.rl.rollout.collect) on tiny deterministic Brax envs, against a
tally computed by hand in numpy: the finished episodes, the running returns carried across
batches, termination kept apart from truncation, and the time-major layout."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import Env, State
from brax.envs.wrappers.training import EpisodeWrapper

from dcnjax.envs import mujoco as envs
from dcnjax.rl.policy import Action, ActorCritic
from dcnjax.rl.rollout import FinishedEpisodes, Rollout, RunningReturns, collect

DT = 0.02  # brax's 'fast' env: vel += (a > 0)·dt, pos += vel·dt, r = pos, obs = (pos, vel)


def threshold_actor(thresholds):
    """Accelerate (a = +1) while the velocity is below the env's threshold, else coast (−1).
    The raw action and log-probability are functions of the observation acted on, so that the
    record can be checked against its own obs."""
    thr = jnp.asarray(thresholds, jnp.float32)

    def act(params, normalizer, obs, key):
        a = jnp.where(obs[:, 1] < thr, 1.0, -1.0)[:, None]
        return Action(action=a, raw_action=2.0 * a + obs[:, :1], log_prob=obs[:, 0] - 3.0 * obs[:, 1])

    return ActorCritic(init=None, act=act, evaluate=None, values=None)


def numpy_fast(thresholds, episode_length, delay, steps):
    """The fast env under EpisodeWrapper (truncation at the limit), DelayedRewardWrapper (pay
    every ``delay`` steps and at episode ends) and auto-reset, stepped by hand, time-major."""
    E = len(thresholds)
    pos, vel, t, acc, k = (np.zeros(E) for _ in range(5))
    out = {name: np.zeros((steps, E)) for name in ("reward", "true_reward", "done", "pos", "vel")}
    for s in range(steps):
        accelerate = vel < np.asarray(thresholds)
        vel = vel + accelerate * DT
        pos = pos + vel * DT
        t, acc, k = t + 1, acc + pos, k + 1
        done = t >= episode_length
        pay = (k >= delay) | done
        out["reward"][s] = np.where(pay, acc, 0.0)
        out["true_reward"][s], out["done"][s], out["pos"][s], out["vel"][s] = pos, done, pos, vel
        acc, k = np.where(pay, 0.0, acc), np.where(pay, 0, k)
        pos, vel, t = (np.where(done, 0.0, x) for x in (pos, vel, t))
    return out


def numpy_tally(true_reward, reward, done, running_true, running_delayed):
    """Episodes finished in a batch, their return sums, and the running returns after it."""
    count = true_sum = delayed_sum = 0.0
    running_true, running_delayed = running_true.copy(), running_delayed.copy()
    for s in range(done.shape[0]):
        running_true += true_reward[s]
        running_delayed += reward[s]
        count += done[s].sum()
        true_sum += (running_true * done[s]).sum()
        delayed_sum += (running_delayed * done[s]).sum()
        running_true, running_delayed = running_true * (1 - done[s]), running_delayed * (1 - done[s])
    return count, true_sum, delayed_sum, running_true, running_delayed


def test_collect_on_the_fast_env_matches_a_hand_tally():
    L, delay, T, thresholds = 5, 3, 7, [np.inf, 0.03]  # env 0 always accelerates, env 1 twice
    env = envs.training_env(envs.make_env("fast", delay=delay, episode_length=L), num_envs=2)
    actor = threshold_actor(thresholds)
    calls = []

    def split(tree):
        calls.append(type(tree).__name__)
        return tree

    run = jax.jit(lambda state, running, key: collect(env, actor, None, None, state, running, key, T, split))
    state = env.reset(jax.random.PRNGKey(0))
    start = RunningReturns(true=jnp.array([10.0, 20.0]), delayed=jnp.array([1.0, 2.0]))  # carried in
    state, running1, finished1, traj1 = run(state, start, jax.random.PRNGKey(1))
    state, running2, finished2, traj2 = run(state, running1, jax.random.PRNGKey(2))
    assert {"State", "Rollout"} <= set(calls)  # split places both the env state and the record

    ref = numpy_fast(thresholds, L, delay, 2 * T)
    # Time-major (unroll_length, num_envs, ...).
    for traj in (traj1, traj2):
        assert isinstance(traj, Rollout)
        assert traj.obs.shape == traj.next_obs.shape == (T, 2, 2)
        assert traj.raw_action.shape == (T, 2, 1)
        assert traj.log_prob.shape == traj.reward.shape == traj.terminated.shape == traj.done.shape == (T, 2)
    traj = jax.tree.map(lambda a, b: np.concatenate([a, b]), traj1, traj2)
    np.testing.assert_allclose(traj.reward, ref["reward"], rtol=1e-5, atol=1e-9)
    np.testing.assert_array_equal(traj.done, ref["done"])
    # Every end is the time limit: done, never terminated (so values bootstrap across it).
    np.testing.assert_array_equal(traj.done[:, 0], [0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0])
    np.testing.assert_array_equal(traj.terminated, np.zeros((2 * T, 2)))
    # next_obs is the true successor (the terminal state at an end); obs is what was acted on,
    # the reset state after an end.
    np.testing.assert_allclose(traj.next_obs[..., 0], ref["pos"], rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(traj.next_obs[..., 1], ref["vel"], rtol=1e-5, atol=1e-9)
    after_end = np.roll(ref["done"], 1, axis=0).astype(bool)
    after_end[0] = True  # the first step starts from the reset state too
    np.testing.assert_array_equal(traj.obs[after_end], 0.0)
    np.testing.assert_allclose(traj.obs[1:][~after_end[1:]], traj.next_obs[:-1][~after_end[1:]], rtol=1e-6)
    np.testing.assert_allclose(traj.log_prob, traj.obs[..., 0] - 3.0 * traj.obs[..., 1], atol=1e-6)
    np.testing.assert_allclose(traj.raw_action[..., 0], 2.0 * np.where(traj.obs[..., 1] < np.array(thresholds), 1, -1)
                               + traj.obs[..., 0], atol=1e-6)

    # The tallies, by hand. Batch 1: one truncated episode per env, carrying the start values in.
    r0 = DT * DT * np.cumsum(np.arange(1, L + 1))  # env 0's rewards at episode steps 1..5
    assert int(finished1.count) == 2 and isinstance(finished1, FinishedEpisodes)
    episode = ref["true_reward"][:L].sum(0)
    np.testing.assert_allclose(ref["true_reward"][:L, 0], r0, rtol=1e-12)
    assert float(finished1.true_sum) == pytest.approx(10.0 + 20.0 + episode.sum(), rel=1e-6)
    assert float(finished1.delayed_sum) == pytest.approx(1.0 + 2.0 + episode.sum(), rel=1e-6)  # flushed at the end
    # Two steps into the next episode: the true return so far, nothing paid yet (delay 3).
    np.testing.assert_allclose(running1.true, ref["true_reward"][L:T].sum(0), rtol=1e-5)
    np.testing.assert_array_equal(running1.delayed, [0.0, 0.0])
    # Batch 2: that episode ends (from its carried start) and the next runs four steps.
    assert int(finished2.count) == 2
    assert float(finished2.true_sum) == pytest.approx(episode.sum(), rel=1e-5)  # every episode is alike
    np.testing.assert_allclose(running2.true, ref["true_reward"][2 * L:].sum(0), rtol=1e-5)
    np.testing.assert_allclose(running2.delayed, ref["true_reward"][2 * L:2 * L + delay].sum(0), rtol=1e-5)
    # And the same numbers from a generic numpy tally of the hand-stepped env.
    for (lo, hi), begin, finished, running in (((0, T), start, finished1, running1), ((T, 2 * T), running1, finished2, running2)):
        count, true_sum, delayed_sum, run_true, run_delayed = numpy_tally(
            ref["true_reward"][lo:hi], ref["reward"][lo:hi], ref["done"][lo:hi],
            np.asarray(begin.true, np.float64), np.asarray(begin.delayed, np.float64))
        assert float(finished.count) == count
        assert float(finished.true_sum) == pytest.approx(true_sum, rel=1e-5)
        assert float(finished.delayed_sum) == pytest.approx(delayed_sum, rel=1e-5)
        np.testing.assert_allclose(running.true, run_true, rtol=1e-5, atol=1e-9)
        np.testing.assert_allclose(running.delayed, run_delayed, rtol=1e-5, atol=1e-9)


class Stopper(Env):
    """obs = [t], r_t = t + 1; terminates after 3 steps under a = 1, after 5 under a = 0.5,
    never under a < 0."""

    def reset(self, rng):
        zero = jnp.zeros(())
        return State(pipeline_state=None, obs=jnp.zeros(1), reward=zero, done=zero, metrics={}, info={})

    def step(self, state, action):
        t = state.obs[0] + 1
        limit = jnp.where(action[0] > 0.75, 3.0, jnp.where(action[0] > 0, 5.0, jnp.inf))
        return state.replace(obs=state.obs + 1, reward=t, done=(t >= limit).astype(jnp.float32))

    @property
    def observation_size(self):
        return 1

    @property
    def action_size(self):
        return 1

    @property
    def backend(self):
        return "none"


def test_termination_is_not_truncation():
    """Env 0 terminates every 3 steps; env 1 terminates at step 5, the time limit itself (a
    termination); env 2 only reaches the limit (done, not terminated)."""
    L, T = 5, 6
    env = envs.training_env(envs.DelayedRewardWrapper(EpisodeWrapper(Stopper(), L, action_repeat=1), 2), num_envs=3)
    actions = jnp.array([[1.0], [0.5], [-1.0]])
    actor = ActorCritic(init=None, evaluate=None, values=None,
                        act=lambda p, n, obs, key: Action(action=actions, raw_action=actions, log_prob=jnp.zeros(3)))
    zeros = jnp.zeros(3)
    _, running, finished, traj = jax.jit(lambda s, k: collect(env, actor, None, None, s, RunningReturns(zeros, zeros), k, T))(
        env.reset(jax.random.PRNGKey(0)), jax.random.PRNGKey(1))
    done = np.zeros((T, 3))
    done[[2, 5], 0] = 1
    done[4, 1:] = 1
    terminated = done.copy()
    terminated[4, 2] = 0
    np.testing.assert_array_equal(traj.done, done)
    np.testing.assert_array_equal(traj.terminated, terminated)
    np.testing.assert_array_equal(traj.next_obs[..., 0], [[1, 1, 1], [2, 2, 2], [3, 3, 3], [1, 4, 4], [2, 5, 5], [3, 1, 1]])
    # Episode returns: env 0 twice 1 + 2 + 3, envs 1 and 2 once 1 + … + 5; delayed = true at ends.
    assert int(finished.count) == 4
    assert float(finished.true_sum) == float(finished.delayed_sum) == 2 * 6 + 2 * 15
    np.testing.assert_array_equal(running.true, [0, 1, 1])
    np.testing.assert_array_equal(running.delayed, [0, 0, 0])  # a payout every 2 steps


def test_recent_returns_are_the_last_hundred_episodes_as_a_deque_keeps_them():
    import collections

    from dcnjax.rl.rollout import no_recent_returns, record_returns

    rng = np.random.default_rng(0)
    recent, running = no_recent_returns(), jnp.zeros(3)
    deque, totals = collections.deque(maxlen=100), np.zeros(3)
    assert np.isnan(recent.mean())
    for batch in range(6):  # one batch of many short episodes: more than 100 in one go
        T = 64
        reward = rng.normal(size=(T, 3)).astype(np.float32)
        done = rng.random((T, 3)) < (0.9 if batch == 2 else 0.1)
        for t in range(T):
            for e in range(3):
                totals[e] += reward[t, e]
                if done[t, e]:
                    deque.append(totals[e])
                    totals[e] = 0.0
        recent = record_returns(recent, running, jnp.asarray(reward), jnp.asarray(done))
        running = jnp.asarray(totals, jnp.float32)
        np.testing.assert_allclose(recent.mean(), np.mean(deque), rtol=1e-4)
    assert int(recent.count) > 100
