"""Benchmark: the device memory a whole training program needs, from XLA's memory analysis.

    python benchmarks/program_memory.py                                   # MinAtar at the anchor's geometry
    python benchmarks/program_memory.py --preset minatar --env minatar-seaquest --methods none gcn dcn --seeds 5

Each ``--methods`` program (``--seeds`` seeds vmapped; a budget of ``--iterations`` updates, no
evaluation) is lowered and compiled on the current device, and nothing is run: XLA's buffer
assignment gives the program's arguments, outputs and scratch (``temp``) bytes, the footprint a
device must hold (:attr:`dcnjax.studies.compilation.Compiled.memory_bytes`). That tells, before a
GPU call is spent on it, whether a queue step's program fits a card: 4096 envs × 128 steps of
MinAtar is 524,288 samples a batch, and whatever the program holds per sample is multiplied by
that. XLA:CPU fuses more than XLA:GPU, so a CPU figure is a guide to a GPU's, not its equal.
Prints the table and appends it to benchmarks/RESULTS.md.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path
from typing import Annotated

import jax
from recording import record_benchmark

from dcnjax.rl import config as config_lib, trainer
from dcnjax.studies import cli, compilation

RESULTS = Path(__file__).with_name("RESULTS.md")


@dataclasses.dataclass(frozen=True)
class Args:
    """The device memory of training programs (compiled, not run)."""

    env: str = "minatar-breakout"
    """The env of every program."""
    preset: str = "minatar"
    """Hyper-parameter preset; the config flags below override it."""
    methods: tuple[str, ...] = ("none", "dcn")
    """One program per method (none = PPO, gcn = φ_GCN, dcn = φ_DCN)."""
    seeds: int = 1
    """Seeds vmapped in each program."""
    iterations: int = 1
    """The programs' budget in updates (the memory does not depend on it)."""
    record: bool = True
    """Append the table to benchmarks/RESULTS.md."""
    config: Annotated[config_lib.TrainConfig, cli.FLAT] = config_lib.PRESETS["minatar"]
    """Every program's configuration (its budget set by --iterations, its method by --methods)."""


def configs(args: Args) -> dict[str, config_lib.TrainConfig]:
    """Each method's config; ``ValueError`` for a bad flag."""
    if args.seeds < 1 or args.iterations < 1:
        raise ValueError(f"--seeds and --iterations must be >= 1, got {args.seeds} and {args.iterations}")
    if not args.methods or any(m not in ("none", "gcn", "dcn") for m in args.methods):
        raise ValueError(f"--methods must name none, gcn or dcn, got {' '.join(args.methods) or 'nothing'}")
    base = config_lib.replace(args.config, env=args.env, eval_envs=0)
    base = config_lib.replace(base, total_steps=args.iterations * base.batch_size)
    return {method: base.with_method(method) for method in args.methods}


def lower(cfg: config_lib.TrainConfig, seeds: int) -> jax.stages.Lowered:
    train = trainer.make_train(cfg)
    keys = trainer.seed_keys(range(seeds)) if seeds > 1 else jax.random.PRNGKey(0)
    return jax.jit(jax.vmap(train) if seeds > 1 else train).lower(keys)


def main(args: Args) -> dict:
    try:
        runs = configs(args)
    except ValueError as e:  # a bad flag: one line, not a traceback
        raise cli.fail(str(e)) from None
    programs = compilation.compile_all({m: functools.partial(lower, cfg, args.seeds) for m, cfg in runs.items()})
    gib = 2.0**-30
    rows = {}
    lines = ["| program | arguments GiB | outputs GiB | scratch GiB | footprint GiB | a seed GiB | lower + compile s |",
             "|---|---|---|---|---|---|---|"]
    for method, program in programs.items():
        m = program.executable.memory_analysis()
        rows[method] = {"argument": m.argument_size_in_bytes, "output": m.output_size_in_bytes,
                        "temp": m.temp_size_in_bytes, "total": program.memory_bytes}
        lines.append(f"| {method}, {args.seeds} seed{'s' if args.seeds > 1 else ''} | {m.argument_size_in_bytes * gib:.3f} "
                     f"| {m.output_size_in_bytes * gib:.3f} | {m.temp_size_in_bytes * gib:.2f} | {program.memory_bytes * gib:.2f} "
                     f"| {program.memory_bytes * gib / args.seeds:.2f} | {program.lower_s + program.compile_s:.0f} |")
    cfg = next(iter(runs.values()))
    details = (f"{args.env}, preset {args.preset} ({cfg.num_envs} envs × {cfg.unroll_length} steps = "
               f"{cfg.batch_size:,} samples a batch, {cfg.update_epochs} epochs of {cfg.num_minibatches} minibatches); "
               f"each program compiled for {args.iterations} update(s), not run; footprint = arguments + outputs + "
               f"scratch − donated (XLA's memory analysis); compiled in parallel threads")
    record_benchmark(RESULTS, "program_memory.py", details, "\n".join(lines), append=args.record)
    return rows


if __name__ == "__main__":
    main(cli.parse(Args, description=__doc__.split("\n")[0]))
