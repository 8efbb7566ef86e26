"""benchmarks/program_memory.py: its configs, and a tiny MinAtar program pair compiled (not
run) whose section is written with the memory analysis' figures. No size is asserted beyond
their consistency: the bound on a rollout's values is tests/rl/test_policy.py's."""

import re

import pytest

from dcnjax.rl.config import PRESETS, replace
from dcnjax.shaping import ShapingConfig

pytest.importorskip("pgx")

BENCHMARK = "program_memory"

TINY = replace(PRESETS["minatar_cpu"], num_envs=4, unroll_length=8, num_minibatches=2, update_epochs=1,
               shaping=ShapingConfig(graph_features="flattened", graph_nodes=16, dcn_steps=1))


def test_each_method_has_its_config_at_the_benchmarks_budget_and_bad_flags_are_refused(bench):
    runs = bench.configs(bench.Args(methods=("none", "dcn"), iterations=3))
    assert [c.method for c in runs.values()] == ["none", "dcn"]
    for cfg in runs.values():
        assert cfg.num_iterations == 3 and cfg.eval_envs == 0 and cfg.env == "minatar-breakout"
        assert (cfg.num_envs, cfg.unroll_length) == (PRESETS["minatar"].num_envs, PRESETS["minatar"].unroll_length)
    for bad in (bench.Args(seeds=0), bench.Args(iterations=0), bench.Args(methods=()), bench.Args(methods=("ppo",))):
        with pytest.raises(ValueError):
            bench.configs(bad)
    with pytest.raises(SystemExit) as info:
        bench.main(bench.Args(methods=("ppo",), record=False))
    assert isinstance(info.value.code, str) and info.value.code.startswith("error: --methods")


def test_a_tiny_pair_of_programs_is_compiled_and_its_section_written(bench, tmp_path, monkeypatch):
    monkeypatch.setattr(bench, "RESULTS", tmp_path / "RESULTS.md")
    rows = bench.main(bench.Args(seeds=2, config=TINY))
    for row in rows.values():
        assert row["temp"] > 0 and row["argument"] > 0 and 0 < row["total"] <= row["argument"] + row["output"] + row["temp"]
    assert rows["dcn"]["total"] > rows["none"]["total"]  # the graph and its network come on top of PPO's
    text = (tmp_path / "RESULTS.md").read_text()
    assert text.count("## program_memory.py — ") == 1 and "compiled for 1 update(s), not run" in text
    assert re.search(r"^\| none, 2 seeds \| [\d.]+ \| [\d.]+ \| [\d.]+ \| [\d.]+ \| [\d.]+ \| \d+ \|$", text, re.M)
