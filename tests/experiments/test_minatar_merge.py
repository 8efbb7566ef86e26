"""experiments/results/minatar/merge.sh: which reports it asks merge_results.py for, from the GPU
queue's folders that are in (a stand-in Python records each call instead of merging)."""

import json
import os
import shutil
import subprocess
from pathlib import Path

from tests.experiments.drivers import fake_python

SCRIPT = Path(__file__).resolve().parents[2] / "experiments" / "results" / "minatar" / "merge.sh"


def run(tmp_path: Path, folders: list[str]) -> tuple[list[list[str]], str]:
    """merge.sh in a tree of its own holding ``folders`` (each with a table.md); the argument
    lists of its calls, and what it printed."""
    results = tmp_path / "experiments" / "results" / "minatar"
    results.mkdir(parents=True)
    shutil.copy(SCRIPT, results / "merge.sh")
    for name in folders:
        (results / name).mkdir()
        (results / name / "table.md").write_text("# a finished step\n")
    (results / "breakout_105").mkdir(exist_ok=True)  # a step still running: state, no table.md
    calls = tmp_path / "calls.jsonl"
    python = fake_python(tmp_path / "python", f"open({str(calls)!r}, 'a').write(__import__('json').dumps(args) + '\\n')\n")
    done = subprocess.run(["bash", str(results / "merge.sh")], check=True, capture_output=True, text=True,
                          env={**os.environ, "PYTHON": str(python)})
    return ([json.loads(line) for line in calls.read_text().splitlines()] if calls.exists() else []), done.stdout


def test_a_block_of_seeds_enters_with_both_its_folders_and_two_games_make_the_all_report(tmp_path):
    R = "experiments/results/minatar"
    calls, out = run(tmp_path, ["breakout_100", "breakout_shuffled_100", "breakout_shuffled_105", "seaquest_105",
                                "seaquest_shuffled_105", "asterix_100"])
    assert calls[0] == ["experiments/merge_results.py", f"{R}/breakout_100", "--ablations", f"{R}/breakout_shuffled_100",
                        "--out", f"{R}/breakout",
                        "--title", "MinAtar Breakout (20M env steps, not Atari): return of the final policy"]
    assert "breakout: seeds 105 wait for their other folder" in out  # its shuffled Φ alone: not in
    assert "asterix: seeds 100 wait" in out and "asterix: no block of seeds in yet" in out
    assert calls[1][:5] == ["experiments/merge_results.py", f"{R}/seaquest_105", "--ablations",
                            f"{R}/seaquest_shuffled_105", "--out"]
    assert calls[2] == ["experiments/merge_results.py", f"{R}/breakout_100", f"{R}/seaquest_105", "--ablations",
                        f"{R}/breakout_shuffled_100", f"{R}/seaquest_shuffled_105", "--out", f"{R}/all",
                        "--title", "MinAtar's games (20M env steps, not Atari): return of the final policy"]
    assert len(calls) == 3


def test_one_game_gets_its_report_alone_and_no_block_none(tmp_path):
    calls, _ = run(tmp_path / "one", ["space_invaders_100", "space_invaders_shuffled_100"])
    assert [c[-3] for c in calls] == ["experiments/results/minatar/space_invaders"]
    assert "MinAtar Space Invaders (20M" in calls[0][-1]
    assert run(tmp_path / "none", ["freeway_105"])[0] == []  # a block without its shuffled Φ is not in
