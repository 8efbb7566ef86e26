"""The environments of a training run, from its env name or from an env the caller built.

:func:`training_envs` gives the trainer (:mod:`dcnjax.rl.trainer`) what it steps: the training
env (``num_envs`` copies), the evaluation env (``eval_envs`` fresh copies, or ``None``), the
observation shape and the action space, and whether it is stepped on the device (an MJX env,
:mod:`dcnjax.envs.mujoco`, in the compiled program) or on the host (a
:class:`~dcnjax.envs.host.HostVectorEnv`: Gymnasium's MuJoCo v5 tasks on EnvPool,
:mod:`dcnjax.envs.native_mujoco`, or Atari, :mod:`dcnjax.envs.atari`), which decides the rollout
that steps it. MinAtar's games (:mod:`dcnjax.envs.minatar`) step in the program too, as frames
with discrete actions. The reward delay has one owner, the env: an MJX env is built with the delay, a host
env applies its own, and :func:`training_envs` refuses a host env whose delay is not the run's.
Every env pays two rewards, the delayed one and the per-step ``true_reward``; the trainer never
delays or undoes a delay, it only picks which of the two a run learns from (an undelayed run
beside delayed ones in one program: :mod:`dcnjax.rl.arms`), and it reads the delay from here
(:attr:`Environments.delay`).
"""

from __future__ import annotations

from typing import Any, NamedTuple


class Environments(NamedTuple):
    """What a run steps (see the module docstring)."""

    train: Any  # num_envs copies: a Brax-style batched env, or a HostVectorEnv
    evaluation: Any  # eval_envs fresh copies (one episode each), or None
    observation_shape: tuple[int, ...]
    action_size: int | None  # continuous actions
    num_actions: int | None  # discrete actions (Atari), else None
    host: bool  # stepped on the host (a callback per step), not in the program
    delay: int  # the delay ``train`` pays its reward with (1: undelayed)
    #: What reads the observations: "vector" (an MLP), "atari" (stacked 84×84 frames: the Nature
    #: CNN) or "minatar" (10×10 grids of channels: pgx's MinAtar network).
    observations: str = "vector"


def training_envs(name: str, num_envs: int, *, delay: int, episode_length: int, eval_envs: int, env=None,
                  normalize_observations: bool = False, split_over_devices: bool = False) -> Environments:
    """The run's envs: ``env`` if given (an unbatched Brax-style env built like
    :func:`dcnjax.envs.mujoco.make_env`'s or a :class:`~dcnjax.envs.minatar.MinAtarEnv`, whose
    delay and episode length are its own, or a host vector env of ``num_envs`` envs), else the env
    ``name`` (a Gymnasium v5 task on EnvPool, a MinAtar game, or an MJX env) with ``delay`` and
    ``episode_length``."""
    from dcnjax.envs import native_mujoco

    if env is None and native_mujoco.is_native(name):  # Gymnasium's MuJoCo v5 on EnvPool
        env = native_mujoco.host_env(name, num_envs, delay=delay, episode_length=episode_length)
    if getattr(env, "batched", False):  # a host vector env (dcnjax.envs.host)
        check_host_env(env, num_envs, delay, eval_envs, normalize_observations, split_over_devices)
        evaluation = env.evaluation_env(eval_envs) if eval_envs else None
        return Environments(env, evaluation, tuple(env.observation_shape), None if env.num_actions is not None else
                            env.action_size, env.num_actions, host=True, delay=env.delay,
                            observations="atari" if env.frames else "vector")
    from dcnjax.envs import minatar

    if env is None and minatar.is_game(name):
        env = minatar.make_env(name, delay=delay, episode_length=episode_length)
    if isinstance(env, minatar.MinAtarEnv):  # in the program, frames of boolean channels, discrete actions
        if split_over_devices:
            raise ValueError("a MinAtar env is not split over a device mesh (one device runs it)")
        evaluation = minatar.EvaluationEnv(env, eval_envs) if eval_envs else None
        return Environments(minatar.TrainingEnv(env, num_envs), evaluation, env.observation_shape, None,
                            env.num_actions, host=False, delay=env.delay, observations="minatar")
    from dcnjax.envs import mujoco

    base = env if env is not None else mujoco.make_env(name, delay=delay, episode_length=episode_length)
    evaluation = mujoco.evaluation_env(base, eval_envs) if eval_envs else None
    return Environments(mujoco.training_env(base, num_envs), evaluation, (mujoco.observation_size(base),),
                        base.action_size, None, host=False, delay=mujoco.delay_of(base) if env is not None else delay)


def check_host_env(env, num_envs: int, delay: int, eval_envs: int, normalize_observations: bool,
                   split_over_devices: bool) -> None:
    """Refuse the settings a host env (:mod:`dcnjax.envs.host`) cannot run with."""
    if delay != env.delay:
        raise ValueError(f"delay must be {env.delay} with this host env, which applies the delay itself "
                         f"({'Atari is undelayed' if env.delay == 1 else 'it was built with that delay'}), got {delay}")
    if normalize_observations and env.frames:
        raise ValueError("normalize_observations must be off with a host env of frames (the CNN scales pixels by 1/255)")
    if env.num_envs != num_envs:
        raise ValueError(f"the host env has {env.num_envs} envs, the config's num_envs is {num_envs}")
    if eval_envs and env.evaluation is None:
        raise ValueError("eval_envs must be 0 with this host env: its policy is evaluated on the host (dcnjax.envs.host)")
    if split_over_devices:
        raise ValueError("a host env cannot be split over a device mesh")
