"""Atari 2600 games from ale-py, stepped on host threads, for PPO with shaping (seed Table 2).

ale-py's :class:`ale_py.vector_env.AtariVectorEnv` does the standard preprocessing itself, on
its own threads: up to 30 no-op starts, FIRE on reset, frame skip 4 with the last two frames
max-pooled, 84×84 grayscale, a stack of 4 frames, sticky actions as a flag. :class:`AtariVector`
runs it with what the trainer needs beside that:

- **the true game score** beside the clipped reward PPO learns from: ale-py's own reward
  clipping would discard the score, so the games run unclipped and :func:`clip_reward` (the
  sign, as ale-py's) is applied here;
- **episodic life** as PPO's Atari setting means it (Gym's ``EpisodicLifeEnv``, envpool,
  CleanRL): a lost life ends the *learning* episode (``terminated``) while the game plays on,
  through ale-py's ``life_loss_info``. Not ale-py's ``episodic_life`` flag: in ale-py 0.12 it
  resets the whole game at every lost life, so no score could exceed one life's;
- **the game's end** apart from a lost life (``game_over``: the game reset itself, or hit the
  frame limit), so a score spans a whole game, all its lives;
- **the true successor** of every step: at a game's end the last frames of the ended game
  (ale-py's same-step autoreset puts them in ``final_obs``), at a lost life the frames the game
  plays on with (ale-py's ``final_obs`` then holds no frames of this game); truncation (the
  frame limit) kept apart from termination.

:class:`ScoreKeeper` sums each env's score over a game and reports the games that ended. Frames
(emulator frames, 4 an agent step) and agent steps are counted apart by whoever steps the env.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np

from dcnjax import validation

#: Emulator frames per agent step (ale-py's frame skip).
FRAME_SKIP = 4

#: The seed's 18 Atari games (Table 2, Figure 3), as ale-py ROM ids.
TABLE2_GAMES: tuple[str, ...] = (
    "alien", "amidar", "assault", "beam_rider", "berzerk", "breakout", "demon_attack", "fishing_derby",
    "frostbite", "gopher", "ice_hockey", "jamesbond", "ms_pacman", "qbert", "robotank", "seaquest",
    "wizard_of_wor", "zaxxon",
)


def games() -> tuple[str, ...]:
    """The games ale-py (a dependency of dcnjax) ships: its ROM ids."""
    from ale_py import roms

    return tuple(roms.get_all_rom_ids())


def is_game(name: str) -> bool:
    """Whether ``name`` is an Atari game ale-py can make."""
    return name in games()


def clip_reward(reward: np.ndarray) -> np.ndarray:
    """The reward PPO learns from on Atari: the sign of the game's, in {−1, 0, 1} (float32)."""
    return np.sign(reward).astype(np.float32)


class AtariStep(NamedTuple):
    """One agent step of every env, arrays with a leading ``num_envs`` axis."""

    obs: np.ndarray  # uint8 (N, 4, 84, 84): what the policy acts on next (a new game's first after a game over)
    next_obs: np.ndarray  # the true successor of this step (the last frame of an ended episode)
    reward: np.ndarray  # float32, clipped: what PPO learns from
    score: np.ndarray  # float32, the game's own reward: what every report uses
    terminated: np.ndarray  # bool: the learning episode ended (a lost life, with episodic life, or the game's end)
    truncated: np.ndarray  # bool: the frame limit cut the game short
    game_over: np.ndarray  # bool: the game itself ended (its score is complete)


@dataclasses.dataclass(frozen=True)
class AtariSettings:
    """How the games are played (the PPO paper's and CleanRL's Atari setting by default)."""

    episodic_life: bool = True
    """A lost life ends the learning episode (the game plays on)."""
    repeat_action_probability: float = 0.0
    """Sticky actions (Machado et al. 2018 use 0.25; the PPO paper and CleanRL's anchors 0)."""
    max_episode_frames: int = 108_000
    """Emulator frames before a game is truncated (30 minutes at 60 Hz)."""
    noop_max: int = 30
    """Up to this many no-op actions at a game's start."""
    num_threads: int = 0
    """ale-py's stepping threads (0: its default)."""

    def __post_init__(self):
        validation.check_unit_interval("repeat_action_probability", self.repeat_action_probability, closed_low=True)
        validation.check_positive_int("max_episode_frames", self.max_episode_frames)
        for name in ("noop_max", "num_threads"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 0):
                raise ValueError(f"{name} must be an integer >= 0, got {value!r}")


