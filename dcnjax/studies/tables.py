"""Tables of a study's records: the final return per environment and method (Table 3's
layout; the last evaluation of the policy, and the training episodes' return beside it) and
the shaping diagnostics at the end of each run."""

from __future__ import annotations

import json
from collections import Counter, defaultdict

import numpy as np

from dcnjax.rl import diagnostics, evaluation
from dcnjax.rl.config import lift_shaped_update
from dcnjax.studies import records as records_lib, stats
from dcnjax.studies.records import flatten

#: Display names of the methods, in table order.
METHOD_NAMES: dict[str, str] = {"none": "PPO", "gcn": "φ_GCN", "dcn": "φ_DCN"}

#: Separates a method's name from the settings in which an arm differs (:func:`label_arms`).
ARM_SEPARATOR = " · "
#: Config fields that name a run rather than set it up (never part of an arm's label).
NAMING_FIELDS = ("env", "method")


def arm(record: dict) -> str:
    """The name a record's run goes by in tables and figures: the ``arm`` that
    :func:`label_arms` gave it, else its method's display name."""
    return record.get("arm") or METHOD_NAMES[record["method"]]


def label_arms(records: list[dict], reference: list[dict] | None = None) -> list[dict]:
    """Copies of ``records`` with an ``arm``: the method's display name, then (after
    :data:`ARM_SEPARATOR`) each config setting in which the record differs from the most common
    config of its env and method among ``reference`` (default: ``records``), e.g.
    ``"PPO · delay=1"`` or ``"φ_DCN · shaping.pagerank.mu=0.1"``. Records of one study with
    one config per (env, method) keep the plain method names; runs of other settings merged
    into it (an undelayed baseline, ablations) are told apart by what they changed.

    Where two configs of an env and method have as many runs (10 seeds of delayed PPO, 10 of
    undelayed PPO), the main one is the config more of the env's other runs agree with outside
    the shaping settings (the delay of φ_GCN's and φ_DCN's runs), then the first."""
    settings = lambda r: flatten(json.loads(json.dumps(r["config"])))  # as JSON: records read back or not
    reference = reference if reference is not None else records
    configs, by_env = defaultdict(Counter), defaultdict(list)
    for r in reference:
        configs[(r["env"], r["method"])][json.dumps(settings(r), sort_keys=True)] += 1
        by_env[r["env"]].append(settings(r))

    def main_config(env: str, counts: Counter) -> dict:
        top = max(counts.values())
        tied = [json.loads(c) for c, n in counts.items() if n == top]
        agree = lambda cfg: sum(all(other.get(k) == v for k, v in cfg.items() if not k.startswith("shaping"))
                                for other in by_env[env])
        return max(tied, key=agree)  # the first of the most agreed with

    modal = {key: main_config(key[0], counts) for key, counts in configs.items()}
    out = []
    for r in records:
        ref, mine = modal.get((r["env"], r["method"]), {}), settings(r)
        changed = [f"{k}={mine.get(k)}" for k in sorted(set(mine) | set(ref))
                   if k not in NAMING_FIELDS and ref and mine.get(k) != ref.get(k)]
        out.append({**r, "arm": METHOD_NAMES[r["method"]] + (ARM_SEPARATOR + ", ".join(changed) if changed else "")})
    return out


def arms(records: list[dict]) -> list[str]:
    """The arms of ``records`` in table order: by method (:data:`METHOD_NAMES`' order), each
    method's plain arm before its variants, variants in order of appearance."""
    first = {}
    for i, r in enumerate(records):
        first.setdefault(arm(r), (list(METHOD_NAMES).index(r["method"]), ARM_SEPARATOR in arm(r), i))
    return sorted(first, key=first.get)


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
    """A run's evaluations, at the iterations :func:`dcnjax.rl.evaluation.schedule` picks for
    ``config`` (a :class:`~dcnjax.rl.config.TrainConfig`): ``eval_returns`` (mean over the eval
    envs), ``eval_returns_std`` and ``eval_env_steps`` (the env steps trained before each);
    empty lists without evaluation (``eval_envs=0``)."""
    n = len(metrics["iteration"])
    due = np.asarray(evaluation.schedule(np.arange(n), warmup=config.warmup_batches, num_iterations=n,
                                         every=config.evaluation_period)) & (config.eval_envs > 0)
    pick = lambda name: [float(v) for v in np.asarray(metrics[name], np.float64)[due]]
    return {"eval_returns": pick("eval_return"), "eval_returns_std": pick("eval_return_std"),
            "eval_env_steps": pick("env_steps")}


