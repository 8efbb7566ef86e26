"""A stand-in Python for the tests of the study drivers (experiments/results/*/run.sh): a
script that each study command runs instead of a study, and the driver copied alone into a
folder, so that no committed state or table sits beside it."""

import shutil
import sys
import textwrap
from pathlib import Path


def copy_alone(script: Path, folder: Path) -> Path:
    """``script`` copied into a fresh ``folder``; returns the copy."""
    folder.mkdir()
    shutil.copy(script, folder / "run.sh")
    return folder / "run.sh"


def fake_python(path: Path, body: str) -> Path:
    """An executable at ``path`` that runs ``body`` (Python; ``args`` holds its arguments)."""
    path.write_text(f"#!{sys.executable}\nimport sys, time\nargs = sys.argv[1:]\n" + textwrap.dedent(body))
    path.chmod(0o755)
    return path
