"""Runs in chunks (dcnjax.studies.runs and the trainer's init/run parts): a run in chunks is the same
run, a stopped run keeps its last good checkpoint, and a study SIGKILLed mid-run and resumed
ends bit-identical to one never interrupted (slow: the script in subprocesses)."""

import dataclasses
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest
from flax import struct

from dcnjax.rl import health, trainer
from dcnjax.studies import checkpoint, cli, compilation, mujoco as study, records as records_lib, runs

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "experiments" / "mujoco_delayed.py"


def finite(tree) -> bool:
    return bool(health.all_finite(tree))


def assert_identical(run, other):
    """Two runs' ``(state, metrics)`` bit for bit: every metric and every leaf of the state."""
    (state, metrics), (other_state, other_metrics) = run, other
    assert metrics.keys() == other_metrics.keys()
    for name in metrics:
        np.testing.assert_array_equal(metrics[name], other_metrics[name], err_msg=name)
    for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(other_state), strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_run_in_chunks_is_the_same_run(fast_config):
    """``run`` in chunks of 4 (the last one past the budget by 2, whose iterations are no-ops)
    computes bit for bit what ``train`` does: states and every metric."""
    parts = trainer.make_trainer(fast_config)
    key = jax.random.PRNGKey(11)
    whole_state, whole = jax.jit(parts.train)(key)
    run = jax.jit(parts.run, static_argnums=2)
    state, chunks = jax.jit(parts.init)(key), []
    for start in (0, 4):
        state, metrics = run(state, start, 4)
        chunks.append(metrics)
    assert [float(i) for i in chunks[1]["iteration"]] == [4, 5, 6, 7]
    assert all(float(v) == 0 for name, m in chunks[1].items() if name != "iteration" for v in m[2:])
    for name in whole:
        joined = np.concatenate([c[name] for c in chunks])[: parts.num_iterations]
        np.testing.assert_array_equal(joined, whole[name], err_msg=name)
    for a, b in zip(jax.tree.leaves(whole_state), jax.tree.leaves(state)):
        np.testing.assert_array_equal(a, b)


def test_the_checkpoint_interval_must_be_a_positive_integer(fast_config, tmp_path):
    for every in (0, -1, 2.5):
        with pytest.raises(ValueError, match="checkpoint interval must be an integer >= 1"):
            runs.ResumableRun(fast_config, [0], tmp_path / "ckpt", every)


def test_stop_in_a_resumable_run_keeps_the_last_good_checkpoint(fast_config, fast_env, tmp_path):
    cfg = dataclasses.replace(fast_config, on_nonfinite="stop")
    run = runs.ResumableRun(cfg, [0, 1], tmp_path / "ckpt", every=1, env=fast_env("reward"))
    with pytest.raises(health.NumericalError, match="non-finite reward at iteration 3"):
        run.execute()
    assert run.checkpointer.latest_step() == 3  # iterations 0–2 saved, the bad chunk not
    state, history, meta = run.checkpointer.restore(run.template())
    assert meta["step"] == 3 and history["iteration"].shape == (2, 3)
    assert finite(state.params) and finite(state.shaping) and not np.asarray(state.halted).any()
    run.close()


def test_a_run_out_of_time_stops_at_a_checkpoint_and_continues_to_the_same_end(fast_config, tmp_path):
    """With a deadline already past, ``execute`` trains one chunk, saves it and raises
    ``Stopped``; executed again it continues from there and ends as a run never stopped."""
    stopped = runs.ResumableRun(fast_config, [0, 1], tmp_path / "stopped", every=2)
    programs = compilation.compile_all(stopped.lower(), workers=1)
    with pytest.raises(runs.Stopped, match=f"stopped at iteration 2 of {fast_config.num_iterations}") as info:
        stopped.execute(programs, deadline=time.perf_counter())
    assert (info.value.done, stopped.checkpointer.latest_step()) == (2, 2)
    state, metrics = stopped.execute(programs, deadline=time.perf_counter() + 3600)  # time enough: to the end
    whole = runs.ResumableRun(fast_config, [0, 1], tmp_path / "whole", every=2)
    whole_state, whole_metrics = whole.execute(programs)
    assert metrics["iteration"].shape[1] == fast_config.num_iterations
    assert_identical((state, metrics), (whole_state, whole_metrics))
    stopped.close()
    whole.close()


