"""Figures of a study's records: the learning curves (Figure 4's layout: evaluation and
training returns) and the shaping diagnostics per iteration."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from dcnjax.studies import stats
from dcnjax.studies.records import write_atomic
from dcnjax.studies.tables import arms, grouped


def _band(ax, x, y, band_alpha: float = 0.25, **style):
    """Mean over seeds (rows of ``y``) and its 95% bootstrap band, from the first point at which
    every seed has a value; returns the line, or None if there is no such point."""
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    valid = np.all(np.isfinite(y), axis=0)
    if not valid.any():
        return None
    start = int(np.argmax(valid))
    x, y = x[start:], y[:, start:]
    est = stats.bootstrap(y, "mean", resamples=1000)
    (line,) = ax.plot(x, est.value, marker="o" if len(x) < 20 else None, **style)
    ax.fill_between(x, est.low, est.high, alpha=band_alpha, color=line.get_color())
    return line


def plot_curves(records: list[dict], path: Path) -> None:
    """Figure 4's layout: the final policy's return against env steps, one panel per
    environment, the mean over seeds and its 95% bootstrap band per method (per
    :func:`~dcnjax.studies.tables.arm`): the evaluations (thick), and the training episodes' return
    (thin, same colour)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = grouped(records)
    envs = list(dict.fromkeys(r["env"] for r in records))
    cols = min(3, len(envs))
    rows = -(-len(envs) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.5 * cols, 3.4 * rows), squeeze=False)
    for ax, env in zip(axes.flat, envs):
        for m in arms(records):
            runs = groups.get((env, m))
            if not runs:
                continue
            name = f"{m} (n={len(runs)})"
            evaluated = None
            if runs[0].get("eval_returns"):
                evaluated = _band(ax, runs[0]["eval_env_steps"], [r["eval_returns"] for r in runs],
                                  label=f"{name}, evaluation", linewidth=2.0)
            _band(ax, runs[0]["env_steps"], [r["true_returns"] for r in runs], band_alpha=0.08, linewidth=0.8,
                  color=evaluated.get_color() if evaluated else None,
                  label=f"{name}, training episodes", alpha=0.7)
        delays = sorted({r["config"]["delay"] for r in records if r["env"] == env and "config" in r})
        delay = delays[-1] if delays else None  # the delayed runs' (an undelayed baseline is labelled by its arm)
        ax.set_title(f"{env}" + ("" if delay is None else " (undelayed)" if delay == 1 else f" (reward delayed {delay} steps)"))
        ax.set_xlabel("environment steps")
        ax.set_ylabel("true episode return")
        ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(envs):]:
        ax.axis("off")
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=120)
    plt.close(fig)
    write_atomic(path, buffer.getvalue())


#: The diagnostics :func:`plot_diagnostics` draws, with their goals (a dashed line).
PLOTTED_DIAGNOSTICS: dict[str, float] = {
    "shaping_to_reward_std": 0.1, "shaping_advantage_share": 0.1, "potential_return_spearman": 0.3,
}


def plot_diagnostics(records: list[dict], path: Path) -> None:
    """The shaping diagnostics per iteration: one column per environment, one row per
    :data:`PLOTTED_DIAGNOSTICS` entry, the mean over seeds per shaping method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = grouped(records)
    envs = list(dict.fromkeys(r["env"] for r in records))
    shaped = arms([r for r in records if r["method"] != "none"])
    rows = len(PLOTTED_DIAGNOSTICS)
    fig, axes = plt.subplots(rows, len(envs), figsize=(3.6 * len(envs), 2.6 * rows), squeeze=False)
    for col, env in enumerate(envs):
        for row, (name, goal) in enumerate(PLOTTED_DIAGNOSTICS.items()):
            ax = axes[row, col]
            for m in shaped:
                runs = groups.get((env, m))
                if not runs:
                    continue
                x = np.asarray(runs[0]["env_steps"], np.float64)
                values = np.array([r["metrics"][name] for r in runs], np.float64)
                defined = np.isfinite(values).any(axis=0)  # a constant Φ's Spearman never is
                y = np.full(len(x), np.nan)
                y[defined] = np.nanmean(values[:, defined], axis=0)
                ax.plot(x[1:], y[1:], label=m)  # the first iteration is the warm-up
            ax.axhline(goal, color="gray", linestyle="--", linewidth=0.8)
            ax.set_title(f"{env}: {name}", fontsize=9)
            ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
            ax.grid(alpha=0.3)
            if row == rows - 1:
                ax.set_xlabel("environment steps")
            if col == 0 and row == 0:
                ax.legend(fontsize=8)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    plt.close(fig)
    write_atomic(path, buffer.getvalue())
