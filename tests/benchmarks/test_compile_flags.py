"""benchmarks/compile_flags.py: the flags it measures by default are the test run's, and a tiny
measurement end to end (figures positive; a bad flag refused). No timing is asserted."""

import json
import os

import pytest

from tests import conftest

BENCHMARK = "compile_flags"  # the module the `bench` fixture (conftest.py) imports


def test_the_benchmark_measures_the_flags_the_tests_run_under(bench):
    assert bench.FLAGS_OF_THE_TESTS == conftest.TEST_XLA_FLAGS
    assert bench.Args().flags == ("", conftest.TEST_XLA_FLAGS)  # the defaults first: the baseline
    assert bench.program_config("plumbing") == conftest.FAST  # the trainer the plumbing tests compile


def test_the_test_run_sets_its_flags_unless_told_otherwise(monkeypatch):
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    conftest.compile_cheaply()
    assert os.environ["XLA_FLAGS"] == conftest.TEST_XLA_FLAGS
    monkeypatch.setenv("XLA_FLAGS", "")  # a user's choice (here XLA's defaults) is kept
    conftest.compile_cheaply()
    assert os.environ["XLA_FLAGS"] == ""
    # A flag this jaxlib does not know would abort every process: tried first, and then left unset.
    monkeypatch.delenv("XLA_FLAGS")
    monkeypatch.setattr(conftest, "TEST_XLA_FLAGS", "--xla_no_such_flag=1")
    conftest.compile_cheaply()
    assert "XLA_FLAGS" not in os.environ


def test_bad_arguments_are_refused_before_measuring(bench):
    with pytest.raises(SystemExit, match="--programs"):
        bench.main(bench.Args(programs=("atari",), record=False))


@pytest.mark.slow
def test_one_program_measured_in_a_child_process(bench, capsys):
    figures = bench.measure("plumbing", os.environ.get("XLA_FLAGS", ""), repeats=1)
    assert figures["compile_cpu_s"] > 0 and figures["run_cpu_s"] > 0 and figures["env_steps"] == 8 * 16 * 6
    with pytest.raises(SystemExit, match="the child failed"):
        bench.measure("plumbing", "--xla_no_such_flag=1", repeats=1)  # XLA aborts on a flag it does not know
