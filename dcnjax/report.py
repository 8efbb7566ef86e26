"""Experiment reports: the JSON-lines record of runs, the results table and the learning curves."""

from __future__ import annotations

import io
import json
import os
import platform
import shlex
import subprocess
import sys
import time
from collections import defaultdict
from importlib import metadata
from pathlib import Path
from typing import Iterable

import numpy as np

from dcnjax import diagnostics, stats

#: Display names of the methods, in table order.
METHOD_NAMES: dict[str, str] = {"none": "PPO", "gcn": "φ_GCN", "dcn": "φ_DCN"}


def source_revision() -> str | None:
    """The git commit of the dcnjax checkout that is running (``+dirty`` with uncommitted
    changes to tracked files other than recorded results), or ``None`` where the package is
    not a git checkout of its own."""
    root = Path(__file__).resolve().parent.parent
    try:
        run = lambda *cmd: subprocess.run(["git", "-C", str(root), *cmd], capture_output=True, text=True, timeout=10)
        top = run("rev-parse", "--show-toplevel")
        if top.returncode or Path(top.stdout.strip()).resolve() != root:
            return None  # not a checkout of dcnjax (e.g. installed inside another repository)
        head = run("rev-parse", "--short=12", "HEAD")
        # recorded results and figures are tracked files too; writing them is not a code change
        dirty = run("status", "--porcelain", "--untracked-files=no", "--", ".",
                    ":(exclude)benchmarks/RESULTS.md", ":(exclude)experiments/results").stdout.strip()
        return head.stdout.strip() + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return None


#: Environment variables that change what a run computes or how fast: recorded with every run
#: and in every benchmark's command line.
RECORDED_VARIABLES: tuple[str, ...] = ("XLA_FLAGS", "JAX_DEFAULT_MATMUL_PRECISION", "JAX_ENABLE_X64")


