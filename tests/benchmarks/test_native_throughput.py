"""benchmarks/native_throughput.py: its pairs and configs, the runs it plans, the bare EnvPool
and host-step loops, and (slow) a tiny run end to end, Brax's trivial env standing for the MJX
side (an MJX MuJoCo program compiles for minutes on a CPU). No timing is asserted."""

import math
import re

import numpy as np
import pytest

from dcnjax.rl.config import PRESETS, replace

pytest.importorskip("envpool")

BENCHMARK = "native_throughput"  # the module the `bench` fixture (conftest.py) imports

#: The paper preset at toy sizes: 2 envs × 8 steps a seed, one epoch of 2 minibatches.
TINY = replace(PRESETS["paper"], num_envs=2, unroll_length=8, num_minibatches=2, update_epochs=1,
               policy_hidden=(8,), value_hidden=(8,))


def test_a_pair_is_a_gymnasium_task_and_its_mjx_port(bench):
    assert bench.pair_of("Hopper-v5") == bench.pair_of("hopper") == ("hopper", "Hopper-v5")
    assert bench.pair_of("HalfCheetah-v5") == ("halfcheetah", "HalfCheetah-v5")
    assert bench.pair_of("fast=Walker2d-v5") == ("fast", "Walker2d-v5")
    for bad in ("Hopper-v4", "pong", "fast=hopper", "nope=Hopper-v5"):
        with pytest.raises(ValueError, match="--pairs"):
            bench.pair_of(bad)


def test_the_configs_are_the_paper_presets_with_eval_off_and_a_budget_for_every_call(bench):
    args = bench.Args(iterations=4, repeats=3)
    base = bench.base_config(args)
    assert (base.num_envs, base.unroll_length, base.eval_envs) == (16, 128, 0)
    assert base.num_iterations == 4 * (3 + 1)  # the untimed call and the three timed ones
    assert replace(base, total_steps=PRESETS["paper"].total_steps, eval_envs=PRESETS["paper"].eval_envs) == PRESETS["paper"]
    ref = bench.reference_config(base, args)
    assert (ref.env, ref.method, ref.num_envs, ref.unroll_length) == ("Hopper-v5", "none", 1, 2048)
    assert ref.batch_size == base.batch_size and ref.num_iterations == base.num_iterations
    for bad in (bench.Args(seeds=0), bench.Args(repeats=0), bench.Args(methods=("ppo",)), bench.Args(pairs=("pong",)),
                bench.Args(reference_task="hopper")):
        with pytest.raises(ValueError):
            bench.base_config(bad)


def test_a_bad_flag_is_refused_with_one_line(bench):
    with pytest.raises(SystemExit) as info:
        bench.main(bench.Args(pairs=("Hopper-v4",), record=False))
    assert isinstance(info.value.code, str) and "\n" not in info.value.code and info.value.code.startswith("error: --pairs")


def test_the_plan_times_every_pair_both_ways_with_its_bare_envs_and_breakdown(bench):
    args = bench.Args()
    makers, rows, reference, geometries = bench.plan(args, bench.base_config(args))  # builds nothing
    assert [(mjx, task, method) for mjx, task, method, *_ in rows] == [
        (mjx, task, m) for mjx, task in (("hopper", "Hopper-v5"), ("halfcheetah", "HalfCheetah-v5"),
                                         ("walker2d", "Walker2d-v5")) for m in ("none", "dcn")]
    for *_, mjx_run, native_run, bare in rows:
        assert {mjx_run, native_run, bare} <= set(makers) and "5 seeds × 16 envs × 128 steps" in native_run
        assert bare.endswith("1 pool × 80 envs")
    names = list(makers)
    assert names.index(rows[0][3]) + 1 == names.index(rows[0][4])  # MJX and EnvPool alternate, pair by pair
    assert reference.seeds == 10 and reference.ppo in makers and reference.bare_one.endswith("1 pool × 10 envs")
    assert reference.bare_pools.endswith("10 pools × 1 env")
    assert len(geometries) == 4 and all({g.host, g.host_by_seed, g.rollout, g.bare_pools} <= set(makers) for g in geometries)
    assert all(g.dcn in makers for g in geometries[:3]) and geometries[3].dcn is None


def test_the_bare_and_host_loops_give_finite_positive_rates(bench):
    cfg = replace(TINY, env="Hopper-v5")
    runs = {"bare": bench.BarePools("Hopper-v5", 2, 2, 8), "one": bench.BarePools("Hopper-v5", 4, 1, 8),
            "host": bench.HostSteps(cfg, 2, 8), "by_seed": bench.HostSteps(cfg, 2, 8, by_seed=True)}
    whole, by_seed = (runs[name].env.pool.envs[0].shared.env for name in ("host", "by_seed"))  # each one pool
    try:
        results = bench.measure(runs, repeats=2, log=lambda *a, **k: None)
    finally:
        for run in runs.values():
            run.close()
    assert runs["bare"].steps == runs["one"].steps == runs["host"].steps == runs["by_seed"].steps == 2 * 2 * 8
    assert runs["host"].env.pool.steps == [8 * 3] * 2  # an untimed call and 2 timed ones
    # the same envs, the same actions: the two ways of stepping left them in the same state
    np.testing.assert_array_equal(whole.info["elapsed_step"], by_seed.info["elapsed_step"])
    np.testing.assert_array_equal(whole.delayed.accumulated, by_seed.delayed.accumulated)
    np.testing.assert_array_equal(whole.sent, by_seed.sent)
    for r in results.values():
        assert r["compile_s"] is None and r["first_s"] > 0 and r["run_s"] > 0 and math.isfinite(r["steps_per_s"]) and r["steps_per_s"] > 0


@pytest.mark.slow
def test_a_tiny_run_prints_every_table_and_records_nothing(bench, capsys, tmp_path, monkeypatch):
    monkeypatch.setattr(bench, "RESULTS", tmp_path / "RESULTS.md")
    args = bench.Args(pairs=("fast=Hopper-v5",), methods=("none",), seeds=1, iterations=1, repeats=1, reference_seeds=2,
                      record=False, config=TINY)
    results = bench.main(args)
    out = capsys.readouterr().out
    # 2 trainers, the reference, 2 rollouts, 2 host loops and the reference's seed by seed, 2 bare layouts (one shared)
    assert len(results) == 10
    for r in results.values():
        assert all(math.isfinite(r[k]) and r[k] > 0 for k in ("first_s", "run_s", "steps_per_s"))
    ratio = re.search(r"\| fast \| Hopper-v5 \| none \| [\d,]+ \| [\d,]+ \| \*\*([0-9.]+)\*\* \| ([0-9.]+) \|", out)
    assert ratio and float(ratio.group(1)) > 0 and float(ratio.group(2)) > 0
    reference = re.search(r"reference geometry \(Hopper-v5, PPO, 2 seeds × 1 env × 16 steps a batch\).*\*\*([0-9.]+)\*\*", out)
    assert reference and float(reference.group(1)) > 0
    assert "| ms per iteration | Hopper-v5, 1 seed × 2 envs | Hopper-v5 reference, 2 seeds × 1 env |" in out
    for row in ("bare EnvPool physics, one pool, as the trainer's", "host side of the steps", "rollout program",
                "host side, seed by seed", "→ what stepping the pool whole saves",
                "whole iteration, PPO", "→ callback + policy (rollout − host side)", "→ PPO's update"):
        assert f"| {row}" in out
    assert "| rollout only Hopper-v5, 1 seed × 2 envs × 8 steps |" in out
    assert not (tmp_path / "RESULTS.md").exists()
