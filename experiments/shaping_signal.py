"""Does the shaping shape? The shaping diagnostics of φ_DCN's design choices, one at a time.

    python experiments/shaping_signal.py                       # hopper, cpu preset, dev seeds 0 and 1
    python experiments/shaping_signal.py --variants defaults "shuffled Φ" --env walker2d

Runs each named variant of :data:`VARIANTS` (a method and the ``TrainConfig`` fields it
changes from the preset) for ``--seeds`` development seeds in one vmapped program and reports
the shaping diagnostics of :mod:`dcnjax.diagnostics` at the end of the run (mean over the last
10% of iterations): how large F is against the reward PPO learns from, how much of the shaped
advantage comes from F, and whether Φ orders the nodes like their returns. The first variants
climb from the first release's settings to today's defaults one change at a time; the others
change one default each, and two are negative controls. Writes ``results.jsonl`` (per-iteration
diagnostics and returns of every seed) and ``table.md`` to ``--out`` and prints the table.

Seeds start at 0: these runs choose defaults, so they must not use the evaluation seeds (100 on).
"""

from __future__ import annotations

import dataclasses
import datetime
import time
from pathlib import Path

import jax
import numpy as np
import tyro

from dcnjax import diagnostics, ppo, report
from dcnjax import config as config_lib

#: The settings of the first releases, before reward normalisation and return labels.
FIRST_RELEASE = dict(
    normalize_rewards=False, label_source="reward", label_mode="minmax", label_prior=0.0, label_min_visits=0.0,
    graph_statistics="running", dcn_steps=10, dcn_learning_rate=1e-3, shaped_critic=True,
)
_LADDER = [
    ("first release", FIRST_RELEASE),
    ("+ reward normalisation", dict(FIRST_RELEASE, normalize_rewards=True)),
    ("+ return labels", dict(graph_statistics="running", dcn_steps=10, dcn_learning_rate=1e-3, shaped_critic=True)),
    ("+ frozen graph statistics", dict(dcn_steps=10, dcn_learning_rate=1e-3, shaped_critic=True)),
    ("+ DCN fit 20 steps at 3e-3", dict(shaped_critic=True)),
    ("defaults (+ one critic)", {}),
]
#: name -> (method, TrainConfig fields changed from the preset).
VARIANTS: dict[str, tuple[str, dict]] = {
    **{name: ("dcn", changes) for name, changes in _LADDER},
    "η = 1": ("dcn", dict(eta=1.0)),
    "graph decay 0.95": ("dcn", dict(graph_decay=0.95)),
    "centroid nodes": ("dcn", dict(graph_assignment="centroids")),
    "label λ = 0.95": ("dcn", dict(label_lambda=0.95)),
    "shuffled Φ": ("dcn", dict(potential_control="shuffled")),
    "constant Φ": ("dcn", dict(potential_control="constant")),
    "φ_GCN defaults": ("gcn", {}),
}


@dataclasses.dataclass(frozen=True)
class Args:
    """Shaping diagnostics of φ_DCN's design choices on one environment."""

    env: str = "hopper"
    """Environment."""
    preset: str = "cpu"
    """Hyper-parameter preset (cpu, brax, seed)."""
    variants: tuple[str, ...] = tuple(VARIANTS)
    """Variants to run (names of VARIANTS), in order."""
    seeds: int = 2
    """Development seeds per variant (0, 1, ...), trained together in one vmapped program."""
    total_steps: int | None = None
    """Agent steps per run (default: the preset's)."""
    out: Path | None = None
    """Output folder (default: runs/shaping_signal-<time>)."""


def main(args: Args) -> Path:
    unknown = [v for v in args.variants if v not in VARIANTS]
    if unknown:
        raise SystemExit(f"error: unknown variant(s) {unknown}; valid: {list(VARIANTS)}")
    if args.seeds < 1:
        raise SystemExit("error: --seeds must be >= 1")
    budget = {} if args.total_steps is None else {"total_steps": args.total_steps}
    try:
        configs = {name: config_lib.preset(args.preset, env=args.env, shaping=VARIANTS[name][0], **budget,
                                           **VARIANTS[name][1]) for name in args.variants}
    except ValueError as e:
        raise SystemExit(f"error: {e}") from None
    out = args.out or Path("runs") / f"shaping_signal-{datetime.datetime.now():%Y%m%d-%H%M%S}"
    out.mkdir(parents=True, exist_ok=True)
    info, command = report.environment_info(), report.command_line()
    seeds = list(range(args.seeds))
    keys = ppo.seed_keys(seeds)
    print(f"device {info['device']}, jax {info['versions']['jax']}; {len(configs)} variants; writing to {out}")
    records = []
    kept = ("env_steps", "true_return", "potential_std", "return_std", *diagnostics.NAMES)
    for name, cfg in configs.items():
        t0 = time.perf_counter()
        _, metrics = jax.jit(jax.vmap(ppo.make_train(cfg)))(keys)
        metrics = {k: np.asarray(v) for k, v in metrics.items()}
        seconds = time.perf_counter() - t0
        batch = [{
            "variant": name, "env": args.env, "method": cfg.shaping, "seed": seed, "changes": VARIANTS[name][1],
            "final_return": report.final_return(metrics["true_return_sum"][i], metrics["episodes"][i]),
            "diagnostics": report.final_diagnostics({k: v[i] for k, v in metrics.items()}),
            "metrics": {k: metrics[k][i] for k in kept}, "seconds": seconds,
            "config": dataclasses.asdict(cfg), "command": command, **info,
        } for i, seed in enumerate(seeds)]
        report.append_records(out / "results.jsonl", batch)
        records += batch
        d = batch[0]["diagnostics"]
        print(f"{name}: {seconds:.0f} s (compile included); seed {seeds[0]}: F/r {d['shaping_to_reward_std']:.3f}, "
              f"F in A_Φ {d['shaping_advantage_share']:.3f}, Spearman {d['potential_return_spearman']:.3f}", flush=True)
    table = report.diagnostics_table(records, row=("variant", "method"), with_return=True)
    text = (f"# Shaping diagnostics by design choice: {args.env}, {args.preset} preset\n\n"
            f"Command: `{command}`  \nSeeds {seeds} (development seeds); {configs[args.variants[0]].total_steps:,} "
            f"steps a run; device {info['device']}; jax {info['versions']['jax']}; dcnjax commit "
            f"{info['commit'] or 'unknown'}.  \n{report.DIAGNOSTICS_NOTE} The last column is the mean "
            f"final true return over the seeds (not a comparison: two seeds, and not what these runs tune).\n\n"
            + table)
    report.write_atomic(out / "table.md", text)
    print(text)
    return out


if __name__ == "__main__":
    main(tyro.cli(Args))
