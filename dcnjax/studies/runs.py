"""Resumable training runs: a config's seeds trained in chunks, checkpointed between them.

:class:`ResumableRun` compiles two programs for one config and a list of seeds — ``init``
(``vmap`` of :func:`~dcnjax.rl.trainer.make_trainer`'s ``init``) and ``run`` (``length`` iterations from
a traced start, the same for every chunk) — then trains chunk by chunk, writing a
:class:`~dcnjax.studies.checkpoint.Checkpointer` checkpoint after each. Started on a folder that holds a
checkpoint, it continues from the newest one. Because every chunk runs the same compiled
program on the restored state, a run that is killed and resumed ends bit-identical (on CPU) to
one that was never interrupted (except with host envs, whose games restart: :mod:`dcnjax.envs.host`).

With ``on_nonfinite="stop"`` each chunk's ``nonfinite`` metric is checked on the host before
the chunk's checkpoint is written: a bad chunk raises :class:`~dcnjax.rl.health.NumericalError`
and the newest checkpoint on disk stays the last good one.
"""

from __future__ import annotations

import functools
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from dcnjax.rl import arms as arms_lib, health, trainer
from dcnjax.rl.config import TrainConfig
from dcnjax.studies import checkpoint, compilation


class Stopped(Exception):
    """A run stopped at a checkpoint before its budget because its time was up
    (:meth:`ResumableRun.execute`'s ``deadline``): ``done`` of ``total`` iterations trained and
    saved; executing it again continues from there."""

    def __init__(self, done: int, total: int):
        super().__init__(f"stopped at iteration {done} of {total}: out of time; the checkpoint continues it")
        self.done, self.total = done, total


class ResumableRun:
    """All ``seeds`` of one ``config``, trained in chunks of ``every`` iterations with a
    checkpoint in ``directory`` after each (see the module docstring).

    ``progress`` is the trainer's per-iteration host callback; ``env`` replaces the config's
    environment (as in :func:`~dcnjax.rl.trainer.make_trainer`); ``meta`` is stored with every
    checkpoint (e.g. the run's identity).

    Runs of several methods share the program when ``config`` is their
    :func:`~dcnjax.rl.arms.template`: ``arms`` then holds one :class:`~dcnjax.rl.arms.Arm` per entry
    of ``seeds`` (a seed may repeat, once per method), and ``operators`` the shaping operators
    they use. Default: every run is ``config``'s own method.

    ``restart(state) -> state`` mends a state restored from a checkpoint written by another
    process (default, for a host env: :func:`dcnjax.rl.trainer.with_new_envs`: new envs, no
    episode in flight, the shaping's episode buffers emptied).
    """

    def __init__(
        self,
        config: TrainConfig,
        seeds: list[int],
        directory: Path | str,
        every: int,
        *,
        progress: Callable | None = None,
        env=None,
        meta: dict | None = None,
        arms: Sequence[arms_lib.Arm] | None = None,
        operators: tuple[str, ...] | None = None,
        restart: Callable[[Any], Any] | None = None,
    ):
        if not (isinstance(every, int) and every >= 1):
            raise ValueError(f"checkpoint interval must be an integer >= 1, got {every!r}")
        self.config, self.seeds = config, list(seeds)
        arms = list(arms) if arms is not None else [arms_lib.arm_of(config)] * len(self.seeds)
        if len(arms) != len(self.seeds):
            raise ValueError(f"arms must hold one Arm per seed: {len(arms)} arms for {len(self.seeds)} seeds")
        self.arms = arms_lib.stack(arms)
        self.trainer = trainer.make_trainer(config, env=env, progress=progress, operators=operators)
        self.env = env
        self.length = min(every, self.trainer.num_iterations)
        self.checkpointer = checkpoint.Checkpointer(directory)
        self.meta = dict(meta or {})
        self.keys = trainer.seed_keys(self.seeds)
        self.run_s = 0.0  # seconds of training so far, set by execute
        host = getattr(self.trainer.env, "batched", False)  # a host vector env (dcnjax.envs.host)
        if restart is None and host:
            restart = functools.partial(trainer.with_new_envs, env=self.trainer.env)
        self.restart = restart
        self._init = jax.jit(jax.vmap(self.trainer.init))
        self._run = jax.jit(jax.vmap(self.trainer.run, in_axes=(0, None, None)), static_argnums=2)

    def template(self) -> Any:
        """The (vmapped) training state's structure, shapes and dtypes."""
        return jax.eval_shape(self._init, self.keys, self.arms)

    def lower(self) -> dict[str, Any]:
        """The two programs, lowered (for :func:`dcnjax.studies.compilation.compile_all`)."""
        template = self.template()
        return {
            "init": lambda: self._init.lower(self.keys, self.arms),
            "run": lambda: self._run.lower(template, jax.ShapeDtypeStruct((), jnp.int32), self.length),
        }

    def execute(self, programs: dict[str, compilation.Compiled] | None = None, deadline: float | None = None):
        """Train to the budget from the newest checkpoint (or from scratch).

        ``programs`` are the compiled :meth:`lower` programs (compiled here if omitted). Returns ``(state,
        metrics)``: the final (vmapped) state and every iteration's metrics, arrays of shape
        ``(seeds, num_iterations)``. ``self.run_s`` is then the run's seconds of training,
        earlier sessions' included.

        ``deadline`` (a :func:`time.perf_counter` time): after each chunk's checkpoint, raise
        :class:`Stopped` if another chunk as long as the last would end past it. At least one
        chunk runs, so a run given too little time still advances.
        """
        if programs is None:
            programs = compilation.compile_all(self.lower(), workers=1)
        init, run = programs["init"].executable, programs["run"].executable
        total = self.trainer.num_iterations
        if self.checkpointer.latest_step() is not None:
            # The runs' arms are their settings, given again by the caller: a checkpoint written
            # before a setting joined the Arm resumes with it.
            state, history, saved = self.checkpointer.restore(self.template(), absent=("arm/",))
            state = state.replace(arm=self.arms)
            done, run_s = saved["step"], saved.get("run_s", 0.0)
            if self.restart is not None and done < total:
                state = self.restart(state)
        else:
            state, history, done, run_s = init(self.keys, self.arms), {}, 0, 0.0
        while done < total:
            t0 = time.perf_counter()
            state, metrics = run(state, jnp.asarray(done, jnp.int32))
            metrics = {k: np.asarray(v)[:, : min(self.length, total - done)] for k, v in metrics.items()}
            run_s += time.perf_counter() - t0
            if self.config.on_nonfinite == "stop":
                health.raise_if_stopped(metrics, offset=done)  # before this chunk is saved
            history = {k: np.concatenate([history[k], v], axis=1) if k in history else v for k, v in metrics.items()}
            done += metrics["iteration"].shape[1]
            self.checkpointer.save(done, state, history, {**self.meta, "run_s": run_s})
            if deadline is not None and done < total and time.perf_counter() + (time.perf_counter() - t0) > deadline:
                self.run_s = run_s
                raise Stopped(done, total)
        self.run_s = run_s
        return state, history

    def close(self) -> None:
        """Close the checkpointer and the host envs the trainer made itself (not an ``env`` passed in)."""
        self.checkpointer.close()
        if self.env is None and getattr(self.trainer.env, "batched", False):
            self.trainer.env.close()

