"""The JSON-lines record of runs: atomic writes and appends, and reading it back."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Iterable

import numpy as np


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
