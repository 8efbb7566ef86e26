"""Delayed-reward MuJoCo study (seed Table 3 and Figure 4): PPO, φ_GCN and φ_DCN.

    python experiments/mujoco_delayed.py                       # CPU default: hopper, 3 methods, 4 seeds
    python experiments/mujoco_delayed.py --preset brax --envs halfcheetah hopper walker2d ant swimmer humanoid

For every environment and method, the seeds train in one compiled program (``jax.vmap`` over
keys). Writes to ``--out``: ``results.jsonl`` (one record per run), ``table.md`` (mean and IQM of
the final true return with 95% bootstrap CIs, then the shaping diagnostics), ``curves.png``
(true return vs env steps) and ``diagnostics.png`` (the shaping diagnostics per iteration), and
prints both tables. Seeds ``--seed-start`` … are evaluation seeds: tune on others.

Long runs are safe to interrupt: every ``--checkpoint-every`` iterations the full training
state is checkpointed (orbax, atomically) under ``--out``/checkpoints, and ``--resume``
continues an interrupted study where it stopped (finished runs are kept, the running one
restarts from its newest checkpoint), refusing a folder written with different flags.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import sys
import time
from pathlib import Path
from typing import Literal

import numpy as np
import tyro
from tqdm import tqdm

from dcnjax import compilation, health, report, runs
from dcnjax import config as config_lib

Method = Literal["none", "gcn", "dcn"]


@dataclasses.dataclass(frozen=True)
class Args:
    """Delayed-reward MuJoCo study: PPO, φ_GCN and φ_DCN."""

    envs: tuple[str, ...] = ("hopper",)
    """Environments (halfcheetah hopper walker2d ant swimmer humanoid, or a small test env)."""
    methods: tuple[Method, ...] = ("none", "gcn", "dcn")
    """Methods: none = plain PPO on the delayed reward, gcn = φ_GCN, dcn = φ_DCN."""
    seeds: int = 4
    """Number of seeds per (env, method), trained together in one vmapped program."""
    seed_start: int = 100
    """First evaluation seed (seeds below 100 are for development and tuning)."""
    preset: str = "cpu"
    """Hyper-parameter preset: cpu (laptop, minutes), brax (one GPU, MJX-parallel), seed (Table 1)."""
    total_steps: int | None = None
    """Agent steps per run, across parallel envs (default: the preset's)."""
    num_envs: int | None = None
    """Parallel environments per run (default: the preset's)."""
    delay: int = 20
    """Reward delay in steps (1 = undelayed)."""
    episode_length: int = 1000
    """Time limit of an episode (a truncation, not a termination)."""
    out: Path | None = None
    """Output folder (default: runs/mujoco_delayed-<time>); refused if it already holds results."""
    progress: bool = True
    """Show a progress bar with env steps/s."""
    compile_workers: int | None = None
    """Threads compiling the (env, method) programs before any runs (default: one per program,
    at most one per CPU core)."""
    checkpoint_every: int = 25
    """Iterations between checkpoints of the training state (and the compiled chunk length)."""
    resume: bool = False
    """Continue the study in --out from its checkpoints (the flags must match the original's)."""
    on_nonfinite: Literal["skip", "stop"] = "skip"
    """On a NaN/inf (or unconverged PageRank): skip the bad update and count it, or stop."""
    overrides: tuple[str, ...] = ()
    """Other TrainConfig fields as KEY=VALUE (e.g. mu=0.05 delta=0.5 gamma=0.995
    policy_hidden=64,64); see dcnjax.config.TrainConfig."""

    def identity(self) -> dict:
        """The flags that define the study's results (those a resume must repeat)."""
        ignored = {"out", "progress", "compile_workers", "resume"}
        return {k: list(v) if isinstance(v, tuple) else v
                for k, v in dataclasses.asdict(self).items() if k not in ignored}


#: TrainConfig fields with a flag of their own (not settable through --overrides).
OWN_FLAGS = {"env": "--envs", "shaping": "--methods", "delay": "--delay", "episode_length": "--episode-length",
             "total_steps": "--total-steps", "num_envs": "--num-envs", "on_nonfinite": "--on-nonfinite"}


def run_config(args: Args, env: str, method: str) -> config_lib.TrainConfig:
    reserved = {field: f"use {flag}" for field, flag in OWN_FLAGS.items()}
    overrides = dict(config_lib.parse_overrides(args.overrides, reserved), env=env, shaping=method, delay=args.delay,
                     episode_length=args.episode_length, on_nonfinite=args.on_nonfinite)
    if args.total_steps is not None:
        overrides["total_steps"] = args.total_steps
    if args.num_envs is not None:
        overrides["num_envs"] = args.num_envs
    return config_lib.preset(args.preset, **overrides)


#: Shaping diagnostics shown in the progress bar (the last iteration's, of one seed), by label.
PROGRESS_DIAGNOSTICS = {"shaping_to_reward_std": "F/r", "shaping_advantage_share": "F_in_A"}


class Progress:
    """Host side of the compiled loop's per-iteration callback: a tqdm bar over all seeds."""

    def __init__(self, iterations: int, seeds: int, batch_size: int, label: str, enabled: bool):
        self.iterations, self.total = iterations, iterations * seeds
        self.batch_size, self.label, self.enabled = batch_size, label, enabled
        self.bar = None
        self.start = None
        self.steps = 0.0
        self.returns: dict[int, float] = {}
        self.shaping: dict[str, float] = {}
        self.wall_time: dict[int, float] = {}  # seconds from the run's start to each iteration's end

    def open(self, done: int = 0):
        """Start the bar and its clock when the compiled run starts (a resumed run with ``done``
        iterations a seed behind it; its clock restarts)."""
        self.bar = tqdm(total=self.total, initial=done * self.total // self.iterations, desc=self.label,
                        unit="it", disable=not self.enabled, dynamic_ncols=True, file=sys.stdout)
        self.start = time.perf_counter()

    def __call__(self, metrics):
        self.steps += self.batch_size
        iteration, ret = int(metrics["iteration"]), float(metrics["true_return"])
        if np.isfinite(ret):
            self.returns[iteration] = ret
        self.shaping = {name: float(metrics[name]) for name in PROGRESS_DIAGNOSTICS}
        elapsed = time.perf_counter() - self.start
        self.wall_time[iteration] = max(self.wall_time.get(iteration, 0.0), elapsed)
        self.bar.update(1)
        if self.bar.n % 10 == 0:
            last = self.returns.get(max(self.returns), float("nan")) if self.returns else float("nan")
            self.bar.set_postfix(steps_per_s=f"{self.steps / max(elapsed, 1e-9):,.0f}", ret=f"{last:.1f}",
                                 **{label: f"{self.shaping[name]:.2f}" for name, label in PROGRESS_DIAGNOSTICS.items()})

    def close(self):
        self.bar.close()


def run_seeds(cfg: config_lib.TrainConfig, run: runs.ResumableRun, programs: dict, tracker: Progress):
    """Train (or finish) all seeds of one config; returns metrics and timings."""
    previous = run.checkpointer.latest_step() or 0
    tracker.open(previous)
    try:
        _, metrics = run.execute(programs)
    finally:
        tracker.close()
    wall = np.array([tracker.wall_time.get(i, np.nan) for i in range(cfg.num_iterations)])
    metrics["wall_time_s"] = np.broadcast_to(wall, metrics["iteration"].shape).copy()
    lower_s = sum(p.lower_s for p in programs.values())
    compile_s = sum(p.compile_s for p in programs.values())
    return metrics, {"lower_s": lower_s, "compile_s": compile_s, "run_s": run.run_s,
                     "resumed_at_iteration": previous or None,
                     "steps_per_s": len(run.seeds) * cfg.num_iterations * cfg.batch_size / run.run_s,
                     "program_bytes": max(p.memory_bytes for p in programs.values())}


def fail(message: str) -> SystemExit:
    return SystemExit(f"error: {message}")


def prepare_out(args: Args, seeds: list[int]) -> Path:
    """Create (or, with --resume, check) the output folder before anything compiles."""
    out = args.out or Path("runs") / f"mujoco_delayed-{datetime.datetime.now():%Y%m%d-%H%M%S}"
    study_file = out / "study.json"
    identity = {"flags": args.identity(), "seeds": seeds}
    if args.resume:
        if not study_file.exists():
            raise fail(f"--resume: {out} holds no study (no study.json) to resume")
        saved = json.loads(study_file.read_text(encoding="utf-8"))
        if saved != identity:
            diff = sorted(k for k in set(saved["flags"]) | set(identity["flags"])
                          if saved["flags"].get(k) != identity["flags"].get(k))
            raise fail(f"--resume: {out} was written with different flags ({', '.join(diff) or 'seeds'}); "
                       f"repeat the original flags or choose another --out")
        return out
    if study_file.exists() or (out / "results.jsonl").exists():
        raise fail(f"{out} already holds a study; pass --resume to continue it or choose another --out")
    try:
        out.mkdir(parents=True, exist_ok=True)
        report.write_atomic(study_file, json.dumps(identity, indent=1))
    except OSError as e:
        raise fail(f"cannot write to --out {out}: {e.strerror or e}") from None
    return out


def main(args: Args) -> Path:
    for name in ("seeds", "checkpoint_every"):
        if getattr(args, name) < 1:
            raise fail(f"--{name.replace('_', '-')} must be >= 1")
    if args.compile_workers is not None and args.compile_workers < 1:
        raise fail("--compile-workers must be >= 1")
    if args.seed_start < 0:
        raise fail("--seed-start must be >= 0")
    for name in ("envs", "methods"):
        if not getattr(args, name):
            raise fail(f"--{name} needs at least one value")
        if len(set(getattr(args, name))) < len(getattr(args, name)):
            raise fail(f"--{name} lists a value twice: {' '.join(getattr(args, name))}")
    try:  # validate every config before compiling anything
        configs = {(e, m): run_config(args, e, m) for e in args.envs for m in args.methods}
    except ValueError as e:
        raise fail(str(e)) from None
    seeds = list(range(args.seed_start, args.seed_start + args.seeds))
    out = prepare_out(args, seeds)
    info = report.environment_info()
    command = report.command_line()
    print(f"device {info['device']}, jax {info['versions']['jax']}; writing to {out}")
    records = report.read_records(out / "results.jsonl") if (out / "results.jsonl").exists() else []
    finished = {(r["env"], r["method"]) for r in records}
    todo = {key: cfg for key, cfg in configs.items() if key not in finished}
    if finished:
        print(f"resuming: {len(finished)} finished run(s) kept, {len(todo)} to go")
    labels = {key: f"{key[0]}/{report.METHOD_NAMES[key[1]]}" for key in todo}
    trackers = {key: Progress(cfg.num_iterations, len(seeds), cfg.batch_size, labels[key], args.progress)
                for key, cfg in todo.items()}
    resumable = {key: runs.ResumableRun(cfg, seeds, out / "checkpoints" / f"{key[0]}-{key[1]}", args.checkpoint_every,
                                        progress=trackers[key], meta={"env": key[0], "method": key[1]})
                 for key, cfg in todo.items()}
    workers = args.compile_workers or compilation.default_workers(2 * len(todo))
    print(f"compiling {2 * len(todo)} programs on {workers} threads ...", flush=True)
    t0 = time.perf_counter()
    compiled = compilation.compile_all(
        {(key, part): lower for key, run in resumable.items() for part, lower in run.lower().items()}, workers
    )
    print(f"compiled in {time.perf_counter() - t0:.1f} s", flush=True)
    try:
        for (env, method), cfg in todo.items():
            label = labels[env, method]
            programs = {part: compiled[(env, method), part] for part in ("init", "run")}
            try:
                metrics, timing = run_seeds(cfg, resumable[env, method], programs, trackers[env, method])
            except health.NumericalError as e:
                raise fail(f"{label}: {e}; the newest checkpoint under {out / 'checkpoints'} is intact") from None
            print(f"{label}: lower {timing['lower_s']:.1f} s, compile {timing['compile_s']:.1f} s, run {timing['run_s']:.1f} s, "
                  f"{timing['steps_per_s']:,.0f} env steps/s"
                  + f", program memory {timing['program_bytes'] / 2**30:.2f} GiB"
                  + (f", {int(metrics['skipped_updates'][:, -1].sum())} skipped update(s)" if metrics["skipped_updates"][:, -1].any() else ""))
            batch = []
            for i, seed in enumerate(seeds):
                per_seed = {k: v[i] for k, v in metrics.items()}
                batch.append({
                    "env": env, "method": method, "seed": seed, "budget": cfg.total_steps,
                    "final_return": report.final_return(per_seed["true_return_sum"], per_seed["episodes"]),
                    "diagnostics": report.final_diagnostics(per_seed),
                    "true_returns": per_seed["true_return"], "delayed_returns": per_seed["delayed_return"],
                    "env_steps": per_seed["env_steps"],
                    "metrics": {k: v for k, v in per_seed.items() if k not in ("true_return", "delayed_return", "env_steps")},
                    "timing": timing, "config": dataclasses.asdict(cfg), "command": command, **info,
                })
            if not np.isfinite([r["final_return"] for r in batch]).all():
                print(f"warning: {label}: some seed finished no episode; raise --total-steps or lower --episode-length")
            report.append_records(out / "results.jsonl", batch)
            records += batch
    finally:
        for run in resumable.values():
            run.close()
    table, diagnostics = report.results_table(records), report.diagnostics_table(records)
    report.write_atomic(
        out / "table.md",
        f"# Delayed-reward MuJoCo (delay {args.delay}), final true return\n\n"
        f"Command: `{command}`  \nSeeds: {seeds}; preset {args.preset}; device {info['device']}; "
        f"jax {info['versions']['jax']}; dcnjax commit {info['commit'] or 'unknown'}.  \nCells: statistic over seeds [95% percentile-bootstrap CI].\n\n"
        + table
        + f"\n## Shaping diagnostics\n\n{report.DIAGNOSTICS_NOTE}\n\n" + diagnostics,
    )
    report.plot_curves(records, out / "curves.png")
    if any(r["method"] != "none" for r in records):
        report.plot_diagnostics(records, out / "diagnostics.png")
    print(table)
    print(diagnostics)
    return out


if __name__ == "__main__":
    main(tyro.cli(Args))
