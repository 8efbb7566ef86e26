"""A study's folder as one archive, to continue it on another machine or in a later session.

    python -m dcnjax.studies.archive pack FOLDER TARGET.tar.gz     # what --resume needs, a few MB
    python -m dcnjax.studies.archive unpack TARGET.tar.gz INTO     # gives INTO/<FOLDER's name>
    python -m dcnjax.studies.archive save ROOT STATE_DIR           # each unfinished study of ROOT, packed
    python -m dcnjax.studies.archive compress FOLDER               # its records as results.jsonl.xz
    python -m dcnjax.studies.archive restore [LISTING]             # the full records back from git

A study folder (``experiments/mujoco_delayed.py --out FOLDER``) holds ``results.jsonl``,
``study.json`` and, while unfinished, ``checkpoints/<program>/<step>/`` (orbax, one folder a
checkpoint). :func:`pack` keeps everything except the checkpoints that ``--resume`` does not read:
of each program only its newest *complete* checkpoint (orbax writes a checkpoint into a temporary
folder and renames it to its step when done, so a temporary folder is one still being written and
is left out; packing beside a running study is safe), and none once ``table.md`` says the study is
finished. The GPU queue (``experiments/gpu_queue.py``) and long CPU studies that outlive a session
(``experiments/results/table3_v5/run.sh``) commit such archives. ``compress`` makes a finished
study's records file ``results.jsonl.xz`` (:func:`dcnjax.studies.records.compress`: about 4×
smaller; every reader takes it where ``results.jsonl`` would be), and its final records
``results.final.jsonl`` beside it (:func:`dcnjax.studies.records.write_final`), before it is committed.

Main's tree keeps the final records; the full ones live in main's history (``restore``,
``experiments/results/README.md``).
"""

from __future__ import annotations

import subprocess
import sys
import tarfile
from pathlib import Path

from dcnjax.studies import records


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


def save(root: Path, into: Path) -> list[Path]:
    """:func:`pack` each unfinished study folder of ``root`` (one with ``checkpoints/`` and no
    ``table.md``) into ``into/<folder's name>.tar.gz``, as a long study's parts are committed
    before a session ends; returns the archives written."""
    unfinished = [f for f in sorted(Path(root).iterdir()) if (f / "checkpoints").is_dir() and not (f / "table.md").exists()]
    for folder in unfinished:
        pack(folder, Path(into) / f"{folder.name}.tar.gz")
    return [Path(into) / f"{folder.name}.tar.gz" for folder in unfinished]


def unpack(archive: Path, into: Path) -> Path:
    """Extract ``archive`` (one folder) into ``into``; returns the folder."""
    with tarfile.open(archive) as tar:
        names = {Path(m.name).parts[0] for m in tar.getmembers()}
        if len(names) != 1:
            raise ValueError(f"{archive} must hold one folder, holds {sorted(names)}")
        tar.extractall(into, filter="data")
    return Path(into) / names.pop()


def compress_records(folder: Path) -> list[Path]:
    """Every ``results.jsonl`` under the finished study ``folder`` as ``results.jsonl.xz``
    (:func:`dcnjax.studies.records.compress`); refuses an unfinished study (no ``table.md``),
    which still appends to its records."""
    folder = Path(folder)
    if not (folder / "table.md").exists():
        raise ValueError(f"{folder} is not a finished study (no table.md): its records are still written")
    packed = [records.compress(f) for f in sorted(folder.rglob("results.jsonl"))]
    return packed + [records.write_final(f) for f in packed]


#: The listing of the full records that main's tree no longer holds: ``COMMIT PATH`` a line
#: (``#`` comments), each path as committed at that commit of main's history.
LISTING = Path("experiments/results/full_records.txt")


def restore(listing: Path = LISTING, root: Path = Path(".")) -> list[Path]:
    """Write each file of ``listing`` under ``root`` (the repository's root) as its commit holds it
    (``git show COMMIT:PATH``), leaving git's index alone; returns the files written."""
    listing, root = Path(listing), Path(root)
    out = []
    for line in listing.read_text(encoding="utf-8").splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        commit, path = line.split(maxsplit=1)
        data = subprocess.run(["git", "show", f"{commit}:{path}"], cwd=root, capture_output=True, check=True).stdout
        (root / path).parent.mkdir(parents=True, exist_ok=True)
        (root / path).write_bytes(data)
        out.append(root / path)
    return out


def main(argv: list[str]) -> int:
    usage = ("usage: python -m dcnjax.studies.archive pack FOLDER TARGET.tar.gz | unpack ARCHIVE INTO "
             "| save ROOT STATE_DIR | compress FOLDER | restore [LISTING]")
    if argv[:1] == ["restore"] and len(argv) <= 2:
        try:
            written = restore(Path(argv[1]) if len(argv) == 2 else LISTING)
        except (OSError, subprocess.CalledProcessError) as e:
            print(f"restore: {getattr(e, 'stderr', b'').decode().strip() or e} (run it in the repository's root)",
                  file=sys.stderr)
            return 1
        print(f"{len(written)} files restored from git ({sum(p.stat().st_size for p in written) / 2**20:.1f} MiB)")
        return 0
    if not ((len(argv) == 3 and argv[0] in ("pack", "unpack", "save")) or (len(argv) == 2 and argv[0] == "compress")):
        print(usage, file=sys.stderr)
        return 2
    verb, source, destination = (*argv, None)[:3]
    if not Path(source).exists():
        print(f"{source}: no such {'archive' if verb == 'unpack' else 'folder'}", file=sys.stderr)
        return 1
    if verb == "compress":
        try:
            for path in compress_records(Path(source)):
                print(f"{path}: {path.stat().st_size / 2**20:.1f} MiB")
        except ValueError as e:
            print(e, file=sys.stderr)
            return 1
    elif verb == "save":
        for path in save(Path(source), Path(destination)):
            print(f"{path}: {path.stat().st_size / 2**20:.1f} MiB")
    elif verb == "pack":
        pack(Path(source), Path(destination))
        print(f"{destination}: {Path(destination).stat().st_size / 2**20:.1f} MiB")
    else:
        print(unpack(Path(source), Path(destination)))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
