"""A study's report from its records: ``table.md`` and the figures.

One function, :func:`write`, serves a single study (``experiments/mujoco_delayed.py`` ends with
it) and a study merged from several calls (``experiments/merge_results.py``: one ``--out``
folder per environment or setting, the tables rebuilt from all their records). ``table.md``
holds the final return (the last evaluation) per environment and arm with mean, IQM and 95%
bootstrap CIs; the probability of improvement between the methods; optionally the seed's
published means beside ours; ablations and negative controls beside the main runs; the share of
the delay gap each shaped arm recovers; the area under the evaluation curve; every seed's
scores; the training episodes' return; and the shaping diagnostics. ``curves.png`` is Figure 4's layout, ``ablations.png`` the same
for the ablations beside their main runs, ``diagnostics.png`` the diagnostics per iteration.
"""

from __future__ import annotations

from pathlib import Path

from typing import Literal

import numpy as np

from dcnjax.envs.native_mujoco import is_native
from dcnjax.studies import figures, published as published_lib, tables
from dcnjax.studies import records as records_lib
from dcnjax.studies.records import write_atomic

#: What a reader must know before setting our numbers beside any published on Gym's MuJoCo.
MODEL_CAVEAT = (
    "Ours run on Brax's MJX models, which are not Gym's: ant's observation has 27 entries, without contact "
    "forces (Gym's v2 Ant observes 111; v4 leaves them out by default, as Brax does), and humanoid's 244, "
    "without external contact forces (Gym's v2 and v4 Humanoid: 376); "
    "swimmer runs on Brax's `generalized` backend (MJX has no swimmer); every model is stepped by MJX's "
    "contact solver with Brax's solver settings. halfcheetah, hopper and walker2d observe what Gym "
    "observes (17, 11, 17 entries). The same tasks and reward terms, not the same numbers."
)
#: The same for Gymnasium's MuJoCo v5 tasks (dcnjax.envs.native_mujoco).
NATIVE_CAVEAT = (
    "Gymnasium's v5 tasks (native MuJoCo on EnvPool, checked step by step against Gymnasium's own) are "
    "the maintained successors of Gym's v2 tasks: the same robots and reward terms, with v5's fixes and "
    "a current MuJoCo, so closer than Brax's ports, still another version."
)


def model_caveat(records: list[dict]) -> str:
    """The caveats of the env families ``records`` ran on (Brax's ports, Gymnasium's v5 tasks)."""
    native = {r["env"] for r in records if is_native(r["env"])}
    return " ".join(([MODEL_CAVEAT] if len(native) < len({r["env"] for r in records}) else [])
                    + ([NATIVE_CAVEAT] if native else []))

#: The published tables a report can set beside ours, by name.
Published = Literal["seed_table3", "cleanrl_ppo", "seed_table2"]
PUBLISHED: tuple[str, ...] = ("seed_table3", "cleanrl_ppo", "seed_table2")


def published_section(records: list[dict], which: Published) -> str:
    """The report's section setting ``records`` beside a published table."""
    if which == "seed_table3":
        return ("\n## Beside the seed's Table 3\n\nTheirs: the seed's Table 3, means of 10 runs on Gym's MuJoCo v2 "
                "tasks, no spread and no stated budget (the φ_GCN reference, whose PPO the seed follows, trains "
                f"3M steps on them). {model_caveat(records)} Compare orderings, not values.\n\n"
                + tables.published_comparison_table(records, published_lib.SEED_TABLE3))
    if which == "cleanrl_ppo":
        return ("\n## Beside Gym PPO\n\nTheirs: CleanRL's `ppo_continuous_action` after 1M steps on Gym's v4 "
                f"tasks (3 seeds, mean ± std), set beside a run only at that budget. {model_caveat(records)}\n\n"
                + tables.anchor_table(records, published_lib.CLEANRL_PPO_1M, "CleanRL PPO, 1M steps"))
    if which == "seed_table2":
        return ("\n## Beside the seed's Table 2 and the published PPO\n\nTheirs: the seed's Table 2, means of 10 "
                "runs (\"10M frames\", which the φ_GCN reference counts as agent steps: 40M frames), no spread; its "
                "text gives 15 of the 18 games. And plain PPO at 10M agent steps (40M frames): CleanRL's "
                "`ppo_atari_envpool_xla_jax` (3 seeds, mean ± std) and the PPO paper's Table 6: the bar our PPO must "
                "reach at that budget before a shaping gain means anything. A run is set beside a published PPO only "
                "at its budget; a shorter run (a pilot) has no published row to sit beside. The delay columns do not "
                "apply (Atari is undelayed).\n\n"
                + tables.published_comparison_table(records, published_lib.SEED_TABLE2) + "\n"
                + tables.anchor_table(records, published_lib.CLEANRL_PPO_ATARI_10M, "CleanRL PPO, 10M agent steps")
                + "\n" + tables.anchor_table(records, published_lib.PPO_PAPER_ATARI_40M_FRAMES,
                                              "PPO paper, 40M frames"))
    raise ValueError(f"published must be one of {', '.join(PUBLISHED)}, got {which!r}")


