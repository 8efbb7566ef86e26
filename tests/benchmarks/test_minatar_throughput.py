"""benchmarks/minatar_throughput.py: its configs, the anchor's command line and log lines, and
(slow) a tiny run end to end that writes its section, a stand-in script playing the anchor (it
prints train.py's lines; the real one needs its own packages). No timing is asserted."""

import re
import sys
import textwrap

import pytest

from dcnjax.rl.config import PRESETS, replace
from dcnjax.shaping import ShapingConfig

pytest.importorskip("pgx")

BENCHMARK = "minatar_throughput"  # the module the `bench` fixture (conftest.py) imports

#: minatar_cpu at toy sizes: 4 envs × 8 steps, one epoch of 2 minibatches, a 16-node graph.
TINY = replace(PRESETS["minatar_cpu"], num_envs=4, unroll_length=8, num_minibatches=2, update_epochs=1, eval_envs=2,
               episode_length=50, shaping=ShapingConfig(graph_features="flattened", graph_nodes=16, dcn_steps=1))

#: Stands in for pgx's train.py: checks its arguments, prints its lines (one before the first update).
ANCHOR = textwrap.dedent("""
    import sys, time
    args = dict(a.split("=", 1) for a in sys.argv[1:])
    assert set(args) == {"env_name", "num_envs", "num_steps", "minibatch_size", "total_timesteps", "num_eval_envs", "seed"}, args
    batch = int(args["num_envs"]) * int(args["num_steps"])
    print("a line that is not a log line", flush=True)
    for i in range(int(args["total_timesteps"]) // batch + 1):
        time.sleep(0.05)
        print({"sec": 0.1 * i, f"{args['env_name']}/eval_R": 0.5 * i, "steps": i * batch}, flush=True)
""")


def test_the_base_config_is_the_presets_with_the_benchmarks_budget_and_no_evaluation(bench):
    base = bench.base_config(bench.Args(iterations=2))
    cpu = PRESETS["minatar_cpu"]
    assert base.num_iterations == 2 and base.eval_envs == 0 and base.env == "minatar-breakout"
    assert replace(base, total_steps=cpu.total_steps, eval_envs=cpu.eval_envs) == cpu  # nothing else
    runs = bench.planned_runs(bench.Args(seeds=3), base)
    assert list(runs) == ["PPO", "φ_DCN", "PPO, 3 seeds vmapped", "PPO, xla convolution", "PPO, 3 seeds vmapped, xla convolution",
                          "PPO, evaluated after every update (32 episodes, sampled)"]  # on a CPU, the matmuls by default
    assert runs["φ_DCN"][0].method == "dcn" and runs["PPO"][0].method == "none" and runs["PPO, 3 seeds vmapped"][1] == 3
    assert [conv for _, _, conv in runs.values()] == ["matmul", "matmul", "matmul", "xla", "xla", "matmul"]
    assert runs["PPO, 3 seeds vmapped, xla convolution"][:2] == runs["PPO, 3 seeds vmapped"][:2]
    assert list(bench.planned_runs(bench.Args(seeds=3, compare_conv=False, evaluation=False), base)) == [
        "PPO", "φ_DCN", "PPO, 3 seeds vmapped"]
    evaluated = runs["PPO, evaluated after every update (32 episodes, sampled)"][0]
    assert (evaluated.eval_envs, evaluated.eval_every, evaluated.eval_policy) == (32, 1, "sampled")
    for bad in (bench.Args(env="breakout"), bench.Args(seeds=0), bench.Args(repeats=0), bench.Args(anchor_script="x.py"),
                bench.Args(config=replace(TINY, eval_envs=0))):
        with pytest.raises(ValueError):
            bench.base_config(bad)


def test_the_anchor_runs_at_our_geometry_and_its_log_lines_are_read(bench):
    args = bench.Args(anchor_python="py", anchor_script="train.py")
    assert bench.anchor_command(args, bench.base_config(args)) == [
        "py", "train.py", "env_name=minatar-breakout", "num_envs=64", "num_steps=128", "minibatch_size=1024",
        "total_timesteps=327680", "num_eval_envs=32", "seed=0"]  # the brief's minatar_cpu: 40 updates
    assert bench.parse_log("{'sec': 14.2, 'minatar-breakout/eval_R': 0.28125, 'steps': 8192}") == {
        "steps": 8192, "eval_R": 0.28125, "sec": 14.2}
    for other in ("env_name='minatar-breakout' seed=0", "{'a': 1}", "{not python}", ""):
        assert bench.parse_log(other) is None


def test_a_bad_flag_is_refused_with_one_line(bench):
    with pytest.raises(SystemExit) as info:
        bench.main(bench.Args(env="pong", record=False))
    assert isinstance(info.value.code, str) and "\n" not in info.value.code and info.value.code.startswith("error: --env")


@pytest.mark.slow
def test_a_tiny_run_writes_its_section_with_positive_figures(bench, tmp_path, monkeypatch):
    monkeypatch.setattr(bench, "RESULTS", tmp_path / "RESULTS.md")
    script = tmp_path / "train.py"
    script.write_text(ANCHOR)
    args = bench.Args(iterations=1, seeds=2, repeats=1, evaluation=False, anchor_python=sys.executable,
                      anchor_script=str(script), anchor_updates=3, config=TINY)
    results = bench.main(args)
    text = (tmp_path / "RESULTS.md").read_text()
    assert text.count("## minatar_throughput.py — ") == 1 and "`train.py` (sha256 " in text
    assert "the matmul convolution (the default) over the xla, one seed: **" in text
    for row in ("PPO", "φ_DCN", "PPO, 2 seeds vmapped", "PPO, xla convolution", "PPO, 2 seeds vmapped, xla convolution"):
        rate = re.search(rf"^\| {re.escape(row)} \| [\d.]+ \| [\d.]+ \| [\d.]+ \| [\d.]+% \| ([\d,]+) \|", text, re.M)
        assert rate and int(rate.group(1).replace(",", "")) > 0, row
    for label in ("φ_DCN / PPO env steps/s", "2 vmapped PPO seeds over 2 one at a time",
                  "our PPO without evaluation over the anchor's updates and evaluations"):
        ratio = re.search(rf"{re.escape(label)}[^*]*\*\*([0-9.]+)×?\*\*", text)
        assert ratio and float(ratio.group(1)) > 0, label
    anchor = results["anchor"]
    assert anchor["updates"] == 3 and anchor["steps"] == 3 * 32 and anchor["final_eval_R"] == 1.5
    assert anchor["steps_per_s"] > 0 and anchor["startup_s"] > 0 and anchor["versions"]["python"]
    assert "| env_name=minatar-breakout num_envs=4 num_steps=8 minibatch_size=16 total_timesteps=96 num_eval_envs=2 seed=0 | " in text
