"""Benchmark: what the Gymnasium wrappers cost an agent's env steps (dcnjax.gymnasium).

    python benchmarks/gymnasium_overhead.py                          # Hopper-v5, 1 and 8 envs
    python benchmarks/gymnasium_overhead.py --env-id HalfCheetah-v5 --num-envs 16

Measured in one run, random actions, no agent: env steps/s of the bare env, of
``DelayedReward`` around it, and of ``DCNShaping`` (``VectorDCNShaping`` for a vector env)
around that, fitting every ``--fit-every`` steps. The shaping's first fit compiles its program
and is run before the clock starts; the timed steps include ``--fits`` fits, so the figure is
the steady cost an agent sees (a Φ look-up per step and the fits). Prints the table, with each
rate's ratio to the bare env's, and appends it to benchmarks/RESULTS.md.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import gymnasium as gym
import tyro
from recording import record_benchmark

from dcnjax.gymnasium import DCNShaping, DelayedReward, VectorDCNShaping

RESULTS = Path(__file__).with_name("RESULTS.md")


@dataclasses.dataclass(frozen=True)
class Args:
    """Gymnasium wrappers' overhead on env steps/s."""

    env_id: str = "Hopper-v5"
    """A Gymnasium env with vector observations."""
    num_envs: tuple[int, ...] = (1, 8)
    """1: a single env and DCNShaping; more: a sync vector env and VectorDCNShaping."""
    fit_every: int = 1024
    """Steps per env between fits."""
    fits: int = 3
    """Fits inside the timed steps (the timed steps are fits × fit_every per env)."""
    delay: int = 20
    """DelayedReward's delay."""
    record: bool = True
    """Append the table to benchmarks/RESULTS.md."""


def make(args: Args, num_envs: int, wrapping: str):
    """The env (``num_envs`` = 1) or sync vector env, bare, delayed, or delayed and shaped."""
    delayed = wrapping != "bare"
    if num_envs == 1:
        env = gym.make(args.env_id)
        env = DelayedReward(env, args.delay) if delayed else env
        return DCNShaping(env, fit_every=args.fit_every) if wrapping == "shaped" else env
    wrappers = [lambda e: DelayedReward(e, args.delay)] if delayed else []
    env = gym.make_vec(args.env_id, num_envs=num_envs, vectorization_mode="sync", wrappers=wrappers)
    return VectorDCNShaping(env, fit_every=args.fit_every) if wrapping == "shaped" else env


def steps_per_s(env, num_envs: int, steps: int, warmup: int) -> float:
    """Env steps/s (all envs counted) over ``steps`` steps after ``warmup`` untimed ones."""
    env.reset(seed=0)
    env.action_space.seed(0)

    def play(n):
        for _ in range(n):
            *_, terminated, truncated, _ = env.step(env.action_space.sample())
            if num_envs == 1 and (terminated or truncated):
                env.reset()

    play(warmup)
    t0 = time.perf_counter()
    play(steps)
    return steps * num_envs / (time.perf_counter() - t0)


def main(args: Args) -> None:
    rows = ["| envs | wrapping | env steps/s | of the bare env |", "| --- | --- | --- | --- |"]
    steps = args.fits * args.fit_every
    for num_envs in args.num_envs:
        bare = None
        for wrapping in ("bare", "delayed", "shaped"):
            # The shaped env's warm-up includes its first fit, which compiles the fit's program.
            rate = steps_per_s(make(args, num_envs, wrapping), num_envs, steps, warmup=args.fit_every)
            bare = bare or rate
            rows.append(f"| {num_envs} | {wrapping} | {rate:,.0f} | {rate / bare:.2f} |")
            print(rows[-1], flush=True)
    record_benchmark(RESULTS, "gymnasium_overhead.py",
                     f"{args.env_id}, fit every {args.fit_every} steps per env, {args.fits} fits timed, random actions",
                     "\n".join(rows), append=args.record)


if __name__ == "__main__":
    main(tyro.cli(Args))
