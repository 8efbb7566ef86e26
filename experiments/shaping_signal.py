"""Does the shaping shape? The shaping diagnostics of φ_DCN's design choices, one at a time.

    python experiments/shaping_signal.py                       # hopper, cpu preset, dev seeds 0 and 1
    python experiments/shaping_signal.py --variants defaults "shuffled Φ" --env walker2d

Runs each named variant of :data:`VARIANTS` (a method and the config fields it changes from
the preset and flags, as :func:`dcnjax.rl.config.replace` takes them) for ``--seeds`` development seeds in one vmapped program and reports
the shaping diagnostics of :mod:`dcnjax.rl.diagnostics` at the end of the run (mean over the last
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
from typing import Annotated

import jax
import numpy as np

from dcnjax.rl import config as config_lib, diagnostics, trainer
from dcnjax.studies import cli, provenance, records as records_lib, tables

#: The DCN fit of the first releases (and their second critic, ``shaped_critic=True``).
_FIRST_FIT = dict(dcn_steps=10, dcn_learning_rate=1e-3)
#: The labels and graph statistics of the first releases, before return labels.
_FIRST_LABELS = dict(label_source="reward", label_mode="minmax", label_prior=0.0, label_min_visits=0.0,
                     graph_statistics="running")
_LADDER = [
    ("first release", dict(normalize_rewards=False, shaped_critic=True, shaping=dict(_FIRST_LABELS, **_FIRST_FIT))),
    ("+ reward normalisation", dict(shaped_critic=True, shaping=dict(_FIRST_LABELS, **_FIRST_FIT))),
    ("+ return labels", dict(shaped_critic=True, shaping=dict(graph_statistics="running", **_FIRST_FIT))),
    ("+ frozen graph statistics", dict(shaped_critic=True, shaping=_FIRST_FIT)),
    ("+ DCN fit 20 steps at 3e-3", dict(shaped_critic=True)),
    ("defaults (+ one critic)", {}),
]
#: name -> (method, config changes from the preset, as dcnjax.rl.config.replace takes them).
VARIANTS: dict[str, tuple[str, dict]] = {
    **{name: ("dcn", changes) for name, changes in _LADDER},
    "η = 1": ("dcn", dict(shaping=dict(eta=1.0))),
    "graph decay 0.95": ("dcn", dict(shaping=dict(graph_decay=0.95))),
    "centroid nodes": ("dcn", dict(shaping=dict(graph_assignment="centroids"))),
    "label λ = 0.95": ("dcn", dict(shaping=dict(label_lambda=0.95))),
    "shuffled Φ": ("dcn", dict(shaping=dict(potential_control="shuffled"))),
    "constant Φ": ("dcn", dict(shaping=dict(potential_control="constant"))),
    "φ_GCN defaults": ("gcn", {}),
}


@dataclasses.dataclass(frozen=True)
class Args:
    """Shaping diagnostics of φ_DCN's design choices on one environment."""

    env: str = "hopper"
    """Environment."""
    preset: str = "cpu"
    """Hyper-parameter preset (cpu, brax, paper, control); the flags below override it."""
    variants: tuple[str, ...] = tuple(VARIANTS)
    """Variants to run (names of VARIANTS), in order."""
    seeds: int = 2
    """Development seeds per variant (0, 1, ...), trained together in one vmapped program."""
    out: Path | None = None
    """Output folder (default: runs/shaping_signal-<time>)."""
    config: Annotated[config_lib.TrainConfig, cli.FLAT] = config_lib.PRESETS["cpu"]
    """The configuration every variant starts from."""


def main(args: Args) -> Path:
    unknown = [v for v in args.variants if v not in VARIANTS]
    if unknown:
        raise cli.fail(f"unknown variant(s) {unknown}; valid: {list(VARIANTS)}")
    if args.seeds < 1:
        raise cli.fail("--seeds must be >= 1")
    try:
        configs = {name: config_lib.replace(args.config, env=args.env, method=VARIANTS[name][0], **VARIANTS[name][1])
                   for name in args.variants}
    except ValueError as e:
        raise cli.fail(str(e)) from None
    out = args.out or Path("runs") / f"shaping_signal-{datetime.datetime.now():%Y%m%d-%H%M%S}"
    out.mkdir(parents=True, exist_ok=True)
    info, command = provenance.environment_info(), provenance.command_line()
    seeds = list(range(args.seeds))
    keys = trainer.seed_keys(seeds)
    print(f"device {info['device']}, jax {info['versions']['jax']}; {len(configs)} variants; writing to {out}")
    records = []
    kept = ("env_steps", "true_return", "potential_std", "return_std", *diagnostics.NAMES)
    for name, cfg in configs.items():
        t0 = time.perf_counter()
        _, metrics = jax.jit(jax.vmap(trainer.make_train(cfg)))(keys)
        metrics = {k: np.asarray(v) for k, v in metrics.items()}
        seconds = time.perf_counter() - t0
        batch = [{
            "variant": name, "env": args.env, "method": cfg.method, "seed": seed, "changes": VARIANTS[name][1],
            "final_return": (tables.evaluations({k: v[i] for k, v in metrics.items()}, cfg)["eval_returns"] or [np.nan])[-1],
            "final_train_return": tables.final_train_return(metrics["true_return_sum"][i], metrics["episodes"][i]),
            "diagnostics": tables.final_diagnostics({k: v[i] for k, v in metrics.items()}),
            "metrics": {k: metrics[k][i] for k in kept}, "seconds": seconds,
            "config": dataclasses.asdict(cfg), "command": command, **info,
        } for i, seed in enumerate(seeds)]
        records_lib.append_records(out / "results.jsonl", batch)
        records += batch
        d = batch[0]["diagnostics"]
        print(f"{name}: {seconds:.0f} s (compile included); seed {seeds[0]}: F/r {d['shaping_to_reward_std']:.3f}, "
              f"F in A_Φ {d['shaping_advantage_share']:.3f}, Spearman {d['potential_return_spearman']:.3f}", flush=True)
    table = tables.diagnostics_table(records, row=("variant", "method"), with_return=True)
    text = (f"# Shaping diagnostics by design choice: {args.env}, {args.preset} preset\n\n"
            f"Command: `{command}`  \nSeeds {seeds} (development seeds); {configs[args.variants[0]].total_steps:,} "
            f"steps a run; device {info['device']}; jax {info['versions']['jax']}; dcnjax commit "
            f"{info['commit'] or 'unknown'}.  \n{tables.DIAGNOSTICS_NOTE} The last column is the mean "
            f"final return (last evaluation) over the seeds (not a comparison: two seeds, and not what these runs tune).\n\n"
            + table)
    records_lib.write_atomic(out / "table.md", text)
    print(text)
    return out


if __name__ == "__main__":
    main(cli.parse(Args, description=__doc__.split("\n")[0]))
