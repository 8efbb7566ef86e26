"""Rebuild a study's tables and figures from the results of several calls (Table 3, Figure 4).

    python experiments/merge_results.py experiments/results/table3/paper_* --out experiments/results/table3/paper
    python experiments/merge_results.py runs/hopper runs/walker2d --ablations runs/hopper_mu01 --out runs/merged

A study too long for one call is run as several (one ``--out`` folder per environment or
setting, each written by ``experiments/mujoco_delayed.py``); this script reads every input's
``results.jsonl`` and writes one report to ``--out`` (:func:`dcnjax.studies.report.write`):
``table.md`` (the final return per environment and arm with mean, IQM and 95% bootstrap CIs;
the probability of improvement of φ_DCN over φ_GCN and over PPO; the seed's Table 3 beside
ours; the ablations; how long each part ran, on what), ``curves.png`` in Figure 4's layout,
``ablations.png`` and ``diagnostics.png``. Runs of one environment and method with other settings (an undelayed PPO,
an ablation) are told apart by the settings they changed. Nothing is trained; the inputs are
only read.
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from pathlib import Path
from typing import Annotated, Literal

import tyro

from dcnjax.studies import cli, provenance, published, records, report


@dataclasses.dataclass(frozen=True)
class Args:
    """Merge studies' results into one report."""

    inputs: Annotated[tuple[Path, ...], tyro.conf.Positional]
    """The main runs: study folders (their results.jsonl) or results.jsonl files."""
    out: Path
    """Where the report goes (table.md, curves.png, diagnostics.png); may be one of the inputs."""
    ablations: tuple[Path, ...] = ()
    """Runs of other settings, tabled apart, each against the main run of its env and method
    (a main input's own controls and variants, --constant-phi and --ppo-gae-lambdas, are too)."""
    title: str = "Delayed-reward MuJoCo: return of the final policy"
    """The report's title."""
    published: Literal["auto", "seed_table3", "cleanrl_ppo", "none"] = "auto"
    """The published table set beside ours: the seed's Table 3, Gym PPO (CleanRL, for an
    undelayed baseline), or none; auto: the seed's Table 3 where every main run's env is one of
    its tasks (MJX's ports or Gymnasium's v5), else none (a MinAtar or Atari merge)."""


def read_inputs(paths: tuple[Path, ...]) -> list[tuple[Path, list[dict]]]:
    """Each input's records (a folder's results.jsonl, or the file itself); a one-line error
    for a missing or empty one."""
    out = []
    for path in paths:
        file = path / "results.jsonl" if path.is_dir() else path
        if not records.has_records(file):
            raise cli.fail(f"{path}: no results.jsonl (nor results.jsonl.xz, nor results.final.jsonl)")
        file = records.stored(file) or records.final_path(file)
        found = records.read_records(file, per_iteration=False)  # the full records where they are, else the final ones
        if not found:
            raise cli.fail(f"{file} holds no records")
        out.append((file, found))
    return out


def identity(run: dict) -> tuple:
    """What tells a run's seeds apart from other runs': env, method, settings."""
    return run["env"], run["method"], repr(records.flatten(run["config"]))


def program(run: dict) -> tuple:
    """The compiled program a run shares its time with: the one ``timing["program"]`` names
    (runs of several methods side by side, :mod:`dcnjax.rl.arms`), else its own seeds'."""
    named = run.get("timing", {}).get("program")
    return (run["env"], named) if named else identity(run)


def check_unique(runs: list[dict]) -> None:
    """The same run (env, method, seed, settings) twice means an input was given twice."""
    twice = [k for k, n in Counter((*identity(r), r["seed"]) for r in runs).items() if n > 1]
    if twice:
        env, method, _, seed = twice[0]
        raise cli.fail(f"the run {env}/{method}/seed {seed} appears twice in the inputs ({len(twice)} such): "
                       "is an input folder listed twice?")


def parts_table(parts: list[tuple[Path, list[dict]]]) -> str:
    """How each input ran: its envs, methods, seeds, device, commit and time (the programs'
    run time, and their compile time, which overlaps across a study's parallel threads)."""
    lines = ["| part | envs | methods | seeds | device | commit | run s | compile s |", "|" + "---|" * 8]
    total = 0.0
    for file, runs in parts:
        timings = {program(r): r["timing"] for r in runs}.values()  # one timing per program, shared by its seeds
        run_s = sum(t["run_s"] for t in timings)
        total += run_s
        unique = lambda key: ", ".join(dict.fromkeys(str(r.get(key)) for r in runs))
        lines.append(
            f"| {file.parent.name if file.name.startswith(('results.jsonl', 'results.final.jsonl')) else file.name} | {unique('env')} | {unique('method')} | "
            f"{len({r['seed'] for r in runs})} | {unique('device')} | {unique('commit')} | "
            f"{run_s:.0f} | {sum(t['compile_s'] for t in timings):.0f} |")
    return "\n".join(lines) + f"\n\nRun time of all parts together: {total:.0f} s ({total / 3600:.2f} h).\n"


def published_tables(choice: str, runs: list[dict]) -> str | None:
    """``--published`` as :func:`dcnjax.studies.report.write` takes it (None: no table beside ours)."""
    if choice == "auto":
        return "seed_table3" if runs and {r["env"] for r in runs} <= set(published.SEED_TABLE3) else None
    return None if choice == "none" else choice


def main(args: Args) -> None:
    main_parts, ablation_parts = read_inputs(args.inputs), read_inputs(args.ablations)
    # A main part's controls and variants trained beside its methods (--constant-phi,
    # --ppo-gae-lambdas) are tabled with the ablations.
    main_runs, beside = records.split_variants([r for _, runs in main_parts for r in runs])
    ablation_runs = beside + [r for _, runs in ablation_parts for r in runs]
    check_unique(main_runs + ablation_runs)
    commands = list(dict.fromkeys(r["command"] for r in main_runs + ablation_runs))
    header = (f"Merged by `{provenance.command_line()}` from {len(main_parts) + len(ablation_parts)} part(s); "
              "the commands that made them:  \n" + "  \n".join(f"`{c}`" for c in commands) + "  \n"
              + f"Seeds: {sorted({r['seed'] for r in main_runs})}; the parts' devices and times are at the end.")
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise cli.fail(f"cannot write to --out {args.out}: {e.strerror or e}") from None
    report.write(args.out, main_runs, title=args.title, header=header, ablations=ablation_runs,
                 published=published_tables(args.published, main_runs),
                 footer="## Parts\n\n" + parts_table(main_parts + ablation_parts))


if __name__ == "__main__":
    main(tyro.cli(Args, description=__doc__.split("\n")[0]))
