"""experiments/compare_runs.py: two studies' results compared, the exit status says whether
they differ (slow: the script in a subprocess)."""

import subprocess
import sys
from pathlib import Path

import pytest

from dcnjax.studies import records as records_lib

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "experiments" / "compare_runs.py"


def record(seed, final_return=1.0):
    return {"env": "fast", "method": "dcn", "seed": seed, "config": {"delay": 5}, "final_return": final_return, "diagnostics": {},
            "true_returns": [1.0], "delayed_returns": [1.0], "env_steps": [8], "metrics": {"wall_time_s": [seed]}}


def compare(*args):
    return subprocess.run([sys.executable, str(SCRIPT), *map(str, args)], capture_output=True, text=True, timeout=120, cwd=ROOT)


@pytest.mark.slow
def test_compare_runs_exits_1_on_a_difference_and_0_without(tmp_path):
    before, after = tmp_path / "before.jsonl", tmp_path / "after.jsonl"
    records_lib.append_records(before, [record(0), record(1)])
    records_lib.append_records(after, [record(1), record(0, final_return=1.0 + 1e-9)])
    differ = compare(before, after)
    assert differ.returncode == 1, differ.stderr[-2000:]
    assert differ.stdout.splitlines() == ["('fast', 'dcn', 5, 0) final_return: differs", "2 runs compared: 1 differences"]
    close = compare(before, after, "--rtol", "1e-6")
    assert close.returncode == 0 and close.stdout.strip() == "2 runs compared: all equal to rtol 1e-06"
    same = compare(before, before)
    assert same.returncode == 0 and same.stdout.strip() == "2 runs compared: all bit-identical"


@pytest.mark.slow
def test_final_records_alone_stop_with_the_command_that_restores_the_full_ones(tmp_path):
    path = tmp_path / "results.jsonl"
    records_lib.append_records(path, [record(0)])
    records_lib.write_final(path)
    path.unlink()  # the full records moved out of the tree, their final ones left
    stopped = compare(path, path)
    assert stopped.returncode == 1 and "Traceback" not in stopped.stderr
    assert stopped.stderr.strip().endswith("get the full records back with: python -m dcnjax.studies.archive restore")
