"""Gymnasium's MuJoCo v5 tasks, stepped natively on the host by EnvPool, with the delayed reward.

The paper (seed §5.3) and the φ_GCN reference ran Gym's MuJoCo tasks; Gymnasium's v5 tasks are
their maintained successors, and EnvPool (``envpool``, CleanRL's CPU engine) implements them in
C++ with its own threads, with v5's parameters (Hopper-v5: frame skip 4, healthy z ≥ 0.7,
healthy angle ±0.2, control cost 1e-3, reset noise 5e-3, 1,000-step limit). They are *other tasks*
than Brax's ports (``hopper``, …; :mod:`dcnjax.envs.mujoco`): other models, other observations,
other rewards; their returns do not compare. ``tests/envs/test_native_fidelity.py`` checks, step
by step, that EnvPool's task is Gymnasium's own (``gymnasium.make(task)``).

:class:`NativeMujocoVector` is a host vector env (:mod:`dcnjax.envs.host`) of ``num_envs`` copies
of a task:

- **the delayed reward** of the MJX path (:class:`DelayedRewards`, the arithmetic of
  :class:`dcnjax.envs.mujoco.DelayedRewardWrapper` in float32): the reward is summed and paid
  every ``delay`` steps and at an episode's end; the undelayed reward is kept as
  ``true_reward`` for every report;
- **termination apart from truncation**: the time limit (``episode_length``) is a truncation,
  a termination on the same step wins; ``next_obs`` is the true successor at both;
- **no auto-reset step**: EnvPool resets an ended env on its *next* step, which returns the
  reset observation with reward 0 and ignores the action. Here an ended env is reset at once,
  in the same :meth:`~NativeMujocoVector.recv` (EnvPool's partial ``reset(env_ids)``): every step
  the trainer sees is a real transition, and the policy acts next on the new episode's first
  observation;
- **seeding**: EnvPool seeds env ``i`` of a pool with ``seed + i``; a seed's envs are seeded from
  a hash of it (:func:`pool_seed`), so the envs of neighbouring training seeds share no stream.
  A run is reproducible on one machine: each env has its own generator, whatever the threads
  do;
- **one pool for every seed**: the trainer's envs of all seeds are one EnvPool pool, a block of
  ``num_envs`` a seed, each block seeded as that seed's own pool would be (EnvPool's
  ``env_seed``), so that a step is one simulator call (:class:`dcnjax.envs.host.SharedVector`;
  10 pools of one env step about three times slower than one pool of 10);
- **actions** from the policy's [−1, 1] rescaled to the task's bounds (Humanoid-v5: ±0.4).

:func:`host_env` gives the trainer its :class:`~dcnjax.envs.host.HostVectorEnv`, with an
evaluation of fresh undelayed envs seeded by each evaluation's key. EnvPool comes with
``dcnjax[mujoco]`` where it has a wheel; without it, :func:`envpool_module` says so in one line,
naming the extra and the MJX envs.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from dcnjax import extras, validation
from dcnjax.envs.host import HostEnvPool, HostStep, HostVectorEnv, WholeSteps

#: Gymnasium's MuJoCo v5 tasks this module steps (EnvPool's ids, Gymnasium's names).
NATIVE_ENVS: tuple[str, ...] = ("Hopper-v5", "Walker2d-v5", "HalfCheetah-v5", "Ant-v5", "Swimmer-v5", "Humanoid-v5")
#: Each task's Brax port (:mod:`dcnjax.envs.mujoco`): the same robot, another task.
BRAX_PORTS: dict[str, str] = {
    "Hopper-v5": "hopper", "Walker2d-v5": "walker2d", "HalfCheetah-v5": "halfcheetah", "Ant-v5": "ant",
    "Swimmer-v5": "swimmer", "Humanoid-v5": "humanoid",
}


def is_native(name: str) -> bool:
    """Whether ``name`` is one of Gymnasium's MuJoCo v5 tasks of :data:`NATIVE_ENVS`."""
    return name in NATIVE_ENVS