@struct.dataclass
class ArmBefore41:
    """dcnjax.rl.arms.Arm as it was before it carried a constant Φ and a GAE λ (issue 41)."""

    shaped: jax.Array
    dcn: jax.Array
    delta: jax.Array
    shaped_weight: jax.Array
    undelayed: jax.Array


def test_a_checkpoint_written_before_a_setting_joined_the_arm_resumes_to_the_same_end(fast_config, tmp_path):
    """A run's arm is its settings, which its caller gives again: a checkpoint whose arm lacks
    the fields added since (the Table 3 study's, written before issue 41's arms) resumes, and
    ends as a run never stopped."""
    stopped = runs.ResumableRun(fast_config, [0, 1], tmp_path / "stopped", every=2)
    programs = compilation.compile_all(stopped.lower(), workers=1)
    with pytest.raises(runs.Stopped):
        stopped.execute(programs, deadline=time.perf_counter())
    state, history, meta = stopped.checkpointer.restore(stopped.template())
    stopped.close()
    arm = state.arm
    old = state.replace(arm=ArmBefore41(arm.shaped, arm.dcn, arm.delta, arm.shaped_weight, arm.undelayed))
    writer = checkpoint.Checkpointer(tmp_path / "old")
    writer.save(2, old, history, meta)
    writer.close()
    assert "arm/gae_lambda" not in {leaf[0] for leaf in checkpoint.Checkpointer(tmp_path / "old", read_only=True).meta(2)["leaves"]}
    resumed = runs.ResumableRun(fast_config, [0, 1], tmp_path / "old", every=2)
    state, metrics = resumed.execute(programs)
    whole = runs.ResumableRun(fast_config, [0, 1], tmp_path / "whole", every=2)
    assert_identical((state, metrics), whole.execute(programs))
    resumed.close()
    whole.close()


STUDY = ["--envs", "fast", "--methods", "dcn", "--seeds", "2", "--total-steps", str(30 * 768),
         "--episode-length", "40", "--delay", "5", "--checkpoint-every", "1", "--no-progress"]


def cli_command(*args):
    return [sys.executable, str(SCRIPT), *STUDY, *args]


def steps_on_disk(folder: Path) -> list[int]:
    return sorted(int(p.name) for p in folder.glob("*") if p.name.isdigit()) if folder.exists() else []


@pytest.mark.slow
def test_killed_run_resumes_to_identical_parameters(tmp_path):
    """A run SIGKILLed after its first checkpoint and resumed ends bit-identical to a run that
    was never interrupted (parameters, optimiser states, graph, metrics)."""
    ref_out, victim_out = tmp_path / "ref", tmp_path / "victim"
    ref = subprocess.Popen(cli_command("--out", str(ref_out)), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    victim = subprocess.Popen(cli_command("--out", str(victim_out)), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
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

    resumed = subprocess.run(cli_command("--out", str(victim_out), "--resume"), cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr[-3000:]

    a, b = (records_lib.read_records(out / "results.jsonl") for out in (ref_out, victim_out))
    assert [r["seed"] for r in a] == [r["seed"] for r in b] == [100, 101]
    for x, y in zip(a, b):
        assert x["final_return"] == y["final_return"] and x["true_returns"] == y["true_returns"]
        assert {k: v for k, v in x["metrics"].items() if k != "wall_time_s"} == \
               {k: v for k, v in y["metrics"].items() if k != "wall_time_s"}
    assert b[0]["timing"]["resumed_at_iteration"] == max(killed_at)

    cfg = cli.parse(study.StudyArgs, STUDY).run_config("fast", "dcn")  # the scripts' config, from its flags
    template = runs.ResumableRun(cfg, [100, 101], tmp_path / "unused", every=1).template()
    (sa, _, ma), (sb, _, mb) = (checkpoint.Checkpointer(out / "checkpoints" / "fast-dcn").restore(template)
                                for out in (ref_out, victim_out))
    assert ma["step"] == mb["step"] == 30
    for x, y in zip(jax.tree.leaves(sa), jax.tree.leaves(sb)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
