"""Checkpoints (dcnjax.studies.checkpoint): atomic writes, exact restore, leaves named by pytree path,
and refusals that name the leaf that does not match."""

import logging
import re

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
import pytest

from dcnjax.studies import checkpoint


def state(hidden=32):
    """A small training-state-like pytree: nested dicts, a tuple, a key and a zero-size array."""
    return {
        "params": {"policy": {"params": {"hidden_0": {"kernel": jnp.ones((hidden, 32)), "bias": jnp.zeros(32)}}}},
        "opt_state": (jnp.arange(3), {"count": jnp.zeros((), jnp.int32)}),
        "key": jax.random.PRNGKey(3),
        "empty": jnp.zeros((0, 4)),
    }


HISTORY = {"loss": np.ones(3)}


def abstract(tree):
    return jax.eval_shape(lambda: tree)


def test_a_checkpoint_write_cut_short_leaves_the_previous_one_usable(tmp_path):
    """Orbax writes into a temporary folder and renames it when complete: a write killed
    midway leaves such a folder behind, which is never taken for a checkpoint."""
    state = {"w": jnp.arange(6.0).reshape(2, 3), "key": jax.random.PRNGKey(3), "empty": jnp.zeros((0, 4))}
    ckpt = checkpoint.Checkpointer(tmp_path)
    ckpt.save(3, state, {"loss": np.ones((2, 3))}, {"run": "a"})
    partial = tmp_path / "4.orbax-checkpoint-tmp-1765000000"  # what a killed save leaves
    partial.mkdir()
    (partial / "state").mkdir()
    (partial / "state" / "half-written").write_bytes(b"\x00" * 10)
    again = checkpoint.Checkpointer(tmp_path)
    assert again.latest_step() == 3
    restored, history, meta = again.restore(jax.eval_shape(lambda: state))
    for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(restored)):
        np.testing.assert_array_equal(a, b)
    assert restored["empty"].shape == (0, 4) and meta["run"] == "a" and history["loss"].shape == (2, 3)
    # A different structure is refused.
    with pytest.raises(ValueError, match="different"):
        again.restore(jax.eval_shape(lambda: {**state, "w": jnp.zeros((3, 3))}))
    for c in (ckpt, again):
        c.close()


def test_leaves_are_saved_under_their_paths(tmp_path):
    saved = state()
    ckpt = checkpoint.Checkpointer(tmp_path)
    ckpt.save(1, saved, HISTORY, {})
    restored, _, meta = ckpt.restore(abstract(saved))
    assert jax.tree.structure(restored) == jax.tree.structure(saved)
    for a, b in zip(jax.tree.leaves(saved), jax.tree.leaves(restored)):
        np.testing.assert_array_equal(a, b)
    paths = [path for path, _, _, _ in meta["leaves"]]
    assert "params/policy/params/hidden_0/kernel" in paths and "opt_state/1/count" in paths and "empty" in paths
    ckpt.close()


def test_a_shape_mismatch_names_the_leaf(tmp_path):
    ckpt = checkpoint.Checkpointer(tmp_path)
    ckpt.save(1, state(hidden=64), HISTORY, {})
    message = re.escape("params/policy/params/hidden_0/kernel: saved shape (64, 32), expected (32, 32)")
    with pytest.raises(ValueError, match=f"different state.*{message}"):
        ckpt.restore(abstract(state(hidden=32)))
    ckpt.close()


def test_a_structure_mismatch_names_the_missing_and_the_extra_leaves(tmp_path):
    ckpt = checkpoint.Checkpointer(tmp_path)
    ckpt.save(1, state(), HISTORY, {})
    other = state()
    other["params"]["value"] = {"bias": jnp.zeros(1)}
    del other["key"]
    other["opt_state"][1]["count"] = jnp.zeros((), jnp.float32)
    with pytest.raises(ValueError) as info:
        ckpt.restore(abstract(other))
    message = str(info.value)
    assert "params/value/bias: not in the checkpoint (expected shape (1,), float32)" in message
    assert "key: in the checkpoint, not in the expected state (shape (2,), uint32)" in message
    assert "opt_state/1/count: saved dtype int32, expected float32" in message
    assert "\n" not in message
    ckpt.close()


def test_leaves_added_since_a_checkpoint_restore_as_zeros_where_allowed(tmp_path):
    """``absent``: leaves under the given path prefixes that an older checkpoint lacks (a setting
    added to the state since) come back as zeros; any other difference is still refused."""
    ckpt = checkpoint.Checkpointer(tmp_path)
    old = state()
    ckpt.save(1, old, HISTORY, {})
    newer = {**state(), "arm": {"shaped": jnp.ones(3, bool), "gae_lambda": jnp.full(3, 0.95)}}
    del old  # the checkpoint's arm lacked gae_lambda, and had no arm at all
    with pytest.raises(ValueError, match="arm/gae_lambda: not in the checkpoint"):
        ckpt.restore(abstract(newer))  # refused unless allowed
    restored, history, _ = ckpt.restore(abstract(newer), absent=("arm/",))
    np.testing.assert_array_equal(restored["arm"]["gae_lambda"], np.zeros(3, np.float32))
    np.testing.assert_array_equal(restored["arm"]["shaped"], np.zeros(3, bool))
    np.testing.assert_array_equal(restored["params"]["policy"]["params"]["hidden_0"]["kernel"], np.ones((32, 32)))
    np.testing.assert_array_equal(history["loss"], HISTORY["loss"])
    # Negative controls: a missing leaf outside the prefix, and a mismatch inside it, are refused.
    elsewhere = {**newer, "params": {"value": {"bias": jnp.zeros(1)}, **newer["params"]}}
    with pytest.raises(ValueError, match="params/value/bias: not in the checkpoint"):
        ckpt.restore(abstract(elsewhere), absent=("arm/",))
    ckpt.save(2, newer, HISTORY, {})
    wrong = {**newer, "arm": {"shaped": jnp.ones(3, bool), "gae_lambda": jnp.full(4, 0.95)}}
    with pytest.raises(ValueError, match="arm/gae_lambda: saved shape"):
        ckpt.restore(abstract(wrong), absent=("arm/",))
    again, _, _ = ckpt.restore(abstract(newer), absent=("arm/",))  # present leaves are restored, not zeroed
    np.testing.assert_array_equal(again["arm"]["gae_lambda"], np.full(3, 0.95, np.float32))
    ckpt.close()


