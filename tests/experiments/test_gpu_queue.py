"""experiments/gpu_queue.py on the CPU with a tiny queue in a scratch repository: a benchmark
step's section and a study sliced over two calls (stopped at a checkpoint by --stop-after-s, its
state committed, continued with --resume to the end), each collected and counted done only once
committed; a step that does not fit the budget is not started."""

import importlib
import json
import subprocess
import sys
from pathlib import Path

import pytest
import tyro

from dcnjax.studies import atari as atari_study, cli, mujoco as study, records as records_lib

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "experiments"))
import gpu_queue  # noqa: E402

BENCHMARK = ("-c", "open('benchmarks/RESULTS.md', 'a').write('\\n## tiny.py\\n\\n| figure |\\n|---|\\n| 42 |\\n')")
STUDY = (str(ROOT / "experiments" / "mujoco_delayed.py"), "--envs", "fast", "--methods", "dcn", "--seeds", "1",
         "--total-steps", str(6 * 768), "--episode-length", "40", "--delay", "5", "--checkpoint-every", "1",
         "--no-progress", "--out", "{out}")
STEPS = (
    gpu_queue.Step("tiny_benchmark", "a section of RESULTS.md", "benchmark", BENCHMARK, "benchmarks/RESULTS.md", 4),
    gpu_queue.Step("tiny_study", "a study in two slices", "study", STUDY, "experiments/results/tiny"),
    gpu_queue.Step("too_long", "never started: longer than any budget here", "records",
                   ("-c", "raise SystemExit('must not run')"), "benchmarks/results/too_long.jsonl", 10**6),
)


def git(repo: Path, *args: str) -> str:
    return subprocess.run(["git", "-C", str(repo), *args], check=True, capture_output=True, text=True).stdout


