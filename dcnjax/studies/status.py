"""Where a study stands, read off its folder while it runs (or after it stopped):

    python -m dcnjax.studies.status FOLDER [FOLDER ...]   # a study's --out, or a folder of them

For each compiled program of a study (``checkpoints/<program>/``), from its newest *complete*
checkpoint (:meth:`dcnjax.studies.checkpoint.Checkpointer.history`, no state, so no template and
no compiling): the iterations done of the budget's, when that checkpoint was written, the seconds
of training so far (earlier sessions' included) and the env steps per second they give, the rate
between the two newest checkpoints (of training seconds, so a resume between them counts no
downtime) and the time left at it, and, per arm, the mean over seeds of the training score at
that iteration (``recent_return``, the mean true return of the last 100 training episodes: the
φ_GCN reference's score). A study with a ``table.md`` is done; one with a ``study.json`` and no checkpoint has not
started training. It reads what the study writes and never writes, so it is safe beside a running
study, and a long study started with ``--no-progress`` (a quiet log) can still be followed.

The arms of a program are read from its name (``<env>-<method>+<method>_delay1+…``,
:func:`dcnjax.studies.mujoco.program_name`), its runs laid out arm by arm, each the study's seeds.
"""

from __future__ import annotations

import datetime
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dcnjax.studies.checkpoint import Checkpointer

#: The per-run metric a status shows per arm, and its name.
SCORE, SCORE_NAME = "recent_return", "last-100 training episodes' return"


@dataclass(frozen=True)
class ProgramStatus:
    """What one compiled program of a study has done (its newest complete checkpoint)."""

    name: str
    runs: int
    done: int  # iterations done (every run the same)
    total: int | None  # iterations of the budget, None where the study does not say
    written: datetime.datetime  # when the newest checkpoint was written (UTC)
    run_s: float  # seconds of training so far, every session's
    env_steps: float  # env steps so far, every run's together
    scores: dict[str, float]  # per arm, the mean over its seeds of SCORE at the newest iteration
    previous: tuple[int, float] | None = None  # the checkpoint before the newest: its step and run_s

    @property
    def steps_per_s(self) -> float:
        """Env steps per second of training so far, every session's."""
        return self.env_steps / self.run_s if self.run_s > 0 else float("nan")

    @property
    def recent_steps_per_s(self) -> float | None:
        """Env steps per second between the two newest checkpoints (of training time, so a
        resume between them does not count its downtime); None with one checkpoint."""
        if self.previous is None or self.run_s <= self.previous[1] or self.done <= self.previous[0]:
            return None
        steps = self.env_steps * (self.done - self.previous[0]) / self.done
        return steps / (self.run_s - self.previous[1])

    @property
    def left_s(self) -> float | None:
        """Seconds of training left at the newest rate (between the two newest checkpoints, else
        the mean so far); None without a budget."""
        if self.total is None or self.done == 0:
            return None
        rate = self.recent_steps_per_s or self.steps_per_s
        return max(self.total - self.done, 0) * (self.env_steps / self.done) / rate


def arms_of(program: str, runs: int) -> list[str] | None:
    """The arm names of ``program`` (``Hopper-v5-none+dcn_delay1`` → ``["none", "dcn_delay1"]``)
    if its ``runs`` split evenly among them, else None."""
    arms = program.rsplit("-", 1)[-1].split("+")
    return arms if runs % len(arms) == 0 else None