def envpool_module():
    """The ``envpool`` module, or a one-line ``ImportError`` saying what to do without it: install
    ``dcnjax[mujoco]``, or use the MJX envs."""
    hint = (f"EnvPool has wheels for Linux, macOS on arm64 and Windows; or use the MJX envs, which run "
            f"everywhere: {', '.join(BRAX_PORTS.values())}")
    extras.require("mujoco", "dcnjax.envs.native_mujoco (Gymnasium's MuJoCo v5 tasks on EnvPool)", "envpool",
                    hint=hint)
    try:
        import envpool
    except ImportError as e:  # installed, but it does not import
        raise ImportError(f"Gymnasium's MuJoCo v5 tasks run on EnvPool, which does not import here "
                          f"({' '.join(str(e).split())}); {hint}") from None
    return envpool


def pool_seed(seed: int) -> int:
    """The EnvPool seed of a pool given ``seed``: a hash of it, in [0, 2³¹ − 1), so that no two
    pools of nearby seeds share an env's stream (EnvPool seeds env ``i`` with ``seed + i``)."""
    return int(np.random.SeedSequence(int(seed)).generate_state(1)[0] % (2**31 - 1))


class DelayedRewards:
    """The delayed reward of ``num_envs`` envs, on the host: each step's reward is summed and
    paid every ``delay`` steps and at an episode's end, the counters restarting with every
    payout (:class:`dcnjax.envs.mujoco.DelayedRewardWrapper`'s arithmetic, in float32; ``delay``
    1 pays every reward as it comes)."""

    def __init__(self, num_envs: int, delay: int):
        validation.check_positive_int("delay", delay)
        self.delay = delay
        self.accumulated = np.zeros(num_envs, np.float32)
        self.steps = np.zeros(num_envs, np.int32)

    def reset(self) -> None:
        self.accumulated[:] = 0.0
        self.steps[:] = 0

    def __call__(self, reward: np.ndarray, ended: np.ndarray) -> np.ndarray:
        """The reward paid for a step with undelayed ``reward`` (ending the episodes ``ended``)."""
        accumulated = self.accumulated + np.asarray(reward, np.float32)
        self.steps += 1
        pay = (self.steps >= self.delay) | np.asarray(ended, bool)
        self.accumulated = np.where(pay, np.float32(0.0), accumulated).astype(np.float32)
        self.steps = np.where(pay, 0, self.steps).astype(np.int32)
        return np.where(pay, accumulated, np.float32(0.0)).astype(np.float32)


