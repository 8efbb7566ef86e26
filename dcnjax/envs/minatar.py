"""MinAtar (Young & Tian 2019) inside the compiled program: pgx's JAX port of its five games.

MinAtar's games are 10×10 miniatures of Atari's: Asterix, Breakout, Freeway, Seaquest and Space
Invaders, each observed as a 10×10 grid of boolean channels. The reference is the ``minatar``
package (numpy); ``pgx.minatar`` (in ``pgx`` since 2.x, the extra ``[minatar]``; the same code
as the ``pgx-minatar`` package) is a JAX port of it, which this module wraps as an env of the
trainer, stepped in the program like
an MJX env (no callback, seeds vmapped). Why pgx and not gymnax, and how faithful either is, is
measured against ``minatar`` itself (``experiments/minatar_fidelity.py``, its folder under
``experiments/results/``, and ``tests/envs/test_minatar_fidelity.py``).

The semantics are MinAtar's:

- **Actions**: the game's minimal action set (MinAtar's gym ``-v1``; pgx's default), in
  MinAtar's order (Breakout: no-op, left, right).
- **Sticky actions**: with probability ``sticky_action_prob`` (MinAtar's default 0.1) a step
  repeats the last action the game took instead of the one given.
- **Difficulty ramping**: on, as MinAtar's default (the games that ramp: Asterix, Seaquest, Space
  Invaders).
- **Episode limits**: the games' own (Freeway's timer, 2,501 steps; the others none), so every end is
  a termination; ``episode_length``, if given, adds a time limit, a truncation
  (``info["truncation"]``), which bootstraps.
- **Seeding by the key alone**: a state carries its key (``info["key"]``); each step splits it
  for the sticky draw and the game's own randomness, and each episode of a
  :func:`training_env` starts from a fresh draw of it.
- **The true successor at an end**: a :func:`training_env` resets an env whose episode ended in
  the same step, and keeps the observation the step produced in ``info["next_obs"]``.

The reward delay is applied here as :class:`~dcnjax.envs.mujoco.DelayedRewardWrapper` applies it
to an MJX env (:func:`dcnjax.envs.delay.pay`): accumulated and paid every ``delay`` steps and at
an episode's end; ``info["true_reward"]`` is the per-step reward.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from dcnjax import extras, validation
from dcnjax.envs import delay as delay_lib

#: MinAtar's five games, by their names in MinAtar (pgx's env id is ``minatar-<game>``).
GAMES: tuple[str, ...] = ("asterix", "breakout", "freeway", "seaquest", "space_invaders")
#: The prefix of a MinAtar env's name as a run's ``TrainConfig.env`` (``minatar-breakout``).
PREFIX = "minatar-"
#: pgx's class of each game (in ``pgx.minatar.<game>``; what ``pgx.make("minatar-<game>")`` builds).
PGX_CLASSES: dict[str, str] = {"asterix": "MinAtarAsterix", "breakout": "MinAtarBreakout", "freeway": "MinAtarFreeway",
                               "seaquest": "MinAtarSeaquest", "space_invaders": "MinAtarSpaceInvaders"}
#: MinAtar's default probability that a step repeats the last action.
STICKY_ACTION_PROB = 0.1


def is_game(name: str) -> bool:
    """Whether ``name`` names a MinAtar env (``minatar-breakout``, …)."""
    return name.startswith(PREFIX) and name[len(PREFIX):] in GAMES


def game_of(name: str) -> str:
    """The game of a MinAtar env's name (``minatar-breakout`` → ``breakout``); a one-line
    ``ValueError`` naming the valid ones otherwise."""
    if not is_game(name):
        raise ValueError(f"unknown MinAtar env {name!r}; valid names: {', '.join(PREFIX + g for g in GAMES)}")
    return name[len(PREFIX):]


@struct.dataclass
class MinAtarState:
    """One env's state, in the fields the trainer's rollout reads of a Brax state (``obs``,
    ``reward``, ``done``, ``info``) beside pgx's state of the game."""

    game: Any  # pgx's State of the game
    obs: jax.Array  # uint8 (10, 10, channels): the game's boolean channels
    reward: jax.Array  # float32: what the run is paid this step (delayed by ``delay``)
    done: jax.Array  # float32: the episode ended this step (a termination, or a truncation)
    info: dict  # key, steps, truncation, true_reward, delay_reward, delay_steps (+ next_obs: training_env)


