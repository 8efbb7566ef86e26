"""The JSON-lines record of runs: atomic writes and appends, reading it back (plain, or
compressed at rest as ``<name>.xz``), and comparing two."""

from __future__ import annotations

import json
import lzma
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
    file in one rename, so an interrupted append never truncates or half-writes it. Where only
    the compressed form ``path.xz`` is kept (:func:`compress`), its lines are the old ones and the
    plain file replaces it."""
    path = Path(path)
    kept = stored(path)
    packed = kept is not None and kept != path
    old = (lzma.decompress(kept.read_bytes()) if packed else kept.read_bytes()) if kept is not None else b""
    if old and not old.endswith(b"\n"):
        old += b"\n"
    new = "".join(json.dumps(r, default=_jsonable) + "\n" for r in records).encode("utf-8")
    write_atomic(path, old + new)
    if packed:
        kept.unlink()


def _jsonable(x):
    if isinstance(x, (np.ndarray, np.generic)):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON serialisable: {type(x)}")


def flatten(nested: dict, prefix: str = "") -> dict:
    """Nested dicts (a config or a study's flags, as JSON) as one dict with dotted names
    (``shaping.pagerank.mu``)."""
    out = {}
    for key, value in nested.items():
        if isinstance(value, dict):
            out.update(flatten(value, f"{prefix}{key}."))
        else:
            out[prefix + key] = value
    return out


#: The suffix of a records file compressed at rest (xz): a finished study's committed records,
#: ``results.jsonl.xz``, read wherever its ``results.jsonl`` would be (:func:`stored`).
COMPRESSED = ".xz"


def stored(path: Path) -> Path | None:
    """Where the records file ``path`` is kept: ``path`` itself if it exists, else its compressed
    form ``path.xz`` if that does (:func:`compress`), else ``None``."""
    path = Path(path)
    for candidate in (path, path.with_name(path.name + COMPRESSED)):
        if candidate.is_file():
            return candidate
    return None


#: A record's per-iteration fields: arrays of one value per training iteration (``metrics`` is a
#: dict of them). A final record (:func:`final_record`) keeps everything else of its record: the
#: config, seed, final and last-100 returns, the evaluations (a few points: the evaluation curve
#: and its area), the diagnostics' summaries, the timing and the provenance.
PER_ITERATION: tuple[str, ...] = ("metrics", "true_returns", "delayed_returns", "env_steps")

#: The command that brings the full per-iteration records back into the working tree, each from
#: the commit of main's history that last held it (``experiments/results/full_records.txt``, a
#: line ``COMMIT PATH`` each; :func:`dcnjax.studies.archive.restore`). Run in the repository's root.
RESTORE = "python -m dcnjax.studies.archive restore"


def final_path(path: Path) -> Path:
    """The final records file beside the records file ``path``: ``results.jsonl`` (or
    ``results.jsonl.xz``) → ``results.final.jsonl``."""
    path = Path(path)
    name = path.name.removesuffix(COMPRESSED).removesuffix(".jsonl")
    return path.with_name(name + ".final.jsonl")


def final_record(record: dict) -> dict:
    """``record`` without its per-iteration arrays (:data:`PER_ITERATION`), each kept as its last
    value under ``last`` (``last["env_steps"]``, ``last["metrics.recent_return"]``, ...), so that
    every table of final values reads the same from it (:func:`last`)."""
    out = {k: v for k, v in record.items() if k not in PER_ITERATION}
    arrays = {k: record[k] for k in PER_ITERATION[1:] if k in record}
    arrays.update({f"metrics.{k}": v for k, v in record.get("metrics", {}).items()})
    out["last"] = {k: (_jsonable_scalar(v[-1]) if len(v) else None) for k, v in arrays.items()}
    return out


def last(record: dict, name: str):
    """The last value of the per-iteration array ``name`` (``env_steps``, ``metrics.recent_return``)
    of a full record or a final one (:func:`final_record`); None if it has none."""
    if "last" in record and name in record["last"]:
        return record["last"][name]
    arrays = record.get("metrics", {}) if name.startswith("metrics.") else record
    values = arrays.get(name.removeprefix("metrics."))
    return values[-1] if values is not None and len(values) else None


def _jsonable_scalar(x):
    return x.item() if isinstance(x, (np.ndarray, np.generic)) else x


def write_final(path: Path) -> Path:
    """Write the final records (:func:`final_record`) of the records file ``path`` (plain or
    compressed) beside it (:func:`final_path`); returns that file."""
    target = final_path(path)
    write_atomic(target, "".join(json.dumps(final_record(r), default=_jsonable) + "\n" for r in read_records(path)))
    return target


def has_records(path: Path) -> bool:
    """Whether the records file ``path`` is kept in full (:func:`stored`) or as final records."""
    return stored(path) is not None or final_path(path).is_file()


def read_records(path: Path, *, per_iteration: bool = True) -> list[dict]:
    """The records of the JSON-lines file ``path``, or of its compressed form (:func:`stored`).

    Without ``per_iteration`` (a table of final values), where neither is in the working tree,
    the final records beside it (:func:`final_path`). A full record's per-iteration arrays are in
    the repository's history, not in main's tree: a reader that needs them and finds only the
    final records fails, naming the command that gets them back (:data:`RESTORE`)."""
    found = stored(path)
    if found is None:
        final = final_path(path)
        if final.is_file() and not per_iteration:
            found = final
        elif final.is_file():
            raise FileNotFoundError(f"{path}: only its final records ({final.name}) are in the tree, without the "
                                    f"per-iteration arrays; get the full records back with: {RESTORE}")
        else:
            raise FileNotFoundError(f"no records at {path} (nor {Path(path).name + COMPRESSED}, nor {final.name})")
    opener = lzma.open if found.name.endswith(COMPRESSED) else open
    with opener(found, "rt", encoding="utf-8") as f:
        return [json.loads(line) for line in f if line.strip()]


def compress(path: Path) -> Path:
    """Replace the records file ``path`` by ``path.xz`` (xz, about 4× smaller for a study's
    per-iteration metrics), for committing a finished study; returns the new file. The records
    read back identical (:func:`read_records`); a study still being written appends to a plain
    file, so compress only finished ones."""
    path = Path(path)
    target = path.with_name(path.name + COMPRESSED)
    write_atomic(target, lzma.compress(path.read_bytes(), preset=9))
    path.unlink()
    return target


#: A study record's result fields (older records lack the evaluation ones).
RESULTS: tuple[str, ...] = (
    "final_return", "final_train_return", "last100_return", "eval_returns", "eval_returns_std", "eval_env_steps",
    "true_returns", "delayed_returns", "env_steps",
)
#: Per-iteration metrics that measure the machine, not the run.
TIMINGS: tuple[str, ...] = ("wall_time_s",)


def _quantities(record: dict) -> dict[str, np.ndarray]:
    """Everything a study record says about its run's numbers, timings aside."""
    out = {name: np.asarray(record[name], float) for name in RESULTS if name in record}
    out.update({f"diagnostics.{k}": np.asarray(v, float) for k, v in record.get("diagnostics", {}).items()})
    out.update({f"metrics.{k}": np.asarray(v, float) for k, v in record["metrics"].items() if k not in TIMINGS})
    return out


def run_key(record: dict) -> tuple[str, str, int, str, int]:
    """What names a study's run and seed: (env, method, delay, variant, seed); the delay tells an
    undelayed PPO baseline from the study's PPO, the variant ("" for none) a control or variant
    trained beside the study's methods (``dcnjax.studies.mujoco.RunKey``)."""
    return record["env"], record["method"], record["config"]["delay"], record.get("variant", ""), record["seed"]


def split_variants(records: list[dict]) -> tuple[list[dict], list[dict]]:
    """``records`` as (the study's methods, the controls and variants trained beside them): the
    records with a ``variant`` (:func:`run_key`) go in the second, to be tabled as ablations."""
    return [r for r in records if not r.get("variant")], [r for r in records if r.get("variant")]


def compare(before: list[dict], after: list[dict], rtol: float = 0.0) -> list[str]:
    """The differences between two studies' records, one line per run or quantity (empty if
    none): records paired by :func:`run_key`; the final return, the diagnostics and every
    per-iteration metric (timings aside) compared exactly, or to ``rtol``; NaNs equal NaNs."""
    a, b = {run_key(r): r for r in before}, {run_key(r): r for r in after}
    shown = lambda k: str(k[:3] + k[4:] if k[3] == "" else k)  # (env, method, delay[, variant], seed)
    problems = [f"{shown(k)}: only in {'before' if k in a else 'after'}" for k in sorted(set(a) ^ set(b))]
    for k in sorted(set(a) & set(b)):
        qa, qb = _quantities(a[k]), _quantities(b[k])
        for name in sorted(set(qa) | set(qb)):
            if name not in qa or name not in qb:
                problems.append(f"{shown(k)} {name}: only in {'before' if name in qa else 'after'}")
            elif qa[name].shape != qb[name].shape or not np.allclose(qa[name], qb[name], rtol=rtol, atol=0, equal_nan=True):
                problems.append(f"{shown(k)} {name}: differs")
    return problems
