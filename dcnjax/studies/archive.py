"""A study's folder as one archive, to continue it on another machine or in a later session.

    python -m dcnjax.studies.archive pack FOLDER TARGET.tar.gz     # what --resume needs, a few MB
    python -m dcnjax.studies.archive unpack TARGET.tar.gz INTO     # gives INTO/<FOLDER's name>

A study folder (``experiments/mujoco_delayed.py --out FOLDER``) holds ``results.jsonl``,
``study.json`` and, while unfinished, ``checkpoints/<program>/<step>/`` (orbax, one folder a
checkpoint). :func:`pack` keeps everything except the checkpoints that ``--resume`` does not read:
of each program only its newest *complete* checkpoint (orbax writes a checkpoint into a temporary
folder and renames it to its step when done, so a temporary folder is one still being written and
is left out; packing beside a running study is safe), and none once ``table.md`` says the study is
finished. The GPU queue (``experiments/gpu_queue.py``) and long CPU studies that outlive a session
(``experiments/results/table3_v5/run.sh``) commit such archives.
"""

from __future__ import annotations

import sys
import tarfile
from pathlib import Path


def _newest_step(program: Path) -> str | None:
    steps = [int(p.name) for p in program.iterdir() if p.is_dir() and p.name.isdigit()]
    return str(max(steps)) if steps else None


def pack(folder: Path, target: Path) -> None:
    """``folder`` into ``target`` (.tar.gz), with only the newest complete checkpoint of each
    program and none once the study is finished (``folder/table.md`` exists)."""
    folder, target = Path(folder), Path(target)
    finished = (folder / "table.md").exists()
    newest = {}
    if (folder / "checkpoints").is_dir():
        newest = {p.name: _newest_step(p) for p in (folder / "checkpoints").iterdir() if p.is_dir()}

    def keep(info: tarfile.TarInfo) -> tarfile.TarInfo | None:
        parts = Path(info.name).parts  # (folder, "checkpoints", program, step, ...)
        if len(parts) >= 2 and parts[1] == "checkpoints":
            if finished:
                return None
            if len(parts) >= 4 and parts[3] != newest.get(parts[2]):
                return None
        return info

    target.parent.mkdir(parents=True, exist_ok=True)
    partial = target.with_name(target.name + ".partial")
    with tarfile.open(partial, "w:gz") as tar:
        tar.add(folder, arcname=folder.name, filter=keep)
    partial.replace(target)


def unpack(archive: Path, into: Path) -> Path:
    """Extract ``archive`` (one folder) into ``into``; returns the folder."""
    with tarfile.open(archive) as tar:
        names = {Path(m.name).parts[0] for m in tar.getmembers()}
        if len(names) != 1:
            raise ValueError(f"{archive} must hold one folder, holds {sorted(names)}")
        tar.extractall(into, filter="data")
    return Path(into) / names.pop()


def main(argv: list[str]) -> int:
    usage = "usage: python -m dcnjax.studies.archive pack FOLDER TARGET.tar.gz | unpack ARCHIVE INTO"
    if len(argv) != 3 or argv[0] not in ("pack", "unpack"):
        print(usage, file=sys.stderr)
        return 2
    verb, source, destination = argv
    if not Path(source).exists():
        print(f"{source}: no such {'folder' if verb == 'pack' else 'archive'}", file=sys.stderr)
        return 1
    if verb == "pack":
        pack(Path(source), Path(destination))
        print(f"{destination}: {Path(destination).stat().st_size / 2**20:.1f} MiB")
    else:
        print(unpack(Path(source), Path(destination)))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
