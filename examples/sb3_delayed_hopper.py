"""Stable-Baselines3 PPO on a delayed-reward MuJoCo task, with φ_DCN shaping and its controls.

    pip install -e '.[examples]'
    python examples/sb3_delayed_hopper.py                                   # 1 seed, 100k steps per run, 5 runs
    python examples/sb3_delayed_hopper.py --seeds 100 101 102 103 104 105 --workers 2 --out sb3.jsonl
    python examples/sb3_delayed_hopper.py --seeds 100 101 102 103 104 105 --workers 2 --out sb3.jsonl --resume  # after a stop
    python examples/sb3_delayed_hopper.py --env-id HalfCheetah-v5 --runs PPO "PPO + φ_DCN"
    python examples/sb3_delayed_hopper.py --total-steps 512 --n-steps 256 --eval-episodes 1   # a smoke run

Every run trains SB3's PPO (its defaults, MlpPolicy) on Gymnasium's ``--env-id`` with the reward
paid every ``--delay`` steps (``dcnjax.gymnasium.DelayedReward``), each seed all the runs
(:data:`RUNS`): plain PPO; PPO with ``dcnjax.gymnasium.DCNShaping``, which refits its transition
graph and DCN every rollout (``fit_every = n_steps``) and adds F = γΦ(s') − Φ(s) to the reward;
the same with Φ made constant (its mean over the nodes) or shuffled across the nodes, the two
negative controls; and plain PPO on the undelayed reward, the ceiling. The controls are what a
gain must beat: Φ ≥ 0 and Φ = 0 at a termination, so F = −Φ(s) at a fall is a termination
penalty of Φ's level whatever Φ ranks (the constant control has it, ranking nothing), and a
shuffled Φ keeps Φ's values but not their order. Each final policy plays ``--eval-episodes``
episodes of the undelayed env with deterministic actions. The tables give the mean and IQM of
the true return over seeds with 95% bootstrap CIs, the probability that the φ_DCN run of a seed
beats each other run, the share of the delay gap it recovers, every seed, and what the shaped
runs' last fits' diagnostics say. Each run's record is appended to ``--out`` as the run ends, so an
interrupted invocation loses only the runs in flight: ``--resume`` trains the runs the file lacks.
A finished file may be kept compressed as ``OUT.xz`` (``dcnjax.studies.records.compress``): it is
read where ``OUT`` is, and a new record writes the plain file in its place.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import multiprocessing
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import tyro

from dcnjax import ShapingConfig
from dcnjax.gymnasium import DCNShaping, DelayedReward
from dcnjax.studies import provenance, records, stats, tables

@dataclasses.dataclass(frozen=True)
class Run:
    """One arm: the shaping's negative control (None: no shaping) and the reward's delay."""

    control: str | None
    delayed: bool = True


#: The arms, by name: plain PPO, φ_DCN, its two controls, and undelayed PPO (the ceiling).
RUNS: dict[str, Run] = {
    "PPO": Run(None), "PPO + φ_DCN": Run("none"), "PPO + constant Φ": Run("constant"),
    "PPO + shuffled Φ": Run("shuffled"), "PPO, undelayed": Run(None, delayed=False),
}
SHAPED = "PPO + φ_DCN"
GAMMA = 0.99  # SB3's default; the shaping must use the agent's discount


@dataclasses.dataclass(frozen=True)
class Args:
    total_steps: int = 100_000
    """Agent steps per run."""
    n_steps: int = 2048
    """SB3's rollout length; the shaping refits once per rollout."""
    delay: int = 20
    """Reward paid every this many steps and at episode ends."""
    seeds: tuple[int, ...] = (0,)
    """Seeds; each trains every run (the policy's initial weights, the envs, the graph)."""
    runs: tuple[str, ...] = tuple(RUNS)
    """Which of the runs to train (names as in the tables)."""
    eval_episodes: int = 10
    """Episodes of the undelayed env each final policy plays."""
    env_id: str = "Hopper-v5"
    """A Gymnasium env with vector observations and continuous actions."""
    workers: int = 1
    """Processes training runs side by side (each PyTorch on one thread)."""
    out: Path | None = None
    """Append one JSON record per run here, each as its run finishes."""
    resume: bool = False
    """Keep the runs ``--out`` already holds for these settings and train only the others."""


