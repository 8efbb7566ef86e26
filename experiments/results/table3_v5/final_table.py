"""Table 3's final table (issue 50): the seed's six tasks at the φ_GCN reference's protocol, the
reference block's six arms, from whichever envs are finished.

    python experiments/results/table3_v5/final_table.py      # writes table.md and table3.png beside it

Per env, the seed's φ_GCN and φ_DCN beside our six arms' final return and last-100 score (mean
[95% bootstrap CI]); the share of the delay gap each arm recovers; the verdict on each of the
seed's three claims (:func:`dcnjax.studies.tables.claim_estimates`, :func:`~dcnjax.studies.tables.verdict`),
per env and over every finished env (stratified bootstrap, as ``reference_all/`` merges them); and
the reference recipe's labels (``class1_share``, ``labelled_node_fraction``), flagged where they
leave the graph nothing to learn. An env is finished when each of its folders holds a
``table.md`` and its records; any other is listed as not run yet, so the table is rebuilt as each
env lands and is complete with all six. Nothing is trained; the records are only read.
"""

from __future__ import annotations

import dataclasses
import io
from pathlib import Path

import numpy as np
import tyro

from dcnjax.studies import cli, published, records, report, stats, tables
from dcnjax.studies.records import write_atomic

HERE = Path(__file__).resolve().parent

#: The seed's six Table 3 rows in the study's order (run.sh's; ``reference_all/`` merges the first
#: three in it, so its stratified "all" estimates are drawn alike), each with the folders of the
#: reference block that answer it: (main parts, ablation parts). Hopper-v5's controls ran as
#: programs of their own (step 1); every other env's six arms are one folder, its controls tabled
#: from their records' ``variant``.
ENVS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "Hopper-v5": (("hopper_reference_main",), ("hopper_reference_constant", "hopper_reference_lambda1")),
    "Walker2d-v5": (("walker2d_reference",), ()),
    "HalfCheetah-v5": (("halfcheetah_reference",), ()),
    "Swimmer-v5": (("swimmer_reference",), ()),
    "Ant-v5": (("ant_reference",), ()),
    "Humanoid-v5": (("humanoid_reference",), ()),
}

#: The block's six arms as :func:`dcnjax.studies.tables.label_arms` names them, with the names this
#: table gives them, in column order.
ARMS: dict[str, str] = {
    "PPO": "PPO", "PPO · delay=1": "PPO undelayed", "φ_GCN": "φ_GCN-ref", "φ_DCN": "φ_DCN-ref",
    "φ_DCN · shaping.potential_control=constant": "constant-Φ mix", "PPO · gae_lambda=1.0": "PPO λ = 1",
}
DELAYED, UNDELAYED = "PPO", "PPO · delay=1"
#: The controls a gain of φ_DCN-ref must beat, beside PPO, to be the graph's (the third claim,
#: :func:`dcnjax.studies.tables.claims`): the Monte-Carlo mix with a constant Φ, and PPO with λ = 1.
CONTROLS: tuple[tuple[str, str], ...] = (("φ_DCN", "φ_DCN · shaping.potential_control=constant"),
                                         ("φ_DCN", "PPO · gae_lambda=1.0"))

#: The scores the table reports: the final policy's return and the reference's own.
SCORES: tuple[str, ...] = ("final_return", "last100_return")

NOT_RUN = "not run yet"

#: ``class1_share`` below this (or above 1 minus it), as the mean over an arm's seeds, is flagged.
DEGENERATE_SHARE = 0.05
#: The labels' diagnostics shown per env, for the arms that learn from them.
LABEL_DIAGNOSTICS: tuple[str, ...] = ("class1_share", "labelled_node_fraction")
LABELLED_ARMS: tuple[str, ...] = ("φ_GCN", "φ_DCN")


@dataclasses.dataclass(frozen=True)
class Args:
    """Build Table 3's final table from the finished envs of the reference block."""

    root: Path = HERE
    """The study's folder: its parts' folders are read from it, table.md and table3.png written to it."""


def finished(folder: Path) -> bool:
    """Whether a part's folder is finished: it holds a table.md (written when its runs end) and its
    records. A table.md without records is an error, not an unfinished part (a committed folder's
    records moved away for a while: retry once they are back)."""
    if not (folder / "table.md").is_file():
        return False
    if not records.has_records(folder / "results.jsonl"):
        raise cli.fail(f"{folder} has a table.md but no results.jsonl(.xz) nor results.final.jsonl: "
                       "are its records moved away for now?")
    return True


