"""Tables of a study's records: the final return per environment and method (Table 3's
layout; the last evaluation of the policy, and the training episodes' return beside it) and
the shaping diagnostics at the end of each run."""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from dcnjax import diagnostics, evaluation, stats

#: Display names of the methods, in table order.
METHOD_NAMES: dict[str, str] = {"none": "PPO", "gcn": "φ_GCN", "dcn": "φ_DCN"}


def _last_tenth(iterations: int) -> int:
    """How many iterations the end of a run is: the last 10%, at least one."""
    return max(1, iterations // 10)


def final_train_return(return_sums: np.ndarray, episodes: np.ndarray) -> float:
    """Mean true return of the training episodes that ended in the last 10% of iterations
    (or, if none did, in the last iteration in which any did); NaN if no episode ever ended.

    Not the final policy's return: these episodes were played by the stochastic policy of
    many updates (a 1,000-step episode spans 1,000 / unroll_length of them). A run's final
    return is its last evaluation (:func:`evaluations`)."""
    k = _last_tenth(len(episodes))
    if episodes[-k:].sum() == 0:
        ended = np.flatnonzero(episodes)
        if ended.size == 0:
            return float("nan")
        k = len(episodes) - ended[-1]
    return float(return_sums[-k:].sum() / episodes[-k:].sum())


def evaluations(metrics: dict[str, np.ndarray], config) -> dict[str, list[float]]:
    """A run's evaluations, at the iterations :func:`dcnjax.evaluation.schedule` picks for
    ``config`` (a :class:`~dcnjax.config.TrainConfig`): ``eval_returns`` (mean over the eval
    envs), ``eval_returns_std`` and ``eval_env_steps`` (the env steps trained before each);
    empty lists without evaluation (``eval_envs=0``)."""
    n = len(metrics["iteration"])
    due = np.asarray(evaluation.schedule(np.arange(n), warmup=config.warmup_batches, num_iterations=n,
                                         every=config.evaluation_period)) & (config.eval_envs > 0)
    pick = lambda name: [float(v) for v in np.asarray(metrics[name], np.float64)[due]]
    return {"eval_returns": pick("eval_return"), "eval_returns_std": pick("eval_return_std"),
            "eval_env_steps": pick("env_steps")}


def _grouped(records: list[dict]) -> dict[tuple[str, str], list[dict]]:
    groups = defaultdict(list)
    for r in records:
        groups[(r["env"], r["method"])].append(r)
    return groups


def _cell(samples: np.ndarray, statistic: stats.Statistic) -> str:
    est = stats.bootstrap(samples, statistic)
    return f"{est.value:.1f} [{est.low:.1f}, {est.high:.1f}]"


def results_table(records: list[dict], field: str = "final_return") -> str:
    """Table 3's layout in Markdown: one row per environment, mean and IQM per method.

    Each cell is the statistic over seeds of the record's ``field`` (``final_return``: the last
    evaluation's undelayed return; ``final_train_return``: the training episodes' at the end),
    with its 95% percentile-bootstrap confidence interval. ``steps``: the env steps of the runs.
    """
    groups = _grouped(records)
    envs = list(dict.fromkeys(r["env"] for r in records))
    methods = [m for m in METHOD_NAMES if any(r["method"] == m for r in records)]
    header = ["env"] + [f"{METHOD_NAMES[m]} {s}" for m in methods for s in ("mean", "IQM")] + ["seeds", "steps"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for env in envs:
        row, seeds, budget = [env], set(), set()
        for m in methods:
            runs = groups.get((env, m), [])
            if not runs:
                row += ["–", "–"]
                continue
            finals = np.array([r[field] for r in runs], np.float64)
            finals = finals[np.isfinite(finals)]  # a seed that finished no episode has no return
            row += [_cell(finals, "mean"), _cell(finals, "iqm")] if finals.size else ["–", "–"]
            seeds.add(finals.size)
            budget.add(runs[0]["env_steps"][-1])
        row += ["/".join(map(str, sorted(seeds))), "/".join(f"{int(b):,}" for b in sorted(budget))]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


TRAINING_RETURN_NOTE = (
    "The mean true return of the training episodes that ended in the last 10% of iterations, played by "
    "the stochastic policy while it was being updated (an episode spans episode_length / unroll_length "
    "updates, and envs that never terminate end their episodes together): not the final policy's return."
)

DIAGNOSTICS_NOTE = (
    "Each diagnostic's mean over the last 10% of a run's iterations (NaN ones skipped), then the "
    "mean over seeds [min, max]. `dcn_supervised` is the DCN's cross-entropy on its labels: ln 2 = "
    "0.693 for predicting ½ everywhere, `label_entropy` its floor."
)


def final_diagnostics(metrics: dict[str, np.ndarray]) -> dict[str, float]:
    """One run's shaping diagnostics at the end: each one's mean over the last 10% of
    iterations (at least one), NaN entries skipped (NaN if all are)."""
    out = {}
    for name in diagnostics.NAMES:
        values = np.asarray(metrics[name], np.float64)
        tail = values[len(values) - _last_tenth(len(values)):]
        out[name] = float(np.nanmean(tail)) if np.isfinite(tail).any() else float("nan")
    return out


def diagnostics_table(records: list[dict], row: tuple[str, ...] = ("env", "method"), *, with_return: bool = False) -> str:
    """Markdown: one row per distinct value of the record fields ``row`` (e.g. environment and
    method), the diagnostics of :func:`final_diagnostics` as mean over seeds [min, max], and
    with ``with_return`` the mean final return (last evaluation) over the seeds. Plain PPO's runs (no
    shaping to diagnose) are left out."""
    groups = defaultdict(list)
    for r in records:
        if r["method"] != "none":
            groups[tuple(r[k] for k in row)].append(r)
    header = list(row) + list(diagnostics.NAMES) + (["final return"] if with_return else [])
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for key, runs in groups.items():
        cells = [METHOD_NAMES.get(v, v) if k == "method" else str(v) for k, v in zip(row, key)]
        for name in diagnostics.NAMES:
            values = np.array([r["diagnostics"][name] for r in runs], np.float64)
            values = values[np.isfinite(values)]
            cells.append(f"{values.mean():.3f} [{values.min():.3f}, {values.max():.3f}]" if values.size else "–")
        if with_return:
            cells.append(f"{np.nanmean([r['final_return'] for r in runs]):.1f}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
