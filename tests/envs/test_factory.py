"""A run's environments from its env name or from an env the caller built, and the reward
delay's one owner: the env (the trainer reads it from :attr:`Environments.delay`)."""

import types

import pytest

from dcnjax.envs import factory, mujoco

KW = dict(episode_length=40, eval_envs=0)


def test_a_named_env_is_built_with_the_runs_delay():
    envs = factory.training_envs("fast", 4, delay=7, **KW)
    assert (envs.delay, envs.host, envs.evaluation) == (7, False, None)
    assert mujoco.delay_of(envs.train) == 7  # what the env pays, through the training wrappers
    assert factory.training_envs("fast", 4, delay=1, **KW).delay == 1


def test_an_env_the_caller_built_keeps_its_own_delay():
    """``delay`` applies to a named env only: a built one pays with its own wrapper's, and that is
    the delay the run reads. Negative control: an env with no delay wrapper is undelayed."""
    built = mujoco.make_env("fast", delay=3, episode_length=40)
    assert factory.training_envs("fast", 4, delay=20, env=built, **KW).delay == 3
    assert mujoco.delay_of(mujoco.brax_env("fast")) == 1


def host_env(delay):
    return types.SimpleNamespace(batched=True, num_envs=4, delay=delay, frames=False, evaluation=None,
                                 observation_shape=(3,), action_size=2, num_actions=None)


def test_a_host_env_applies_its_own_delay_and_the_run_must_agree():
    envs = factory.training_envs("ignored", 4, delay=5, env=host_env(5), **KW)
    assert (envs.delay, envs.host) == (5, True)
    with pytest.raises(ValueError, match="delay must be 1 with this host env"):
        factory.training_envs("ignored", 4, delay=5, env=host_env(1), **KW)


def test_a_minatar_env_steps_in_the_program_and_is_read_by_pgxs_network():
    pytest.importorskip("pgx")
    envs = factory.training_envs("minatar-seaquest", 4, delay=3, episode_length=1000, eval_envs=2)
    assert (envs.host, envs.delay, envs.observations, envs.num_actions, envs.observation_shape) == (
        False, 3, "minatar", 6, (10, 10, 10))
    assert envs.train.fresh_starts and envs.evaluation.num_envs == 2
    with pytest.raises(ValueError, match="not split over a device mesh"):
        factory.training_envs("minatar-seaquest", 4, delay=3, episode_length=1000, eval_envs=0, split_over_devices=True)
    assert factory.training_envs("fast", 4, delay=1, **KW).observations == "vector"
