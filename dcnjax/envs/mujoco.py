"""Delayed-reward MuJoCo environments on Brax (seed §5.3: reward paid every 20 steps).

``make_env(name, delay=20)`` builds a Brax environment (MJX physics, or Brax's ``generalized``
pipeline for swimmer, which has no MJX version in Brax), bounds its episodes with Brax's
``EpisodeWrapper`` (truncation kept apart from termination in ``state.info['truncation']``),
and delays its reward with :class:`DelayedRewardWrapper`. The undelayed reward is kept in
``state.info['true_reward']`` so that every report can show the true return. (Not in
``state.metrics``: Brax's ``EpisodeWrapper`` sums the inner env's metric keys, which must not
change between reset and step.)

``training_env`` adds what a batched training loop needs: Brax's ``AutoResetWrapper`` and
``VmapWrapper``, plus :class:`NextObservationWrapper`, which keeps the true successor
observation (the terminal one at an episode end) in ``state.info['next_obs']`` before the
auto-reset replaces ``state.obs``. Brax's auto-reset restarts every episode from the start
state its env was first reset to; :func:`dcnjax.envs.brax_compat.refresh_reset_states` draws new
ones, and the trainer calls it once per batch, so episodes start from the environment's random
initial states.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from dcnjax import extras, validation
from dcnjax.envs import brax_compat, delay as delay_lib

extras.require("mjx", "dcnjax.envs.mujoco (the MJX envs)", "brax", "mujoco", "mujoco.mjx")
brax_compat.quiet_imports()  # before Brax imports MJX: without MJX's messages about its optional Warp backend

from brax import envs as brax_envs  # noqa: E402
from brax.envs.wrappers import training as brax_wrappers  # noqa: E402


class Corridor(brax_envs.Env):
    """A small delayed-reward task with directed structure, for positive controls (pure JAX).

    A point at x ∈ [0, 1] starts anywhere (uniform on [0, ``start_spread``]) and moves by its
    action a ∈ [−1, 1]: forward slowly, x' = x + ``forward``·a for a > 0, back fast,
    x' = x + ``backward``·a for a < 0 (clipped to [0, 1]), so the transition graph is
    directed: the way up is a chain of short steps, the way down a few long jumps. The reward
    is the new position, r = x' (the further, the better; the best policy climbs and stays at
    1). Delayed by :class:`DelayedRewardWrapper`, the payouts no longer say which actions moved
    the point; a potential that grows with x says it at every step. There is no termination.

    The observation is x, or with ``features`` > 0 also ``features/2`` sinusoids of it. With
    the one-dimensional observation, use ``ShapingConfig(graph_assignment="centroids")``: random hyperplanes
    through the mean of a line cut it into two nodes only, while random centroids on it cut
    it into a chain of intervals.
    """

    def __init__(self, forward: float = 0.04, backward: float = 0.12, start_spread: float = 1.0,
                 features: int = 0, **_):
        self.forward, self.backward, self.start_spread = forward, backward, start_spread
        self.frequencies = jnp.pi * jnp.arange(1, features // 2 + 1, dtype=jnp.float32)

    @property
    def observation_size(self) -> int:
        return 1 + 2 * len(self.frequencies)

    @property
    def action_size(self) -> int:
        return 1

    @property
    def backend(self) -> str:
        return "jax"

    def _obs(self, x):
        return jnp.concatenate([x[None], jnp.sin(self.frequencies * x), jnp.cos(self.frequencies * x)])

    def reset(self, rng: jax.Array) -> brax_envs.State:
        x = jax.random.uniform(rng, (), minval=0.0, maxval=self.start_spread)
        zero = jnp.zeros(())
        return brax_envs.State(pipeline_state=x, obs=self._obs(x), reward=zero, done=zero, metrics={}, info={})

    def step(self, state: brax_envs.State, action: jax.Array) -> brax_envs.State:
        a = jnp.clip(action[0], -1.0, 1.0)
        x = jnp.clip(state.pipeline_state + jnp.where(a > 0, self.forward, self.backward) * a, 0.0, 1.0)
        return state.replace(pipeline_state=x, obs=self._obs(x), reward=x, done=jnp.zeros(()))


brax_envs.register_environment("corridor", Corridor)

#: The delayed-reward study's environments and the Brax backend each runs on.
MUJOCO_ENVS: dict[str, str] = {
    "halfcheetah": "mjx",
    "hopper": "mjx",
    "walker2d": "mjx",
    "ant": "mjx",
    "humanoid": "mjx",
    "swimmer": "generalized",  # Brax has no MJX swimmer
}
#: Small environments for tests and smoke runs.
SMALL_ENVS: dict[str, str] = {
    "inverted_pendulum": "mjx",
    "inverted_double_pendulum": "mjx",
    "fast": "generalized",  # Brax's trivial unit-test env; the backend is unused
    "corridor": "jax",  # dcnjax's positive-control task (Corridor); pure JAX, no physics backend
}
ENVIRONMENTS: dict[str, str] = {**MUJOCO_ENVS, **SMALL_ENVS}


class DelayedRewardWrapper(brax_envs.Wrapper):
    """Accumulate the reward and pay it every ``delay`` steps or at the episode's end
    (:func:`dcnjax.envs.delay.pay`).

    Must wrap an env whose ``done`` already includes truncation (Brax's ``EpisodeWrapper``), so
    that the accumulated reward is flushed at time limits too. The counters live in
    ``state.info['delay_reward']`` and ``state.info['delay_steps']`` and restart after every
    payout, hence with every episode. ``state.info['true_reward']`` is the undelayed reward.
    ``delay=1`` is the undelayed environment.
    """

    def __init__(self, env: brax_envs.Env, delay: int):
        validation.check_positive_int("delay", delay)
        super().__init__(env)
        self.delay = delay

    def reset(self, rng: jax.Array) -> brax_envs.State:
        state = self.env.reset(rng)
        zero = jnp.zeros_like(state.reward)
        return state.replace(reward=zero, info={**state.info, **delay_lib.start(zero), "true_reward": zero})

    def step(self, state: brax_envs.State, action: jax.Array) -> brax_envs.State:
        state = self.env.step(state, action)
        paid, counters = delay_lib.pay(state.info, state.reward, state.done, self.delay)
        return state.replace(reward=paid, info={**state.info, **counters, "true_reward": state.reward})


class NextObservationWrapper(brax_envs.Wrapper):
    """Keep the observation a step produced in ``state.info['next_obs']``.

    Placed inside Brax's ``AutoResetWrapper``, which swaps ``state.obs`` for the reset
    observation when an episode ends; ``info['next_obs']`` still holds the true successor,
    which bootstrapping at truncations and the transition graph both need.
    """

    def reset(self, rng: jax.Array) -> brax_envs.State:
        state = self.env.reset(rng)
        return state.replace(info={**state.info, "next_obs": state.obs})

    def step(self, state: brax_envs.State, action: jax.Array) -> brax_envs.State:
        state = self.env.step(state, action)
        return state.replace(info={**state.info, "next_obs": state.obs})


def make_env(
    name: str,
    *,
    delay: int = 20,
    episode_length: int = 1000,
    backend: str | None = None,
    **env_kwargs,
) -> brax_envs.Env:
    """A single (unbatched) delayed-reward environment.

    Args:
      name: one of :data:`ENVIRONMENTS` (the six of the study, or a small test env).
      delay: pay the accumulated reward every ``delay`` steps (and at episode ends); 1 = none.
      episode_length: time limit; reaching it is a truncation, not a termination.
      backend: override the Brax backend (default: :data:`ENVIRONMENTS`' entry).
      env_kwargs: passed to the Brax environment's constructor.
    """
    validation.check_positive_int("episode_length", episode_length)
    validation.check_positive_int("delay", delay)
    env = brax_wrappers.EpisodeWrapper(brax_env(name, backend, **env_kwargs), episode_length, action_repeat=1)
    return DelayedRewardWrapper(env, delay)


def brax_env(name: str, backend: str | None = None, **env_kwargs) -> brax_envs.Env:
    """Brax's own environment ``name`` (no time limit, no delay) on its backend of
    :data:`ENVIRONMENTS`, with the compatibility patches it needs (:mod:`dcnjax.envs.brax_compat`)."""
    if name not in ENVIRONMENTS:
        raise ValueError(f"unknown environment {name!r}; valid names: {', '.join(sorted(ENVIRONMENTS))}")
    brax_compat.patch_fluid_clip()  # swimmer's fluid model, on JAX >= 0.10
    brax_compat.patch_model_validation()  # swimmer's model check, on MuJoCo >= 4.1
    return brax_envs.get_environment(name, backend=backend or ENVIRONMENTS[name], **env_kwargs)


def delay_of(env: brax_envs.Env) -> int:
    """The delay ``env`` pays its reward with: that of the :class:`DelayedRewardWrapper` among its
    wrappers (1 if it has none)."""
    while env is not None:
        if isinstance(env, DelayedRewardWrapper):
            return env.delay
        env = env.env if isinstance(env, brax_envs.Wrapper) else None
    return 1


def observation_size(env: brax_envs.Env) -> int:
    """The observation size, by abstract evaluation of ``reset`` (Brax's ``env.observation_size``
    runs an un-jitted reset, slow for an MJX env on CPU)."""
    return int(jax.eval_shape(env.reset, jax.random.PRNGKey(0)).obs.shape[-1])


def training_env(env: brax_envs.Env, num_envs: int) -> brax_envs.Env:
    """``num_envs`` copies of ``env`` that reset themselves and record ``info['next_obs']``.

    ``reset`` takes one PRNG key (raw ``jax.random.PRNGKey`` form, as Brax expects) and splits
    it across the copies.
    """
    validation.check_positive_int("num_envs", num_envs)
    env = brax_wrappers.AutoResetWrapper(NextObservationWrapper(env))
    return brax_wrappers.VmapWrapper(env, batch_size=num_envs)


def evaluation_env(env: brax_envs.Env, num_envs: int) -> brax_envs.Env:
    """``num_envs`` copies of the unbatched ``env`` (no auto-reset: each plays one episode)."""
    return brax_wrappers.VmapWrapper(env, batch_size=num_envs)
