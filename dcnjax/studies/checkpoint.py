"""Checkpoints of a training run (orbax), for exact resume.

A checkpoint holds three items: the full training state (every leaf of the
:class:`~dcnjax.rl.ppo.TrainState` pytree — policy, value, optimiser states, observation
normaliser, DCN parameters and optimiser, the transition graph, env states, RNG keys, step
counters), the per-iteration metrics so far (``history``) and a JSON ``meta`` record (the
iteration reached, the run's identity). Orbax writes each checkpoint into a temporary folder
and renames it when complete, so a crash mid-write leaves the previous checkpoint usable;
:meth:`Checkpointer.restore` reads the newest complete one.

The state is stored as its leaves, each named by its pytree path (``params/policy/params/
hidden_0/kernel``, sanitised into a valid name), and restored into the structure of a template
state (``jax.eval_shape`` of the run's ``init``): a checkpoint whose leaves do not match the
template in path, shape or dtype — one written by a different configuration — is refused with
an error naming the leaves that differ (e.g. ``params/policy/params/hidden_0/kernel: saved
shape (64, 32), expected (32, 32)``). Checkpoints written before leaves were named by path
(``leaf_00042``, in flattening order) are still read.
"""

from __future__ import annotations

import contextlib
import logging
import re
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

#: How many differing leaves a refusal lists (then "and N more").
_SHOWN_MISMATCHES = 5

#: What orbax warns (through absl's logger) each time a read-only manager is made: that it is
#: read-only, which the reader asked for. Not shown.
_READ_ONLY_NOTICE = "Given directory is read only"


