"""Vector environments stepped on the host, inside the compiled training program or around it.

The trainer (:mod:`dcnjax.rl.trainer`) was written for on-device Brax environments: the rollout is
a ``lax.scan`` that steps the env in the program. A host environment joins it with the same
trainer. Two kinds exist, behind one interface:

* **frame stacks** (ale-py's Atari, :mod:`dcnjax.envs.atari`): uint8 stacks of frames, discrete
  actions;
* **state vectors** (Gymnasium's MuJoCo v5 tasks stepped natively by EnvPool,
  :mod:`dcnjax.envs.native_mujoco`): float observations, continuous actions, the reward delayed on
  the host.

A host vector env has ``reset() -> obs``, ``send(actions)``, ``recv() ->`` :class:`HostStep`
(numpy arrays with a leading ``num_envs`` axis) and ``close()``. It joins the program in one
of two ways:

* **in the program** (:func:`dcnjax.rl.host_rollout.collect`, the default): each step of the rollout's scan calls the
  host envs through :func:`jax.pure_callback`, with the actions, and gets the step's arrays
  back. The whole run stays one jitted ``train(key)``. Under ``jax.vmap`` over seeds one call
  steps every seed's envs (``vmap_method="broadcast_all"``).

  Why ``pure_callback`` for an impure step: ``io_callback``, the callback for effects, cannot
  be vmapped inside a ``lax.cond`` (JAX 0.10: "IO effect not supported in vmap-of-cond"), and
  the trainer's iterations are conds. A pure callback could be dropped if its results were
  unused, or merged with an identical call; neither can happen here, since every step's
  actions depend on the last step's observations and feed the next. The pool counts the steps it
  took (:attr:`HostEnvPool.steps`) and the tests check them against the trainer's count.
  (ale-py's and EnvPool's own XLA functions need next-step auto-reset: each episode's end
  costs an extra reset step whose action is ignored, which the rollout would have to mask out
  of PPO's batch; EnvPool's also segfaults with the JAX we use.)
* **around the program** (:class:`dcnjax.rl.host_loop.HostLoop`, ``loop="host"``): a Python loop steps the envs
  with a jitted policy step, then hands the finished batch to the jitted iteration, whose
  :func:`~dcnjax.rl.host_rollout.replay` builds the same :class:`~dcnjax.rl.rollout.Rollout` from it. With two seeds or
  more it keeps two halves of the seeds in flight: one half's envs step while the device
  acts for the other.

What a step ships from host to device is the kind's **transfer**: :class:`WholeSteps` ships
the :class:`HostStep` as it is (state vectors are small); :class:`NewestFrames` ships only
the frames that changed (:class:`HostFrames`: each env's newest frame, and the ended episode's
last one), from which the device rebuilds the stacks (:meth:`NewestFrames.unpack`) exactly as
:class:`dcnjax.envs.atari.AtariVector` does, 2 frames an env a step where two stacks would be 8.

Both loops give the same batch for the same keys (``tests/rl/test_host_loop.py``); the benchmarks
``benchmarks/atari_throughput.py`` and ``benchmarks/native_throughput.py`` measure their speed.

The host envs live in a :class:`HostEnvPool`, one slot per seed, made on the first ``reset``;
the device-side :class:`HostEnvState` holds a slot's number and its current observations. The
envs' states are not part of the training state: a checkpoint restored in a new process
restarts its episodes (:meth:`HostVectorEnv.restart`), so a resumed run is not bit-identical to
an uninterrupted one (its episodes in flight are lost, their returns uncounted).

Episodes: ``Rollout.done`` ends a *learning* episode (with Atari's episodic life a lost life
does), while the returns the trainer reports (``true_return``, ``episodes``) are those of whole
episodes, from ``episode_over`` (a whole game on Atari); ``Rollout.reward`` is the reward PPO
learns from (clipped on Atari, delayed on MuJoCo) and ``Rollout.true_reward`` the task's own.

:class:`HostEvaluationEnv` is the in-program evaluation's env (:mod:`dcnjax.rl.evaluation`) on
the host: fresh envs, made for each evaluation and seeded from its key, one episode each.
"""

from __future__ import annotations

import threading
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

#: Folded into a seed's key for the episodes a restored run restarts.
RESTART_STREAM = 0x5EA7