class MinAtarEnv:
    """One MinAtar game as an unbatched env: ``reset(key)``, ``step(state, action)`` (see the
    module docstring for its semantics)."""

    def __init__(self, game: str, *, delay: int = 1, episode_length: int | None = None,
                 sticky_action_prob: float = STICKY_ACTION_PROB):
        if game not in GAMES:
            raise ValueError(f"unknown MinAtar game {game!r}; valid: {', '.join(GAMES)}")
        validation.check_positive_int("delay", delay)
        if episode_length is not None:
            validation.check_positive_int("episode_length", episode_length)
        validation.check_unit_interval("sticky_action_prob", sticky_action_prob)
        extras.require("minatar", "dcnjax.envs.minatar (MinAtar's games)", "pgx")
        import importlib
        self.game, self.delay, self.episode_length = game, delay, episode_length
        self.sticky_action_prob = sticky_action_prob
        module = importlib.import_module(f"pgx.minatar.{game}")
        self.pgx_env = getattr(module, PGX_CLASSES[game])(sticky_action_prob=sticky_action_prob)
        self.observation_shape: tuple[int, ...] = tuple(self.pgx_env.observation_shape)
        self.num_actions: int = int(self.pgx_env.num_actions)

    def reset(self, key: jax.Array) -> MinAtarState:
        key, k_init = jax.random.split(key)
        game = self.pgx_env.init(k_init)
        zero = jnp.zeros(())
        info = {"key": key, "steps": jnp.zeros((), jnp.int32), "truncation": zero, "true_reward": zero,
                **delay_lib.start(zero)}
        return MinAtarState(game=game, obs=_observation(game), reward=zero, done=zero, info=info)

    def step(self, state: MinAtarState, action: jax.Array) -> MinAtarState:
        key, k_step = jax.random.split(state.info["key"])
        game = self.pgx_env.step(state.game, jnp.asarray(action, jnp.int32), k_step)
        steps = state.info["steps"] + 1
        true_reward = game.rewards[0].astype(jnp.float32)
        terminated = game.terminated
        truncated = jnp.zeros((), bool) if self.episode_length is None else (steps >= self.episode_length) & ~terminated
        done = (terminated | truncated).astype(jnp.float32)
        paid, counters = delay_lib.pay(state.info, true_reward, done, self.delay)
        info = {**state.info, "key": key, "steps": steps, "truncation": truncated.astype(jnp.float32),
                "true_reward": true_reward, **counters}
        return MinAtarState(game=game, obs=_observation(game), reward=paid, done=done, info=info)


def _observation(game) -> jax.Array:
    """The game's boolean channels as uint8 (a byte a cell: a batch of 4096 envs × 128 steps of
    Seaquest's 10 channels is 0.5 GB, four times that as float32); networks cast them."""
    return game.observation.astype(jnp.uint8)


def make_env(name: str, *, delay: int = 1, episode_length: int | None = None,
             sticky_action_prob: float = STICKY_ACTION_PROB) -> MinAtarEnv:
    """The MinAtar env ``name`` (``minatar-breakout``, …) with MinAtar's semantics."""
    return MinAtarEnv(game_of(name), delay=delay, episode_length=episode_length,
                      sticky_action_prob=sticky_action_prob)


class TrainingEnv:
    """``num_envs`` copies of a :class:`MinAtarEnv` that reset themselves: an env whose episode
    ended in a step starts a fresh one from its own key, and ``info["next_obs"]`` keeps the
    observation the step produced (the true successor)."""

    #: Each episode starts from a fresh draw of its env's key: no start states to refresh
    #: (:func:`dcnjax.rl.rollout.collect` refreshes Brax's auto-reset's).
    fresh_starts = True

    def __init__(self, env: MinAtarEnv, num_envs: int):
        validation.check_positive_int("num_envs", num_envs)
        self.env, self.num_envs = env, num_envs
        self.delay = env.delay

    def reset(self, key: jax.Array) -> MinAtarState:
        state = jax.vmap(self.env.reset)(jax.random.split(key, self.num_envs))
        return state.replace(info={**state.info, "next_obs": state.obs})

    def step(self, state: MinAtarState, action: jax.Array) -> MinAtarState:
        return jax.vmap(self._step)(state, action)

    def _step(self, state: MinAtarState, action: jax.Array) -> MinAtarState:
        info = {k: v for k, v in state.info.items() if k != "next_obs"}
        stepped = self.env.step(state.replace(info=info), action)
        key, k_reset = jax.random.split(stepped.info["key"])
        fresh = self.env.reset(k_reset)
        restart = stepped.done > 0
        game = jax.tree.map(lambda a, b: jnp.where(restart, a, b), fresh.game, stepped.game)
        kept = {"key": key, "next_obs": stepped.obs}
        for name in ("steps", *delay_lib.COUNTERS):  # a new episode's counters start afresh
            kept[name] = jnp.where(restart, fresh.info[name], stepped.info[name])
        return stepped.replace(game=game, obs=jnp.where(restart, fresh.obs, stepped.obs),
                               info={**stepped.info, **kept})


class EvaluationEnv:
    """``num_envs`` fresh copies of a :class:`MinAtarEnv`, each playing one episode (no reset)."""

    def __init__(self, env: MinAtarEnv, num_envs: int):
        validation.check_positive_int("num_envs", num_envs)
        self.env, self.num_envs = env, num_envs

    def reset(self, key: jax.Array) -> MinAtarState:
        return jax.vmap(self.env.reset)(jax.random.split(key, self.num_envs))

    def step(self, state: MinAtarState, action: jax.Array) -> MinAtarState:
        return jax.vmap(self.env.step)(state, action)