def test_many_mismatches_are_summarised(tmp_path):
    ckpt = checkpoint.Checkpointer(tmp_path)
    ckpt.save(1, {f"w{i}": jnp.zeros(2) for i in range(8)}, HISTORY, {})
    with pytest.raises(ValueError, match=r"w4: saved shape \(2,\), expected \(3,\); and 3 more$"):
        ckpt.restore(abstract({f"w{i}": jnp.zeros(3) for i in range(8)}))
    ckpt.close()


def test_leaf_names_are_valid_and_unique():
    paths = ["params/policy/kernel", "a b/c", "a_b/c", "a?b/c", "", "x/['y']"]
    names = checkpoint._leaf_names(paths)
    assert names[0] == "params.policy.kernel"
    assert len(set(names)) == len(names)
    assert all(re.fullmatch(r"[A-Za-z0-9_.-]+", n) for n in names), names


def test_checkpoints_with_numbered_leaves_are_still_read(tmp_path):
    """Checkpoints written before leaves were named by path (``leaf_00042`` in flattening
    order, a shape-and-dtype signature in ``meta``) restore as before, and a mismatch is
    named by the expected leaf's path."""
    saved = state()
    leaves = jax.tree.leaves(saved)
    manager = ocp.CheckpointManager(tmp_path, options=ocp.CheckpointManagerOptions(create=True, enable_async_checkpointing=False),
                                    item_names=("state", "history", "meta"))
    manager.save(2, args=ocp.args.Composite(
        state=ocp.args.StandardSave({f"leaf_{i:05d}": x for i, x in enumerate(leaves) if np.size(x)}),
        history=ocp.args.StandardSave({"loss": np.ones(2)}),
        meta=ocp.args.JsonSave({"run": "old", "step": 2,
                                "signature": [[list(np.shape(x)), str(np.dtype(x.dtype))] for x in leaves]}),
    ))
    manager.wait_until_finished()
    manager.close()
    ckpt = checkpoint.Checkpointer(tmp_path)
    restored, history, meta = ckpt.restore(abstract(saved))
    for a, b in zip(leaves, jax.tree.leaves(restored)):
        np.testing.assert_array_equal(a, b)
    assert meta["run"] == "old" and history["loss"].shape == (2,)
    with pytest.raises(ValueError, match=re.escape("params/policy/params/hidden_0/kernel: saved shape (32, 32), expected (64, 32)")):
        ckpt.restore(abstract(state(hidden=64)))
    ckpt.close()


def test_a_read_only_checkpointer_reads_the_history_and_refuses_to_save(tmp_path):
    writer = checkpoint.Checkpointer(tmp_path / "run")
    for step in (1, 2, 3):  # max_to_keep=2: the writer keeps 2 and 3
        writer.save(step, state(), {"loss": np.full((2, step), float(step))}, {"run": "a"})
    reader = checkpoint.Checkpointer(tmp_path / "run", read_only=True)
    history, meta = reader.history()
    assert meta["step"] == 3 and meta["run"] == "a"
    np.testing.assert_array_equal(history["loss"], np.full((2, 3), 3.0))
    np.testing.assert_array_equal(reader.history(2)[0]["loss"], np.full((2, 2), 2.0))
    assert reader.steps() == [2, 3] and reader.meta(2)["step"] == 2
    with pytest.raises(ValueError, match="read-only"):
        reader.save(4, state(), HISTORY, {})
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == ["2", "3"]
    with pytest.raises(FileNotFoundError):
        checkpoint.Checkpointer(tmp_path / "empty").history()
    checkpoint.Checkpointer(tmp_path / "nothing", read_only=True).close()
    assert not (tmp_path / "nothing").exists()  # a reader creates no folder


def test_a_read_only_checkpointer_makes_no_read_only_warnings_and_hides_no_others(tmp_path, caplog):
    writer = checkpoint.Checkpointer(tmp_path / "run")
    writer.save(1, state(), HISTORY, {"run": "a"})
    absl = logging.getLogger("absl")
    with caplog.at_level(logging.WARNING, logger="absl"):
        checkpoint.Checkpointer(tmp_path / "run", read_only=True).close()
        assert not [r for r in caplog.records if "read only" in r.getMessage() or "read_only" in r.getMessage()]
        # negative control: orbax's own warning, made outside a reader's construction, still shows
        ocp.CheckpointManagerOptions(read_only=True)
        absl.warning("Given directory is read only=%s", tmp_path)
    shown = [r.getMessage() for r in caplog.records]
    assert any(m.startswith("CheckpointManagerOptions.read_only=True") for m in shown), shown
    assert f"Given directory is read only={tmp_path}" in shown
    assert not absl.filters  # the reader's filter is gone