class HostStep(NamedTuple):
    """One step of every env of a vector env, with a leading ``num_envs`` axis: what a host
    vector env's ``recv()`` returns (numpy) and what the trainer reads (on the device)."""

    obs: Any  # what the policy acts on next (a new episode's first after an episode's end)
    next_obs: Any  # the true successor of this step (the ended episode's last observation)
    reward: Any  # float32: what PPO learns from (Atari: clipped; MuJoCo: delayed)
    true_reward: Any  # float32: the task's own reward, what every report uses
    terminated: Any  # bool: the learning episode ended by the task (not by a time limit)
    truncated: Any  # bool: a time limit cut the episode short
    episode_over: Any  # bool: the scored episode ended (Atari: the whole game); its return is complete


class HostFrames(NamedTuple):
    """A step of every env of a slot as :class:`NewestFrames` ships it: only the frames that
    changed, the newest of each env's stack and, for an env whose episode ended, its last frame
    (the other stack frames the device already holds)."""

    frame: Any  # (num_envs, *frame): the newest frame (a new episode's first after an episode's end)
    final_frame: Any  # (num_envs, *frame): the newest frame of the true successor (the ended episode's last)
    reward: Any
    true_reward: Any
    terminated: Any
    truncated: Any
    episode_over: Any


class WholeSteps:
    """The transfer of state vectors: a step ships as the :class:`HostStep` it is."""

    @staticmethod
    def shapes(num_envs: int, observation_shape: tuple[int, ...], dtype) -> HostStep:
        obs = jax.ShapeDtypeStruct((num_envs, *observation_shape), dtype)
        flags, scalars = (jax.ShapeDtypeStruct((num_envs,), t) for t in (np.bool_, np.float32))
        return HostStep(obs, obs, scalars, scalars, flags, flags, flags)

    @staticmethod
    def pack(step: HostStep) -> HostStep:
        return step

    @staticmethod
    def unpack(obs: jax.Array, sent: HostStep) -> HostStep:
        """The step the trainer reads, from what was shipped and the observations acted on."""
        return sent


class NewestFrames:
    """The transfer of frame stacks (``(num_envs, stack, *frame)``): a step ships the frames
    that changed (:class:`HostFrames`); :meth:`unpack` rebuilds the stacks on the device."""

    @staticmethod
    def shapes(num_envs: int, observation_shape: tuple[int, ...], dtype) -> HostFrames:
        frames = jax.ShapeDtypeStruct((num_envs, *observation_shape[1:]), dtype)
        flags, scalars = (jax.ShapeDtypeStruct((num_envs,), t) for t in (np.bool_, np.float32))
        return HostFrames(frames, frames, scalars, scalars, flags, flags, flags)

    @staticmethod
    def pack(step: HostStep) -> HostFrames:
        return HostFrames(step.obs[:, -1], step.next_obs[:, -1], *step[2:])

    @staticmethod
    def unpack(obs: jax.Array, frames: HostFrames) -> HostStep:
        """The stacks a step leads to, from the stacks ``obs`` ``(num_envs, stack, *frame)``
        acted on and the step's :class:`HostFrames`: the successor is ``obs``'s newer frames and
        the new frame (the ended episode's last at an episode's end); what the policy acts on
        next is the same, or, after an episode's end, the new episode's first frame repeated.
        The stacking of :class:`dcnjax.envs.atari.AtariVector`, on the device."""
        kept = obs[:, 1:]
        shifted = jnp.concatenate([kept, frames.frame[:, None]], axis=1)
        over = frames.episode_over.reshape((-1,) + (1,) * (obs.ndim - 1))
        next_obs = jnp.where(over, jnp.concatenate([kept, frames.final_frame[:, None]], axis=1), shifted)
        first = jnp.broadcast_to(frames.frame[:, None], obs.shape)
        return HostStep(jnp.where(over, first, shifted), next_obs, *frames[2:])


@struct.dataclass
class HostEnvState:
    """A seed's host envs as the training state holds them: their pool slot and current observations."""

    slot: jax.Array  # int32 scalar
    obs: jax.Array  # (num_envs, *observation_shape): what the policy acts on next


def seed_of(key_data) -> int:
    """A host env's integer seed from a raw PRNG key (``uint32[2]``): its two words."""
    words = np.asarray(key_data, np.uint64).reshape(-1)
    return int((words[0] << np.uint64(32) | words[-1]) % np.uint64(2**31 - 1))