def env_records(root: Path, env: str) -> list[dict] | None:
    """An env's records, each with its :func:`dcnjax.studies.tables.label_arms` arm (a main part's
    controls and every ablation part named by what they changed against its main runs, as
    ``merge_results.py`` names them); None if any of its folders is not :func:`finished`. Fails
    unless they hold exactly the block's six arms (:data:`ARMS`) of this env."""
    parts, ablations = ENVS[env]
    if not all(finished(root / part) for part in parts + ablations):
        return None
    read = lambda names: [r for name in names for r in records.read_records(root / name / "results.jsonl", per_iteration=False)]
    main, beside = records.split_variants(read(parts))
    labelled = tables.label_arms(main) + tables.label_arms(beside + read(ablations), reference=main)
    found = {(r["env"], tables.arm(r)) for r in labelled}
    if found != {(env, a) for a in ARMS}:
        raise cli.fail(f"{env}: expected the reference block's six arms of {env}, found {sorted(found)}")
    return labelled


def finished_records(root: Path) -> dict[str, list[dict] | None]:
    """Every env of :data:`ENVS`, in order, with its :func:`env_records` (None: not run yet)."""
    return {env: env_records(root, env) for env in ENVS}


def fmt(estimate: stats.Estimate) -> str:
    """A P(X > Y) estimate as ``value [low, high]``."""
    return f"{estimate.value:.2f} [{estimate.low:.2f}, {estimate.high:.2f}]"


def claim_cell(found: list[tuple[str, str, stats.Estimate]]) -> str:
    """A claim's verdict and the P(X > Y) [95% CI] it rests on, each named by its Y where there are several."""
    if not found:
        return "–"
    named = lambda y, e: fmt(e) if len(found) == 1 else f"vs {ARMS.get(y, y)} {fmt(e)}"
    return f"**{tables.verdict([e for _, _, e in found])}**: " + "; ".join(named(y, e) for _, y, e in found)


def claims_section(by_env: dict[str, list[dict] | None], field: str) -> str:
    """Markdown: one row per env of :data:`ENVS` (not run yet where unfinished) and one over every
    finished env, the verdict on each of the seed's three claims on the
    :func:`~dcnjax.studies.tables.score` ``field``."""
    finished = [r for rs in by_env.values() if rs for r in rs]
    found = tables.claim_estimates(finished, CONTROLS, field)
    claims = [name for name, _ in tables.claims(CONTROLS, tables.is_delayed(finished))]
    done = [env for env, rs in by_env.items() if rs]
    seeds = lambda env: str(len({r["seed"] for r in by_env[env]})) if by_env[env] else "–"
    cells = lambda env: [claim_cell(found.get(env, {}).get(c, [])) for c in claims]
    lines = ["| env | seeds | " + " | ".join(claims) + " |", "|" + "---|" * (len(claims) + 2)]
    for env, rs in by_env.items():
        lines.append(f"| {env} | {seeds(env)} | " + " | ".join(cells(env) if rs else [NOT_RUN] * len(claims)) + " |")
    overall = cells(tables.ALL) if tables.ALL in found else ["– (one env: its row)" if done else NOT_RUN] * len(claims)
    lines.append(f"| {tables.ALL} ({len(done)} of {len(by_env)} envs) | {'/'.join(map(seeds, done)) or '–'} | "
                 + " | ".join(overall) + " |")
    return "\n".join(lines) + "\n"


def header_lines(header: list[str]) -> list[str]:
    """A markdown table's header row and rule."""
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]


def not_run_row(env: str, columns: int) -> str:
    """The row of an env not finished yet, in a table of ``columns`` columns after env and arm."""
    return f"| {env} | – | {NOT_RUN} |" + " – |" * (columns - 3)


