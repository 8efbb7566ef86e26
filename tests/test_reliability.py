"""Reliability: NaN/inf guards, checkpoint and exact resume, bad input, output safety."""

import dataclasses
import json
import os
import re
import shlex
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import Wrapper
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from benchmarks import recording
from dcnjax import checkpoint, envs, health, ppo, provenance, runs
from dcnjax import records as records_lib
from dcnjax.config import TrainConfig
from test_trainer import FAST

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "experiments" / "mujoco_delayed.py"
POISON_STEP = 3 * FAST.unroll_length + 5  # an env step inside iteration 3 (of 0–5)


class Poison(Wrapper):
    """Makes one field NaN in every env at one global step (a counter that survives resets)."""

    def __init__(self, env, at: int, field: str):
        super().__init__(env)
        self.at, self.field = at, field

    def reset(self, rng):
        state = self.env.reset(rng)
        return state.replace(info={**state.info, "poison_t": jnp.zeros(())})

    def step(self, state, action):
        t = state.info["poison_t"] + 1
        out = self.env.step(state, action)
        bad = t == self.at
        if self.field == "reward":
            out = out.replace(reward=jnp.where(bad, jnp.nan, out.reward))
        else:
            out = out.replace(obs=jnp.where(bad, jnp.nan, out.obs))
        return out.replace(info={**out.info, "poison_t": t})


def fast_env(poison: str | None = None):
    env = envs.make_env("fast", delay=FAST.delay, episode_length=FAST.episode_length)
    return env if poison is None else Poison(env, POISON_STEP, poison)


def finite(tree) -> bool:
    return bool(health.all_finite(tree))


# ---- numerical health -------------------------------------------------------------------

@pytest.mark.parametrize("poison", [None, "reward", "observation"])
def test_skip_discards_exactly_the_poisoned_update(poison):
    """Iteration by iteration (one compiled 1-iteration chunk): the poisoned iteration is
    flagged with the right quantity and changes no parameters; every other learning iteration
    does. The clean env is the negative control: nothing flagged, nothing skipped."""
    trainer = ppo.make_trainer(FAST, env=fast_env(poison))
    step = jax.jit(trainer.run, static_argnums=2)
    state = trainer.init(jax.random.PRNGKey(0))
    codes, changed = [], []
    for i in range(trainer.num_iterations):
        new, metrics = step(state, i, 1)
        codes.append(int(metrics["nonfinite"][0]))
        changed.append(not np.array_equal(new.params["policy"]["params"]["hidden_0"]["kernel"],
                                          state.params["policy"]["params"]["hidden_0"]["kernel"]))
        state = new
    assert finite(state.params) and finite(state.opt_state) and finite(state.shaping) and finite(state.normalizer)
    if poison is None:
        assert codes == [0] * 6 and int(state.skipped_updates) == 0
        assert changed == [False] + [True] * 5  # iteration 0 is the warm-up
    else:
        assert [i for i, c in enumerate(codes) if c] == [3]
        assert poison in health.describe(codes[3])
        assert changed == [False, True, True, False, True, True]
        assert int(state.skipped_updates) == 1


def test_stop_halts_the_program_and_names_the_quantity():
    cfg = dataclasses.replace(FAST, on_nonfinite="stop")
    state, metrics = jax.jit(ppo.make_train(cfg, env=fast_env("reward")))(jax.random.PRNGKey(0))
    codes = np.asarray(metrics["nonfinite"]).astype(int)
    assert codes[3] & health.BITS["reward"] and not codes[:3].any() and not codes[4:].any()
    assert bool(state.halted) and int(state.skipped_updates) == 1 and finite(state.params)
    with pytest.raises(health.NumericalError, match="non-finite reward at iteration 3"):
        health.raise_if_stopped(metrics)


def test_stop_in_a_resumable_run_keeps_the_last_good_checkpoint(tmp_path):
    cfg = dataclasses.replace(FAST, on_nonfinite="stop")
    run = runs.ResumableRun(cfg, [0, 1], tmp_path / "ckpt", every=1, env=fast_env("reward"))
    with pytest.raises(health.NumericalError, match="non-finite reward at iteration 3"):
        run.execute()
    assert run.checkpointer.latest_step() == 3  # iterations 0–2 saved, the bad chunk not
    state, history, meta = run.checkpointer.restore(run.template())
    assert meta["step"] == 3 and history["iteration"].shape == (2, 3)
    assert finite(state.params) and finite(state.shaping) and not np.asarray(state.halted).any()
    run.close()


