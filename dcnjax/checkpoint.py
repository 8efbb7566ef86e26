"""Checkpoints of a training run (orbax), for exact resume.

A checkpoint holds three items: the full training state (every leaf of the
:class:`~dcnjax.ppo.TrainState` pytree — policy, value, optimiser states, observation
normaliser, DCN parameters and optimiser, the transition graph, env states, RNG keys, step
counters), the per-iteration metrics so far (``history``) and a JSON ``meta`` record (the
iteration reached, the run's identity). Orbax writes each checkpoint into a temporary folder
and renames it when complete, so a crash mid-write leaves the previous checkpoint usable;
:meth:`Checkpointer.restore` reads the newest complete one.

The state is stored as its flat list of leaves and restored into the structure of a template
state (``jax.eval_shape`` of the run's ``init``): a checkpoint whose leaves do not match the
template in number, shape or dtype — one written by a different configuration — is refused.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp


def _leaf_key(i: int) -> str:
    return f"leaf_{i:05d}"


def _signature(tree: Any) -> list[list]:
    return [[list(np.shape(x)), str(np.dtype(x.dtype))] for x in jax.tree.leaves(tree)]


class Checkpointer:
    """Orbax checkpoints of one run in ``directory``, the newest ``max_to_keep`` kept."""

    def __init__(self, directory: Path | str, *, max_to_keep: int = 2):
        options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, enable_async_checkpointing=False, create=True)
        self.directory = Path(directory).absolute()
        self._manager = ocp.CheckpointManager(self.directory, options=options, item_names=("state", "history", "meta"))

    def latest_step(self) -> int | None:
        """The newest complete checkpoint's step (iterations done), or ``None``."""
        return self._manager.latest_step()

    def save(self, step: int, state: Any, history: dict[str, np.ndarray], meta: dict) -> None:
        """Write a checkpoint at ``step`` and wait until it is complete on disk."""
        # Orbax stores no zero-size arrays (MJX states have some); the signature restores them.
        leaves = {_leaf_key(i): x for i, x in enumerate(jax.tree.leaves(state)) if np.size(x)}
        meta = {**meta, "step": int(step), "signature": _signature(state)}
        self._manager.save(
            int(step),
            args=ocp.args.Composite(
                state=ocp.args.StandardSave(leaves),
                history=ocp.args.StandardSave({k: np.asarray(v) for k, v in history.items()}),
                meta=ocp.args.JsonSave(meta),
            ),
        )
        self._manager.wait_until_finished()

    def restore(self, template: Any, step: int | None = None) -> tuple[Any, dict[str, np.ndarray], dict]:
        """``(state, history, meta)`` of the checkpoint at ``step`` (default: the newest), the
        state in the structure of ``template`` (arrays or ``jax.ShapeDtypeStruct``s).

        Raises:
          FileNotFoundError: if there is no checkpoint.
          ValueError: if the checkpoint's state does not match ``template``.
        """
        step = self.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no checkpoint in {self.directory}")
        meta = self._manager.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore())).meta
        if meta["signature"] != _signature(template):
            raise ValueError(
                f"the checkpoint in {self.directory} was written by a run with a different state "
                f"(another configuration); refusing to resume from it"
            )
        leaves, treedef = jax.tree.flatten(template)
        abstract = {_leaf_key(i): jax.ShapeDtypeStruct(np.shape(x), x.dtype) for i, x in enumerate(leaves) if np.size(x)}
        restored = self._manager.restore(
            step,
            args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract), history=ocp.args.StandardRestore()),
        )
        state = jax.tree.unflatten(treedef, [
            restored.state[_leaf_key(i)] if np.size(x) else jnp.zeros(np.shape(x), x.dtype) for i, x in enumerate(leaves)
        ])
        history = {k: np.asarray(v) for k, v in restored.history.items()}
        return state, history, meta

    def close(self) -> None:
        self._manager.close()
