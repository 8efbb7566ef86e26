"""experiments/results/table3_v5/run.sh, the driver of issue 41's study: its parts run in order,
JOBS at a time, never one twice at once (a lock), finished ones skipped, unknown ones refused.
A stand-in for Python records what each study command would have run; nothing trains."""

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.experiments.drivers import copy_alone, fake_python

SCRIPT = Path(__file__).parents[2] / "experiments" / "results" / "table3_v5" / "run.sh"
PARTS = ["walker2d_reference", "halfcheetah_reference", "hopper_ours"]

pytestmark = pytest.mark.skipif(shutil.which("flock") is None or sys.platform != "linux", reason="needs flock (util-linux)")


@pytest.fixture
def driver(tmp_path):
    """run.sh copied alone into a folder (no committed state or tables beside it), and a fake
    PYTHON that logs each study's start and end (its --out) to events.log and sleeps a little."""
    here = copy_alone(SCRIPT, tmp_path / "table3_v5").parent
    events = tmp_path / "events.log"
    fake = fake_python(tmp_path / "python", f"""\
        part = args[args.index("--out") + 1].rsplit("/", 1)[-1]
        with open({str(events)!r}, "a") as f:
            f.write(f"start {{part}} {{'--resume' in args}}\\n")
        time.sleep(0.6)
        with open({str(events)!r}, "a") as f:
            f.write(f"end {{part}}\\n")
        """)

    def run(*parts, jobs=None):
        env = {**os.environ, "PYTHON": str(fake)}
        if jobs is not None:
            env["JOBS"] = str(jobs)
        out = subprocess.run(["bash", str(here / "run.sh"), str(tmp_path / "out"), *parts], env=env,
                             capture_output=True, text=True, timeout=60)
        lines = events.read_text().splitlines() if events.exists() else []
        events.unlink(missing_ok=True)
        return out, lines

    return run, tmp_path / "out"


def most_at_once(lines):
    running, most = 0, 0
    for line in lines:
        running += 1 if line.startswith("start") else -1
        most = max(most, running)
    return most


def test_one_part_after_another_by_default(driver):
    run, _ = driver
    out, lines = run(*PARTS)
    assert out.returncode == 0, out.stderr
    assert lines == [e for p in PARTS for e in (f"start {p} False", f"end {p}")]


def test_a_failed_part_stops_the_driver(driver, tmp_path):
    run, out_root = driver
    fake = tmp_path / "python"
    fake.write_text(fake.read_text() + "sys.exit(3 if part == %r else 0)\n" % PARTS[0])
    out, lines = run(*PARTS)
    assert out.returncode == 1 and "a part failed; starting no more" in out.stderr
    assert lines == [f"start {PARTS[0]} False", f"end {PARTS[0]}"]


def test_jobs_parts_at_a_time_in_order(driver):
    run, _ = driver
    out, lines = run(*PARTS, jobs=2)
    assert out.returncode == 0, out.stderr
    starts = [line.split()[1] for line in lines if line.startswith("start")]
    # the first two start together (in either order, as their processes come up), the third when one ends
    assert set(starts[:2]) == set(PARTS[:2]) and starts[2] == PARTS[2]
    assert lines.index(f"start {PARTS[2]} False") > min(lines.index(f"end {p}") for p in PARTS[:2])
    assert most_at_once(lines) == 2 and len(lines) == 6


def test_a_running_part_is_skipped_and_a_finished_one_done(driver):
    run, out_root = driver
    out_root.mkdir()
    (out_root / PARTS[1]).mkdir()
    (out_root / PARTS[1] / "table.md").write_text("done")
    (out_root / PARTS[2] / "checkpoints").mkdir(parents=True)  # an unfinished part resumes
    lock = out_root / f"{PARTS[0]}.lock"
    holder = subprocess.Popen(["flock", str(lock), "sleep", "30"])  # another driver running that part
    try:
        while not subprocess.run(["flock", "-n", str(lock), "true"]).returncode:  # until it holds the lock
            time.sleep(0.05)
        out, lines = run(*PARTS)
    finally:
        holder.kill()
    assert out.returncode == 0, out.stderr
    assert f"{PARTS[0]}: already running" in out.stdout and f"{PARTS[1]}: done" in out.stdout
    assert lines == [f"start {PARTS[2]} True", f"end {PARTS[2]}"]


def test_an_unknown_part_is_refused_before_any_runs(driver):
    run, _ = driver
    out, lines = run(PARTS[0], "walker2d_reference_typo")
    assert out.returncode == 2 and "unknown part walker2d_reference_typo" in out.stderr and lines == []
    assert "parts: hopper_reference_main hopper_reference_constant" in out.stderr  # the valid ones


def test_a_state_that_left_the_tree_is_taken_from_git_history(driver, tmp_path):
    """A part's state committed, then removed from the tree with its commit named in
    state/history.txt: the driver writes it back from git and unpacks it before the part starts.
    Negative control: a part not in the history starts from scratch."""
    run, out = driver
    here = tmp_path / "table3_v5"
    state_path = "experiments/results/table3_v5/state/walker2d_reference.tar.gz"
    repo = tmp_path / "repo"
    (repo / "experiments/results/table3_v5/state").mkdir(parents=True)
    git = lambda *a: subprocess.run(["git", "-C", str(repo), *a], check=True, capture_output=True, text=True).stdout
    git("init", "-q")
    (repo / state_path).write_bytes(b"the packed state")
    git("add", "."), git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "state")
    commit = git("rev-parse", "HEAD").strip()
    git("rm", "-q", state_path)
    (repo / "experiments/results/table3_v5/state").mkdir(parents=True, exist_ok=True)  # git rm took the empty folders
    shutil.copy(here / "run.sh", repo / "experiments/results/table3_v5/run.sh")
    (repo / "experiments/results/table3_v5/state/history.txt").write_text(f"{commit} {state_path}\n")
    shutil.rmtree(here)
    (tmp_path / "table3_v5").symlink_to(repo / "experiments/results/table3_v5")
    unpacked = tmp_path / "unpacked.log"
    fake = tmp_path / "python"
    fake.write_text(fake.read_text().replace("args = sys.argv[1:]\n", "args = sys.argv[1:]\n"
                    f"if args[:3] == ['-m', 'dcnjax.studies.archive', 'unpack']:\n"
                    f"    open({str(unpacked)!r}, 'a').write(open(args[3], 'rb').read().decode() + '\\n'); sys.exit(0)\n"))
    result, lines = run("walker2d_reference", "hopper_ours")
    assert result.returncode == 0, result.stderr
    assert unpacked.read_text().splitlines() == ["the packed state"]  # once: walker2d's, not hopper_ours'
    assert lines == ["start walker2d_reference False", "end walker2d_reference",
                     "start hopper_ours False", "end hopper_ours"]