def test_unconverged_pagerank_is_flagged():
    cfg = dataclasses.replace(FAST, pagerank_max_iters=1, pagerank_check_every=1, pagerank_tol=1e-12)
    _, metrics = jax.jit(ppo.make_train(cfg, env=fast_env()))(jax.random.PRNGKey(0))
    codes = np.asarray(metrics["nonfinite"]).astype(int)
    assert all(health.describe(c) == ["PageRank residual"] for c in codes[1:]) and codes[0] == 0


def test_health_helpers():
    assert bool(health.all_finite({"a": jnp.ones(3), "k": jnp.arange(2)}))
    assert not bool(health.all_finite([jnp.ones(3), jnp.array([1.0, jnp.inf])]))
    no, yes = jnp.asarray(False), jnp.asarray(True)
    code = int(health.mask({"reward": no, "PPO loss": yes, "DCN loss": no}))
    assert health.describe(code) == ["reward", "DCN loss"]
    assert bool(health.all_ok({"reward": yes, "DCN loss": no}, ["reward"]))
    assert not bool(health.all_ok({"reward": yes, "DCN loss": no}, ["reward", "DCN loss"]))
    assert health.first_failure(np.zeros((2, 4))) is None
    assert health.first_failure(np.array([[0, 0, 2, 1], [0, 4, 0, 0]])) == (1, ["PageRank residual"])


# ---- checkpoint and exact resume ----------------------------------------------------------

def test_a_run_in_chunks_is_the_same_run():
    """``run`` in chunks of 4 (the last one past the budget by 2, whose iterations are no-ops)
    computes bit for bit what ``train`` does: states and every metric."""
    trainer = ppo.make_trainer(FAST)
    key = jax.random.PRNGKey(11)
    whole_state, whole = jax.jit(trainer.train)(key)
    run = jax.jit(trainer.run, static_argnums=2)
    state, chunks = jax.jit(trainer.init)(key), []
    for start in (0, 4):
        state, metrics = run(state, start, 4)
        chunks.append(metrics)
    assert [float(i) for i in chunks[1]["iteration"]] == [4, 5, 6, 7]
    assert all(float(v) == 0 for name, m in chunks[1].items() if name != "iteration" for v in m[2:])
    for name in whole:
        joined = np.concatenate([c[name] for c in chunks])[: trainer.num_iterations]
        np.testing.assert_array_equal(joined, whole[name], err_msg=name)
    for a, b in zip(jax.tree.leaves(whole_state), jax.tree.leaves(state)):
        np.testing.assert_array_equal(a, b)


STUDY = ["--envs", "fast", "--methods", "dcn", "--seeds", "2", "--total-steps", str(30 * 768),
         "--episode-length", "40", "--delay", "5", "--checkpoint-every", "1", "--no-progress"]


