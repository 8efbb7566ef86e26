"""Where a study stands (dcnjax.studies.status), read off checkpoints written by the study's own
Checkpointer, against numbers worked out here from what was saved."""

import json
import os

import numpy as np
import pytest

from dcnjax.studies import mujoco, status
from dcnjax.studies.checkpoint import Checkpointer

SEEDS, DONE, BATCH, TOTAL_STEPS, RUN_S = 3, 6, 2048, 3_000_000, 1_800.0
KEYS = [("Hopper-v5", "none", 20), ("Hopper-v5", "dcn", 20), ("Hopper-v5", "none", 1)]


def study(root, *, steps=(DONE,), runs=SEEDS * len(KEYS), name=None, scores=None, run_s=None):
    """A study folder like the mujoco study's: its study.json and one program's checkpoints
    (``run_s``: each step's training seconds; default RUN_S · step / DONE)."""
    run_s = run_s or {step: RUN_S * step / DONE for step in steps}
    folder = root / "part"
    folder.mkdir()
    (folder / "study.json").write_text(json.dumps({"flags": {"config": {"total_steps": TOTAL_STEPS}}, "seeds": [0]}))
    program = folder / "checkpoints" / (name or mujoco.program_name(KEYS, 20))
    checkpointer = Checkpointer(program)
    for step in steps:
        env_steps = np.tile(BATCH * np.arange(1, step + 1, dtype=np.float32), (runs, 1))
        recent = np.zeros((runs, step), np.float32) if scores is None else np.repeat(scores[:, None], step, 1)
        history = {"env_steps": env_steps, "recent_return": recent, "iteration": env_steps / BATCH - 1}
        checkpointer.save(step, {"w": np.ones(2, np.float32)}, history, {"program": program.name, "run_s": run_s[step]})
    checkpointer.close()
    return folder, program


def test_a_program_in_progress_reports_its_iteration_rate_time_left_and_each_arms_score(tmp_path):
    scores = np.array([100.0, 110.0, 120.0, 200.0, 220.0, np.nan, 900.0, 1000.0, 1100.0], np.float32)
    # the last 3 iterations took 300 s of the 1,800: faster than the first 3 (a faster commit, say)
    folder, program = study(tmp_path, steps=(3, DONE), scores=scores, run_s={3: RUN_S - 300.0, DONE: RUN_S})
    s = status.program_status(program, TOTAL_STEPS)
    total = TOTAL_STEPS // BATCH  # 1,464 iterations
    assert (s.runs, s.done, s.total, s.previous) == (9, DONE, total, (3, RUN_S - 300.0))
    assert s.steps_per_s == pytest.approx(9 * DONE * BATCH / RUN_S)
    recent = 9 * 3 * BATCH / 300.0
    assert s.recent_steps_per_s == pytest.approx(recent)
    assert s.left_s == pytest.approx((total - DONE) * 9 * BATCH / recent)  # at the newest rate
    # arm-major blocks of the seeds, a NaN seed (no episode yet) left out of its arm's mean
    assert s.scores == pytest.approx({"none": 110.0, "dcn": 210.0, "none_delay1": 1000.0})
    lines = status.describe(folder)
    assert lines[0] == f"{folder}: in progress"
    assert f"iteration {DONE} of {total:,} ({100 * DONE / total:.1f}%)" in lines[1]
    assert f"{9 * DONE * BATCH / RUN_S:,.0f} env steps/s, {recent:,.0f} over iterations 3–{DONE}" in lines[1]
    assert f"≈ {(total - DONE) * 9 * BATCH / recent / 3600:.1f} h to go at the latter rate" in lines[1]
    assert lines[2].endswith("mean of 3 seed(s): none 110.0 · dcn 210.0 · none_delay1 1,000.0")


def test_a_program_at_its_budget_says_it_finished_training(tmp_path):
    folder, program = study(tmp_path, steps=(TOTAL_STEPS // BATCH,))
    line = status.describe(folder)[1]
    assert "iteration 1,464 of 1,464 (100.0%)" in line and line.endswith("; finished training")


def test_reading_leaves_the_folder_as_it_was(tmp_path):
    folder, program = study(tmp_path, steps=(3, DONE))
    (program / "9.orbax-checkpoint-tmp-1").mkdir()  # a checkpoint the running study is still writing
    before = sorted(p.relative_to(folder) for p in folder.rglob("*"))
    s = status.program_status(program, TOTAL_STEPS)
    assert s.done == DONE  # the newest *complete* checkpoint
    assert sorted(p.relative_to(folder) for p in folder.rglob("*")) == before


def test_a_program_whose_runs_do_not_split_among_its_arms_shows_no_scores(tmp_path):
    folder, program = study(tmp_path, runs=4)  # 4 runs, 3 arms in the name
    assert status.arms_of(program.name, 4) is None
    assert status.program_status(program, TOTAL_STEPS).scores == {}
    assert len(status.describe(folder)) == 2


def test_with_one_checkpoint_the_time_left_is_at_the_mean_rate(tmp_path):
    folder, program = study(tmp_path)
    s = status.program_status(program, TOTAL_STEPS)
    assert s.previous is None and s.recent_steps_per_s is None
    assert s.left_s == pytest.approx((TOTAL_STEPS // BATCH - DONE) * RUN_S / DONE)
    assert "over iterations" not in status.describe(folder)[1] and "at the same rate" in status.describe(folder)[1]


def test_without_a_budget_there_is_no_total_and_no_time_left(tmp_path):
    folder, program = study(tmp_path)
    s = status.program_status(program, None)
    assert s.total is None and s.left_s is None
    (folder / "study.json").write_text(json.dumps({"flags": {}}))
    line = status.describe(folder)[1]
    assert f"iteration {DONE}, checkpoint" in line and "to go" not in line


def test_finished_unstarted_and_foreign_folders(tmp_path):
    done = tmp_path / "done"
    done.mkdir()
    (done / "table.md").write_text("the table")
    assert status.describe(done) == [f"{done}: done (table.md)"]
    fresh = tmp_path / "fresh"
    (fresh / "checkpoints" / "Hopper-v5-none").mkdir(parents=True)
    (fresh / "study.json").write_text("{}")
    assert status.describe(fresh) == [f"{fresh}: not started training (no complete checkpoint)"]
    assert status.describe(tmp_path / "other") == [f"{tmp_path / 'other'}: no study here (no study.json)"]
    assert status.studies_in(tmp_path) == [done, fresh]  # a folder of studies, in name order


def test_command_line(tmp_path, capsys):
    folder, _ = study(tmp_path)
    assert status.main([str(tmp_path)]) == 0  # the folder of studies
    out = capsys.readouterr().out
    assert out.startswith(f"{folder}: in progress") and f"iteration {DONE} of" in out
    assert status.main([str(tmp_path / "missing")]) == 1 and "no such folder" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert status.main([str(empty)]) == 1 and "no study here" in capsys.readouterr().err
    assert status.main([]) == 2


def test_the_written_time_is_the_newest_checkpoints(tmp_path):
    folder, program = study(tmp_path)
    os.utime(program / str(DONE), (1_766_000_000, 1_766_000_000))
    assert status.program_status(program, TOTAL_STEPS).written.timestamp() == 1_766_000_000