def make_env(args: Args, run: Run, seed: int) -> gym.Env:
    env = DelayedReward(gym.make(args.env_id), args.delay if run.delayed else 1)
    if run.control is None:
        return env
    return DCNShaping(env, ShapingConfig(potential_control=run.control), gamma=GAMMA, fit_every=args.n_steps, seed=seed)


def true_return(model, args: Args) -> float:
    """Mean undelayed return of the model's deterministic policy over fresh episodes."""
    env, returns = gym.make(args.env_id), []
    for episode in range(args.eval_episodes):
        obs, _ = env.reset(seed=10_000 + episode)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(model.predict(obs, deterministic=True)[0])
            total, done = total + float(reward), terminated or truncated
        returns.append(total)
    return float(np.mean(returns))


def train(args: Args, run: str, seed: int) -> dict:
    """Train one run of one seed and score its final policy."""
    import torch
    from stable_baselines3 import PPO

    if args.workers > 1:
        torch.set_num_threads(1)
    t0 = time.perf_counter()
    env = make_env(args, RUNS[run], seed)
    model = PPO("MlpPolicy", env, n_steps=args.n_steps, gamma=GAMMA, seed=seed, device="cpu", verbose=0)
    model.learn(total_timesteps=args.total_steps)
    shaper = getattr(env, "shaper", None)
    return {"run": run, "seed": seed, "true_return": true_return(model, args), "seconds": time.perf_counter() - t0,
            "fits": shaper.history if shaper is not None else []}


def summary(records: list[dict]) -> str:
    """The tables: each run's true return over seeds with the shaped runs' last-fit diagnostics;
    P(φ_DCN > run) and the share of the delay gap each shaped run recovers; every seed."""
    names = [run for run in RUNS if any(r["run"] == run for r in records)]
    returns = {run: np.array([r["true_return"] for r in records if r["run"] == run]) for run in names}
    rows = ["| run | seeds | true return: mean | IQM | Φ/return Spearman | F/r std |", "| --- | --- | --- | --- | --- | --- |"]
    for run in names:
        cells = [tables.estimate_cell(returns[run], statistic) for statistic in ("mean", "iqm")]
        fits = [r["fits"][-1] for r in records if r["run"] == run and r["fits"]]
        values = [np.array([f[k] for f in fits], dtype=float) for k in ("potential_return_spearman", "shaping_to_reward_std")]
        diag = [f"{np.nanmean(v):.2f}" if np.isfinite(v).any() else "–" for v in values]  # a constant Φ ranks nothing: no Spearman
        rows.append(f"| {run} | {len(returns[run])} | {cells[0]} | {cells[1]} | {diag[0]} | {diag[1]} |")
    text = "\n".join(rows) + "\n"
    seeds = sorted({r["seed"] for r in records})
    by_seed = {(r["run"], r["seed"]): r["true_return"] for r in records}
    if SHAPED in names and len(names) > 1:
        def versus(other: str) -> str:
            e = stats.probability_of_improvement(returns[SHAPED], returns[other])
            paired = [s for s in seeds if (SHAPED, s) in by_seed and (other, s) in by_seed]
            ahead = sum(by_seed[SHAPED, s] > by_seed[other, s] for s in paired)
            return f"{e.value:.2f} [{e.low:.2f}, {e.high:.2f}]; ahead on {ahead}/{len(paired)} seeds"

        text += ("\n| P(φ_DCN > run) | " + " | ".join(n for n in names if n != SHAPED) + " |\n"
                 + "|---" * len(names) + "|\n| | " + " | ".join(versus(n) for n in names if n != SHAPED) + " |\n")
    if {"PPO", "PPO, undelayed"} <= set(names):
        shaped = [n for n in names if RUNS[n].control is not None]
        text += ("\n| share of the delay gap recovered | " + " | ".join(shaped) + " |\n" + "|---" * (len(shaped) + 1)
                 + "|\n| | " + " | ".join(tables.recovery_cell(stats.recovery_share(
                     returns["PPO"], returns["PPO, undelayed"], returns[n])) for n in shaped) + " |\n")
    text += ("\n| run | " + " | ".join(f"seed {s}" for s in seeds) + " |\n" + "|---" * (len(seeds) + 1) + "|\n"
             + "\n".join(f"| {run} | " + " | ".join(f"{by_seed[run, s]:.0f}" if (run, s) in by_seed else "–" for s in seeds)
                         + " |" for run in names))
    return text


