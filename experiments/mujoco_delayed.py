"""Delayed-reward MuJoCo study (seed Table 3 and Figure 4): PPO, φ_GCN and φ_DCN.

    python experiments/mujoco_delayed.py                       # CPU default: hopper, 3 methods, 4 seeds
    python experiments/mujoco_delayed.py --preset brax --envs halfcheetah hopper walker2d ant swimmer humanoid

For every environment and method, the seeds train in one compiled program (``jax.vmap`` over
keys). Writes to ``--out``: ``results.jsonl`` (one record per run), ``table.md`` (mean and IQM of
the final true return with 95% bootstrap CIs) and ``curves.png`` (true return vs env steps),
and prints the table. Seeds ``--seed-start`` … are evaluation seeds: tune on others.
"""

from __future__ import annotations

import dataclasses
import datetime
import functools
import sys
import time
from pathlib import Path
from typing import Literal

import jax
import numpy as np
import tyro
from tqdm import tqdm

from dcnjax import config as config_lib
from dcnjax import compilation, ppo, report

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


def run_config(args: Args, env: str, method: str) -> config_lib.TrainConfig:
    overrides = dict(env=env, shaping=method, delay=args.delay, episode_length=args.episode_length)
    if args.total_steps is not None:
        overrides["total_steps"] = args.total_steps
    if args.num_envs is not None:
        overrides["num_envs"] = args.num_envs
    return config_lib.preset(args.preset, **overrides)


class Progress:
    """Host side of the compiled loop's per-iteration callback: a tqdm bar over all seeds."""

    def __init__(self, total: int, batch_size: int, label: str, enabled: bool):
        self.total, self.batch_size, self.label, self.enabled = total, batch_size, label, enabled
        self.bar = None
        self.start = None
        self.steps = 0.0
        self.returns: dict[int, float] = {}
        self.wall_time: dict[int, float] = {}  # seconds from the run's start to each iteration's end

    def open(self):
        """Start the bar and its clock (called when the compiled run starts)."""
        self.bar = tqdm(total=self.total, desc=self.label, unit="it", disable=not self.enabled,
                        dynamic_ncols=True, file=sys.stdout)
        self.start = time.perf_counter()

    def __call__(self, metrics):
        self.steps += self.batch_size
        ret = float(metrics["true_return"])
        if np.isfinite(ret):
            self.returns[int(metrics["iteration"])] = ret
        elapsed = time.perf_counter() - self.start
        iteration = int(metrics["iteration"])
        self.wall_time[iteration] = max(self.wall_time.get(iteration, 0.0), elapsed)
        self.bar.update(1)
        if self.bar.n % 10 == 0:
            last = self.returns.get(max(self.returns), float("nan")) if self.returns else float("nan")
            self.bar.set_postfix(steps_per_s=f"{self.steps / max(elapsed, 1e-9):,.0f}", ret=f"{last:.1f}")

    def close(self):
        self.bar.close()


def lower_seeds(cfg: config_lib.TrainConfig, seeds: list[int], tracker: Progress):
    """The program that trains all ``seeds`` of one config at once (``vmap`` over keys), lowered."""
    return jax.jit(jax.vmap(ppo.make_train(cfg, progress=tracker))).lower(ppo.seed_keys(seeds))


def run_seeds(cfg: config_lib.TrainConfig, seeds: list[int], program: compilation.Compiled, tracker: Progress):
    """Run a compiled :func:`lower_seeds` program; returns metrics and timings."""
    tracker.open()
    t0 = time.perf_counter()
    _, metrics = program.executable(ppo.seed_keys(seeds))
    metrics = jax.tree.map(np.asarray, jax.block_until_ready(metrics))
    run_s = time.perf_counter() - t0
    tracker.close()
    memory = jax.devices()[0].memory_stats() or {}
    metrics["wall_time_s"] = np.array([[tracker.wall_time.get(i, np.nan) for i in range(cfg.num_iterations)]] * len(seeds))
    return metrics, {"lower_s": program.lower_s, "compile_s": program.compile_s, "run_s": run_s,
                     "steps_per_s": len(seeds) * cfg.num_iterations * cfg.batch_size / run_s,
                     "peak_device_bytes": memory.get("peak_bytes_in_use")}


