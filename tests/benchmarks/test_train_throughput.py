"""benchmarks/train_throughput.py: its configs (the shared base, each --ablations string of
config flags) and, end to end on the trivial env, the --shared comparison (slow)."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

from dcnjax.rl.config import PRESETS, replace
from dcnjax.studies import cli

BENCHMARK = "train_throughput"  # the module the `bench` fixture (conftest.py) imports


def test_the_base_config_has_the_benchmarks_env_and_budget(bench):
    base = bench.base_config(bench.Args(env="fast", iterations=4))
    assert base.env == "fast" and base.num_iterations == 4 and base.total_steps == 4 * base.batch_size
    cpu = PRESETS["cpu"]
    assert replace(base, env=cpu.env, total_steps=cpu.total_steps, eval_envs=cpu.eval_envs) == cpu  # nothing else
    assert base.eval_envs == 0  # the timed runs do not evaluate (one more run measures evaluation)
    with pytest.raises(ValueError, match="--repeats must be >= 1"):
        bench.base_config(bench.Args(repeats=0))


def test_an_ablation_is_a_string_of_config_flags_on_the_dcn_config(bench):
    base = bench.base_config(bench.Args(env="fast", iterations=4)).with_method("none")
    solve = bench.ablation_config(base, "--shaping.pagerank.solver solve")
    assert solve == replace(base, method="dcn", shaping={"pagerank": {"solver": "solve"}})
    several = bench.ablation_config(base, "--shaping.dcn-steps 1 --shaped-critic --total-steps 999999")
    assert several.shaping.dcn_steps == 1 and several.shaped_critic and several.method == "dcn"
    assert bench.ablation_config(base, "--shaping.shaped-critic") == replace(base, method="dcn", shaped_critic=True)  # its old name
    assert several.total_steps == base.total_steps  # the budget stays the benchmark's
    for bad in ("--shaping.pagerank.solver lu", "--momentum 0.9", "delta=1.0"):
        with pytest.raises(ValueError, match=r"--ablations .*: not a valid list of config flags"):
            bench.ablation_config(base, bad)


def test_a_bad_ablation_is_refused_with_one_line_before_compiling(bench, monkeypatch):
    def compile_all(*args, **kwargs):
        raise AssertionError("compiled despite bad input")

    monkeypatch.setattr(bench.compilation, "compile_all", compile_all)
    with pytest.raises(SystemExit) as info:
        bench.main(bench.Args(env="fast", ablations=("--delta 1.0", "--shaping.pagerank.mu two")))
    message = info.value.code
    assert isinstance(message, str) and "\n" not in message
    assert message.startswith("error: --ablations '--shaping.pagerank.mu two': not a valid list of config flags")


def test_ablations_come_from_the_command_line_one_string_each(bench):
    """Each --ablations="..." is one string of config flags; the flag repeats for more runs."""
    args = cli.parse(bench.Args, ["--ablations=--shaping.pagerank.solver solve",
                                  "--ablations=--shaping.dcn-steps 1 --shaped-critic"])
    assert args.ablations == ("--shaping.pagerank.solver solve", "--shaping.dcn-steps 1 --shaped-critic")
    base = bench.base_config(args)
    solve, short = (bench.ablation_config(base, a) for a in args.ablations)
    assert solve.shaping.pagerank.solver == "solve" and short.shaping.dcn_steps == 1 and short.shaped_critic
    assert base.shaping.pagerank.solver == "power" and solve.total_steps == base.total_steps


@pytest.mark.slow
def test_shared_program_is_timed_against_the_four_programs_it_replaces(tmp_path):
    """--shared end to end on the trivial env: the table holds the shared program's row and the
    ratio line, and nothing is written to RESULTS.md under --no-record."""
    script = Path(__file__).resolve().parents[2] / "benchmarks" / "train_throughput.py"
    proc = subprocess.run(
        [sys.executable, str(script), "--env", "fast", "--episode-length", "40", "--iterations", "3", "--seeds", "2",
         "--repeats", "1", "--shared", "--no-evaluation", "--no-record"],
        capture_output=True, text=True, timeout=900, cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "| none + gcn + dcn + none undelayed, 2 seeds each, one program |" in proc.stdout
    assert "| gcn, 2 seeds vmapped |" in proc.stdout and "| none, 2 seeds vmapped |" in proc.stdout
    ratio = re.search(r"in one shared program over their four programs .*?\*\*([0-9.]+)×\*\*", proc.stdout)
    assert ratio and float(ratio.group(1)) > 0