def returns_section(by_env: dict[str, list[dict] | None], field: str) -> str:
    """Markdown: per env, the seed's φ_GCN and φ_DCN (Table 3) beside each of our six arms' mean
    :func:`~dcnjax.studies.tables.score` ``field`` [95% bootstrap CI]."""
    header = ["env", "seed φ_GCN", "seed φ_DCN"] + list(ARMS.values())
    lines = header_lines(header)
    for env, rs in by_env.items():
        seed = published.SEED_TABLE3[env]
        groups = tables.grouped(rs or [])
        cells = [tables.estimate_cell(tables.finite_scores(groups[(env, a)], field), "mean") for a in ARMS] if rs \
            else [NOT_RUN] + ["–"] * (len(ARMS) - 1)
        lines.append(f"| {env} | {seed['gcn']:.1f} | {seed['dcn']:.1f} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def recovery_section(by_env: dict[str, list[dict] | None]) -> str:
    """Markdown: per finished env and score, PPO's mean on the delayed and the undelayed reward, and
    the share of that gap each other arm recovers (:func:`dcnjax.studies.stats.recovery_share`)."""
    arms = [a for a in ARMS if a not in (DELAYED, UNDELAYED)]
    header = ["env", "score", ARMS[DELAYED], ARMS[UNDELAYED]] + [ARMS[a] for a in arms]
    lines = header_lines(header)
    for env, rs in by_env.items():
        if not rs:
            lines.append(not_run_row(env, len(header)))
            continue
        groups = tables.grouped(rs)
        for field in SCORES:
            of = lambda a: tables.finite_scores(groups[(env, a)], field)
            delayed, undelayed = of(DELAYED), of(UNDELAYED)
            cells = [tables.recovery_cell(stats.recovery_share(delayed, undelayed, of(a))) for a in arms]
            lines.append(f"| {env} | {tables.SCORE_LABELS[field]} | {delayed.mean():.1f} | {undelayed.mean():.1f} | "
                         + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def label_note(shares: np.ndarray) -> str:
    """What an arm's ``class1_share`` over its seeds says of its labels: nothing to learn where
    class 1 is (nearly) absent, little beyond "a payout step" where nearly every payout is class 1."""
    mean, empty = float(shares.mean()), int(np.sum(shares == 0))
    notes = []
    if mean < DEGENERATE_SHARE:
        notes.append("**degenerate**: almost no 20-step payout reaches 8.32, so almost every label is class 0 and "
                     "the graph has nothing to learn; its Φ is a near-constant")
    elif mean > 1 - DEGENERATE_SHARE:
        notes.append("nearly every payout reaches 8.32: class 0 is little more than each episode's first node, so "
                     "the labels say \"a payout step\", little about which payouts are good")
    if empty and mean >= DEGENERATE_SHARE:
        notes.append(f"{empty} of {shares.size} seeds without a class-1 label")
    return "; ".join(notes) or "–"


def labels_section(by_env: dict[str, list[dict] | None]) -> str:
    """Markdown: per env, the label diagnostics (:data:`LABEL_DIAGNOSTICS`, each run's mean over its
    last 10% of iterations) of the arms that learn from labels, mean over seeds [min, max], with a
    note where the recipe degenerates (:func:`label_note`)."""
    header = ["env", "arm"] + list(LABEL_DIAGNOSTICS) + ["note"]
    lines = header_lines(header)
    for env, rs in by_env.items():
        if not rs:
            lines.append(not_run_row(env, len(header)))
            continue
        groups = tables.grouped(rs)
        for a in LABELLED_ARMS:
            values = {d: np.array([r["diagnostics"].get(d, np.nan) for r in groups[(env, a)]], np.float64)
                      for d in LABEL_DIAGNOSTICS}
            cells = [f"{v.mean():.3f} [{v.min():.3f}, {v.max():.3f}]" for v in values.values()]
            lines.append(f"| {env} | {ARMS[a]} | " + " | ".join(cells) + f" | {label_note(values['class1_share'])} |")
    return "\n".join(lines) + "\n"


def plot(by_env: dict[str, list[dict] | None], path: Path) -> None:
    """One panel per env of :data:`ENVS`: our six arms' mean final return and last-100 score with
    their 95% bootstrap CIs, and the seed's φ_GCN and φ_DCN (stars) beside our φ_GCN-ref and
    φ_DCN-ref; an unfinished env's panel holds the seed's values alone, marked not run yet."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(15, 8), squeeze=False)
    x = np.arange(len(ARMS))
    styles = {"final_return": dict(marker="o", color="C0", label="ours: final return"),
              "last100_return": dict(marker="s", color="C2", mfc="none", label="ours: last 100 training episodes")}
    for ax, (env, rs) in zip(axes.flat, by_env.items()):
        groups = tables.grouped(rs or [])
        for offset, (field, style) in zip((-0.12, 0.12), styles.items() if rs else ()):
            est = [stats.bootstrap(tables.finite_scores(groups[(env, a)], field), "mean") for a in ARMS]
            mean = np.array([float(e.value) for e in est])
            err = np.array([[mean[i] - float(e.low), float(e.high) - mean[i]] for i, e in enumerate(est)]).T
            ax.errorbar(x + offset, mean, yerr=err, linestyle="none", capsize=3, **style)
        seed = published.SEED_TABLE3[env]
        where = {m: list(ARMS).index(a) for m, a in (("gcn", "φ_GCN"), ("dcn", "φ_DCN"))}
        ax.scatter([where["gcn"] + 0.3, where["dcn"] + 0.3], [seed["gcn"], seed["dcn"]], marker="*", s=160,
                   color="C3", zorder=3, label="seed's Table 3 (Gym v2, 10 runs)")
        if not rs:
            ax.text(0.5, 0.5, NOT_RUN, transform=ax.transAxes, ha="center", va="center", fontsize=14, color="gray")
            ax.set_ylim(0, 1.3 * max(seed.values()))  # not the seed's two values' span alone
        seeds = f", {len({r['seed'] for r in rs})} seeds" if rs else ""
        ax.set_title(f"{env}{seeds}")
        ax.set_xticks(x, list(ARMS.values()), rotation=30, ha="right", fontsize=8)
        ax.set_xlim(-0.5, len(ARMS) - 0.5)
        ax.set_ylabel("true episode return")
        ax.grid(alpha=0.3, axis="y")
    handles, labels = max((ax.get_legend_handles_labels() for ax in axes.flat), key=lambda hl: len(hl[0]))
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=9)
    fig.suptitle("Table 3 at the reference's protocol (Gymnasium v5, 3M steps, reward delayed 20 steps): "
                 "mean [95% CI] over seeds", fontsize=11)
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    plt.close(fig)
    write_atomic(path, buffer.getvalue())


COMMAND = "python experiments/results/table3_v5/final_table.py"


def text(by_env: dict[str, list[dict] | None]) -> str:
    """table.md: the claims' verdicts first, then the returns beside the seed's, the delay gap
    recovered and the labels."""
    done = [env for env, rs in by_env.items() if rs]
    runs = [r for rs in by_env.values() if rs for r in rs]
    waiting = [env for env, rs in by_env.items() if not rs]
    out = ("# Table 3 at the reference's protocol: the final table\n\n"
           f"Built by `{COMMAND}` from the finished envs of the reference block ({', '.join(done) or 'none'}"
           + (f"; not run yet: {', '.join(waiting)}" if waiting else "") + "). Every arm 3M agent steps, the reward "
           "delayed by 20 steps (PPO undelayed excepted), evaluation seeds from 100, `--preset reference`. "
           + (tables.recipe_note(runs) + " " if runs else "") + report.NATIVE_CAVEAT + "\n\n"
           "The arms: PPO; PPO on the undelayed reward (the ceiling); φ_GCN-ref; φ_DCN-ref; the constant-Φ "
           "Monte-Carlo mix (the recipe's control: the mix without a graph); PPO with GAE λ = 1 (the textbook fix "
           "for a delay). The seed's Table 3: means of 10 runs on Gym's MuJoCo v2 tasks, no spread and no "
           "stated budget (the φ_GCN reference, whose PPO the seed follows, trains 3M steps on them). Compare "
           "orderings, not values.\n\n"
           "## The seed's claims\n\nEach verdict from the P(X > Y) it rests on [95% bootstrap CI]: **yes** where "
           "every CI lies above 0.5, **no** where one lies below it, else **not separated**. Claim 3: φ_DCN-ref "
           "must beat PPO, the constant-Φ mix and PPO λ = 1. The **all** row averages the finished envs "
           "(stratified bootstrap: each env's runs of each arm resampled on their own).\n\n")
    for field in SCORES:
        out += f"{tables.SCORE_LABELS[field].capitalize()}:\n\n" + claims_section(by_env, field) + "\n"
    out += ("## Beside the seed's Table 3\n\nMean over seeds [95% bootstrap CI]. Final return: the last "
            "evaluation, 16 fresh undelayed episodes, deterministic policy.\n\n" + returns_section(by_env, "final_return")
            + "\nThe last-100 score, the φ_GCN reference's own: the mean undelayed return of each run's last 100 "
            "training episodes (stochastic policy) at the end of the run.\n\n" + returns_section(by_env, "last100_return")
            + "\n## The delay gap recovered\n\nThe share of the delay's damage to PPO each arm recovers, "
            "(R_arm − R_PPO) / (R_PPO undelayed − R_PPO), of the means over seeds [95% bootstrap CI, each arm's "
            "seeds resampled on their own]: 1 = all of it, 0 = none, below 0 = worse than PPO.\n\n"
            + recovery_section(by_env)
            + "\n## The labels\n\nThe reference recipe labels node 0 class 0 and each payout (and terminal) node class 1 "
            "only where its 20-step payment reaches 8.32. `class1_share`: the share of class 1 among the labelled "
            "nodes of the episodes fitted; `labelled_node_fraction`: the share of nodes labelled; each run's mean "
            "over its last 10% of iterations, then mean over seeds [min, max]. Flagged where class 1 is under "
            f"{DEGENERATE_SHARE:.0%} or over {1 - DEGENERATE_SHARE:.0%} of the labels.\n\n" + labels_section(by_env)
            + "\n![Table 3: our six arms beside the seed's values, per env](table3.png)\n")
    return out


def build(root: Path) -> str:
    """Write ``root``/table.md and table3.png from the finished envs; returns table.md's text."""
    by_env = finished_records(root)
    out = text(by_env)
    write_atomic(root / "table.md", out)
    plot(by_env, root / "table3.png")
    return out


def main(args: Args) -> None:
    out = build(args.root)
    print(out[out.index("## The seed's claims"):out.index("## Beside")])


if __name__ == "__main__":
    main(tyro.cli(Args, description=__doc__.split("\n")[0]))
