"""The positive control, recorded: φ_DCN against PPO and a shuffled Φ on the delayed-reward corridor.

    python experiments/positive_control.py                # 8 development seeds, the control preset
    python experiments/positive_control.py --recipe reference   # the φ_GCN reference's shaping

Trains each arm of :data:`ARMS` (the ``control`` preset: :class:`dcnjax.envs.mujoco.Corridor`, reward
delayed 20 steps, one critic, δ = 0.5, 64 centroid nodes) for the same seeds, in one vmapped
program per arm, and reports per seed the area under the learning curve (the mean true return
over the run) and its gain over PPO with the same seed, with the mean Spearman correlation of
Φ and the nodes' returns over the second half. The two ``2 critics`` arms repeat the informative
and the shuffled potential with a second critic on the shaped return at the paper's δ = 0.9.
``tests/rl/test_positive_control.py`` asserts the first three arms' outcome. Writes
``results.jsonl`` and ``table.md`` to ``--out`` and prints the table.
"""

from __future__ import annotations

import dataclasses
import datetime
from pathlib import Path
from typing import Literal

import jax
import numpy as np
import tyro

from dcnjax.rl import config as config_lib, trainer
from dcnjax.studies import cli, provenance, records as records_lib

#: arm -> its changes from the ``control`` preset (as :func:`dcnjax.rl.config.replace` takes them).
ARMS: dict[str, dict] = {
    "PPO": dict(method="none"),
    "φ_DCN": dict(method="dcn"),
    "φ_DCN, shuffled Φ": dict(method="dcn", shaping=dict(potential_control="shuffled")),
    "φ_DCN, 2 critics, δ 0.9": dict(method="dcn", shaped_critic=True, delta=0.9),
    "φ_DCN, shuffled Φ, 2 critics, δ 0.9": dict(
        method="dcn", shaped_critic=True, delta=0.9, shaping=dict(potential_control="shuffled")
    ),
}

#: The same question in the φ_GCN reference's recipe (``--recipe reference``): its shaping
#: (:func:`dcnjax.rl.config.with_reference_recipe`, α = 0.6) on the ``control`` preset's PPO with the
#: reference's Gaussian policy (its hidden activations are the graph's node features), against
#: the same PPO and the recipe's control, a constant Φ (the Monte-Carlo mix).
REFERENCE_ARMS: dict[str, dict] = {
    "PPO": dict(method="none"),
    "φ_DCN-ref": dict(method="dcn"),
    "φ_GCN-ref": dict(method="gcn"),
    "Monte-Carlo mix (constant Φ)": dict(method="dcn", shaping=dict(potential_control="constant")),
}
RECIPES: dict[str, dict[str, dict]] = {"ours": ARMS, "reference": REFERENCE_ARMS}


def base_config(recipe: str) -> config_lib.TrainConfig:
    """The ``control`` preset, or with ``recipe="reference"`` its PPO with the Gaussian policy
    and the reference's shaping."""
    base = config_lib.preset("control")
    if recipe == "reference":
        base = config_lib.with_reference_recipe(config_lib.replace(base, policy_distribution="gaussian"))
    return base


@dataclasses.dataclass(frozen=True)
class Args:
    """The positive control on the delayed-reward corridor."""

    seeds: int = 8
    """Development seeds (0, 1, ...), paired across arms."""
    recipe: Literal["ours", "reference"] = "ours"
    """The shaping recipe: ours (the control preset), or the φ_GCN reference's (REFERENCE_ARMS)."""
    out: Path | None = None
    """Output folder (default: runs/positive_control-<time>)."""


def main(args: Args) -> Path:
    if args.seeds < 1:
        raise cli.fail("--seeds must be >= 1")
    out = args.out or Path("runs") / f"positive_control-{datetime.datetime.now():%Y%m%d-%H%M%S}"
    out.mkdir(parents=True, exist_ok=True)
    info, command = provenance.environment_info(), provenance.command_line()
    seeds = list(range(args.seeds))
    base = base_config(args.recipe)
    arms = RECIPES[args.recipe]
    areas, records = {}, []
    for arm, changes in arms.items():
        cfg = config_lib.replace(base, **changes)
        _, metrics = jax.jit(jax.vmap(trainer.make_train(cfg)))(trainer.seed_keys(seeds))
        metrics = {k: np.asarray(v) for k, v in metrics.items()}
        areas[arm] = np.nanmean(metrics["true_return"], axis=1)
        late = slice(cfg.num_iterations // 2, None)
        spearman = np.nanmean(metrics["potential_return_spearman"][:, late], axis=1)
        records += [{"arm": arm, "seed": seed, "area": float(areas[arm][i]), "spearman_second_half": float(spearman[i]),
                     "true_returns": metrics["true_return"][i], "config": dataclasses.asdict(cfg),
                     "command": command, **info} for i, seed in enumerate(seeds)]
        print(f"{arm}: area {areas[arm].mean():.1f}", flush=True)
    records_lib.append_records(out / "results.jsonl", records)
    lines = ["| arm | mean true return over the run | gain over PPO (paired) | seeds better than PPO | Spearman(Φ, return), 2nd half |",
             "|---|---|---|---|---|"]
    for arm in arms:
        gain = areas[arm] - areas["PPO"]
        rho = np.array([r["spearman_second_half"] for r in records if r["arm"] == arm])
        lines.append(f"| {arm} | {areas[arm].mean():.1f} | {gain.mean():+.1f} ± {gain.std(ddof=1) / np.sqrt(len(seeds)) if len(seeds) > 1 else 0:.1f} "
                     f"| {int((gain > 0).sum())} of {len(seeds)} | {'–' if arm == 'PPO' else f'{np.nanmean(rho):.2f}'} |")
    text = (f"# Positive control: the delayed-reward corridor\n\nCommand: `{command}`  \nSeeds {seeds} (development "
            f"seeds); {base.total_steps:,} steps a run; `control` preset, {args.recipe} recipe; device {info['device']}; jax "
            f"{info['versions']['jax']}; dcnjax commit {info['commit'] or 'unknown'}.  \nGain: mean ± standard error "
            f"over seeds of the arm's area minus PPO's with the same seed.\n\n" + "\n".join(lines) + "\n")
    records_lib.write_atomic(out / "table.md", text)
    print(text)
    return out


if __name__ == "__main__":
    main(tyro.cli(Args))