def final_return(return_sums: np.ndarray, episodes: np.ndarray) -> float:
    """Mean true return of the training episodes that ended in the last 10% of iterations
    (or, if none did, in the last iteration in which any did); NaN if no episode ever ended."""
    k = max(1, len(episodes) // 10)
    if episodes[-k:].sum() == 0:
        ended = np.flatnonzero(episodes)
        if ended.size == 0:
            return float("nan")
        k = len(episodes) - ended[-1]
    return float(return_sums[-k:].sum() / episodes[-k:].sum())


def main(args: Args) -> Path:
    if args.seeds < 1:
        raise SystemExit("error: --seeds must be >= 1")
    if args.compile_workers is not None and args.compile_workers < 1:
        raise SystemExit("error: --compile-workers must be >= 1")
    try:  # validate every config before compiling anything
        configs = {(e, m): run_config(args, e, m) for e in args.envs for m in args.methods}
    except ValueError as e:
        raise SystemExit(f"error: {e}") from None
    out = args.out or Path("runs") / f"mujoco_delayed-{datetime.datetime.now():%Y%m%d-%H%M%S}"
    if (out / "results.jsonl").exists():
        raise SystemExit(f"error: {out} already holds results.jsonl; choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    seeds = list(range(args.seed_start, args.seed_start + args.seeds))
    info = report.environment_info()
    command = " ".join(["python", *sys.argv])
    print(f"device {info['device']}, jax {info['versions']['jax']}; writing to {out}")
    labels = {key: f"{key[0]}/{report.METHOD_NAMES[key[1]]}" for key in configs}
    trackers = {key: Progress(cfg.num_iterations * len(seeds), cfg.batch_size, labels[key], args.progress)
                for key, cfg in configs.items()}
    workers = args.compile_workers or compilation.default_workers(len(configs))
    print(f"compiling {len(configs)} programs on {workers} threads ...", flush=True)
    t0 = time.perf_counter()
    programs = compilation.compile_all(
        {key: functools.partial(lower_seeds, cfg, seeds, trackers[key]) for key, cfg in configs.items()}, workers
    )
    print(f"compiled in {time.perf_counter() - t0:.1f} s", flush=True)
    records = []
    for (env, method), cfg in configs.items():
        label = labels[env, method]
        metrics, timing = run_seeds(cfg, seeds, programs[env, method], trackers[env, method])
        peak = timing["peak_device_bytes"]
        print(f"{label}: lower {timing['lower_s']:.1f} s, compile {timing['compile_s']:.1f} s, run {timing['run_s']:.1f} s, "
              f"{timing['steps_per_s']:,.0f} env steps/s"
              + (f", peak device memory {peak / 2**30:.2f} GiB" if peak else ""))
        batch = []
        for i, seed in enumerate(seeds):
            per_seed = {k: v[i] for k, v in metrics.items()}
            batch.append({
                "env": env, "method": method, "seed": seed, "budget": cfg.total_steps,
                "final_return": final_return(per_seed["true_return_sum"], per_seed["episodes"]),
                "true_returns": per_seed["true_return"], "delayed_returns": per_seed["delayed_return"],
                "env_steps": per_seed["env_steps"],
                "metrics": {k: v for k, v in per_seed.items() if k not in ("true_return", "delayed_return", "env_steps")},
                "timing": timing, "config": dataclasses.asdict(cfg), "command": command, **info,
            })
        if not np.isfinite([r["final_return"] for r in batch]).all():
            print(f"warning: {label}: some seed finished no episode; raise --total-steps or lower --episode-length")
        report.append_records(out / "results.jsonl", batch)
        records += batch
    table = report.results_table(records)
    (out / "table.md").write_text(
        f"# Delayed-reward MuJoCo (delay {args.delay}), final true return\n\n"
        f"Command: `{command}`  \nSeeds: {seeds}; preset {args.preset}; device {info['device']}; "
        f"jax {info['versions']['jax']}.  \nCells: statistic over seeds [95% percentile-bootstrap CI].\n\n"
        + table,
        encoding="utf-8",
    )
    report.plot_curves(records, out / "curves.png")
    print(table)
    return out


if __name__ == "__main__":
    main(tyro.cli(Args))
