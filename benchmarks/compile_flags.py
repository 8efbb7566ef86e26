"""Benchmark: what XLA's CPU compiler flags cost and save: the CPU seconds to compile a trainer
and to run it, under XLA's defaults and under other ``XLA_FLAGS``.

    python benchmarks/compile_flags.py                       # the defaults against the test suite's flags
    python benchmarks/compile_flags.py --programs plumbing --no-record

The test suite compiles many small programs and runs each briefly, so compiling is most of its
time; ``tests/conftest.py`` sets :data:`FLAGS_OF_THE_TESTS` (LLVM at -O0, XLA's loop emitters in
place of its fusion emitters) for that reason, and this benchmark measures the trade. XLA reads its
flags once, when its CPU client starts, so each (flags, program) pair is measured in a fresh child
process of this script, with the persistent compilation cache off: the CPU time (every thread's,
``time.process_time``) of lowering and compiling the trainer, and the median CPU time of
``--repeats`` calls of it after one untimed call. CPU time, not wall time, so that other work on
the machine moves the figures little. The programs:

- ``plumbing``: φ_DCN on Brax's trivial ``fast`` env at the size of the trainer's plumbing tests
  (``tests/conftest.py``'s ``FAST``: 8 envs × 16 steps, 6 iterations, a 16-node graph);
- ``pendulum``: PPO on MJX's inverted pendulum at the ``cpu`` preset (32 envs × 32 steps, 20
  iterations), the geometry of the test that PPO learns it, whose run is longer.

Prints the table and appends it to benchmarks/RESULTS.md (``--no-record``: only print).
"""

from __future__ import annotations

import dataclasses
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import tyro
from recording import record_benchmark

RESULTS = Path(__file__).with_name("RESULTS.md")
#: The flags ``tests/conftest.py`` sets for a test run (kept equal by the benchmark's test).
FLAGS_OF_THE_TESTS = "--xla_backend_optimization_level=0 --xla_cpu_use_fusion_emitters=false"
PROGRAMS = ("plumbing", "pendulum")


@dataclasses.dataclass(frozen=True)
class Args:
    """XLA compiler flags: compile and run CPU seconds of a trainer."""

    flags: tuple[str, ...] = ("", FLAGS_OF_THE_TESTS)
    """Each entry one ``XLA_FLAGS`` value to measure ("" for XLA's defaults, the first the baseline
    the ratios are taken against)."""
    programs: tuple[str, ...] = PROGRAMS
    """Which trainers (plumbing, pendulum)."""
    repeats: int = 3
    """Timed calls of each compiled trainer (after one untimed call); the run's figure is their median."""
    record: bool = True
    """Append the table to benchmarks/RESULTS.md."""
    child: str = ""
    """Internal: measure this one program in this process and print its figures as JSON."""


def program_config(name: str):
    from dcnjax.rl.config import TrainConfig, preset
    from dcnjax.shaping import ShapingConfig

    if name == "plumbing":
        return TrainConfig(env="fast", episode_length=40, delay=5, num_envs=8, unroll_length=16, num_minibatches=4,
                           update_epochs=2, total_steps=8 * 16 * 6, policy_hidden=(16,), value_hidden=(16,),
                           dcn_every=2, shaping=ShapingConfig(graph_nodes=16, dcn_steps=2))
    return preset("cpu", env="inverted_pendulum", method="none", delay=1, total_steps=32 * 32 * 20, num_envs=32,
                  unroll_length=32)


def measure_here(name: str, repeats: int) -> dict:
    """Compile ``name``'s trainer and call it, in this process: CPU seconds."""
    import jax

    from dcnjax.rl import trainer

    cfg = program_config(name)
    cpu, wall = time.process_time(), time.perf_counter()
    compiled = jax.jit(trainer.make_train(cfg)).lower(jax.random.PRNGKey(0)).compile()
    compile_cpu, compile_wall = time.process_time() - cpu, time.perf_counter() - wall
    jax.block_until_ready(compiled(jax.random.PRNGKey(0)))  # one-time costs
    runs = []
    for k in range(repeats):
        cpu = time.process_time()
        jax.block_until_ready(compiled(jax.random.PRNGKey(k + 1)))
        runs.append(time.process_time() - cpu)
    return {"compile_cpu_s": compile_cpu, "compile_wall_s": compile_wall, "run_cpu_s": statistics.median(runs),
            "env_steps": cfg.num_iterations * cfg.batch_size}


def measure(name: str, flags: str, repeats: int) -> dict:
    """:func:`measure_here` in a child process under ``XLA_FLAGS=flags``."""
    env = {**os.environ, "XLA_FLAGS": flags, "JAX_COMPILATION_CACHE_DIR": "", "JAX_PLATFORMS": "cpu"}
    proc = subprocess.run([sys.executable, __file__, "--child", name, "--repeats", str(repeats), "--no-record"],
                          env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"error: XLA_FLAGS={flags!r}, {name}: the child failed:\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(args: Args) -> None:
    if args.child:
        print(json.dumps(measure_here(args.child, args.repeats)))
        return
    unknown = sorted(set(args.programs) - set(PROGRAMS))
    if unknown or not args.flags or args.repeats < 1:
        raise SystemExit(f"error: --programs from {PROGRAMS}, at least one --flags, --repeats >= 1 (got {unknown or args})")
    lines = ["| program | XLA_FLAGS | compile CPU s | compile wall s | run CPU s | compile × | run × |",
             "|---|---|---|---|---|---|---|"]
    for name in args.programs:
        base = None
        for flags in args.flags:
            r = measure(name, flags, args.repeats)
            base = base or r
            print(name, repr(flags), r, flush=True)
            lines.append(f"| {name} ({r['env_steps']:,} env steps) | `{flags or '(defaults)'}` | {r['compile_cpu_s']:.1f} "
                         f"| {r['compile_wall_s']:.1f} | {r['run_cpu_s']:.2f} | {r['compile_cpu_s'] / base['compile_cpu_s']:.2f} "
                         f"| {r['run_cpu_s'] / base['run_cpu_s']:.2f} |")
    lines.append("\n× : over the first flags' figure (CPU seconds of every thread; a run's figure the median of "
                 f"{args.repeats} calls after one untimed call). Each row a fresh process, no compilation cache.")
    record_benchmark(RESULTS, "compile_flags.py", f"programs {', '.join(args.programs)}", "\n".join(lines),
                     append=args.record)


if __name__ == "__main__":
    main(tyro.cli(Args, description=__doc__.split("\n")[0]))