def load_script():
    import importlib.util

    spec = importlib.util.spec_from_file_location("mujoco_delayed", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def cli(*args):
    return [sys.executable, str(SCRIPT), *STUDY, *args]


def steps_on_disk(folder: Path) -> list[int]:
    return sorted(int(p.name) for p in folder.glob("*") if p.name.isdigit()) if folder.exists() else []


def test_killed_run_resumes_to_identical_parameters(tmp_path):
    """A run SIGKILLed after its first checkpoint and resumed ends bit-identical to a run that
    was never interrupted (parameters, optimiser states, graph, metrics)."""
    ref_out, victim_out = tmp_path / "ref", tmp_path / "victim"
    ref = subprocess.Popen(cli("--out", str(ref_out)), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    victim = subprocess.Popen(cli("--out", str(victim_out)), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ckpts = victim_out / "checkpoints" / "fast-dcn"
    deadline = time.time() + 600
    while not steps_on_disk(ckpts) and victim.poll() is None and time.time() < deadline:
        time.sleep(0.01)
    victim.kill()  # SIGKILL: no clean-up runs
    assert victim.wait() == -9
    killed_at = steps_on_disk(ckpts)
    assert killed_at and max(killed_at) < 30, killed_at  # interrupted mid-run, after a checkpoint
    assert not (victim_out / "results.jsonl").exists()
    assert ref.wait(timeout=600) == 0, ref.stdout.read().decode()[-3000:]

    resumed = subprocess.run(cli("--out", str(victim_out), "--resume"), cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr[-3000:]

    a, b = (records_lib.read_records(out / "results.jsonl") for out in (ref_out, victim_out))
    assert [r["seed"] for r in a] == [r["seed"] for r in b] == [100, 101]
    for x, y in zip(a, b):
        assert x["final_return"] == y["final_return"] and x["true_returns"] == y["true_returns"]
        assert {k: v for k, v in x["metrics"].items() if k != "wall_time_s"} == \
               {k: v for k, v in y["metrics"].items() if k != "wall_time_s"}
    assert b[0]["timing"]["resumed_at_iteration"] == max(killed_at)

    cli_module = load_script()
    cfg = cli_module.run_config(cli_module.Args(envs=("fast",), total_steps=30 * 768, episode_length=40, delay=5), "fast", "dcn")
    template = runs.ResumableRun(cfg, [100, 101], tmp_path / "unused", every=1).template()
    (sa, _, ma), (sb, _, mb) = (checkpoint.Checkpointer(out / "checkpoints" / "fast-dcn").restore(template)
                                for out in (ref_out, victim_out))
    assert ma["step"] == mb["step"] == 30
    for x, y in zip(jax.tree.leaves(sa), jax.tree.leaves(sb)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


# ---- bad input: refused with one line, before anything compiles ---------------------------

@pytest.fixture
def script(monkeypatch):
    """The CLI module, with compilation replaced by a tripwire."""
    module = load_script()

    def tripwire(*args, **kwargs):
        raise AssertionError("compiled despite bad input")

    monkeypatch.setattr(module.compilation, "compile_all", tripwire)
    return module


def refused(script, **flags) -> str:
    with pytest.raises(SystemExit) as info:
        script.main(script.Args(**flags))
    message = str(info.value)
    assert message.startswith("error: ") and "\n" not in message
    return message


@pytest.mark.parametrize("flags, words", [
    (dict(envs=("pong",)), "unknown environment 'pong'"),
    (dict(methods=("ddpg",)), "shaping must be one of"),
    (dict(total_steps=0), "total_steps must be"),
    (dict(num_envs=-4), "num_envs must be"),
    (dict(seeds=0), "--seeds must be >= 1"),
    (dict(checkpoint_every=0), "--checkpoint-every must be >= 1"),
    (dict(compile_workers=0), "--compile-workers must be >= 1"),
    (dict(preset="gpu"), "unknown preset"),
    (dict(seed_start=-1), "--seed-start must be >= 0"),
    (dict(envs=()), "--envs needs at least one value"),
    (dict(methods=("dcn", "dcn")), "--methods lists a value twice"),
    (dict(delay=0), "delay must be an integer >= 1"),
    (dict(episode_length=0), "episode_length must be an integer >= 1"),
    (dict(overrides=("num_minibatches=7",)), "must be divisible by num_minibatches = 7"),
    (dict(overrides=("mu=1.5",)), "mu must lie in the open interval (0, 1)"),
    (dict(overrides=("delta=-0.1",)), "delta must lie in [0, 1]"),
    (dict(overrides=("gamma=0",)), "gamma must lie in (0, 1]"),
    (dict(overrides=("gamma=high",)), "expected a float"),
    (dict(overrides=("total_steps=5",)), "use --total-steps"),
    (dict(overrides=("momentum=0.9",)), "not a TrainConfig field"),
    (dict(overrides=("pagerank_solver=lu",)), "solver must be one of ('power', 'solve')"),
])
def test_bad_flags_are_refused_before_compiling(script, tmp_path, flags, words):
    assert words in refused(script, out=tmp_path / "out", **flags)
    assert not (tmp_path / "out").exists()


def test_unwritable_output_folder_is_refused(script, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert "cannot write to --out" in refused(script, out=blocker / "study")


def test_resume_checks_the_folder_and_the_flags(script, tmp_path):
    out = tmp_path / "study"
    assert "holds no study" in refused(script, out=out, resume=True)
    with pytest.raises(AssertionError, match="tripwire|compiled"):
        script.main(script.Args(out=out, envs=("fast",), delay=20))  # valid: writes study.json, then the tripwire
    assert json.loads((out / "study.json").read_text())["flags"]["delay"] == 20
    assert "different flags (delay)" in refused(script, out=out, envs=("fast",), delay=10, resume=True)
    assert "different flags (seeds)" in refused(script, out=out, envs=("fast",), seeds=2, resume=True)
    assert "already holds a study" in refused(script, out=out)
    with pytest.raises(AssertionError):  # the same flags resume (and would compile)
        script.main(script.Args(out=out, envs=("fast",), delay=20, resume=True, progress=False))


LIMITS = {"mu": (0, 1, False, False), "delta": (0, 1, True, True), "gamma": (0, 1, False, True),
          "gae_lambda": (0, 1, True, True), "graph_decay": (0, 1, False, True)}


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    num_envs=st.integers(-2, 64), unroll_length=st.integers(-1, 40), num_minibatches=st.integers(0, 16),
    total_steps=st.integers(-10, 5000), graph_nodes=st.integers(0, 70),
    mu=st.floats(-0.5, 1.5), delta=st.floats(-0.5, 1.5), gamma=st.floats(-0.5, 1.5) | st.just(float("nan")),
    learning_rate=st.floats(-1e-3, 1e-2) | st.sampled_from([float("inf"), 0.0]),
    shaping=st.sampled_from(["none", "gcn", "dcn", "dqn"]), on_nonfinite=st.sampled_from(["skip", "stop", "warn"]),
    graph_mode=st.sampled_from(["abstract", "trajectory"]),
)
def test_config_validation_property(**fields):
    """Any field values either build a config that satisfies every invariant the trainer
    relies on, or raise a one-line ValueError that names an offending field."""
    try:
        cfg = TrainConfig(env="fast", **fields)
    except ValueError as e:
        message = str(e)
        assert "\n" not in message
        assert any(name in message for name in fields), message
        return
    assert cfg.num_envs >= 1 and cfg.unroll_length >= 1 and cfg.num_minibatches >= 1
    assert cfg.batch_size % cfg.num_minibatches == 0 and cfg.num_iterations > cfg.warmup_batches
    assert cfg.learning_rate > 0 and np.isfinite(cfg.learning_rate)
    for name, (lo, hi, lo_closed, hi_closed) in LIMITS.items():
        v = getattr(cfg, name)
        assert (v >= lo if lo_closed else v > lo) and (v <= hi if hi_closed else v < hi), (name, v)
    assert cfg.shaping in ("none", "gcn", "dcn") and cfg.on_nonfinite in ("skip", "stop")
    if cfg.shaping != "none":
        assert cfg.graph_nodes >= 1
        if cfg.graph_mode == "abstract":
            assert cfg.graph_nodes & (cfg.graph_nodes - 1) == 0  # simhash: a power of two
        else:
            assert cfg.graph_nodes >= cfg.batch_size


# ---- output safety ----------------------------------------------------------------------

def test_appends_are_atomic(tmp_path, monkeypatch):
    path = tmp_path / "results.jsonl"
    records_lib.append_records(path, [{"a": 1}])
    records_lib.append_records(path, [{"a": 2}, {"a": np.float32(3.5)}])
    assert records_lib.read_records(path) == [{"a": 1}, {"a": 2}, {"a": 3.5}]
    before = path.read_bytes()

    def crash(*args):
        raise OSError("disk vanished")

    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(OSError):
        records_lib.append_records(path, [{"a": 4}])
    assert path.read_bytes() == before  # untouched, not truncated
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.jsonl"]  # no temporary left


def test_benchmark_records_name_the_variables_they_ran_under(tmp_path, monkeypatch):
    """A figure measured under JAX_DEFAULT_MATMUL_PRECISION=highest must say so in its command."""
    path = tmp_path / "RESULTS.md"
    monkeypatch.delenv("JAX_DEFAULT_MATMUL_PRECISION", raising=False)
    recording.record_benchmark(path, "bench.py", "plain run", "| a |")
    monkeypatch.setenv("JAX_DEFAULT_MATMUL_PRECISION", "highest")
    recording.record_benchmark(path, "bench.py", "precise run", "| b |")
    plain, precise = path.read_text().split("## bench.py")[1:]
    assert "JAX_DEFAULT_MATMUL_PRECISION" not in plain and "| a |" in plain
    assert "Command: `JAX_DEFAULT_MATMUL_PRECISION=highest python " in precise and "| b |" in precise
    assert provenance.environment_info()["variables"] == {"JAX_DEFAULT_MATMUL_PRECISION": "highest"} | (
        {"XLA_FLAGS": os.environ["XLA_FLAGS"]} if "XLA_FLAGS" in os.environ else {})


def test_benchmark_records_quote_their_command_so_a_shell_reruns_it(tmp_path, monkeypatch):
    argv = ["benchmarks/bench.py", "--ablations", "delta=1.0 mu=0.05", "dcn_steps=1"]
    monkeypatch.setattr(sys, "argv", argv)
    for name in provenance.RECORDED_VARIABLES:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("XLA_FLAGS", "--xla_a=1 --xla_b=2")
    recording.record_benchmark(tmp_path / "RESULTS.md", "bench.py", "run", "| a |")
    command = re.search(r"Command: `(.*)`", (tmp_path / "RESULTS.md").read_text()).group(1)
    assert shlex.split(command) == ["XLA_FLAGS=--xla_a=1 --xla_b=2", "python", *argv]
    assert shlex.split(command.replace("'", "")) != ["XLA_FLAGS=--xla_a=1 --xla_b=2", "python", *argv]  # the quotes matter