def grouped(records: list[dict]) -> dict[tuple[str, str], list[dict]]:
    """The records by (env, :func:`arm`)."""
    groups = defaultdict(list)
    for r in records:
        groups[(r["env"], arm(r))].append(r)
    return groups


#: What a run is scored by (:func:`score`), with each score's name in table headers: its final
#: return (the last evaluation), the area under its evaluation curve (the mean of its
#: evaluations), the training episodes' return.
SCORE_LABELS: dict[str, str] = {"final_return": "final return", "eval_auc": "area under the curve",
                                "final_train_return": "training episodes",
                                "last100_return": "last 100 training episodes"}
SCORES: tuple[str, ...] = tuple(SCORE_LABELS)


def score(record: dict, field: str = "final_return") -> float:
    """A run's score by name (:data:`SCORES`): a field of its record (``last100_return``: the mean
    undelayed return of its last 100 training episodes, the φ_GCN reference's score, NaN for
    records from before it was kept), or ``eval_auc``, the mean of its evaluations' returns (the area under its evaluation curve divided by the number of
    evaluations, which the schedule spaces evenly but for the last; NaN without evaluations)."""
    if field == "eval_auc":
        returns = record.get("eval_returns") or []
        return float(np.mean(returns)) if returns else float("nan")
    if field == "last100_return" and field not in record:  # a record older than the score
        recent = records_lib.last(record, "metrics.recent_return")
        return float(recent) if recent is not None else float("nan")
    if field not in SCORES:
        raise ValueError(f"unknown score {field!r}; valid: {', '.join(SCORES)}")
    return float(record[field])


def is_control(record: dict) -> bool:
    """Whether a run is a negative control of the shaping (its Φ shuffled across nodes or made
    constant, ``shaping.potential_control``): an arm the method must beat, not a variant of it."""
    shaping = record.get("config", {}).get("shaping") or {}
    return shaping.get("potential_control", "none") != "none"


def ablation_pairs(main: list[dict], extra: list[dict]) -> tuple[tuple[tuple[str, str], ...], tuple[tuple[str, str], ...]]:
    """The comparisons P(X > Y) of an ablation table, as (all pairs, the pairs against controls),
    for ``main`` runs and the ``extra`` (ablation) runs beside them, both :func:`label_arms`-ed:

    - a variant of a shaped method: (variant, method), whether the change helps;
    - a negative control (:func:`is_control`): (shaped arm, control) for every shaped main arm of
      its envs, its own method first: a gain counts only if it beats the control;
    - a variant of PPO (no shaping: another GAE λ, say): (variant, PPO), and (shaped arm, variant)
      for every shaped main arm: the shaping must beat the baseline's own fixes too."""
    plain = lambda r: ARM_SEPARATOR not in arm(r)
    pairs, control_pairs = [], []
    for a in arms(extra):
        r = next(x for x in extra if arm(x) == a)
        method = METHOD_NAMES[r["method"]]
        shaped = [arm(x) for x in main if x["env"] == r["env"] and plain(x) and x["method"] != "none"]
        shaped = sorted(dict.fromkeys(shaped), key=lambda s: (s != method, list(METHOD_NAMES.values()).index(s)))
        if is_control(r):
            control_pairs += [(s, a) for s in shaped]
        elif r["method"] == "none":
            pairs.append((a, method))
            control_pairs += [(s, a) for s in shaped]
        else:
            pairs.append((a, method))
    pairs = list(dict.fromkeys(pairs + control_pairs))
    return tuple(pairs), tuple(dict.fromkeys(control_pairs))


#: What a report says of runs in the φ_GCN reference's recipe (ShapingConfig.recipe "reference").
REFERENCE_RECIPE_NOTE = (
    "Recipe: the φ_GCN reference's (`--preset reference`, docs/method.md §14): φ_GCN and φ_DCN here are "
    "φ_GCN-ref and φ_DCN-ref (a chain graph per episode, Φ mixed into Monte-Carlo advantages at α = {alpha})."
)