class SharedVector:
    """One vector env holding the envs of several seeds, a block of ``num_envs`` each, seen as
    one vector env a seed (:meth:`views`): a pool of ``shared`` envs makes one of these per
    reset, so that every seed's envs step in one call of the simulator (EnvPool steps one pool
    of 10 envs about three times faster than 10 pools of one env each). A view's ``send`` stores
    its block's actions, and the last seed's sends the whole; the first ``recv`` receives the
    whole, and each view takes its block. Every seed is stepped together: all views send before
    any receives (as :meth:`HostEnvPool.step` and the host loop do). :meth:`send_all` and
    :meth:`recv_all` step every block at once, without the views (what :class:`HostEnvPool` does
    when a step's slots are every view in order: the same arrays, without the per-seed slicing and
    stacking)."""

    def __init__(self, env, blocks: int):
        if env.num_envs % blocks:
            raise ValueError(f"{env.num_envs} envs cannot be split into {blocks} equal blocks")
        self.env, self.blocks, self.size = env, blocks, env.num_envs // blocks
        self._actions: dict[int, np.ndarray] = {}
        self._received: HostStep | None = None
        self._taken: set[int] = set()
        self._first = None
        self._open = set(range(blocks))

    def views(self) -> list["SharedVector.View"]:
        return [SharedVector.View(self, i) for i in range(self.blocks)]

    def block(self, tree, i: int):
        return type(tree)(*(np.asarray(x)[i * self.size:(i + 1) * self.size] for x in tree))

    def send_all(self, actions) -> None:
        """Start the step of every block with ``actions`` ``(blocks × size, ...)``, block by block."""
        if self._actions:
            raise RuntimeError("a shared vector env steps all its seeds at once: some seeds already sent their actions")
        self.env.send(np.asarray(actions))
        self._received, self._taken = None, set()

    def recv_all(self):
        """Finish the step :meth:`send_all` started: every block's step, ``(blocks × size, ...)``."""
        if self._actions or self._received is not None or self._taken:
            raise RuntimeError("a shared vector env's step is received once, whole or by its views")
        self._taken = set(range(self.blocks))
        return self.env.recv()

    class View:
        """Seed ``index``'s block of a :class:`SharedVector`, with a vector env's interface."""

        def __init__(self, shared: "SharedVector", index: int):
            self.shared, self.index, self.num_envs = shared, index, shared.size

        def reset(self) -> np.ndarray:
            shared = self.shared
            if self.index == 0:
                shared._first = np.asarray(shared.env.reset())
            return shared._first[self.index * shared.size:(self.index + 1) * shared.size]

        def send(self, actions) -> None:
            shared = self.shared
            shared._actions[self.index] = np.asarray(actions)
            if len(shared._actions) == shared.blocks:
                shared.env.send(np.concatenate([shared._actions[i] for i in range(shared.blocks)]))
                shared._actions, shared._received, shared._taken = {}, None, set()

        def recv(self) -> HostStep:
            shared = self.shared
            if shared._actions:
                raise RuntimeError("a shared vector env steps all its seeds at once: send every seed's "
                                   "actions before receiving any")
            if shared._received is None:
                shared._received = shared.env.recv()
            if self.index in shared._taken:
                raise RuntimeError(f"seed block {self.index} received this step twice")
            shared._taken.add(self.index)
            return shared.block(shared._received, self.index)

        def close(self) -> None:
            self.shared._open.discard(self.index)
            if not self.shared._open:
                self.shared.env.close()


