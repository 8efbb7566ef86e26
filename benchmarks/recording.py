"""The benchmarks' record: each table printed and appended to benchmarks/RESULTS.md under a
heading that says how it was measured."""

from __future__ import annotations

import shlex
import time
from pathlib import Path

from dcnjax.provenance import command_line, environment_info


def record_benchmark(path: Path, script: str, details: str, table: str, *, append: bool = True) -> None:
    """Print a benchmark's table and (with ``append``) add it to ``path`` under a heading naming
    the script, the time, the exact command (with the :data:`dcnjax.provenance.RECORDED_VARIABLES`
    that are set), the device and the JAX versions (``details`` adds the run's settings)."""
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
