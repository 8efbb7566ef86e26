"""Stable-Baselines3 PPO on delayed-reward Hopper-v5, with and without φ_DCN shaping.

    pip install -e '.[examples]'
    python examples/sb3_delayed_hopper.py                                   # 1 seed, 100k steps per run
    python examples/sb3_delayed_hopper.py --seeds 100 101 102 103 --workers 8 --out sb3.jsonl
    python examples/sb3_delayed_hopper.py --total-steps 512 --n-steps 256 --eval-episodes 1   # a smoke run

Both runs train SB3's PPO (its defaults, MlpPolicy) on Gymnasium's Hopper-v5 with the reward
paid every ``--delay`` steps (``dcnjax.gymnasium.DelayedReward``); the shaped run adds
``dcnjax.gymnasium.DCNShaping``, which refits its transition graph and DCN every rollout
(``fit_every = n_steps``) and adds F = γΦ(s') − Φ(s) to the reward. Each final policy then plays
``--eval-episodes`` episodes of the undelayed Hopper-v5 with deterministic actions. The table
gives the mean and IQM of the true return over seeds with 95% bootstrap CIs,
and for the shaped run what its last fit's diagnostics say, averaged over seeds.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import json
import multiprocessing
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import tyro

from dcnjax import provenance, tables
from dcnjax.gymnasium import DCNShaping, DelayedReward

RUNS = {"PPO": False, "PPO + φ_DCN": True}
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
    """Seeds; each trains both runs (the policy's initial weights, the envs, the graph)."""
    eval_episodes: int = 10
    """Episodes of the undelayed env each final policy plays."""
    env_id: str = "Hopper-v5"
    """A Gymnasium env with vector observations and continuous actions."""
    workers: int = 1
    """Processes training runs side by side (each PyTorch on one thread)."""
    out: Path | None = None
    """Append one JSON record per run here."""


def make_env(args: Args, shaped: bool, seed: int) -> gym.Env:
    env = DelayedReward(gym.make(args.env_id), args.delay)
    return DCNShaping(env, gamma=GAMMA, fit_every=args.n_steps, seed=seed) if shaped else env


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
    """The table: each run's true return over seeds, and the shaped run's last-fit diagnostics."""
    rows = ["| run | seeds | true return: mean | IQM | Φ/return Spearman | F/r std |", "| --- | --- | --- | --- | --- | --- |"]
    for run in RUNS:
        mine = [r for r in records if r["run"] == run]
        returns = np.array([r["true_return"] for r in mine])
        cells = [tables.estimate_cell(returns, statistic) for statistic in ("mean", "iqm")]
        fits = [r["fits"][-1] for r in mine if r["fits"]]
        diag = [f"{np.mean([f[k] for f in fits]):.2f}" if fits else "–"
                for k in ("potential_return_spearman", "shaping_to_reward_std")]
        rows.append(f"| {run} | {len(mine)} | {cells[0]} | {cells[1]} | {diag[0]} | {diag[1]} |")
    return "\n".join(rows)


def main(args: Args) -> list[dict]:
    jobs = [(run, seed) for seed in args.seeds for run in RUNS]
    if args.workers > 1:
        context = multiprocessing.get_context("spawn")  # fresh interpreters: no forked JAX or PyTorch
        with concurrent.futures.ProcessPoolExecutor(args.workers, mp_context=context) as pool:
            records = list(pool.map(train, [args] * len(jobs), *zip(*jobs)))
    else:
        records = [train(args, run, seed) for run, seed in jobs]
    if args.out is not None:
        info = {"command": provenance.command_line(), **provenance.environment_info(),
                "total_steps": args.total_steps, "delay": args.delay, "env_id": args.env_id}
        with open(args.out, "a", encoding="utf-8") as f:
            for record in records:
                f.write(json.dumps({**record, **info}) + "\n")
    print(f"{args.env_id}, reward delayed by {args.delay}, {args.total_steps:,} steps per run, seeds {list(args.seeds)}, "
          f"true return of the final deterministic policy over {args.eval_episodes} episodes")
    print(summary(records))
    return records


if __name__ == "__main__":
    main(tyro.cli(Args))