def settings(args: Args) -> dict:
    """What makes two records of a run and seed the same measurement."""
    return {"env_id": args.env_id, "total_steps": args.total_steps, "delay": args.delay, "n_steps": args.n_steps,
            "eval_episodes": args.eval_episodes}


def recorded(args: Args) -> dict[tuple[str, int], dict]:
    """The records ``--out`` holds for these settings, by (run, seed)."""
    if args.out is None or records.stored(args.out) is None:  # the file, or its compressed form OUT.xz
        return {}
    same = settings(args)
    return {(r["run"], r["seed"]): r for r in records.read_records(args.out) if all(r.get(k) == v for k, v in same.items())}


def trained(args: Args, jobs: list[tuple[str, int]]):
    """Train the jobs, yielding each run's record as it finishes (in any order with workers)."""
    if args.workers > 1 and len(jobs) > 1:
        context = multiprocessing.get_context("spawn")  # fresh interpreters: no forked JAX or PyTorch
        with concurrent.futures.ProcessPoolExecutor(args.workers, mp_context=context) as pool:
            for future in concurrent.futures.as_completed([pool.submit(train, args, *job) for job in jobs]):
                yield future.result()
    else:
        for job in jobs:
            yield train(args, *job)


def main(args: Args) -> list[dict]:
    unknown = [run for run in args.runs if run not in RUNS]
    if unknown:
        raise SystemExit(f"error: unknown run(s) {unknown}; valid: {', '.join(RUNS)}")
    if args.out is not None and args.out.name.endswith(records.COMPRESSED):
        raise SystemExit(f"error: --out names the plain records file ({args.out.name.removesuffix(records.COMPRESSED)}); "
                         f"its compressed form {args.out.name} is read in its place")
    jobs = [(run, seed) for seed in args.seeds for run in args.runs]
    done = {job: record for job, record in recorded(args).items() if job in jobs}
    if done and not args.resume:
        raise SystemExit(f"error: {args.out} already holds {len(done)} of these runs with these settings; "
                         "--resume trains only the others")
    todo = [job for job in jobs if job not in done]
    if done:
        print(f"{len(done)} of {len(jobs)} runs already in {args.out}; training the other {len(todo)}", flush=True)
    info = {"command": provenance.command_line(), **provenance.environment_info(), **settings(args)}
    for count, record in enumerate(trained(args, todo), 1):
        done[record["run"], record["seed"]] = record = {**record, **info}
        if args.out is not None:
            records.append_records(args.out, [record])
        print(f"[{count}/{len(todo)}] {record['run']}, seed {record['seed']}: true return {record['true_return']:.1f} "
              f"({record['seconds']:.0f} s)", flush=True)
    results = [done[job] for job in jobs]
    print(f"{args.env_id}, reward delayed by {args.delay}, {args.total_steps:,} steps per run, seeds {list(args.seeds)}, "
          f"true return of the final deterministic policy over {args.eval_episodes} episodes")
    print(summary(results))
    return results


if __name__ == "__main__":
    main(tyro.cli(Args))
