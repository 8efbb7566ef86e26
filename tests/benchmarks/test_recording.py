"""The benchmarks' record (benchmarks/recording.py): each table under a heading with the exact
command, the recorded variables included and quoted so that a shell reruns it."""

import re
import shlex
import sys

from benchmarks import recording
from dcnjax.studies import provenance


def test_benchmark_records_name_the_variables_they_ran_under(tmp_path, monkeypatch):
    """A figure measured under JAX_DEFAULT_MATMUL_PRECISION=highest must say so in its command."""
    path = tmp_path / "RESULTS.md"
    for name in provenance.RECORDED_VARIABLES:  # the test run's own XLA_FLAGS (conftest.py) too
        monkeypatch.delenv(name, raising=False)
    recording.record_benchmark(path, "bench.py", "plain run", "| a |")
    monkeypatch.setenv("JAX_DEFAULT_MATMUL_PRECISION", "highest")
    recording.record_benchmark(path, "bench.py", "precise run", "| b |")
    plain, precise = path.read_text().split("## bench.py")[1:]
    assert "JAX_DEFAULT_MATMUL_PRECISION" not in plain and "| a |" in plain and "plain run" in plain
    assert "Command: `JAX_DEFAULT_MATMUL_PRECISION=highest python " in precise and "| b |" in precise
    assert provenance.environment_info()["variables"] == {"JAX_DEFAULT_MATMUL_PRECISION": "highest"}


def test_benchmark_records_quote_their_command_so_a_shell_reruns_it(tmp_path, monkeypatch):
    argv = ["benchmarks/bench.py", "--ablations", "--shaping.delta 1.0 --shaping.pagerank.mu 0.05",
            "--shaping.dcn-steps 1"]
    monkeypatch.setattr(sys, "argv", argv)
    for name in provenance.RECORDED_VARIABLES:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("XLA_FLAGS", "--xla_a=1 --xla_b=2")
    recording.record_benchmark(tmp_path / "RESULTS.md", "bench.py", "run", "| a |")
    command = re.search(r"Command: `(.*)`", (tmp_path / "RESULTS.md").read_text()).group(1)
    assert shlex.split(command) == ["XLA_FLAGS=--xla_a=1 --xla_b=2", "python", *argv]
    assert shlex.split(command.replace("'", "")) != ["XLA_FLAGS=--xla_a=1 --xla_b=2", "python", *argv]  # the quotes matter


def test_without_append_the_table_is_only_printed(tmp_path, capsys):
    path = tmp_path / "RESULTS.md"
    recording.record_benchmark(path, "bench.py", "run", "| only printed |", append=False)
    assert "| only printed |" in capsys.readouterr().out and not path.exists()