class NativeMujocoVector:
    """``num_envs`` copies of Gymnasium's MuJoCo v5 ``task`` on EnvPool behind the host vector
    env's ``reset``/``send``/``recv`` (see the module docstring), seeded by ``seed``; or, with
    ``seed`` a list of seeds, ``num_envs`` copies for each, in blocks in one EnvPool pool (one
    simulator call for every seed: :class:`dcnjax.envs.host.SharedVector`), each block seeded as
    the pool of that one seed would be. ``threads``: EnvPool's stepping threads (0: its default,
    one per core up to the envs' number)."""

    def __init__(self, task: str, num_envs: int, *, delay: int = 1, episode_length: int = 1000,
                 seed: int | Sequence[int] = 0, threads: int = 0):
        if not is_native(task):
            raise ValueError(f"unknown native MuJoCo task {task!r}; valid: {', '.join(NATIVE_ENVS)}")
        validation.check_positive_int("num_envs", num_envs)
        validation.check_positive_int("episode_length", episode_length)
        seeds = [seed] if isinstance(seed, (int, np.integer)) else list(seed)
        self.task, self.seed, self.num_envs = task, seed, num_envs * len(seeds)
        env_seeds = [pool_seed(s) + i for s in seeds for i in range(num_envs)]  # EnvPool's seed + i, a block a seed
        self.env = envpool_module().make_gymnasium(
            task, num_envs=self.num_envs, env_seed=env_seeds, max_episode_steps=episode_length, num_threads=threads,
        )
        space = self.env.action_space
        self.action_size = int(np.prod(space.shape))
        self.low, self.high = np.asarray(space.low, np.float64), np.asarray(space.high, np.float64)
        self.observation_shape = tuple(self.env.observation_space.shape)
        self.delayed = DelayedRewards(self.num_envs, delay)
        self.sent: np.ndarray | None = None  # the actions the envs last played, in the task's bounds
        self.info: dict | None = None  # EnvPool's info of the last step, rows in env order
        self._started = False

    def reset(self) -> np.ndarray:
        """Start an episode in every env; returns the first observations (float32)."""
        obs, info = self.env.reset()
        self.delayed.reset()
        self._started = True
        return self._ordered(obs, info["env_id"]).astype(np.float32)

    def step(self, actions: np.ndarray) -> HostStep:
        self.send(actions)
        return self.recv()

    def send(self, actions: np.ndarray) -> None:
        """Start a step with the policy's ``actions`` in [−1, 1] (``(num_envs, action_size)``;
        clipped, then rescaled to the task's bounds)."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        a = np.clip(np.asarray(actions, np.float64).reshape(self.num_envs, self.action_size), -1.0, 1.0)
        self.sent = self.low + (a + 1.0) * 0.5 * (self.high - self.low)
        self.env.send(self.sent)

    def recv(self) -> HostStep:
        """Finish the step :meth:`send` started; the envs it ended are reset at once."""
        obs, reward, terminated, truncated, info = self.env.recv()
        order = np.argsort(info["env_id"])
        self.info = {k: np.asarray(v)[order] for k, v in info.items() if not isinstance(v, dict)}
        obs, reward = np.asarray(obs)[order].astype(np.float32), np.asarray(reward, np.float32)[order]
        terminated = np.asarray(terminated, bool)[order]
        truncated = np.asarray(truncated, bool)[order] & ~terminated
        ended = terminated | truncated
        next_obs = obs.copy()
        if ended.any():  # the new episodes' first observations, without EnvPool's auto-reset step
            ids = np.flatnonzero(ended).astype(np.int32)
            first, first_info = self.env.reset(ids)
            obs[ids] = self._ordered(first, first_info["env_id"], ids).astype(np.float32)
        return HostStep(obs=obs, next_obs=next_obs, reward=self.delayed(reward, ended), true_reward=reward,
                        terminated=terminated, truncated=truncated, episode_over=ended)

    @staticmethod
    def _ordered(rows: np.ndarray, env_ids, ids=None) -> np.ndarray:
        """``rows`` EnvPool returned for ``env_ids``, in the order of ``ids`` (default: all, ascending)."""
        env_ids = np.asarray(env_ids)
        ids = np.sort(env_ids) if ids is None else np.asarray(ids)
        position = {int(e): i for i, e in enumerate(env_ids)}
        return np.asarray(rows)[[position[int(e)] for e in ids]]

    def close(self) -> None:
        close = getattr(self.env, "close", None)
        if close is not None:
            close()


def host_env(task: str, num_envs: int, *, delay: int = 20, episode_length: int = 1000, threads: int = 0,
             vector: type = NativeMujocoVector):
    """``num_envs`` envs of ``task`` per seed, for the trainer: a
    :class:`~dcnjax.envs.host.HostVectorEnv` whose pool makes, at each reset, one
    :class:`NativeMujocoVector` holding every seed's envs (each seed's block seeded by its key;
    reward delayed by ``delay``), shipping whole steps, with an in-program evaluation on fresh
    undelayed envs (seeded by the evaluation's key). ``vector``: the training envs' class (a
    subclass of :class:`NativeMujocoVector`, to instrument them)."""
    probe = NativeMujocoVector(task, 1, delay=delay, episode_length=episode_length)
    observation_shape, action_size = probe.observation_shape, probe.action_size
    probe.close()
    pool = HostEnvPool(lambda seeds: vector(task, num_envs, delay=delay, episode_length=episode_length, seed=seeds,
                                            threads=threads), WholeSteps, shared=True)
    evaluation = lambda seeds, n: NativeMujocoVector(task, n, delay=1, episode_length=episode_length, seed=seeds,
                                                     threads=threads)
    return HostVectorEnv(pool, num_envs, observation_shape, np.float32, action_size=action_size, delay=delay,
                         evaluation=evaluation)
