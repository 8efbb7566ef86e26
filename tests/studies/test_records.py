"""The JSON-lines record (dcnjax.studies.records): atomic writes and appends, read back as written."""

import os
from pathlib import Path

import numpy as np
import pytest

from dcnjax.studies import records as records_lib


def test_appends_are_atomic(tmp_path, monkeypatch):
    path = tmp_path / "results.jsonl"
    records_lib.append_records(path, [{"a": 1}])
    records_lib.append_records(path, [{"a": 2}, {"a": np.float32(3.5)}])
    assert records_lib.read_records(path) == [{"a": 1}, {"a": 2}, {"a": 3.5}]
    before = path.read_bytes()

    def crash(*args):
        raise OSError("disk vanished")

    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(OSError):
        records_lib.append_records(path, [{"a": 4}])
    assert path.read_bytes() == before  # untouched, not truncated
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.jsonl"]  # no temporary left


def test_records_hold_arrays_and_paths_and_refuse_anything_else(tmp_path):
    path = tmp_path / "results.jsonl"
    records_lib.append_records(path, [{"curve": np.arange(3), "x": np.float64(0.5), "out": Path("runs/a")}])
    assert records_lib.read_records(path) == [{"curve": [0, 1, 2], "x": 0.5, "out": "runs/a"}]
    with pytest.raises(TypeError, match="not JSON serialisable"):
        records_lib.append_records(path, [{"bad": object()}])
    assert len(records_lib.read_records(path)) == 1


def test_an_append_after_a_line_cut_short_starts_a_new_line(tmp_path):
    path = tmp_path / "results.jsonl"
    path.write_bytes(b'{"a": 1}')  # no final newline (written by hand, or by another tool)
    records_lib.append_records(path, [{"a": 2}])
    assert records_lib.read_records(path) == [{"a": 1}, {"a": 2}]
    path.write_text('{"a": 1}\n\n{"a": 2}\n')  # blank lines are skipped
    assert records_lib.read_records(path) == [{"a": 1}, {"a": 2}]


def test_write_atomic_replaces_the_whole_file(tmp_path):
    path = tmp_path / "table.md"
    records_lib.write_atomic(path, "a long first version\n")
    records_lib.write_atomic(path, b"short")
    assert path.read_bytes() == b"short"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["table.md"]


def study_record(seed, method="dcn", **changes):
    record = {"env": "fast", "method": method, "seed": seed, "config": {"delay": 5}, "final_return": 1.5,
              "diagnostics": {"label_entropy": 0.5},
              "true_returns": [float("nan"), 1.0, 2.0], "delayed_returns": [float("nan"), 0.5, 1.0], "env_steps": [8, 16, 24],
              "metrics": {"dcn_loss": [0.0, 0.7, 0.6], "wall_time_s": [0.1, 0.2, 0.3]}}
    return {**record, **changes}


def test_compare_pairs_runs_and_names_every_quantity_that_differs():
    before = [study_record(0), study_record(1), study_record(2, method="none")]
    # The same numbers, NaNs included, in another order and with other timings: no difference.
    same = [study_record(2, method="none"), study_record(1), dict(study_record(0), metrics={
        "dcn_loss": [0.0, 0.7, 0.6], "wall_time_s": [9.0, 9.0, 9.0]})]
    assert records_lib.compare(before, same) == []
    after = [
        study_record(0, final_return=1.5 + 1e-12),  # a round-off difference
        study_record(1, metrics={"dcn_loss": [0.0, 0.7, float("nan")], "wall_time_s": [0.1, 0.2, 0.3]}),
        study_record(3),  # a run the other study does not have
    ]
    assert records_lib.compare(before, after) == [
        "('fast', 'dcn', 5, 3): only in after",
        "('fast', 'none', 5, 2): only in before",
        "('fast', 'dcn', 5, 0) final_return: differs",
        "('fast', 'dcn', 5, 1) metrics.dcn_loss: differs",
    ]
    # A control trained beside the methods (a record with a variant) is a run of its own.
    lam = study_record(0, variant="gae_lambda=1.0")
    assert records_lib.compare([study_record(0)], [study_record(0), lam]) == [
        "('fast', 'dcn', 5, 'gae_lambda=1.0', 0): only in after"]
    # To a tolerance the round-off goes; a NaN against a number never does.
    assert records_lib.compare(before[:2], after[:2], rtol=1e-9) == ["('fast', 'dcn', 5, 1) metrics.dcn_loss: differs"]
    # A quantity one side lacks, and curves of different lengths, are differences too.
    fewer = dict(study_record(0), diagnostics={})
    longer = study_record(0, true_returns=[float("nan"), 1.0, 2.0, 3.0])
    assert records_lib.compare([study_record(0)], [fewer]) == ["('fast', 'dcn', 5, 0) diagnostics.label_entropy: only in before"]
    assert records_lib.compare([study_record(0)], [longer]) == ["('fast', 'dcn', 5, 0) true_returns: differs"]
    # An undelayed baseline is another run than the study's PPO of the same seed.
    undelayed = study_record(2, method="none", config={"delay": 1})
    assert records_lib.compare(before, before + [undelayed]) == ["('fast', 'none', 1, 2): only in after"]