def environment_info() -> dict:
    """Device, library versions and source revision, for every record."""
    import jax

    def version(pkg):
        try:
            return metadata.version(pkg)
        except metadata.PackageNotFoundError:
            return None

    device = jax.devices()[0]
    return {
        "device": f"{device.platform}:{getattr(device, 'device_kind', '')}",
        "device_count": jax.device_count(),
        "host": platform.node(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "variables": {name: os.environ[name] for name in RECORDED_VARIABLES if name in os.environ},
        "matmul_precision": str(jax.config.jax_default_matmul_precision or "default"),
        "commit": source_revision(),
        "versions": {p: version(p) for p in ("dcnjax", "jax", "jaxlib", "brax", "mujoco", "mujoco-mjx", "flax", "optax")},
    }


def command_line() -> str:
    """This process's command, ``python`` and its arguments, quoted so a shell reruns it as is."""
    return shlex.join(["python", *sys.argv])


def record_benchmark(path: Path, script: str, details: str, table: str, *, append: bool = True) -> None:
    """Print a benchmark's table and (with ``append``) add it to ``path`` under a heading naming
    the script, the time, the exact command (with the :data:`RECORDED_VARIABLES` that are set),
    the device and the JAX versions (``details`` adds the run's settings)."""
    print(table)
    if not append:
        return
    info = environment_info()
    variables = "".join(f"{name}={shlex.quote(value)} " for name, value in info["variables"].items())
    header = (
        f"\n## {script} — {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}\n\n"
        f"Command: `{variables}{command_line()}`  \n"
        f"Device: {info['device']} ({info['cpu_count']} CPU cores); jax {info['versions']['jax']}, "
        f"jaxlib {info['versions']['jaxlib']}; dcnjax commit {info['commit'] or 'unknown'}; {details}\n\n"
    )
    with open(path, "a", encoding="utf-8") as f:
        f.write(header + table + "\n")


def write_atomic(path: Path, data: str | bytes) -> None:
    """Replace ``path`` with ``data`` atomically: written to a temporary file in the same
    folder, flushed to disk, then renamed over ``path``, so a reader (or a crash) sees the old
    file or the new one, never a part."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            f.write(data.encode("utf-8") if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def append_records(path: Path, records: Iterable[dict]) -> None:
    """Append JSON lines to ``path`` atomically: the old lines plus the new ones replace the
    file in one rename, so an interrupted append never truncates or half-writes it."""
    path = Path(path)
    old = path.read_bytes() if path.exists() else b""
    if old and not old.endswith(b"\n"):
        old += b"\n"
    new = "".join(json.dumps(r, default=_jsonable) + "\n" for r in records).encode("utf-8")
    write_atomic(path, old + new)


def _jsonable(x):
    if isinstance(x, (np.ndarray, np.generic)):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON serialisable: {type(x)}")


def read_records(path: Path) -> list[dict]:
    with open(path, encoding="utf-8") as f:
        return [json.loads(line) for line in f if line.strip()]


def _last_tenth(iterations: int) -> int:
    """How many iterations the end of a run is: the last 10%, at least one."""
    return max(1, iterations // 10)


def final_return(return_sums: np.ndarray, episodes: np.ndarray) -> float:
    """Mean true return of the training episodes that ended in the last 10% of iterations
    (or, if none did, in the last iteration in which any did); NaN if no episode ever ended."""
    k = _last_tenth(len(episodes))
    if episodes[-k:].sum() == 0:
        ended = np.flatnonzero(episodes)
        if ended.size == 0:
            return float("nan")
        k = len(episodes) - ended[-1]
    return float(return_sums[-k:].sum() / episodes[-k:].sum())


def _grouped(records: list[dict]) -> dict[tuple[str, str], list[dict]]:
    groups = defaultdict(list)
    for r in records:
        groups[(r["env"], r["method"])].append(r)
    return groups


def _cell(samples: np.ndarray, statistic: stats.Statistic) -> str:
    est = stats.bootstrap(samples, statistic)
    return f"{est.value:.1f} [{est.low:.1f}, {est.high:.1f}]"


def results_table(records: list[dict]) -> str:
    """Table 3's layout in Markdown: one row per environment, mean and IQM per method.

    Each cell is the statistic over seeds of the final true (undelayed) return, with its 95%
    percentile-bootstrap confidence interval.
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
            finals = np.array([r["final_return"] for r in runs], np.float64)
            finals = finals[np.isfinite(finals)]  # a seed that finished no episode has no return
            row += [_cell(finals, "mean"), _cell(finals, "iqm")] if finals.size else ["–", "–"]
            seeds.add(finals.size)
            budget.add(runs[0]["env_steps"][-1])
        row += ["/".join(map(str, sorted(seeds))), "/".join(f"{int(b):,}" for b in sorted(budget))]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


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
    with ``with_return`` the mean final true return over the seeds. Plain PPO's runs (no
    shaping to diagnose) are left out."""
    groups = defaultdict(list)
    for r in records:
        if r["method"] != "none":
            groups[tuple(r[k] for k in row)].append(r)
    header = list(row) + list(diagnostics.NAMES) + (["final true return"] if with_return else [])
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


def plot_curves(records: list[dict], path: Path) -> None:
    """Figure 4's layout: true return against env steps, one panel per environment,
    mean over seeds and its 95% bootstrap band per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = _grouped(records)
    envs = list(dict.fromkeys(r["env"] for r in records))
    cols = min(3, len(envs))
    rows = -(-len(envs) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.5 * cols, 3.4 * rows), squeeze=False)
    for ax, env in zip(axes.flat, envs):
        for m in METHOD_NAMES:
            runs = groups.get((env, m))
            if not runs:
                continue
            x = np.asarray(runs[0]["env_steps"], np.float64)
            y = np.array([r["true_returns"] for r in runs], np.float64)
            valid = np.all(np.isfinite(y), axis=0)  # from the first iteration every seed finished an episode
            if not valid.any():
                continue
            start = int(np.argmax(valid))
            x, y = x[start:], y[:, start:]
            est = stats.bootstrap(y, "mean", resamples=1000)
            ax.plot(x, est.value, marker="o" if len(x) < 20 else None, label=f"{METHOD_NAMES[m]} (n={len(runs)})")
            ax.fill_between(x, est.low, est.high, alpha=0.25)
        ax.set_title(f"{env} (delayed reward)")
        ax.set_xlabel("environment steps")
        ax.set_ylabel("true episode return")
        ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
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

    groups = _grouped(records)
    envs = list(dict.fromkeys(r["env"] for r in records))
    rows = len(PLOTTED_DIAGNOSTICS)
    fig, axes = plt.subplots(rows, len(envs), figsize=(3.6 * len(envs), 2.6 * rows), squeeze=False)
    for col, env in enumerate(envs):
        for row, (name, goal) in enumerate(PLOTTED_DIAGNOSTICS.items()):
            ax = axes[row, col]
            for m in METHOD_NAMES:
                runs = groups.get((env, m))
                if not runs or m == "none":
                    continue
                x = np.asarray(runs[0]["env_steps"], np.float64)
                y = np.nanmean(np.array([r["metrics"][name] for r in runs], np.float64), axis=0)
                ax.plot(x[1:], y[1:], label=METHOD_NAMES[m])  # the first iteration is the warm-up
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