def program_status(directory: Path, total_steps: int | None) -> ProgramStatus | None:
    """The status of the program checkpointed in ``directory``; None without a complete checkpoint."""
    checkpointer = Checkpointer(directory, read_only=True)
    try:
        step = checkpointer.latest_step()
        if step is None:
            return None
        history, meta = checkpointer.history(step)
        earlier = [s for s in checkpointer.steps() if s < step]
        before = checkpointer.meta(earlier[-1]) if earlier else None
    finally:
        checkpointer.close()
    env_steps = np.asarray(history["env_steps"], np.float64)[:, -1]
    runs, done = len(env_steps), int(meta["step"])
    batch = float(env_steps[0]) / done if done else 0.0
    total = int(total_steps // batch) if total_steps and batch else None
    scores = {}
    arms = arms_of(directory.name, runs)
    if arms and SCORE in history:
        final = np.asarray(history[SCORE], np.float64)[:, -1].reshape(len(arms), -1)
        with np.errstate(all="ignore"):
            scores = {arm: float(np.nanmean(row)) if np.isfinite(row).any() else float("nan")
                      for arm, row in zip(arms, final)}
    written = datetime.datetime.fromtimestamp((directory / str(step)).stat().st_mtime, datetime.timezone.utc)
    previous = None if before is None else (int(before["step"]), float(before.get("run_s", 0.0)))
    return ProgramStatus(directory.name, runs, done, total, written, float(meta.get("run_s", 0.0)),
                         float(env_steps.sum()), scores, previous)


def total_steps_of(study: dict) -> int | None:
    """A run's agent-step budget, from a study's ``study.json``."""
    config = study.get("flags", {}).get("config", {})
    value = config.get("total_steps")
    return int(value) if isinstance(value, (int, float)) else None


def _hours(seconds: float) -> str:
    return f"{seconds / 3600:.1f} h" if seconds >= 3600 else f"{seconds / 60:.0f} min"


def describe(folder: Path) -> list[str]:
    """The lines of one study folder's status."""
    folder = Path(folder)
    if (folder / "table.md").exists():
        return [f"{folder}: done (table.md)"]
    study_file = folder / "study.json"
    if not study_file.is_file():
        return [f"{folder}: no study here (no study.json)"]
    total_steps = total_steps_of(json.loads(study_file.read_text(encoding="utf-8")))
    root = folder / "checkpoints"
    programs = [p for p in sorted(root.iterdir()) if p.is_dir()] if root.is_dir() else []
    statuses = [(p.name, program_status(p, total_steps)) for p in programs]
    if not any(s for _, s in statuses):
        return [f"{folder}: not started training (no complete checkpoint)"]
    lines = [f"{folder}: in progress"]
    for name, s in statuses:
        if s is None:
            lines.append(f"  {name}: no complete checkpoint yet")
            continue
        of = f" of {s.total:,} ({100 * s.done / s.total:.1f}%)" if s.total else ""
        recent = s.recent_steps_per_s
        rate = f"{s.steps_per_s:,.0f} env steps/s" + (
            "" if recent is None else f", {recent:,.0f} over iterations {s.previous[0]:,}–{s.done:,}")
        left = "" if s.left_s is None else f"; ≈ {_hours(s.left_s)} to go at the {'latter' if recent else 'same'} rate"
        if s.total and s.done >= s.total:
            left = "; finished training"
        lines.append(f"  {name} ({s.runs} runs): iteration {s.done:,}{of}, checkpoint of "
                     f"{s.written:%Y-%m-%d %H:%M} UTC; {_hours(s.run_s)} of training, {rate}{left}")
        if s.scores:
            seeds = s.runs // len(s.scores)
            shown = " · ".join(f"{arm} {score:,.1f}" for arm, score in s.scores.items())
            lines.append(f"    {SCORE_NAME}, mean of {seeds} seed(s): {shown}")
    return lines


def studies_in(path: Path) -> list[Path]:
    """``path`` if it is a study folder (a ``study.json`` or ``table.md``), else the study folders in it."""
    path = Path(path)
    if (path / "study.json").exists() or (path / "table.md").exists():
        return [path]
    return sorted(p for p in path.iterdir() if p.is_dir() and ((p / "study.json").exists() or (p / "table.md").exists()))


def main(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: python -m dcnjax.studies.status FOLDER [FOLDER ...]  (a study's --out, or a folder of them)",
              file=sys.stderr)
        return 2
    status = 0
    for arg in argv:
        path = Path(arg)
        if not path.is_dir():
            print(f"{arg}: no such folder", file=sys.stderr)
            status = 1
            continue
        folders = studies_in(path)
        if not folders:
            print(f"{arg}: no study here (no study.json in it or its folders)", file=sys.stderr)
            status = 1
        for folder in folders:
            print("\n".join(describe(folder)))
    return status


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
