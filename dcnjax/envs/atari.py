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
- **FIRE after a lost life** (``fire_after_life_loss``, on by default with episodic life): the
  agent step after a lost life plays FIRE, whatever the agent chose, in the games whose actions
  have it, as envpool's life-loss reset does (CleanRL's PPO, the anchor of our Atari tables);
  without it Breakout-like games wait, ball unlaunched, for the agent to find FIRE. envpool
  plays 1–30 no-ops before that FIRE, which one agent step of ``FRAME_SKIP`` frames cannot hold:
  they are left out;
- **the game's end** apart from a lost life (``episode_over``: the game reset itself, or hit the
  frame limit), read off ale-py's frame counters: a new game is one whose first frame
  (``frame_number − episode_frame_number``) moved, which no count of lives can misread, so a
  score spans a whole game, all its lives;
- **the frame stack** as the published pipelines make it (envpool, Gym's ``FrameStack``): a new
  game's first stack is its first frame four times, not ale-py's zero padding; the stack is
  kept here, ale-py giving one frame a step;
- **the true successor** of every step: at a game's end the stack that ends with the ended
  game's last frame (ale-py's same-step autoreset puts it in ``final_obs``), at a lost life the
  frames the game plays on with; truncation (the frame limit) kept apart from termination.

:class:`ScoreKeeper` sums each env's score over a game and reports the games that ended. Frames
(emulator frames, 4 an agent step) and agent steps are counted apart by whoever steps the env.
"""

from __future__ import annotations

import dataclasses
import numpy as np

from dcnjax import extras, validation
from dcnjax.envs.host import HostEnvPool, HostStep, HostVectorEnv, NewestFrames

#: Emulator frames per agent step (ale-py's frame skip).
FRAME_SKIP = 4

#: The seed's 18 Atari games (Table 2, Figure 3), as ale-py ROM ids.
TABLE2_GAMES: tuple[str, ...] = (
    "alien", "amidar", "assault", "beam_rider", "berzerk", "breakout", "demon_attack", "fishing_derby",
    "frostbite", "gopher", "ice_hockey", "jamesbond", "ms_pacman", "qbert", "robotank", "seaquest",
    "wizard_of_wor", "zaxxon",
)


def missing_ale_py() -> str:
    """The one line that says ale-py is not installed, naming ``dcnjax[atari]`` ("" where it is)."""
    return extras.missing("atari", "dcnjax.envs.atari (the Atari games)", "ale_py")


def require_ale_py() -> None:
    """A one-line ``ImportError`` naming ``dcnjax[atari]`` unless ale-py is installed."""
    if text := missing_ale_py():
        raise ImportError(text)


def games() -> tuple[str, ...]:
    """The games ale-py (of ``dcnjax[atari]``) ships: its ROM ids."""
    require_ale_py()
    from ale_py import roms

    return tuple(roms.get_all_rom_ids())


def is_game(name: str) -> bool:
    """Whether ``name`` is an Atari game ale-py can make; without ale-py (``dcnjax[atari]``),
    whether it is one of the seed's games (:data:`TABLE2_GAMES`, which the Atari presets name),
    so that a config names one without ale-py, and playing it says what is missing."""
    return name in games() if not missing_ale_py() else name in TABLE2_GAMES


def clip_reward(reward: np.ndarray) -> np.ndarray:
    """The reward PPO learns from on Atari: the sign of the game's, in {−1, 0, 1} (float32)."""
    return np.sign(reward).astype(np.float32)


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
    fire_after_life_loss: bool = True
    """With episodic life: the agent step after a lost life plays FIRE (games with FIRE), as
    envpool's life-loss reset does (its no-ops before it left out)."""
    num_threads: int = 0
    """ale-py's stepping threads (0: its default)."""

    def __post_init__(self):
        validation.check_unit_interval("repeat_action_probability", self.repeat_action_probability, closed_low=True)
        validation.check_positive_int("max_episode_frames", self.max_episode_frames)
        for name in ("noop_max", "num_threads"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 0):
                raise ValueError(f"{name} must be an integer >= 0, got {value!r}")


#: Frames in an observation's stack (the PPO paper's, envpool's, ale-py's default).
STACK = 4


def new_games(started: np.ndarray, frame_number: np.ndarray, episode_frame_number: np.ndarray) -> tuple:
    """Which envs began a new game in a step, from ale-py's frame counters: each env's game
    began at ``frame_number − episode_frame_number``; a game that ended (and was reset in the
    same step) moved that first frame, a lost life does not. Returns the mask and the new
    first frames. ``started``: the first frames before the step."""
    now = np.asarray(frame_number, np.int64) - np.asarray(episode_frame_number, np.int64)
    return now != started, now


def fire_action(game: str) -> int | None:
    """The index of FIRE among ``game``'s minimal actions (the agent's), or None without it."""
    require_ale_py()
    import ale_py
    from ale_py import roms

    ale = ale_py.ALEInterface()
    ale.setLoggerMode(ale_py.LoggerMode.Error)
    ale.loadROM(roms.get_rom_path(game))
    actions = list(ale.getMinimalActionSet())
    return actions.index(ale_py.Action.FIRE) if ale_py.Action.FIRE in actions else None


