"""Are two studies' results the same? Compare two ``results.jsonl`` run by run, metric by metric.

    python experiments/compare_runs.py before/results.jsonl after/results.jsonl

Pairs the records by (env, method, delay, seed) and compares the final return, the diagnostics and
every per-iteration metric (timings aside) exactly, or to ``--rtol`` if given
(:func:`dcnjax.studies.records.compare`). Prints one line per differing quantity and a summary; exits
with status 1 if anything differs. It showed that issue 15's refactor changed no number
(``experiments/results/refactor_identity_cpu/``).
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import tyro

from dcnjax.studies import records as records_lib


@dataclasses.dataclass(frozen=True)
class Args:
    """Compare two studies' results."""

    before: tyro.conf.Positional[Path]
    after: tyro.conf.Positional[Path]
    rtol: float = 0.0
    """Relative tolerance (0: bit-identical)."""


def main(args: Args) -> int:
    try:  # every per-iteration metric is compared: the full records, not the final ones
        before, after = records_lib.read_records(args.before), records_lib.read_records(args.after)
    except FileNotFoundError as e:
        raise SystemExit(str(e)) from None
    problems = records_lib.compare(before, after, args.rtol)
    print("\n".join(problems + [f"{len({records_lib.run_key(r) for r in before})} runs compared: "
                                + (f"{len(problems)} differences" if problems else
                                   "all bit-identical" if args.rtol == 0 else f"all equal to rtol {args.rtol}")]))
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(tyro.cli(Args)))
