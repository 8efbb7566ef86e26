"""The delayed-reward wrapper and the training env stack, on a tiny env with known rewards."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import Env, State

from dcnjax import brax_compat, envs


class Countdown(Env):
    """obs = [t], reward r_t = t + 1, terminates after ``terminate_at`` steps (if set)."""

    def __init__(self, terminate_at=None):
        self.terminate_at = terminate_at

    def reset(self, rng):
        return State(pipeline_state=None, obs=jnp.zeros(1), reward=jnp.zeros(()), done=jnp.zeros(()), metrics={}, info={})

    def step(self, state, action):
        t = state.obs[0]
        done = jnp.zeros(()) if self.terminate_at is None else (t + 1 >= self.terminate_at).astype(jnp.float32)
        return state.replace(obs=state.obs + 1, reward=t + 1, done=done)

    @property
    def observation_size(self):
        return 1

    @property
    def action_size(self):
        return 1

    @property
    def backend(self):
        return "none"


def run(env, steps, batched=False):
    """Roll ``steps`` steps of ``env`` under jit; returns stacked states."""
    def body(state, _):
        state = env.step(state, jnp.zeros((2, 1)) if batched else jnp.zeros(1))
        return state, state

    @jax.jit
    def go(key):
        return jax.lax.scan(body, env.reset(key), None, length=steps)[1]

    return go(jax.random.PRNGKey(0))


def delayed(base, delay, episode_length):
    from brax.envs.wrappers.training import EpisodeWrapper

    return envs.DelayedRewardWrapper(EpisodeWrapper(base, episode_length, action_repeat=1), delay)


def test_payout_timing_and_flush_at_truncation():
    states = run(delayed(Countdown(), delay=3, episode_length=10), 10)
    paid = np.asarray(states.reward)
    true = np.asarray(states.info["true_reward"])
    np.testing.assert_array_equal(true, np.arange(1, 11))
    # Paid at steps 3, 6, 9, and the rest (step 10's) at the time limit.
    np.testing.assert_array_equal(paid, [0, 0, 6, 0, 0, 15, 0, 0, 24, 10])
    assert paid.sum() == true.sum() == 55
    np.testing.assert_array_equal(states.done, [0] * 9 + [1])
    np.testing.assert_array_equal(states.info["truncation"], [0] * 9 + [1])


def test_flush_at_termination_and_reset_clears_state():
    env = envs.training_env(delayed(Countdown(terminate_at=5), delay=3, episode_length=100), num_envs=2)
    states = run(env, 10, batched=True)
    paid = np.asarray(states.reward)[:, 0]
    # Episode 1: steps 1..5 (r = 1..5) pays 6 at step 3 and 4 + 5 = 9 at its termination; the
    # auto-reset episode 2 starts from zeroed counters and repeats the pattern exactly.
    np.testing.assert_array_equal(paid, [0, 0, 6, 0, 9, 0, 0, 6, 0, 9])
    np.testing.assert_array_equal(states.done[:, 0], [0, 0, 0, 0, 1, 0, 0, 0, 0, 1])
    np.testing.assert_array_equal(states.info["truncation"][:, 0], np.zeros(10))  # a termination
    # The auto-reset swaps obs for the reset observation; next_obs keeps the terminal one.
    np.testing.assert_array_equal(states.obs[4, :, 0], [0, 0])
    np.testing.assert_array_equal(states.info["next_obs"][4, :, 0], [5, 5])
    np.testing.assert_array_equal(states.info["delay_steps"][:, 0], [1, 2, 0, 1, 0, 1, 2, 0, 1, 0])


def test_delay_one_is_the_undelayed_env():
    states = run(delayed(Countdown(), delay=1, episode_length=10), 10)
    np.testing.assert_array_equal(states.reward, states.info["true_reward"])


def test_bad_env_arguments():
    with pytest.raises(ValueError, match="unknown environment 'cheetah'; valid names: .*halfcheetah"):
        envs.make_env("cheetah")
    with pytest.raises(ValueError, match="delay"):
        envs.make_env("fast", delay=0)
    with pytest.raises(ValueError, match="episode_length"):
        envs.make_env("fast", episode_length=0)


def test_make_env_study_names_and_sizes():
    assert set(envs.MUJOCO_ENVS) == {"halfcheetah", "hopper", "walker2d", "ant", "humanoid", "swimmer"}
    assert envs.MUJOCO_ENVS["swimmer"] == "generalized"
    env = envs.make_env("fast", delay=4, episode_length=8)
    assert envs.observation_size(env) == 2 and env.action_size == 1


class RandomStart(Countdown):
    """Countdown whose reset draws a random start time, to see which start states episodes get."""

    def reset(self, rng):
        start = jax.random.randint(rng, (), 0, 1000).astype(jnp.float32)
        return super().reset(rng).replace(obs=jnp.full(1, start))


def test_refreshed_reset_states_differ_between_batches():
    env = envs.training_env(delayed(RandomStart(terminate_at=10_000), delay=1, episode_length=2), num_envs=4)

    @jax.jit
    def two_batches(key):
        k0, k1, k2 = jax.random.split(key, 3)
        state = env.reset(k0)
        starts = []
        for k in (k1, k2):
            state = brax_compat.refresh_reset_states(env, state, k)
            for _ in range(2):  # one whole episode: it ends and restarts from first_obs
                state = env.step(state, jnp.zeros((4, 1)))
            starts.append(state.obs[:, 0])
        return state, starts

    _, (first, second) = two_batches(jax.random.PRNGKey(0))
    assert len(set(np.asarray(first).tolist())) == 4  # each env its own start
    assert not np.array_equal(first, second)  # and new ones for the next batch

