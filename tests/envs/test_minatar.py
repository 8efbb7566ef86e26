"""MinAtar's games as envs of the trainer (dcnjax.envs.minatar): the semantics its docstring
promises, each against a control. How faithful the games are to MinAtar's own code is
tests/envs/test_minatar_fidelity.py's."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("pgx")

from dcnjax.envs import minatar  # noqa: E402

KEY = jax.random.PRNGKey(0)


def play(env, steps, key=KEY, action=0, num_envs=16):
    """``steps`` steps of a TrainingEnv of ``env`` with one fixed action; the stacked states."""
    train = minatar.TrainingEnv(env, num_envs)

    def body(state, _):
        state = train.step(state, jnp.full((num_envs,), action, jnp.int32))
        return state, state

    return jax.jit(lambda k: jax.lax.scan(body, train.reset(k), None, length=steps)[1])(key)


def test_names_and_shapes():
    assert [minatar.is_game(f"minatar-{g}") for g in minatar.GAMES] == [True] * 5
    assert not minatar.is_game("breakout") and not minatar.is_game("minatar-pong")
    with pytest.raises(ValueError, match="unknown MinAtar env 'minatar-pong'; valid names: minatar-asterix"):
        minatar.make_env("minatar-pong")
    shapes = {g: (minatar.make_env(f"minatar-{g}").observation_shape, minatar.make_env(f"minatar-{g}").num_actions)
              for g in minatar.GAMES}
    assert shapes == {"asterix": ((10, 10, 4), 5), "breakout": ((10, 10, 4), 3), "freeway": ((10, 10, 7), 3),
                      "seaquest": ((10, 10, 10), 6), "space_invaders": ((10, 10, 6), 4)}


def test_the_key_alone_seeds_a_run():
    env = minatar.make_env("minatar-asterix")
    a, b = play(env, 60), play(env, 60)
    np.testing.assert_array_equal(a.obs, b.obs)
    c = play(env, 60, key=jax.random.PRNGKey(1))  # negative control: another key, another run
    assert not np.array_equal(a.obs, c.obs)


def test_each_episode_of_a_training_env_starts_from_a_fresh_draw():
    """Breakout's ball starts in one of two corners at random: over the episodes of one env both
    come (a start state kept from the first reset, as Brax's auto-reset keeps, would give one)."""
    states = play(minatar.make_env("minatar-breakout", sticky_action_prob=0.0), 400, num_envs=4)
    done = np.asarray(states.done) > 0
    ball = np.asarray(states.obs)[..., 1]  # the ball's channel
    starts = {int(np.argmax(ball[t, e].any(axis=0))) for t, e in zip(*np.nonzero(done))}  # the fresh start
    assert starts == {0, 9} and done.sum() > 20


def test_an_end_keeps_its_true_successor_and_is_a_termination():
    states = play(minatar.make_env("minatar-breakout"), 200)
    done = np.asarray(states.done) > 0
    assert done.any() and not np.asarray(states.info["truncation"]).any()  # MinAtar's ends terminate
    next_obs, obs = np.asarray(states.info["next_obs"]), np.asarray(states.obs)
    # At an end the successor is the lost ball's last frame, the observation the fresh start.
    assert not np.array_equal(next_obs[done], obs[done])
    np.testing.assert_array_equal(next_obs[~done], obs[~done])  # elsewhere they are one


def test_an_episode_length_is_a_truncation():
    states = play(minatar.make_env("minatar-freeway", episode_length=50), 120, num_envs=2)
    truncated = np.asarray(states.info["truncation"]) > 0
    assert truncated[49].all() and truncated[99].all() and truncated.sum() == 4
    np.testing.assert_array_equal(np.asarray(states.done) > 0, truncated)


def test_freeway_ends_at_minatars_own_time_limit():
    states = play(minatar.make_env("minatar-freeway"), 2600, num_envs=2, action=1)
    done = np.asarray(states.done) > 0
    assert np.nonzero(done[:, 0])[0].tolist() == [2500]  # its timer of 2,500 runs out on step 2,501: a termination
    assert not np.asarray(states.info["truncation"]).any()


def test_sticky_actions_repeat_the_last_action():
    """Breakout's paddle under "right" (action 2): it moves, except with prob 1 of repeating the
    first no-op, when it never moves; at MinAtar's 0.1 it moves nearly every step."""
    paddle = lambda prob: np.asarray(play(minatar.make_env("minatar-breakout", sticky_action_prob=prob), 4,
                                          action=2).obs[..., 9, :, 0].argmax(-1))
    assert (paddle(1.0) == 4).all()  # the paddle starts at column 4
    assert (paddle(0.0)[-1] == 8).all()
    some = paddle(0.1)[-1]
    assert (some >= 6).all() and (some < 8).any()  # 16 envs × 4 steps: some repeat a no-op


def test_the_delay_pays_the_same_reward_later():
    delayed = play(minatar.make_env("minatar-freeway", delay=20), 600, action=1)
    undelayed = play(minatar.make_env("minatar-freeway", delay=1), 600, action=1)
    true = np.asarray(delayed.info["true_reward"])
    np.testing.assert_array_equal(true, np.asarray(undelayed.reward))  # the same game, the same key
    paid = np.asarray(delayed.reward)
    assert true.sum() > 10 and paid.sum() == true.sum() - np.asarray(delayed.info["delay_reward"])[-1].sum()
    steps = np.nonzero(paid.any(axis=1))[0] + 1
    assert set(steps % 20) == {0} and not np.array_equal(paid, true)
