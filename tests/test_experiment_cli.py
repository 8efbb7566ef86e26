"""The main job's command line at a reduced budget: its three output files, and its refusals."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from dcnjax import diagnostics
from dcnjax.config import preset

BATCHES = 8
BUDGET = BATCHES * preset("cpu").batch_size  # the default preset's batch, eight times

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "experiments" / "mujoco_delayed.py"


def run_cli(*args, timeout=900):
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT)


def test_default_run_at_reduced_budget_writes_results_table_and_curves(tmp_path):
    out = tmp_path / "study"
    proc = run_cli("--total-steps", str(BUDGET), "--seeds", "2", "--out", str(out), "--no-progress")
    assert proc.returncode == 0, proc.stderr[-3000:]
    records = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    head = shutil.which("git") and subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "--short=12", "HEAD"], capture_output=True, text=True).stdout.strip()
    assert sorted((r["env"], r["method"], r["seed"]) for r in records) == sorted(
        ("hopper", m, s) for m in ("none", "gcn", "dcn") for s in (100, 101)
    )
    for r in records:
        assert r["budget"] == BUDGET and r["env_steps"][-1] == BUDGET
        assert len(r["true_returns"]) == len(r["env_steps"]) == BATCHES  # the first a warm-up
        assert r["final_return"] == pytest.approx(r["final_return"])  # finite
        assert r["config"]["shaping"] == r["method"] and r["config"]["delay"] == 20
        assert r["timing"]["compile_s"] > 0 and r["timing"]["steps_per_s"] > 0
        assert r["versions"]["jax"] and r["device"].startswith("cpu")
        assert not head or r["commit"].split("+")[0] == head  # the source that produced the record
        assert 0 < r["timing"]["program_bytes"] < 2**30
        assert "mujoco_delayed.py" in r["command"]
    table = (out / "table.md").read_text()
    for word in ("hopper", "PPO mean", "φ_GCN IQM", "φ_DCN mean", f"{BUDGET:,}"):
        assert word in table
    assert table.count("[") >= 6  # a CI for each cell
    # The shaping diagnostics: in every record, and a table of them (shaping methods only).
    for r in records:
        assert set(r["diagnostics"]) == set(diagnostics.NAMES)
        assert set(diagnostics.NAMES) <= set(r["metrics"])
    diagnostic_rows = [line for line in table.splitlines() if line.startswith("| hopper | φ_")]
    assert len(diagnostic_rows) == 2 and "| hopper | PPO |" not in table
    assert "shaping_to_reward_std" in table and "potential_return_spearman" in table
    printed = [line for line in proc.stdout.splitlines() if line.startswith("| hopper |")]
    assert len(printed) == 3 and sum(line.startswith("| hopper | φ_") for line in printed) == 2  # both tables
    assert (out / "diagnostics.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    png = (out / "curves.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000

    # Rerunning into the same folder is refused, and nothing is overwritten.
    before = (out / "results.jsonl").read_bytes()
    again = run_cli("--total-steps", str(BUDGET), "--seeds", "1", "--out", str(out))
    assert again.returncode != 0 and "already holds a study" in again.stderr
    assert (out / "results.jsonl").read_bytes() == before


@pytest.mark.parametrize("args, message", [
    (["--envs", "pong"], "unknown environment 'pong'"),
    (["--total-steps", "10"], "less than one iteration"),
    (["--seeds", "0"], "--seeds must be >= 1"),
    (["--preset", "gpu"], "unknown preset"),
])
def test_bad_flags_fail_fast_with_one_line(tmp_path, args, message):
    proc = run_cli(*args, "--out", str(tmp_path / "x"), timeout=120)
    assert proc.returncode != 0
    assert message in proc.stderr
    assert not (tmp_path / "x").exists()


def test_shaping_signal_script_tabulates_each_variants_diagnostics(tmp_path):
    script = ROOT / "experiments" / "shaping_signal.py"
    out = tmp_path / "signal"
    args = ["--env", "corridor", "--variants", "first release", "shuffled Φ", "--seeds", "2",
            "--total-steps", str(4 * preset("cpu").batch_size), "--out", str(out)]
    proc = subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    records = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert [(r["variant"], r["seed"]) for r in records] == [("first release", 0), ("first release", 1),
                                                           ("shuffled Φ", 0), ("shuffled Φ", 1)]
    assert records[0]["config"]["normalize_rewards"] is False and records[2]["config"]["potential_control"] == "shuffled"
    for r in records:
        assert set(r["diagnostics"]) == set(diagnostics.NAMES) and len(r["metrics"]["true_return"]) == 4
    table = (out / "table.md").read_text()
    assert "| first release | φ_DCN |" in table and "| shuffled Φ | φ_DCN |" in table and "final true return" in table
    bad = subprocess.run([sys.executable, str(script), "--variants", "nope", "--out", str(tmp_path / "x")],
                         capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert bad.returncode != 0 and "unknown variant" in bad.stderr and not (tmp_path / "x").exists()
