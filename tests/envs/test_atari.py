"""The Atari adapter (dcnjax.envs.atari) over ale-py's AtariVectorEnv: shapes and dtypes, clipped
reward against the true score, episodic life's lost lives against whole games (checked against
the same games played without it), the true successor at episode ends."""

import numpy as np
import pytest

from dcnjax.envs.atari import AtariSettings, AtariVector, ScoreKeeper, clip_reward, new_games

STEPS = 1200  # random Breakout: a game lasts about 300 agent steps


def play(episodic_life: bool, steps: int = STEPS, seed: int = 0, fire: bool = True, sent: list | None = None):
    env = AtariVector("breakout", 2, AtariSettings(episodic_life=episodic_life, num_threads=1,
                                                   fire_after_life_loss=fire), seed=seed)
    keeper, rng = ScoreKeeper(2), np.random.default_rng(seed)
    first = env.reset()
    trace = []
    for _ in range(steps):
        step = env.step(rng.integers(0, env.num_actions, size=2))
        trace.append((step, keeper.update(step)))
        if sent is not None:
            sent.append(env.sent.copy())
    env.close()
    return env, first, trace


@pytest.fixture(scope="module")
def with_lives():
    return play(episodic_life=True, fire=False)


def test_shapes_dtypes_and_the_clipped_reward(with_lives):
    env, first, trace = with_lives
    assert env.num_actions == 4 and env.frame_shape == (4, 84, 84)
    assert first.shape == (2, 4, 84, 84) and first.dtype == np.uint8
    step = trace[0][0]
    assert step.obs.shape == step.next_obs.shape == (2, 4, 84, 84) and step.obs.dtype == np.uint8
    for field in ("reward", "true_reward"):
        assert getattr(step, field).shape == (2,) and getattr(step, field).dtype == np.float32
    assert all(getattr(step, f).dtype == bool for f in ("terminated", "truncated", "episode_over"))
    scores = np.concatenate([s.true_reward for s, _ in trace])
    rewards = np.concatenate([s.reward for s, _ in trace])
    np.testing.assert_array_equal(rewards, np.sign(scores))
    assert scores.max() >= 1 and set(np.unique(rewards)) <= {0.0, 1.0}  # Breakout scores 1, 4 or 7 a brick
    np.testing.assert_array_equal(clip_reward(np.array([-3.5, 0.0, 7.0])), [-1.0, 0.0, 1.0])


def test_a_game_spans_its_lives_as_the_same_game_played_without_episodic_life(with_lives):
    """Same seed, same actions: with episodic life every lost life ends a learning episode, but
    the games and their scores are the ones the plain env (ended only by game overs) plays."""
    _, _, lives = with_lives
    _, _, plain = play(episodic_life=False)
    episode_over = np.array([s.episode_over for s, _ in lives])
    np.testing.assert_array_equal(episode_over, np.array([s.terminated | s.truncated for s, _ in plain]))
    np.testing.assert_array_equal(np.array([s.true_reward for s, _ in lives]), np.array([s.true_reward for s, _ in plain]))
    scores = lambda trace: np.concatenate([done for _, done in trace])
    np.testing.assert_array_equal(scores(lives), scores(plain))
    # Independently: each env's game scores are the sums of its scores between game overs.
    raw = np.array([s.true_reward for s, _ in plain])
    for e in range(2):
        ends = np.flatnonzero(episode_over[:, e])
        sums = [raw[a + 1:b + 1, e].sum() for a, b in zip(np.r_[-1, ends[:-1]], ends)]
        got = [done[[e == i for i in np.flatnonzero(s.episode_over)]] for s, done in lives if s.episode_over.any()]
        np.testing.assert_array_equal(np.concatenate(got), sums)
    # Negative control: lives were lost (4 per game of Breakout's 5) without ending the game.
    terminated = np.array([s.terminated for s, _ in lives])
    assert episode_over.sum() >= 2 and terminated.sum() >= 4 * episode_over.sum()


def test_a_lost_life_is_followed_by_fire_and_the_agents_actions_elsewhere():
    """fire_after_life_loss (the default): the step after a lost life plays FIRE (Breakout's
    action 1) whatever the agent chose; every other step plays the agent's action."""
    sent = []
    env, _, trace = play(episodic_life=True, steps=600, sent=sent)
    assert env.fire == 1
    rng = np.random.default_rng(0)
    chosen = [rng.integers(0, env.num_actions, size=2) for _ in trace]
    lost = np.array([s.terminated & ~s.episode_over for s, _ in trace])
    assert lost.sum() >= 4  # lives were lost
    after = np.zeros_like(lost)
    after[1:] = lost[:-1]
    sent, chosen = np.array(sent), np.array(chosen)
    assert (sent[after] == 1).all() and (sent[~after] == chosen[~after]).all()
    assert (chosen[after] != 1).any()  # the agent would not have fired there every time
    # Negative control: without the setting (or without episodic life) the agent's actions play.
    assert AtariVector("breakout", 1, AtariSettings(fire_after_life_loss=False)).fire is None
    assert AtariVector("breakout", 1, AtariSettings(episodic_life=False)).fire is None
    assert AtariVector("ms_pacman", 1).fire is None  # a game without FIRE


def test_a_game_over_is_read_off_the_frame_counter_not_the_lives():
    """A game that ends with more lives than a new one starts with (bonus lives): the count of
    lives reads it as a lost life, the game's first frame moving does not."""
    started = np.array([0, 0])
    # env 0 lost a life (same game, frames counting on); env 1's game ended and a new one began.
    over, now = new_games(started, frame_number=np.array([900, 900]), episode_frame_number=np.array([900, 12]))
    assert over.tolist() == [False, True] and now.tolist() == [0, 888]
    lives_before, lives_now, terminated = np.array([3, 6]), np.array([2, 5]), np.array([True, True])
    assert not (terminated & (lives_now >= lives_before))[1]  # the rule by lives misses env 1's end


def test_a_games_first_stack_is_its_first_frame_four_times(with_lives):
    env, first, trace = with_lives
    for stack in [first] + [s.obs[s.episode_over] for s, _ in trace if s.episode_over.any()]:
        for frames in stack:
            assert all(np.array_equal(frames[0], frames[i]) for i in range(1, 4)) and frames[0].any()


def test_the_true_successor_of_an_episodes_last_step(with_lives):
    _, first, trace = with_lives
    previous = first
    for step, _ in trace:
        # Within a game (a lost life included) the successor is what the policy acts on next.
        np.testing.assert_array_equal(step.next_obs[~step.episode_over], step.obs[~step.episode_over])
        # A game over restarts the game: the policy acts next on a new game's first frames,
        # not on the successor of the last step.
        if step.episode_over.any():
            assert not np.array_equal(step.next_obs[step.episode_over], step.obs[step.episode_over])
        # Frames stack: the successor's older frames are the previous observation's newer ones.
        np.testing.assert_array_equal(step.next_obs[:, :3], previous[:, 1:])
        previous = step.obs


def test_bad_settings_and_games_are_refused():
    with pytest.raises(ValueError, match="repeat_action_probability"):
        AtariSettings(repeat_action_probability=1.5)
    with pytest.raises(ValueError, match="noop_max"):
        AtariSettings(noop_max=-1)
    with pytest.raises(ValueError, match="cannot make game 'pongg'"):
        AtariVector("pongg", 1)
    with pytest.raises(RuntimeError, match="reset"):
        AtariVector("pong", 1).step(np.zeros(1, int))