def test_records_compressed_at_rest_read_back_identical_where_the_plain_file_was(tmp_path):
    path = tmp_path / "results.jsonl"
    runs = [{"env": "hopper", "seed": s, "metrics": {"loss": np.linspace(0, 1, 500) * s}} for s in range(3)]
    records_lib.append_records(path, runs)
    plain, size = records_lib.read_records(path), path.stat().st_size
    packed = records_lib.compress(path)
    assert packed == tmp_path / "results.jsonl.xz" and not path.exists()
    assert packed.stat().st_size < size / 2 and packed.read_bytes()[:6] == b"\xfd7zXZ\x00"  # xz's magic
    assert records_lib.stored(path) == packed
    assert records_lib.read_records(path) == plain == records_lib.read_records(packed)
    assert records_lib.stored(tmp_path / "none.jsonl") is None
    with pytest.raises(FileNotFoundError, match="none.jsonl"):
        records_lib.read_records(tmp_path / "none.jsonl")
    # appending to compressed records (a committed study resumed) brings them back plain, old lines first
    records_lib.append_records(path, [{"env": "walker2d", "seed": 9}])
    assert path.exists() and not packed.exists()
    assert records_lib.read_records(path) == plain + [{"env": "walker2d", "seed": 9}]


def test_final_records_keep_all_but_the_per_iteration_arrays_and_read_where_the_full_ones_are_gone(tmp_path):
    path = tmp_path / "results.jsonl"
    full = [{"env": "hopper", "seed": s, "final_return": 10.0 + s, "eval_returns": [1.0, 2.0], "config": {"delay": 20},
             "diagnostics": {"class1_share": 0.5}, "true_returns": [0.0, 5.0], "delayed_returns": [0.0, 4.0],
             "env_steps": [128.0, 256.0], "metrics": {"recent_return": [1.0, 7.0], "loss": [0.3, 0.2]}} for s in range(2)]
    records_lib.append_records(path, full)
    packed = records_lib.compress(path)
    final = records_lib.write_final(packed)
    assert final == tmp_path / "results.final.jsonl" == records_lib.final_path(path)
    # Both in the tree: every reader gets the full records.
    assert records_lib.read_records(path) == records_lib.read_records(path, per_iteration=False) == full
    compact = records_lib.read_records(final)
    assert [set(r) for r in compact] == [{"env", "seed", "final_return", "eval_returns", "config", "diagnostics", "last"}] * 2
    assert compact[1]["last"] == {"true_returns": 5.0, "delayed_returns": 4.0, "env_steps": 256.0,
                                  "metrics.recent_return": 7.0, "metrics.loss": 0.2}
    for name in ("env_steps", "metrics.recent_return", "metrics.loss"):
        assert records_lib.last(full[1], name) == records_lib.last(compact[1], name)
    assert records_lib.last(full[1], "metrics.none") is None
    # Only the final records in the tree: a table of final values reads them, a reader of the
    # curves fails naming the command that brings the full records back from git.
    packed.unlink()
    assert records_lib.has_records(path) and records_lib.stored(path) is None
    assert records_lib.read_records(path, per_iteration=False) == compact
    with pytest.raises(FileNotFoundError, match="python -m dcnjax.studies.archive restore"):
        records_lib.read_records(path)
    # Neither: a clear error naming all three.
    final.unlink()
    assert not records_lib.has_records(path)
    with pytest.raises(FileNotFoundError, match=r"results.jsonl \(nor results.jsonl.xz, nor results.final.jsonl\)"):
        records_lib.read_records(path, per_iteration=False)
