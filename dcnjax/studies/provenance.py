"""Provenance of a run or a benchmark: the source revision, the device and library versions,
the environment variables that change what is computed, and the command that ran."""

from __future__ import annotations

import os
import platform
import shlex
import subprocess
import sys
from importlib import metadata
from pathlib import Path


def source_revision() -> str | None:
    """The git commit of the dcnjax checkout that is running (``+dirty`` with uncommitted
    changes to tracked files other than recorded results), or ``None`` where the package is
    not a git checkout of its own."""
    root = Path(__file__).resolve().parents[2]  # dcnjax/studies/provenance.py -> the checkout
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
        "versions": {p: version(p) for p in (
            "dcnjax", "jax", "jaxlib", "brax", "mujoco", "mujoco-mjx", "flax", "optax", "ale-py", "gymnasium", "envpool", "pgx")},
    }


def command_line() -> str:
    """This process's command, ``python`` and its arguments, quoted so a shell reruns it as is."""
    return shlex.join(["python", *sys.argv])