class AtariVector:
    """``num_envs`` copies of ``game`` (an ale-py ROM id, e.g. ``"breakout"``) behind
    :meth:`reset` and :meth:`step` (see the module docstring)."""

    def __init__(self, game: str, num_envs: int, settings: AtariSettings = AtariSettings(), *, seed: int = 0):
        require_ale_py()
        from ale_py.vector_env import AtariVectorEnv  # the optional Atari dependency, imported when used

        validation.check_positive_int("num_envs", num_envs)
        self.game, self.num_envs, self.settings, self.seed = game, num_envs, settings, seed
        try:
            self.env = AtariVectorEnv(
                game, num_envs, num_threads=settings.num_threads, autoreset_mode="SameStep", reward_clipping=False,
                episodic_life=False, life_loss_info=settings.episodic_life, stack_num=1,
                repeat_action_probability=settings.repeat_action_probability,
                max_num_frames_per_episode=settings.max_episode_frames, noop_max=settings.noop_max,
            )
        except Exception as e:  # ale-py names the ROMs it has in its own error
            raise ValueError(f"ale-py cannot make game {game!r}: {e}") from None
        self.num_actions = int(self.env.single_action_space.n)
        self.frame_shape = (STACK, *self.env.single_observation_space.shape[1:])
        fire = fire_action(game) if settings.episodic_life and settings.fire_after_life_loss else None
        self.fire = fire  # the action index played after a lost life, or None
        self.sent: np.ndarray | None = None  # the actions the emulators last played
        self._started = np.zeros(num_envs, np.int64)  # each game's first frame
        self._lost_life = np.zeros(num_envs, bool)
        self._obs = None

    def reset(self) -> np.ndarray:
        """Start every game (seeded by ``seed``); returns the first observations: each game's
        first frame, four times."""
        frames, info = self.env.reset(seed=self.seed)
        _, self._started = new_games(self._started, info["frame_number"], info["episode_frame_number"])
        self._lost_life[:] = False
        self._obs = np.repeat(np.asarray(frames), STACK, axis=1)
        return self._obs

    def step(self, actions: np.ndarray) -> HostStep:
        """One agent step (``FRAME_SKIP`` frames) of every env with integer ``actions``."""
        self.send(actions)
        return self.recv()

    def send(self, actions: np.ndarray) -> None:
        """Start a step (:meth:`step` in two halves: several vector envs step at once when each
        is sent its actions before any is received). After a lost life the env plays FIRE
        instead (``fire_after_life_loss``)."""
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        actions = np.asarray(actions, np.int64)
        if self.fire is not None:
            actions = np.where(self._lost_life, self.fire, actions)
        self.sent = actions
        self.env.send(actions)

    def recv(self) -> HostStep:
        """Finish the step :meth:`send` started: a :class:`dcnjax.envs.host.HostStep` whose
        ``reward`` is the clipped one PPO learns from, ``true_reward`` the game's score,
        ``terminated`` a lost life (with episodic life) or the game's end, ``episode_over`` the
        game's end (its score complete)."""
        frames, score, terminated, truncated, info = self.env.recv()
        terminated, truncated, frames = np.asarray(terminated), np.asarray(truncated), np.asarray(frames)
        game_over, self._started = new_games(self._started, info["frame_number"], info["episode_frame_number"])
        game_over |= truncated
        # The stack the step leads to: the last one's newer frames and this frame. After a game's
        # end its last frame is ale-py's final_obs, and the policy acts next on the new game's
        # first frame, four times.
        shifted = np.concatenate([self._obs[:, 1:], frames], axis=1)
        next_obs, obs = shifted, shifted
        if game_over.any():
            ended = np.concatenate([self._obs[:, 1:], np.asarray(info["final_obs"])], axis=1)
            over = game_over[:, None, None, None]
            next_obs = np.where(over, ended, shifted)
            obs = np.where(over, np.repeat(frames, STACK, axis=1), shifted)
        self._obs = obs
        self._lost_life = terminated & ~game_over  # with episodic life, a life lost and the game on
        score = np.asarray(score, np.float32)
        return HostStep(obs=obs, next_obs=next_obs, reward=clip_reward(score), true_reward=score,
                        terminated=terminated & ~truncated, truncated=truncated, episode_over=game_over)

    def close(self) -> None:
        self.env.close()


class ScoreKeeper:
    """Each env's score over its current game, and the scores of the games that ended."""

    def __init__(self, num_envs: int):
        self.running = np.zeros(num_envs, np.float64)

    def update(self, step: HostStep) -> np.ndarray:
        """Add a step's scores; returns the complete scores of the games it ended."""
        self.running += step.true_reward
        finished = self.running[step.episode_over].copy()
        self.running[step.episode_over] = 0.0
        return finished


def host_env(game: str, num_envs: int, settings: AtariSettings = AtariSettings()):
    """``num_envs`` envs of ``game`` per seed, for the trainer: a
    :class:`dcnjax.envs.host.HostVectorEnv` whose pool makes one :class:`AtariVector` per
    seed (seeded by the seed's key), shipping the newest frames (:class:`dcnjax.envs.host.NewestFrames`)."""
    probe = AtariVector(game, 1, settings)
    frame_shape, num_actions = probe.frame_shape, probe.num_actions
    probe.close()
    pool = HostEnvPool(lambda seed: AtariVector(game, num_envs, settings, seed=seed), NewestFrames)
    return HostVectorEnv(pool, num_envs, frame_shape, np.uint8, num_actions=num_actions)