class HostEnvPool:
    """Host vector envs, one per slot, made on each :meth:`reset`; each step ships what
    ``transfer`` (:class:`WholeSteps` or :class:`NewestFrames`) packs.

    ``make(seed)`` returns a vector env with ``reset() -> obs``, ``send(actions)``, ``recv() ->``
    :class:`HostStep` and ``close()``; with ``shared``, ``make(seeds)`` returns one such env
    holding every seed's envs in blocks, each seed's slot a view of it (:class:`SharedVector`),
    whose steps equal those of one env a seed where each block is seeded as ``make``'s one env
    would be. Thread-safe: XLA may call back from its own threads.
    """

    def __init__(self, make: Callable[[Any], Any], transfer=WholeSteps, *, shared: bool = False):
        self.make, self.transfer, self.shared = make, transfer, shared
        self.envs: list[Any] = []
        self.steps: list[int] = []  # steps each slot's vector env took (each num_envs agent steps)
        self._lock = threading.Lock()
        self._wholes: dict[tuple[int, ...], SharedVector | None] = {}  # slots → the shared env they all are

    def reset(self, key_data) -> tuple[np.ndarray, np.ndarray]:
        """A new slot with a new env for each key (``(..., 2)`` raw keys), seeded by it; returns
        their first observations ``(..., num_envs, *observation)`` and slots ``(...)``."""
        key_data = np.asarray(key_data)
        batch = key_data.shape[:-1]
        seeds = [seed_of(key) for key in key_data.reshape(-1, key_data.shape[-1])]
        envs = SharedVector(self.make(seeds), len(seeds)).views() if self.shared else [self.make(s) for s in seeds]
        obs, slots = [], []
        for env in envs:
            with self._lock:
                self.envs.append(env)
                self.steps.append(0)
                slots.append(len(self.envs) - 1)
            obs.append(np.asarray(env.reset()))
        return np.stack(obs).reshape(batch + obs[0].shape), np.asarray(slots, np.int32).reshape(batch)

    def renew(self, key_data) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`reset` after closing every env made so far (an evaluation's fresh envs)."""
        self.close()
        return self.reset(key_data)

    def env(self, slot) -> Any:
        slot = int(slot)
        if not 0 <= slot < len(self.envs):
            raise RuntimeError(
                f"host env slot {slot} does not exist in this process (a restored state must restart its episodes)"
            )
        if self.envs[slot] is None:
            raise RuntimeError(f"host env slot {slot} was closed (HostEnvPool.close)")
        return self.envs[slot]

    def step(self, slots, actions):
        """Step each slot's envs (``slots``: ``(...)``) with its ``actions`` (``(..., num_envs,
        ...)``); returns what the transfer ships (arrays ``(..., num_envs, ...)``)."""
        self.send(slots, actions)
        return self.recv(slots)

    def whole(self, slots) -> SharedVector | None:
        """The :class:`SharedVector` whose views, every one and in order, are ``slots`` (flat),
        which then step as one vector env (one call, no per-seed slicing); else None."""
        key = tuple(np.asarray(slots).reshape(-1).tolist())
        if key not in self._wholes:
            views = [self.env(slot) for slot in key]
            shared = getattr(views[0], "shared", None) if self.shared and views else None
            every = shared is not None and len(views) == shared.blocks and all(
                getattr(v, "shared", None) is shared and v.index == i for i, v in enumerate(views))
            self._wholes[key] = shared if every else None
        return self._wholes[key]

    def send(self, slots, actions) -> None:
        """Start the step of each slot's envs (:meth:`step`'s first half: the envs run on
        their own threads until :meth:`recv`)."""
        slots, actions = np.asarray(slots), np.asarray(actions)
        flat = actions.reshape((-1,) + actions.shape[slots.ndim:])
        whole = self.whole(slots)
        if whole is not None:  # every seed of one shared env, in order: one send
            whole.send_all(flat.reshape((-1,) + flat.shape[2:]))
            return
        for slot, action in zip(slots.reshape(-1), flat):  # every env steps at once, on its own threads
            self.env(slot).send(action)

    def recv(self, slots):
        """Finish the step :meth:`send` started for ``slots``."""
        slots = np.asarray(slots)
        whole = self.whole(slots)
        if whole is not None:  # the shared env's whole step, each field (slots, num_envs, ...)
            step = self.transfer.pack(whole.recv_all())
            shipped = type(step)(*(np.asarray(x).reshape(slots.shape + (whole.size,) + np.shape(x)[1:]) for x in step))
        else:
            steps = [self.transfer.pack(self.env(slot).recv()) for slot in slots.reshape(-1)]
            shipped = type(steps[0])(*(np.stack(field).reshape(slots.shape + np.shape(field[0])) for field in zip(*steps)))
        for slot in slots.reshape(-1):
            self.steps[int(slot)] += 1
        return shipped

    def close(self) -> None:
        with self._lock:
            self._wholes = {}
            for env in self.envs:
                if env is not None:
                    env.close()
            self.envs = [None] * len(self.envs)


class HostVectorEnv:
    """The device's handle on a :class:`HostEnvPool`: ``num_envs`` envs per seed whose
    observations are ``observation_shape`` (``observation_dtype``), with ``num_actions``
    discrete actions (int32 ``(num_envs,)``) or, without it, ``action_size`` continuous ones
    in [−1, 1] (float32 ``(num_envs, action_size)``). ``delay`` is the reward delay the envs
    apply (1: none); ``evaluation(seeds, num_envs)``, if given, makes the vector env the
    in-program evaluation plays (:class:`HostEvaluationEnv`): ``num_envs`` envs for each seed,
    in blocks (:class:`SharedVector`). :meth:`reset` and :meth:`step`
    call the host (see the module docstring); they work under ``jit`` and ``vmap``. The trainer
    takes it as ``env`` (``batched`` says it is a vector env)."""

    batched = True

    def __init__(self, pool: HostEnvPool, num_envs: int, observation_shape: tuple[int, ...],
                 observation_dtype=np.uint8, *, num_actions: int | None = None, action_size: int | None = None,
                 delay: int = 1, evaluation: Callable[[int, int], Any] | None = None):
        if (num_actions is None) == (action_size is None):
            raise ValueError("a host vector env has either num_actions (discrete) or action_size (continuous)")
        self.pool, self.num_envs, self.num_actions, self.action_size = pool, num_envs, num_actions, action_size
        self.observation_shape, self.observation_dtype = tuple(observation_shape), np.dtype(observation_dtype)
        self.delay, self.evaluation = delay, evaluation
        self.evaluations: list[HostEvaluationEnv] = []  # the evaluation envs made for trainers
        stacks = jax.ShapeDtypeStruct((num_envs, *self.observation_shape), self.observation_dtype)
        self.reset_shapes = (stacks, jax.ShapeDtypeStruct((), np.int32))
        self.step_shapes = pool.transfer.shapes(num_envs, self.observation_shape, self.observation_dtype)

    @property
    def transfer(self):
        """What a step ships (:class:`WholeSteps` or :class:`NewestFrames`)."""
        return self.pool.transfer

    @property
    def frames(self) -> bool:
        """Whether the observations are frame stacks (pixels, not normalised)."""
        return self.transfer is NewestFrames

    def reset(self, key: jax.Array) -> HostEnvState:
        """A new slot of envs seeded by ``key`` (raw ``PRNGKey`` form)."""
        obs, slot = jax.pure_callback(self.pool.reset, self.reset_shapes, key, vmap_method="broadcast_all")
        return HostEnvState(slot=slot, obs=obs)

    def restart(self, key: jax.Array) -> HostEnvState:
        """New envs in a new slot for a run restored in a new process, seeded by
        ``fold_in(key, RESTART_STREAM)`` of its key (the trainer puts them in its state:
        :func:`dcnjax.rl.trainer.with_new_envs`)."""
        return self.reset(jax.random.fold_in(key, RESTART_STREAM))

    def actions(self, action: jax.Array) -> jax.Array:
        """The policy's actions as the host envs take them."""
        return action.astype(jnp.int32 if self.num_actions is not None else jnp.float32)

    def step(self, state: HostEnvState, action: jax.Array) -> tuple[HostEnvState, HostStep]:
        sent = jax.pure_callback(self.pool.step, self.step_shapes, state.slot, self.actions(action),
                                 vmap_method="broadcast_all")
        out = self.transfer.unpack(state.obs, sent)
        return state.replace(obs=out.obs), out

    def evaluation_env(self, num_envs: int) -> "HostEvaluationEnv":
        """The env of the in-program evaluation: ``num_envs`` fresh envs a seed (``evaluation``'s)."""
        if self.evaluation is None:
            raise ValueError("this host env has no in-program evaluation (eval_envs must be 0)")
        self.evaluations.append(HostEvaluationEnv(self, num_envs))
        return self.evaluations[-1]

    def close(self) -> None:
        """Close every env of the pool and of the evaluations."""
        self.pool.close()
        for evaluation in self.evaluations:
            evaluation.pool.close()


@struct.dataclass
class HostEvaluationState:
    """A seed's evaluation envs, in the shape :func:`dcnjax.rl.evaluation.evaluate` reads."""

    slot: jax.Array
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    info: dict


class HostEvaluationEnv:
    """The in-program evaluation's env on the host (:func:`dcnjax.rl.evaluation.evaluate`'s
    ``eval_env``): ``reset(key)`` closes the last evaluation's envs and makes ``num_envs`` fresh
    ones a seed, seeded by the key; ``step`` steps them. An episode's end is ``done``; the steps
    after it are the evaluation's to ignore."""

    def __init__(self, env: HostVectorEnv, num_envs: int):
        self.num_envs = num_envs
        self.pool = HostEnvPool(lambda seeds: env.evaluation(seeds, num_envs), WholeSteps, shared=True)
        self.vector = HostVectorEnv(self.pool, num_envs, env.observation_shape, env.observation_dtype,
                                    num_actions=env.num_actions, action_size=env.action_size)

    def reset(self, key: jax.Array) -> HostEvaluationState:
        obs, slot = jax.pure_callback(self.pool.renew, self.vector.reset_shapes, key, vmap_method="broadcast_all")
        zeros = jnp.zeros((self.num_envs,), jnp.float32)
        return HostEvaluationState(slot=slot, obs=obs, reward=zeros, done=zeros, info={"true_reward": zeros})

    def step(self, state: HostEvaluationState, action: jax.Array) -> HostEvaluationState:
        _, out = self.vector.step(HostEnvState(slot=state.slot, obs=state.obs), action)
        done = (out.terminated | out.truncated).astype(jnp.float32)
        return state.replace(obs=out.obs, reward=out.true_reward, done=done, info={"true_reward": out.true_reward})