def write(out: Path, records: list[dict], *, title: str, header: str, ablations: list[dict] = (),
          published: Published | None = None, footer: str = "") -> str:
    """Write ``out``/table.md, curves.png, ablations.png and diagnostics.png from ``records``
    (a study's main runs) and ``ablations`` (runs of other settings, each named by what it
    changed against the main run of its env and method, :func:`dcnjax.studies.tables.label_arms`);
    ``header``: Markdown lines under the title (command, seeds, device); ``published``: the
    published table to set beside ours (:data:`PUBLISHED`: the seed's Table 3, or Gym PPO for
    an undelayed baseline); ``footer``: Markdown to end with. Prints and returns the
    final-return table."""
    main = tables.label_arms(records)
    extra = tables.label_arms(list(ablations), reference=records)
    table = tables.results_table(main)
    recipe = tables.recipe_note(records + list(ablations))
    text = (f"# {title}\n\n{header.rstrip()}  \n" + (f"{recipe}  \n" if recipe else "")
            + "Cells: statistic over seeds [95% percentile-bootstrap CI].\n\n" + table)
    if len(tables.arms(main)) > 1:
        text += ("\n## Probability of improvement\n\nP(X > Y): the chance that a run of X ends above a run of Y "
                 "(ties count half), on the final return; 0.5 = no difference. The last row averages the "
                 "environments (stratified bootstrap).\n\n" + tables.improvement_table(main))
    if published is not None:
        text += published_section(records, published)
    control_pairs: tuple[tuple[str, str], ...] = ()
    if extra:
        pairs, control_pairs = tables.ablation_pairs(main, extra)
        compared = {a for pair in pairs for a in pair}
        envs = {r["env"] for r in extra}
        beside = [r for r in main if r["env"] in envs and tables.arm(r) in compared]
        text += ("\n## Ablations\n\nEach ablation arm is named by the settings it changed against the main run of its "
                 "environment and method (shown beside it). A variant is compared as P(variant > method); a negative "
                 "control of the shaping (Φ shuffled across nodes, or constant) as P(shaped arm > control), for every "
                 "shaped arm; a variant of PPO (another GAE λ, say: the textbook fix for a delay) both as "
                 "P(variant > PPO) and as P(shaped arm > variant): a gain counts only if it beats the controls "
                 "and the baseline's own fixes too.\n\n" + tables.results_table(beside + extra)
                 + "\n" + tables.improvement_table(beside + extra, pairs))
    everything = main + extra
    has_last100 = any(np.isfinite(tables.score(r, "last100_return")) for r in everything)
    scored = ("final_return",) + (("last100_return",) if has_last100 else ())
    verdicts = tables.claims_table(everything, control_pairs, scored)
    if verdicts:
        text += ("\n## The seed's claims\n\nEach claim's verdict from the comparisons it rests on: **yes** where "
                 "every P(X > Y)'s 95% CI lies above 0.5, **no** where one lies below it, else **not separated**. "
                 "Claim 3 asks whether a gain of φ_DCN is the graph's: whether it beats PPO and every control that "
                 "could fake it (a constant or shuffled Φ, PPO's own variants).\n\n" + verdicts)
    recovery = tables.recovery_table(everything)
    if recovery:
        text += ("\n## The delay gap recovered\n\nThe share of the delay's damage to PPO that each shaped arm "
                 "(and each variant of PPO on the delayed reward) recovers, (R_arm − R_PPO) / (R_PPO undelayed − "
                 "R_PPO), of the means over seeds, for the final return "
                 "and the area under the evaluation curve; 1 = all of it, 0 = none, below 0 = worse than PPO. "
                 "[95% bootstrap CI], each arm's seeds resampled on their own.\n\n" + recovery)
    if any(len(r["eval_returns"]) > 1 for r in everything if r.get("eval_returns")):
        text += ("\n## Area under the evaluation curve\n\nEach run's mean return over all its evaluations (how soon "
                 "it learned, not only where it ended).\n\n" + tables.results_table(everything, "eval_auc")
                 + ("\n" + tables.improvement_table(everything, tables.IMPROVEMENTS + control_pairs, "eval_auc")
                    if len(tables.arms(everything)) > 1 else ""))
    text += ("\n## Per seed\n\nFinal return:\n\n" + tables.per_seed_table(everything)
             + ("\nArea under the evaluation curve:\n\n" + tables.per_seed_table(everything, "eval_auc")
                if any(r.get("eval_returns") for r in everything) else ""))
    shaped = any(r["method"] != "none" for r in everything)
    diagnostics = tables.diagnostics_table(everything) if shaped else ""
    text += (f"\n## Training episodes\n\n{tables.TRAINING_RETURN_NOTE}\n\n"
             + tables.results_table(everything, "final_train_return")
             + (f"\n{tables.LAST100_NOTE}\n\n" + tables.results_table(everything, "last100_return")
                + "\n" + tables.per_seed_table(everything, "last100_return")
                + ("\nP(X > Y) on this score:\n\n"
                   + tables.improvement_table(everything, tables.IMPROVEMENTS + control_pairs, "last100_return")
                   if len(tables.arms(everything)) > 1 else "")
                if has_last100 else "")
             + (f"\n## Shaping diagnostics\n\n{tables.DIAGNOSTICS_NOTE}\n\n" + diagnostics if shaped else "")
             + (f"\n{footer.strip()}\n" if footer else ""))
    out = Path(out)
    write_atomic(out / "table.md", text)
    if any("true_returns" not in r for r in everything):  # final records (records.final_record): no curves to draw
        print(f"figures left as they are: drawn from the full records, which are not in the tree; get them with: "
              f"{records_lib.RESTORE}")
    else:
        figures.plot_curves(main, out / "curves.png")
        if extra:
            figures.plot_curves(beside + extra, out / "ablations.png")
        if shaped:
            figures.plot_diagnostics(everything, out / "diagnostics.png")
    print("final return (last evaluation):\n" + table + diagnostics)
    return table
