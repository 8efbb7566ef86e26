"""experiments/results/minatar/merge.sh: which reports it asks merge_results.py for, from the GPU
queue's folders that are in (a stand-in Python records each call instead of merging)."""

import json
import os
import shutil
import subprocess
from pathlib import Path

from tests.experiments.drivers import fake_python

SCRIPT = Path(__file__).resolve().parents[2] / "experiments" / "results" / "minatar" / "merge.sh"


def run(tmp_path: Path, folders: list[str]) -> list[list[str]]:
    """merge.sh in a tree of its own holding ``folders`` (each with a table.md); the argument
    lists of its calls."""
    results = tmp_path / "experiments" / "results" / "minatar"
    results.mkdir(parents=True)
    shutil.copy(SCRIPT, results / "merge.sh")
    for name in folders:
        (results / name).mkdir()
        (results / name / "table.md").write_text("# a finished step\n")
    (results / "breakout_105").mkdir(exist_ok=True)  # a step still running: state, no table.md
    calls = tmp_path / "calls.jsonl"
    python = fake_python(tmp_path / "python", f"open({str(calls)!r}, 'a').write(__import__('json').dumps(args) + '\\n')\n")
    subprocess.run(["bash", str(results / "merge.sh")], check=True, capture_output=True, text=True,
                   env={**os.environ, "PYTHON": str(python)})
    return [json.loads(line) for line in calls.read_text().splitlines()] if calls.exists() else []


def test_each_game_merges_the_folders_that_are_in_and_two_games_make_the_all_report(tmp_path):
    R = "experiments/results/minatar"
    calls = run(tmp_path, ["breakout_100", "breakout_shuffled_100", "breakout_shuffled_105", "seaquest_105"])
    assert calls[0] == ["experiments/merge_results.py", f"{R}/breakout_100", "--ablations", f"{R}/breakout_shuffled_100",
                        f"{R}/breakout_shuffled_105", "--out", f"{R}/breakout",
                        "--title", "MinAtar Breakout (20M env steps, not Atari): return of the final policy"]
    assert calls[1][:3] == ["experiments/merge_results.py", f"{R}/seaquest_105", "--out"]  # no shuffled part: no --ablations
    assert calls[2] == ["experiments/merge_results.py", f"{R}/breakout_100", f"{R}/seaquest_105", "--ablations",
                        f"{R}/breakout_shuffled_100", f"{R}/breakout_shuffled_105", "--out", f"{R}/all",
                        "--title", "MinAtar's games (20M env steps, not Atari): return of the final policy"]
    assert len(calls) == 3


def test_one_game_gets_its_report_alone_and_no_folder_none(tmp_path):
    calls = run(tmp_path / "one", ["space_invaders_100"])
    assert [c[-3] for c in calls] == ["experiments/results/minatar/space_invaders"]
    assert "MinAtar Space Invaders (20M" in calls[0][-1]
    assert run(tmp_path / "none", []) == []  # a folder without table.md is not in
