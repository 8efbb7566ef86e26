"""experiments/results/minatar_cpu/run.sh, the driver of issue 52's CPU pass: its four parts in
order, each with its arms' flags, a finished one skipped, a checkpointed one resumed, an unknown
one refused before any runs. A stand-in for Python records each study command; nothing trains."""

import os
import subprocess
from pathlib import Path

import pytest

from tests.experiments.drivers import copy_alone, fake_python

SCRIPT = Path(__file__).parents[2] / "experiments" / "results" / "minatar_cpu" / "run.sh"
PARTS = ["breakout", "breakout_shuffled", "seaquest", "seaquest_shuffled"]


@pytest.fixture
def driver(tmp_path):
    """run.sh copied alone into a folder (no committed results beside it), and a fake PYTHON
    that logs each study command's part, arms and --resume to events.log."""
    here = copy_alone(SCRIPT, tmp_path / "minatar_cpu").parent
    events = tmp_path / "events.log"
    fake = fake_python(tmp_path / "python", f"""\
        part = args[args.index("--out") + 1].rsplit("/", 1)[-1]
        env = args[args.index("--envs") + 1]
        methods = []
        for a in args[args.index("--methods") + 1:]:
            if a.startswith("-"):
                break
            methods.append(a)
        with open({str(events)!r}, "a") as f:
            f.write(" ".join([part, env, args[args.index("--preset") + 1], args[args.index("--seed-start") + 1],
                              "+".join(methods), "constant" if "--constant-phi" in args else "",
                              "shuffled" if "shuffled" in args else "", str("--resume" in args)]) + "\\n")
        """)

    def run(*parts):
        out = subprocess.run(["bash", str(here / "run.sh"), str(tmp_path / "out"), *parts],
                             env={**os.environ, "PYTHON": str(fake)}, capture_output=True, text=True, timeout=60)
        lines = events.read_text().splitlines() if events.exists() else []
        events.unlink(missing_ok=True)
        return out, lines

    return run, tmp_path / "out"


def test_the_four_parts_in_order_with_their_arms(driver):
    run, _ = driver
    out, lines = run()
    assert out.returncode == 0, out.stderr
    assert lines == ["breakout minatar-breakout minatar_cpu 100 none+gcn+dcn constant  False",
                     "breakout_shuffled minatar-breakout minatar_cpu 100 dcn  shuffled False",
                     "seaquest minatar-seaquest minatar_cpu 100 none+gcn+dcn constant  False",
                     "seaquest_shuffled minatar-seaquest minatar_cpu 100 dcn  shuffled False"]


def test_a_finished_part_is_skipped_a_checkpointed_one_resumed_an_unknown_one_refused(driver):
    run, out_root = driver
    (out_root / "breakout").mkdir(parents=True)
    (out_root / "breakout" / "table.md").write_text("done")
    (out_root / "seaquest" / "checkpoints").mkdir(parents=True)
    out, lines = run("breakout", "seaquest")
    assert out.returncode == 0, out.stderr
    assert "breakout: done" in out.stdout and [line.split()[0] for line in lines] == ["seaquest"]
    assert lines[0].endswith("True")
    out, lines = run("breakout_shuffled", "pong")
    assert out.returncode == 2 and "unknown part pong" in out.stderr and lines == []