class AtariVector:
    """``num_envs`` copies of ``game`` (an ale-py ROM id, e.g. ``"breakout"``) behind
    :meth:`reset` and :meth:`step` (see the module docstring)."""

    def __init__(self, game: str, num_envs: int, settings: AtariSettings = AtariSettings(), *, seed: int = 0):
        from ale_py.vector_env import AtariVectorEnv  # the optional Atari dependency, imported when used

        validation.check_positive_int("num_envs", num_envs)
        self.game, self.num_envs, self.settings, self.seed = game, num_envs, settings, seed
        try:
            self.env = AtariVectorEnv(
                game, num_envs, num_threads=settings.num_threads, autoreset_mode="SameStep", reward_clipping=False,
                episodic_life=False, life_loss_info=settings.episodic_life,
                repeat_action_probability=settings.repeat_action_probability,
                max_num_frames_per_episode=settings.max_episode_frames, noop_max=settings.noop_max,
            )
        except Exception as e:  # ale-py names the ROMs it has in its own error
            raise ValueError(f"ale-py cannot make game {game!r}: {e}") from None
        self.num_actions = int(self.env.single_action_space.n)
        self.frame_shape = tuple(self.env.single_observation_space.shape)
        self._lives = np.zeros(num_envs, np.int64)
        self._obs = None

    def reset(self) -> np.ndarray:
        """Start every game (seeded by ``seed``); returns the first observations."""
        self._obs, info = self.env.reset(seed=self.seed)
        self._lives = np.asarray(info["lives"]).copy()
        return self._obs

    def step(self, actions: np.ndarray) -> AtariStep:
        """One agent step (``FRAME_SKIP`` frames) of every env with integer ``actions``."""
        self.send(actions)
        return self.recv()

    def send(self, actions: np.ndarray) -> None:
        """Start a step (:meth:`step` in two halves: several vector envs step at once when each
        is sent its actions before any is received)."""
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        self.env.send(np.asarray(actions, np.int64))

    def recv(self) -> AtariStep:
        """Finish the step :meth:`send` started."""
        obs, score, terminated, truncated, info = self.env.recv()
        terminated, truncated, lives = (np.asarray(x) for x in (terminated, truncated, info["lives"]))
        # A lost life leaves the game running with one life fewer; a game that ended has reset
        # itself (as many lives as before or more, its frame count restarted).
        game_over = truncated | (terminated & (lives >= self._lives))
        # After a lost life the game plays on and ``obs`` is the successor (ale-py's final_obs
        # is then not this game's frames); after a game's end the game restarted, and the
        # successor is the ended game's final_obs.
        next_obs = np.where(game_over[:, None, None, None], info["final_obs"], obs) if game_over.any() else obs
        self._lives, self._obs = lives.copy(), obs
        score = np.asarray(score, np.float32)
        return AtariStep(obs=obs, next_obs=next_obs, reward=clip_reward(score), score=score,
                         terminated=terminated & ~truncated, truncated=truncated, game_over=game_over)

    def close(self) -> None:
        self.env.close()


class ScoreKeeper:
    """Each env's score over its current game, and the scores of the games that ended."""

    def __init__(self, num_envs: int):
        self.running = np.zeros(num_envs, np.float64)

    def update(self, step: AtariStep) -> np.ndarray:
        """Add a step's scores; returns the complete scores of the games it ended."""
        self.running += step.score
        finished = self.running[step.game_over].copy()
        self.running[step.game_over] = 0.0
        return finished


def host_env(game: str, num_envs: int, settings: AtariSettings = AtariSettings()):
    """``num_envs`` envs of ``game`` per seed, for the trainer: a
    :class:`dcnjax.host_envs.HostVectorEnv` whose pool makes one :class:`AtariVector` per
    seed (seeded by the seed's key)."""
    from dcnjax import host_envs

    probe = AtariVector(game, 1, settings)
    frame_shape, num_actions = probe.frame_shape, probe.num_actions
    probe.close()
    pool = host_envs.HostEnvPool(lambda seed: AtariVector(game, num_envs, settings, seed=seed))
    return host_envs.HostVectorEnv(pool, num_envs, frame_shape, num_actions)