def commit_all(repo: Path, message: str) -> None:
    git(repo, "add", "-A")
    git(repo, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", message)


def states(repo: Path) -> list[str]:
    return [gpu_queue.state_of(step, repo) for step in STEPS]


@pytest.fixture()
def repo(tmp_path):
    repo = tmp_path / "repo"
    (repo / "benchmarks").mkdir(parents=True)
    (repo / "benchmarks" / "RESULTS.md").write_text("# Results\n")
    git(repo, "init", "-q")
    commit_all(repo, "start")
    return repo


def test_a_tiny_queue_runs_slices_and_collects_what_came_back(repo, tmp_path, monkeypatch, capsys):
    assert states(repo) == ["to do", "to do", "to do"]
    # First call: the benchmark (4 s estimated + 295 s margin fits the 300 s), then the study's
    # first slice. With 295 of the 300 s kept back for packing, the study is told to stop after
    # 5 s: it stops at the first checkpoint past that, at least one chunk in and (6 chunks in all)
    # short of the end. How many chunks fit in 5 s depends on the machine, so the resumed
    # iteration is checked as a range below.
    monkeypatch.setattr(gpu_queue, "MARGIN_S", 295.0)
    first = tmp_path / "first"
    reports = gpu_queue.run_next(STEPS, repo, first, count=3, budget_s=300, min_slice_s=1)
    assert [(r["step"], r["status"], r["finished"]) for r in reports] == [("tiny_benchmark", 0, True), ("tiny_study", 0, False)]
    assert "--stop-after-s" in reports[1]["argv"] and "--resume" not in reports[1]["argv"]
    assert sorted(p.name for p in first.iterdir()) == ["tiny_benchmark.tar.gz", "tiny_study.tar.gz"]
    assert (repo / "benchmarks" / "RESULTS.md").read_text() == "# Results\n"  # the tree is left as it came
    assert "rerun with --resume to continue" in capsys.readouterr().out  # the study's own message, from its log

    changed = gpu_queue.collect(STEPS, first, repo)
    assert changed == ["benchmarks/RESULTS.md", "experiments/gpu_queue_state/tiny_study.tar.gz"]
    results_md = (repo / "benchmarks" / "RESULTS.md").read_text()
    assert results_md.startswith("# Results\n") and "<!-- gpu_queue step: tiny_benchmark -->\n## tiny.py" in results_md
    assert states(repo) == ["to do", "to do", "to do"]  # nothing is done until it is committed
    commit_all(repo, "first slot")
    assert states(repo) == ["done", "in progress", "to do"]

    # Second call: the study continues from its committed state and finishes; the benchmark is
    # not run again, and the step longer than the budget is not started.
    monkeypatch.setattr(gpu_queue, "MARGIN_S", 20.0)
    second = tmp_path / "second"
    reports = gpu_queue.run_next(STEPS, repo, second, count=3, budget_s=600, min_slice_s=1)
    assert [(r["step"], r["finished"]) for r in reports] == [("tiny_study", True)] and "--resume" in reports[0]["argv"]
    assert "stopping: too_long needs" in capsys.readouterr().out
    assert gpu_queue.collect(STEPS, second, repo) == ["experiments/gpu_queue_state/tiny_study.tar.gz",
                                                      "experiments/results/tiny"]
    lands = repo / "experiments" / "results" / "tiny"
    assert not (repo / gpu_queue.STATE / "tiny_study.tar.gz").exists() and not (lands / "checkpoints").exists()
    assert {"results.jsonl.xz", "table.md", "study.json", "step.log"} <= {p.name for p in lands.iterdir()}  # records compressed
    (record,) = records_lib.read_records(lands / "results.jsonl")
    assert 1 <= record["timing"]["resumed_at_iteration"] < 6 and len(record["true_returns"]) == 6
    commit_all(repo, "second slot")
    assert states(repo) == ["done", "done", "to do"]
    assert gpu_queue.run_next(STEPS[:2], repo, tmp_path / "third", count=3, budget_s=600, min_slice_s=1) == []
    # A copy of the checkout without its git folder (as a GPU machine may get it) reads its files.
    copy = tmp_path / "copy"
    subprocess.run(["cp", "-r", str(repo), str(copy)], check=True)
    subprocess.run(["rm", "-rf", str(copy / ".git")], check=True)
    assert states(copy) == ["done", "done", "to do"]


def check_flags(step: gpu_queue.Step) -> None:
    """Parse a step's flags as its script does (and, for a study, check every run's config),
    compiling nothing."""
    script, argv = step.argv[0], step.command("/tmp/unused")[1:]
    assert (ROOT / script).is_file(), script
    if script == "experiments/mujoco_delayed.py":
        study.check_flags(cli.parse(study.StudyArgs, argv))
    elif script == "experiments/atari.py":
        atari_study.check_flags(cli.parse(atari_study.AtariArgs, argv))
    else:
        sys.path.insert(0, str(ROOT / "benchmarks"))
        try:
            args_type = importlib.import_module(f"benchmarks.{Path(script).stem}").Args
        finally:
            sys.path.remove(str(ROOT / "benchmarks"))
        cli.parse(args_type, argv) if "config" in args_type.__dataclass_fields__ else tyro.cli(args_type, args=argv)


def test_the_committed_queue_lists_and_prints_every_step():
    names = [s.name for s in gpu_queue.STEPS]
    assert len(set(names)) == len(names) and names[0] == "throughput_paper_hopper"
    assert {f"table3_{e}{arm}" for e in gpu_queue.TABLE3_ENVS for arm in ("", "_constant", "_shuffled", "_reference")} <= set(names)
    reference = {s.name: s for s in gpu_queue.STEPS}["table3_hopper_reference"].argv  # the block's six arms, one program
    assert {"--undelayed-ppo", "--constant-phi", "--ppo-gae-lambdas", "--share-programs"} <= set(reference)
    assert all(s.estimate_s and s.estimate_s < 540 for s in gpu_queue.STEPS if s.kind != "study")  # each fits a slot
    assert len({s.lands for s in gpu_queue.STEPS if s.kind != "benchmark"}) == sum(s.kind != "benchmark" for s in gpu_queue.STEPS)
    for step in gpu_queue.STEPS:  # every command is one of our scripts, and its flags are valid
        check_flags(step)
    printed = gpu_queue.print_commands(gpu_queue.STEPS).splitlines()
    assert len(printed) == len(gpu_queue.STEPS) and not any("{out}" in line for line in printed)
    assert printed[1].endswith("--share-programs --out experiments/results/table3/hopper")
    assert any(line.endswith("--out benchmarks/results/brax_ppo_parity/halfcheetah/brax_1.jsonl") for line in printed)
    listed = gpu_queue.list_steps(gpu_queue.STEPS, ROOT)
    assert listed.count("\n    ") == len(gpu_queue.STEPS)
    # Each step's line says what is committed of it: done exactly where its result is (a fact of
    # the repository that changes as the queue runs, so read here, not written into the test).
    heads = listed.split("\n")[::2]
    assert [f"[{gpu_queue.state_of(s, ROOT)}] {s.name} " in line for s, line in zip(gpu_queue.STEPS, heads)] == [True] * len(heads)
    assert {gpu_queue.state_of(s, ROOT) for s in gpu_queue.STEPS} >= {"done", "to do"}
    json.dumps([step.argv for step in gpu_queue.STEPS])  # plain strings all


def test_a_copy_sent_to_a_gpu_machine_reads_its_files_not_a_stale_git(repo):
    """On the device the tree is fresh but a .git left by an earlier copy may be stale: --next
    reads the files as they are; here (--list, --collect) what is committed counts."""
    (repo / "note.md").write_text("old")
    commit_all(repo, "old")
    (repo / "note.md").write_text("new")  # as a fresh copy over a stale .git
    assert gpu_queue.committed(repo, "note.md") == b"old"
    with gpu_queue.reading_tree():
        assert gpu_queue.committed(repo, "note.md") == b"new"
    assert gpu_queue.committed(repo, "note.md") == b"old"