def recipe_note(records: list[dict]) -> str:
    """A line naming the shaping recipe of ``records``' shaped runs where it is the φ_GCN
    reference's (``shaping.graph_mode`` "episode"), so that its φ_GCN and φ_DCN read as φ_GCN-ref
    and φ_DCN-ref; empty for our recipe."""
    configs = [lift_shaped_update(r["config"]) for r in records if r["method"] != "none"]
    shapings = [c.get("shaping") or {} for c in configs]
    reference = [c for c, s in zip(configs, shapings) if s.get("graph_mode") == "episode"]
    if not reference:
        return ""
    alphas = ", ".join(f"{a:g}" for a in sorted({float(c.get("delta", float("nan"))) for c in reference}))
    note = REFERENCE_RECIPE_NOTE.format(alpha=alphas)
    if len(reference) < len(shapings):
        note += " Some shaped runs here are in our recipe: they differ in `shaping.graph_mode`."
    return note


def estimate_cell(samples: np.ndarray, statistic: stats.Statistic) -> str:
    """A table cell: the statistic over seeds and its 95% bootstrap CI, ``value [low, high]``."""
    est = stats.bootstrap(samples, statistic)
    return f"{est.value:.1f} [{est.low:.1f}, {est.high:.1f}]"


def results_table(records: list[dict], field: str = "final_return") -> str:
    """Table 3's layout in Markdown: one row per environment, mean and IQM per method (per
    :func:`arm`, where :func:`label_arms` has told apart runs of other settings).

    Each cell is the statistic over seeds of the runs' :func:`score` ``field`` (``final_return``:
    the last evaluation's undelayed return; ``eval_auc``: the mean of all its evaluations;
    ``final_train_return``: the training episodes' at the end), with its 95%
    percentile-bootstrap confidence interval. ``steps``: the env steps of the runs.
    """
    groups = grouped(records)
    envs = list(dict.fromkeys(r["env"] for r in records))
    methods = arms(records)
    header = ["env"] + [f"{m} {s}" for m in methods for s in ("mean", "IQM")] + ["seeds", "steps"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for env in envs:
        row, seeds, budget = [env], set(), set()
        for m in methods:
            runs = groups.get((env, m), [])
            if not runs:
                row += ["–", "–"]
                continue
            finals = finite_scores(runs, field)  # a seed that finished no episode has no return
            row += [estimate_cell(finals, "mean"), estimate_cell(finals, "iqm")] if finals.size else ["–", "–"]
            seeds.add(finals.size)
            budget.add(records_lib.last(runs[0], "env_steps"))
        row += ["/".join(map(str, sorted(seeds))), "/".join(f"{int(b):,}" for b in sorted(budget))]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


TRAINING_RETURN_NOTE = (
    "The mean true return of the training episodes that ended in the last 10% of iterations, played by "
    "the stochastic policy while it was being updated (an episode spans episode_length / unroll_length "
    "updates, and envs that never terminate end their episodes together): not the final policy's return."
)

LAST100_NOTE = (
    "The φ_GCN reference's score: the mean undelayed return of each run's last 100 training episodes "
    "(its `deque(maxlen=100)`, stochastic policy), at the end of the run, and per seed:"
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
    method; the method shown as its :func:`arm`), the diagnostics of :func:`final_diagnostics`
    as mean over seeds [min, max], and with ``with_return`` the mean final return (last
    evaluation) over the seeds. Plain PPO's runs (no shaping to diagnose) are left out."""
    groups = defaultdict(list)
    for r in records:
        if r["method"] != "none":
            groups[tuple(arm(r) if k == "method" else r[k] for k in row)].append(r)
    header = list(row) + list(diagnostics.NAMES) + (["final return"] if with_return else [])
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for key, runs in groups.items():
        cells = [str(v) for v in key]
        for name in diagnostics.NAMES:
            values = np.array([r["diagnostics"].get(name, np.nan) for r in runs], np.float64)  # older records lack newer ones
            values = values[np.isfinite(values)]
            cells.append(f"{values.mean():.3f} [{values.min():.3f}, {values.max():.3f}]" if values.size else "–")
        if with_return:
            cells.append(f"{np.nanmean([r['final_return'] for r in runs]):.1f}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def finite_scores(runs: list[dict], field: str = "final_return") -> np.ndarray:
    """The runs' finite :func:`score` ``field`` (a seed that finished no episode has none)."""
    values = np.array([score(r, field) for r in runs], np.float64)
    return values[np.isfinite(values)]


#: The comparisons of :func:`improvement_table`: (X, Y) for P(X > Y), by arm.
IMPROVEMENTS: tuple[tuple[str, str], ...] = (("φ_DCN", "φ_GCN"), ("φ_DCN", "PPO"), ("φ_GCN", "PPO"))


def improvement_table(records: list[dict], pairs: tuple[tuple[str, str], ...] = IMPROVEMENTS,
                      field: str = "final_return") -> str:
    """Markdown: per environment, the probability of improvement P(X > Y) of the :func:`score`
    ``field`` (:func:`dcnjax.studies.stats.probability_of_improvement`) [95% bootstrap CI] for each pair
    of arms, and a last row with its mean over the environments that have both
    (:func:`dcnjax.studies.stats.mean_probability_of_improvement`, stratified bootstrap)."""
    groups = grouped(records)
    envs = list(dict.fromkeys(r["env"] for r in records))
    pairs = tuple(p for p in pairs if any(groups.get((e, p[0])) and groups.get((e, p[1])) for e in envs))
    lines = ["| env | " + " | ".join(f"P({x} > {y})" for x, y in pairs) + " |", "|" + "---|" * (len(pairs) + 1)]
    scores = lambda env, a: finite_scores(groups.get((env, a), []), field)
    fmt = lambda e: f"{e.value:.2f} [{e.low:.2f}, {e.high:.2f}]"
    for env in envs:
        cells = []
        for x, y in pairs:
            sx, sy = scores(env, x), scores(env, y)
            cells.append(fmt(stats.probability_of_improvement(sx, sy)) if sx.size and sy.size else "–")
        lines.append(f"| {env} | " + " | ".join(cells) + " |")
    if len(envs) > 1:
        cells = []
        for x, y in pairs:
            both = [(scores(e, x), scores(e, y)) for e in envs if scores(e, x).size and scores(e, y).size]
            cells.append(fmt(stats.mean_probability_of_improvement(both)) + f" ({len(both)} envs)" if both else "–")
        lines.append("| **all** | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def verdict(estimates: list[stats.Estimate]) -> str:
    """A claim's verdict from its comparisons' P(X > Y) estimates (each X must beat its Y):
    ``yes`` where every 95% CI lies above 0.5, ``no`` where any lies below it (a Y beats its X),
    else ``not separated``."""
    if estimates and all(e.low > 0.5 for e in estimates):
        return "yes"
    if any(e.high < 0.5 for e in estimates):
        return "no"
    return "not separated"


def claims(controls: tuple[tuple[str, str], ...] = (),
           delayed: bool = True) -> tuple[tuple[str, tuple[tuple[str, str], ...]], ...]:
    """The seed's three claims as the comparisons P(X > Y) each needs above 0.5: φ_DCN over
    φ_GCN; φ_DCN over PPO (on the delayed reward, Table 3's claim; ``delayed=False`` names it
    without the delay, Table 2's); and, for a gain to be the graph's, φ_DCN over PPO and over
    every control in ``controls`` (pairs of :func:`ablation_pairs`: a constant or shuffled Φ,
    PPO's own variants); without controls, no third claim."""
    mine = tuple(p for p in controls if p[0] == "φ_DCN")
    return (("1. φ_DCN beats φ_GCN", (("φ_DCN", "φ_GCN"),)),
            ("2. φ_DCN beats PPO" + (" under the delay" if delayed else ""), (("φ_DCN", "PPO"),))) + (
        (("3. the gain is the graph's (φ_DCN beats PPO and every control)", (("φ_DCN", "PPO"),) + mine),) if mine else ())


#: The name of the row that averages every environment (stratified bootstrap).
ALL = "**all**"


def is_delayed(records: list[dict]) -> bool:
    """Whether any run of ``records`` trained on a delayed reward (``delay`` > 1); the claims
    of an undelayed study (MinAtar's, Table 2's question) are named without the delay."""
    return any(r["config"]["delay"] > 1 for r in records)


def claim_estimates(records: list[dict], controls: tuple[tuple[str, str], ...] = (),
                    field: str = "final_return") -> dict[str, dict[str, list[tuple[str, str, stats.Estimate]]]]:
    """The P(X > Y) of :func:`score` ``field`` [95% CI] each claim of :func:`claims` rests on, as
    ``{env: {claim: [(X, Y, estimate), ...]}}``: per environment of ``records``, and, with several,
    under :data:`ALL` their mean over the environments that have both arms
    (:func:`dcnjax.studies.stats.mean_probability_of_improvement`, stratified bootstrap); a
    comparison whose arms are not both in an env is left out, and a claim with none left."""
    groups = grouped(records)
    envs = list(dict.fromkeys(r["env"] for r in records))
    scores = lambda env, a: finite_scores(groups.get((env, a), []), field)
    out, named = {}, claims(controls, is_delayed(records))
    for env in envs + ([ALL] if len(envs) > 1 else []):
        for claim, pairs in named:
            found = []
            for x, y in pairs:
                tasks = [(scores(e, x), scores(e, y)) for e in (envs if env == ALL else [env])]
                tasks = [(sx, sy) for sx, sy in tasks if sx.size and sy.size]
                if tasks:
                    found.append((x, y, stats.mean_probability_of_improvement(tasks) if env == ALL
                                  else stats.probability_of_improvement(*tasks[0])))
            if found:
                out.setdefault(env, {})[claim] = found
    return out


def claims_table(records: list[dict], controls: tuple[tuple[str, str], ...] = (),
                 fields: tuple[str, ...] = ("final_return",)) -> str:
    """Markdown: per environment (and, with several, their mean, stratified bootstrap) and claim
    of :func:`claims`, its :func:`verdict` and the P(X > Y) [95% CI] it rests on
    (:func:`claim_estimates`), for each :func:`score` in ``fields``; a claim with none of its arms
    in ``records`` is left out."""
    found = {f: claim_estimates(records, controls, f) for f in fields}
    fmt = lambda e: f"{e.value:.2f} [{e.low:.2f}, {e.high:.2f}]"
    cell = lambda ests: (f"**{verdict([e for _, _, e in ests])}**: "
                         + "; ".join(f"P({x} > {y}) = {fmt(e)}" for x, y, e in ests)) if ests else "–"
    lines = ["| env | claim | " + " | ".join(f"{SCORE_LABELS[f]}: verdict, P(X > Y)" for f in fields) + " |",
             "|" + "---|" * (len(fields) + 2)]
    envs, named = list(dict.fromkeys(r["env"] for r in records)), claims(controls, is_delayed(records))
    for env in envs + ([ALL] if len(envs) > 1 else []):
        for claim, _ in named:
            cells = [cell(found[f].get(env, {}).get(claim, [])) for f in fields]
            if any(c != "–" for c in cells):
                lines.append(f"| {env} | {claim} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n" if len(lines) > 2 else ""


def published_comparison_table(records: list[dict], published: dict[str, dict[str, float]]) -> str:
    """Markdown: per environment of a study's records (its main runs: one config per method
    and delay), our mean final return of φ_GCN and φ_DCN beside a published table's means
    (``published[env][method]``, e.g. :data:`dcnjax.studies.published.SEED_TABLE3`, labelled theirs),
    and our PPO on the delayed reward and, where the records hold it (``delay`` 1), on the
    undelayed one (:func:`recovery_table` gives the share of the gap each arm recovers)."""
    envs = list(dict.fromkeys(r["env"] for r in records))
    mean = lambda runs: float(np.mean(finite_scores(runs))) if finite_scores(runs).size else float("nan")
    show = lambda v: "–" if not np.isfinite(v) else f"{v:.1f}"
    lines = ["| env | φ_GCN ours | φ_GCN theirs | φ_DCN ours | φ_DCN theirs | PPO ours | PPO undelayed ours |",
             "|" + "---|" * 7]
    for env in envs:
        runs = [r for r in records if r["env"] == env]
        delay = max(r["config"]["delay"] for r in runs)
        of = lambda method, d=delay: [r for r in runs if r["method"] == method and r["config"]["delay"] == d]
        ours = {m: mean(of(m)) for m in ("gcn", "dcn", "none")}
        undelayed = mean(of("none", 1)) if delay > 1 else float("nan")
        theirs = published.get(env, {})
        lines.append(f"| {env} | {show(ours['gcn'])} | {show(theirs.get('gcn', np.nan))} | {show(ours['dcn'])} | "
                     f"{show(theirs.get('dcn', np.nan))} | {show(ours['none'])} | {show(undelayed)} |")
    return "\n".join(lines) + "\n"


def recovery_cell(estimate: stats.Recovery) -> str:
    """A share of the delay gap as a table cell, ``value [low, high]`` in percent, with the
    fraction of resamples in which the gap vanished where there were any."""
    if not np.isfinite(estimate.value):
        return "– (no gap)"
    pct = lambda v: f"{v:.0%}" if np.isfinite(v) else "?"
    cell = f"{pct(estimate.value)} [{pct(estimate.low)}, {pct(estimate.high)}]"
    return cell + (f" (no gap in {estimate.undefined:.0%} of resamples)" if estimate.undefined > 0 else "")


def recovery_table(records: list[dict], fields: tuple[str, ...] = ("final_return", "eval_auc")) -> str:
    """Markdown: per environment whose records hold plain PPO on the delayed reward (the arm
    ``PPO``) and on the undelayed reward (``delay`` 1), each shaped arm's share of the delay gap
    it recovers, and each variant of PPO on the delayed reward (another GAE λ, say)
    (:func:`dcnjax.studies.stats.recovery_share`, of the means over seeds) [95% bootstrap CI],
    for each :func:`score` in ``fields``; an empty string where no environment has both."""
    groups = grouped(records)
    envs = list(dict.fromkeys(r["env"] for r in records))
    header = ["env", "arm", "PPO", "PPO undelayed"] + [f"{SCORE_LABELS[f]}: recovered" for f in fields]
    lines = []
    for env in envs:
        runs = [r for r in records if r["env"] == env]
        delay = max(r["config"]["delay"] for r in runs)
        delayed = groups.get((env, METHOD_NAMES["none"]), [])
        undelayed = [r for r in runs if r["method"] == "none" and r["config"]["delay"] == 1]
        if delay == 1 or not delayed or not undelayed:
            continue
        shaped = [a for a in arms(runs) if a != METHOD_NAMES["none"]
                  and any(r["config"]["delay"] == delay for r in groups[(env, a)])]
        for name in shaped:
            cells = [env, name, f"{np.mean(finite_scores(delayed)):.1f}", f"{np.mean(finite_scores(undelayed)):.1f}"]
            for field in fields:
                parts = [finite_scores(group, field) for group in (delayed, undelayed, groups[(env, name)])]
                cells.append(recovery_cell(stats.recovery_share(*parts)) if all(p.size for p in parts) else "–")
            lines.append("| " + " | ".join(cells) + " |")
    if not lines:
        return ""
    return "\n".join(["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + lines) + "\n"


def per_seed_table(records: list[dict], field: str = "final_return") -> str:
    """Markdown: one row per environment and arm, each seed's :func:`score` ``field`` in a
    column of its own (– where the arm has no such seed or it has no score)."""
    groups = grouped(records)
    seeds = sorted({r["seed"] for r in records})
    lines = ["| env | arm | " + " | ".join(f"seed {s}" for s in seeds) + " |", "|" + "---|" * (len(seeds) + 2)]
    for env in dict.fromkeys(r["env"] for r in records):
        for name in arms([r for r in records if r["env"] == env]):
            by_seed = {r["seed"]: score(r, field) for r in groups[(env, name)]}
            show = lambda v: f"{v:.1f}" if v is not None and np.isfinite(v) else "–"
            lines.append(f"| {env} | {name} | " + " | ".join(show(by_seed.get(s)) for s in seeds) + " |")
    return "\n".join(lines) + "\n"


def budget_label(record: dict) -> str:
    """A run's budget in agent steps, with its emulator frames where it has them (Atari)."""
    steps = int(record["budget"])
    return f"{steps:,} agent steps" + (f" ({steps * 4:,} frames)" if "frames" in record else "")


def anchor_table(records: list[dict], anchors: dict, label: str) -> str:
    """Markdown: per environment and arm, our final return (mean [95% CI]) beside a published
    figure for the same task (``anchors[env]``, a :class:`dcnjax.studies.published.Anchor`, e.g.
    :data:`dcnjax.studies.published.CLEANRL_PPO_1M`, under the column ``label``) only where our runs'
    budget is the anchor's; elsewhere the cell says that no published figure exists at our
    budget, and which one does."""
    groups = grouped(records)
    lines = [f"| env | arm | budget | ours, mean | {label} | source |", "|---|---|---|---|---|---|"]
    for (env, name), runs in groups.items():
        finals = finite_scores(runs)
        ours = estimate_cell(finals, "mean") if finals.size else "–"
        anchor = anchors.get(env)
        if anchor is None:
            theirs, source = "–", "–"
        elif int(runs[0]["budget"]) == anchor.agent_steps:
            theirs, source = anchor.cell(), anchor.source
        else:
            theirs = f"none at this budget (theirs: {anchor.cell()} at {anchor.agent_steps:,} agent steps)"
            source = anchor.source
        lines.append(f"| {env} | {name} | {budget_label(runs[0])} | {ours} | {theirs} | {source} |")
    return "\n".join(lines) + "\n"