@contextlib.contextmanager
def _without_read_only_notice():
    """Drop orbax's :data:`_READ_ONLY_NOTICE` from absl's logger while the block runs (every
    other record passes)."""
    logger = logging.getLogger("absl")

    def quiet(record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith(_READ_ONLY_NOTICE)

    logger.addFilter(quiet)
    try:
        yield
    finally:
        logger.removeFilter(quiet)


def leaf_path(path: tuple) -> str:
    """A leaf's pytree path as ``a/b/0/c`` (dict keys, attribute names and indices)."""
    try:
        return jax.tree_util.keystr(path, simple=True, separator="/")
    except TypeError:  # an older JAX: no simple form
        return "/".join(re.sub(r"^\.|^\[['\"]?|['\"]?\]$", "", jax.tree_util.keystr((k,))) for k in path)


def _leaf_names(paths: list[str]) -> list[str]:
    """A valid, unique storage name for each leaf path: characters other than letters, digits,
    ``_`` and ``-`` become ``.`` (the separator) or ``_``; a name taken already gets a suffix."""
    names, taken = [], set()
    for path in paths:
        base = re.sub(r"[^A-Za-z0-9_.-]", "_", path.replace("/", ".")).strip(".") or "leaf"
        name, i = base, 1
        while name in taken:
            name, i = f"{base}-{i}", i + 1
        names.append(name)
        taken.add(name)
    return names


def _leaves(tree: Any) -> list[list]:
    """``[path, storage name, shape, dtype]`` of each leaf, in flattening order."""
    flat, _ = jax.tree_util.tree_flatten_with_path(tree)
    paths = [leaf_path(p) for p, _ in flat]
    return [[path, name, list(np.shape(x)), str(np.dtype(x.dtype))]
            for path, name, (_, x) in zip(paths, _leaf_names(paths), flat)]


def _legacy_key(i: int) -> str:
    return f"leaf_{i:05d}"


def _mismatches(saved: list[list], expected: list[list]) -> list[str]:
    """What differs between two ``[path, shape, dtype]`` lists, leaf by leaf, named by path."""
    shape = lambda s: str(tuple(s))
    out = []
    saved_by_path, expected_by_path = ({p: (s, d) for p, s, d in leaves} for leaves in (saved, expected))
    for path, (s, d) in expected_by_path.items():
        if path not in saved_by_path:
            out.append(f"{path}: not in the checkpoint (expected shape {shape(s)}, {d})")
            continue
        s0, d0 = saved_by_path[path]
        if s0 != s:
            out.append(f"{path}: saved shape {shape(s0)}, expected {shape(s)}")
        if d0 != d:
            out.append(f"{path}: saved dtype {d0}, expected {d}")
    out += [f"{path}: in the checkpoint, not in the expected state (shape {shape(s)}, {d})"
            for path, (s, d) in saved_by_path.items() if path not in expected_by_path]
    return out


def _legacy_mismatches(signature: list[list], expected: list[list]) -> list[str]:
    """:func:`_mismatches` for a checkpoint that recorded only shapes and dtypes in order: the
    i-th saved leaf is compared with the i-th expected one, named by the expected path."""
    shape = lambda s: str(tuple(s))
    out = [f"saved {len(signature)} leaves, expected {len(expected)}"] if len(signature) != len(expected) else []
    for (s0, d0), (path, _, s, d) in zip(signature, expected):
        if s0 != s:
            out.append(f"{path}: saved shape {shape(s0)}, expected {shape(s)}")
        if d0 != d:
            out.append(f"{path}: saved dtype {d0}, expected {d}")
    return out


class Checkpointer:
    """Orbax checkpoints of one run in ``directory``, the newest ``max_to_keep`` kept;
    ``read_only``: to read another process's checkpoints (nothing is created, saved or deleted)."""

    def __init__(self, directory: Path | str, *, max_to_keep: int = 2, read_only: bool = False):
        self.directory, self.read_only = Path(directory).absolute(), read_only
        options = ocp.CheckpointManagerOptions(  # a reader saves at no interval (orbax warns where it must set that)
            max_to_keep=None if read_only else max_to_keep, save_interval_steps=0 if read_only else 1,
            enable_async_checkpointing=False, create=not read_only, read_only=read_only)
        with _without_read_only_notice() if read_only else contextlib.nullcontext():
            self._manager = ocp.CheckpointManager(self.directory, options=options, item_names=("state", "history", "meta"))

    def latest_step(self) -> int | None:
        """The newest complete checkpoint's step (iterations done), or ``None``."""
        return self._manager.latest_step()

    def save(self, step: int, state: Any, history: dict[str, np.ndarray], meta: dict) -> None:
        """Write a checkpoint at ``step`` and wait until it is complete on disk."""
        if self.read_only:
            raise ValueError(f"{self.directory}: a read-only Checkpointer does not save")
        # Orbax stores no zero-size arrays (MJX states have some); the leaf list restores them.
        described = _leaves(state)
        leaves = {name: x for (_, name, _, _), x in zip(described, jax.tree.leaves(state)) if np.size(x)}
        meta = {**meta, "step": int(step), "leaves": described}
        self._manager.save(
            int(step),
            args=ocp.args.Composite(
                state=ocp.args.StandardSave(leaves),
                history=ocp.args.StandardSave({k: np.asarray(v) for k, v in history.items()}),
                meta=ocp.args.JsonSave(meta),
            ),
        )
        self._manager.wait_until_finished()

    def _step(self, step: int | None) -> int:
        """``step``, or the newest complete checkpoint's; ``FileNotFoundError`` if there is none."""
        step = self.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no checkpoint in {self.directory}")
        return step

    def steps(self) -> list[int]:
        """The steps of every complete checkpoint kept, ascending."""
        return sorted(self._manager.all_steps())

    def meta(self, step: int) -> dict:
        """The JSON ``meta`` record of the checkpoint at ``step``."""
        return self._manager.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore())).meta

    def history(self, step: int | None = None) -> tuple[dict[str, np.ndarray], dict]:
        """``(history, meta)`` of the checkpoint at ``step`` (default: the newest), without the
        state (so without its template): what a run has done so far.

        Raises:
          FileNotFoundError: if there is no checkpoint.
        """
        step = self._step(step)
        restored = self._manager.restore(
            step, args=ocp.args.Composite(history=ocp.args.StandardRestore(), meta=ocp.args.JsonRestore()))
        return {k: np.asarray(v) for k, v in restored.history.items()}, restored.meta

    def restore(self, template: Any, step: int | None = None, *,
                absent: tuple[str, ...] = ()) -> tuple[Any, dict[str, np.ndarray], dict]:
        """``(state, history, meta)`` of the checkpoint at ``step`` (default: the newest), the
        state in the structure of ``template`` (arrays or ``jax.ShapeDtypeStruct``s).

        ``absent``: path prefixes (``arm/``) of the template's leaves that the checkpoint may
        lack, settings added to the state since it was written: they come back as zeros, for
        the caller to set (a run's arm, which its flags give again on resume).

        Raises:
          FileNotFoundError: if there is no checkpoint.
          ValueError: if the checkpoint's state does not match ``template``.
        """
        step = self._step(step)
        meta = self.meta(step)
        expected = _leaves(template)
        if "leaves" in meta:
            saved = {p for p, _, _, _ in meta["leaves"]}
            missing = {p for p, _, _, _ in expected if p not in saved and p.startswith(absent)} if absent else set()
            problems = _mismatches([[p, s, d] for p, _, s, d in meta["leaves"]],
                                   [[p, s, d] for p, _, s, d in expected if p not in missing])
            names = [None if p in missing else name for p, name, _, _ in expected]
        else:  # written before leaves were named by path
            problems = _legacy_mismatches(meta["signature"], expected)
            names = [_legacy_key(i) for i in range(len(expected))]
        if problems:
            shown = "; ".join(problems[:_SHOWN_MISMATCHES])
            more = f"; and {len(problems) - _SHOWN_MISMATCHES} more" if len(problems) > _SHOWN_MISMATCHES else ""
            raise ValueError(
                f"the checkpoint in {self.directory} was written by a run with a different state "
                f"(another configuration); refusing to resume from it: {shown}{more}"
            )
        leaves, treedef = jax.tree.flatten(template)
        kept = lambda name, x: name is not None and np.size(x)
        abstract = {name: jax.ShapeDtypeStruct(np.shape(x), x.dtype) for name, x in zip(names, leaves) if kept(name, x)}
        restored = self._manager.restore(
            step,
            args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract), history=ocp.args.StandardRestore()),
        )
        state = jax.tree.unflatten(treedef, [
            restored.state[name] if kept(name, x) else jnp.zeros(np.shape(x), x.dtype) for name, x in zip(names, leaves)
        ])
        history = {k: np.asarray(v) for k, v in restored.history.items()}
        return state, history, meta

    def close(self) -> None:
        self._manager.close()
