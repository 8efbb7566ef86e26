"""The package's layout (issue 32): the method in dcnjax/ itself, and on top of it four
subpackages, each importing only what is below it, with no import loop anywhere.

    method (dcnjax/*.py)  <  envs  <  rl  <  studies  <  gymnasium

A module may import modules of its own part or of the parts below it, never above, with no
exception.

The import graph is read from the sources with ``ast``: every import, at the top of a module or
inside a function (a lazy import closes a loop as surely, once it runs), plus the package
``__init__`` that importing a module of another package runs. The unit checks on made-up graphs
show that the checks fail on the loops this layout broke. The slow test imports every module
alone: a fresh interpreter imports the third-party packages all of them import (never dcnjax)
and forks a child per module, which imports that one module; a made-up package shows that it
names a module that imports only after another.
"""

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "dcnjax"

#: The parts, bottom to top: a module may import those at its own level or below.
LEVELS = {"method": 0, "envs": 1, "rl": 2, "studies": 3, "gymnasium": 4}
#: The method's modules, at the top of the package (with its ``__init__``, the public API).
METHOD = {"graph", "episode_graph", "pagerank", "operators", "model", "losses", "shaping", "validation",
          "running_statistics", "extras", "shaper", "diagnostics", "returns"}


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules(root: Path = ROOT, package: str = "dcnjax") -> dict[str, Path]:
    """Every module of the package under ``root``, by dotted name."""
    return {module_name(p, root): p for p in sorted((root / package).rglob("*.py"))}


def part(module: str) -> str:
    """The part a module of the package belongs to (a subpackage, or the method)."""
    names = module.split(".")
    return names[1] if len(names) > 1 and names[1] in LEVELS else "method"


def imports(module: str, path: Path, known: set[str]) -> set[str]:
    """The package's modules that importing ``module`` imports directly: every ``import`` and
    ``from ... import`` in its source (a name from a package that is not a module of its own is
    the package), and the ``__init__`` of each package above an imported module that is not
    above ``module`` too."""
    is_package = path.name == "__init__.py"
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = module.split(".")[: len(module.split(".")) - node.level + (1 if is_package else 0)]
                base = ".".join(anchor + ([base] if base else []))
            for alias in node.names:
                found.add(f"{base}.{alias.name}" if f"{base}.{alias.name}" in known else base)
    own = {".".join(module.split(".")[:i]) for i in range(1, module.count(".") + 2)}
    edges = set()
    for name in found:
        if name not in known:
            continue
        edges.add(name)
        edges.update(p for p in (".".join(name.split(".")[:i]) for i in range(1, name.count(".") + 1)) if p not in own)
    edges.discard(module)
    return edges


def import_graph(root: Path = ROOT, package: str = "dcnjax") -> dict[str, set[str]]:
    found = modules(root, package)
    return {name: imports(name, path, set(found)) for name, path in found.items()}


def against_the_direction(graph: dict[str, set[str]], exempt=frozenset()) -> list[str]:
    """Each import of a module from a part above its own, as ``importer -> imported``."""
    return sorted(f"{a} -> {b}" for a, targets in graph.items() for b in targets
                  if LEVELS[part(b)] > LEVELS[part(a)] and (a, b) not in exempt)


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """An import loop of the graph as its modules in order (the first repeated at the end), or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        path.pop()
        state[node] = 2
        return None

    for start in sorted(graph):
        if start not in state and (cycle := visit(start)):
            return cycle
    return None


# ---- the package -------------------------------------------------------------------------------

def test_the_package_has_the_method_and_four_parts_on_top():
    found = modules()
    top = {name.split(".")[1] for name in found if name != "dcnjax"}
    assert top == METHOD | (set(LEVELS) - {"method"}), top
    for sub in set(LEVELS) - {"method"}:
        assert f"dcnjax.{sub}" in found, f"dcnjax/{sub}/__init__.py"


def test_imports_point_down_the_layers():
    assert against_the_direction(import_graph()) == []


def test_the_wrappers_import_only_the_method():
    """The Gymnasium and SB3 wrappers shape through the method layer alone (dcnjax.shaper), not
    the trainer (rl) nor the studies; the code that plays our trained policies on Gymnasium is a study's."""
    graph = import_graph()
    wrappers = {m for m in graph if m.startswith("dcnjax.gymnasium")}
    assert wrappers >= {"dcnjax.gymnasium.wrappers", "dcnjax.gymnasium.sb3"}
    above = sorted(f"{a} -> {b}" for a in wrappers for b in graph[a] if part(b) != "method" and part(b) != "gymnasium")
    assert above == []


def test_no_import_loop():
    assert find_cycle(import_graph()) is None


def test_the_graph_sees_the_imports_the_package_has():
    """A sample of known edges, so that an empty graph cannot pass the two checks above."""
    graph = import_graph()
    assert "dcnjax.graph" in graph["dcnjax"] and not any(m.startswith("dcnjax.envs") for m in graph["dcnjax"])
    assert {"dcnjax.extras", "dcnjax.envs.brax_compat"} <= graph["dcnjax.rl"]
    assert {"dcnjax.rl.rollout", "dcnjax.rl.host_rollout", "dcnjax.envs.factory", "dcnjax.envs", "dcnjax.shaper"} <= graph["dcnjax.rl.trainer"]
    assert "dcnjax.shaper" in graph["dcnjax.gymnasium.wrappers"]
    assert "dcnjax.rl.trainer" in graph["dcnjax.rl.host_loop"]
    assert "dcnjax.envs.host" in graph["dcnjax.envs.atari"]  # imported inside host_env
    assert "dcnjax.gymnasium.sb3" in graph["dcnjax.gymnasium"]  # imported on first use


# ---- the checks themselves, on made-up graphs ------------------------------------------------

def test_the_checks_fail_on_the_loops_this_layout_broke():
    # Before: config -> atari (is_game) -> host_envs (host_env) -> trainer (HostLoop) -> config,
    # and host_envs <-> trainer (the trainer's collect, HostLoop's make_trainer).
    loop = {
        "dcnjax.rl.config": {"dcnjax.envs.atari"},
        "dcnjax.envs.atari": {"dcnjax.envs.host"},
        "dcnjax.envs.host": {"dcnjax.rl.trainer"},
        "dcnjax.rl.trainer": {"dcnjax.rl.config"},
    }
    assert find_cycle(loop) == ["dcnjax.envs.atari", "dcnjax.envs.host", "dcnjax.rl.trainer", "dcnjax.rl.config",
                                "dcnjax.envs.atari"]
    before = {**loop, "dcnjax.rl.trainer": {"dcnjax.rl.config", "dcnjax.envs.host"}}
    assert find_cycle(before) == ["dcnjax.envs.host", "dcnjax.rl.trainer", "dcnjax.envs.host"]
    assert against_the_direction(before) == ["dcnjax.envs.host -> dcnjax.rl.trainer"]
    after = {**before, "dcnjax.envs.host": set()}
    assert find_cycle(after) is None and against_the_direction(after) == []
    # The method reading the trainer's diagnostics (graph -> diagnostics, before average_ranks moved).
    assert against_the_direction({"dcnjax.graph": {"dcnjax.rl.diagnostics"}}) == ["dcnjax.graph -> dcnjax.rl.diagnostics"]
    assert against_the_direction({"dcnjax.rl.trainer": {"dcnjax.studies.cli"}, "dcnjax.studies.cli": {"dcnjax.gymnasium"}}) \
        == ["dcnjax.rl.trainer -> dcnjax.studies.cli", "dcnjax.studies.cli -> dcnjax.gymnasium"]
    assert find_cycle({"a": {"a"}}) == ["a", "a"]


def test_the_graph_reads_lazy_imports_and_package_inits(tmp_path):
    """A made-up package: a loop closed by an import inside a function, and one through a
    package ``__init__`` that re-exports a module importing the package's parent."""
    pkg = tmp_path / "dcnjax"
    (pkg / "rl").mkdir(parents=True)
    (pkg / "__init__.py").write_text("from dcnjax.graph import node\n")
    (pkg / "graph.py").write_text("def node():\n    from dcnjax.rl import trainer\n")
    (pkg / "rl" / "__init__.py").write_text("from dcnjax.rl.trainer import train\n")
    (pkg / "rl" / "trainer.py").write_text("from dcnjax import graph\n\ndef train():\n    pass\n")
    graph = import_graph(tmp_path)
    assert graph["dcnjax.graph"] == {"dcnjax.rl", "dcnjax.rl.trainer"}
    assert graph["dcnjax.rl"] == {"dcnjax.rl.trainer"} and graph["dcnjax.rl.trainer"] == {"dcnjax.graph"}
    assert find_cycle(graph) == ["dcnjax.graph", "dcnjax.rl", "dcnjax.rl.trainer", "dcnjax.graph"]
    assert against_the_direction(graph) == ["dcnjax.graph -> dcnjax.rl", "dcnjax.graph -> dcnjax.rl.trainer"]


# ---- every module alone ------------------------------------------------------------------------

#: Imported once before the children fork: third-party packages that every dcnjax module imports
#: anyway, top-level only, so a child sees what its own ``import jax`` would give it. Nothing of
#: dcnjax is imported before a child does.
PRELOADED = ("numpy", "jax", "brax")

#: The fresh interpreter's script: import PRELOADED, then fork a child per module (as many at once
#: as there are cores) that imports that module alone and exits; print a last line naming those
#: that failed.
FORK_EACH = r"""
import importlib, os, sys, traceback
for name in sys.argv[1].split(","):
    importlib.import_module(name)
assert not [m for m in sys.modules if m.split(".")[0] == "dcnjax"]
names, running, failed = sys.argv[2:], {}, []
while names or running:
    if names and len(running) < (os.cpu_count() or 1):
        name = names.pop()
        pid = os.fork()
        if pid == 0:
            try:
                importlib.import_module(name)
            except BaseException:
                print(f"--- import {name} failed:", file=sys.stderr)
                traceback.print_exc()
                sys.stderr.flush()
                os._exit(1)
            os._exit(0)
        running[pid] = name
    else:
        pid, status = os.wait()
        if status:
            failed.append(running[pid])
        del running[pid]
print("failed:", ",".join(sorted(failed)))
"""


@pytest.mark.slow
def test_every_module_imports_alone_in_a_fresh_interpreter():
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
    run = subprocess.run([sys.executable, "-c", FORK_EACH, ",".join(PRELOADED), *sorted(modules())], cwd=ROOT,
                         env=env, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    assert run.stdout.splitlines()[-1] == "failed: ", (run.stdout, run.stderr[-5000:])


def test_a_module_that_imports_only_after_another_is_named(tmp_path):
    """The negative control: ``late`` reads ``pkg.helper`` having imported only ``pkg``, which
    works in one interpreter after ``good`` has imported ``pkg.helper``, and fails alone."""
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "helper.py").write_text("X = 1\n")
    (pkg / "good.py").write_text("import pkg.helper\n")
    (pkg / "late.py").write_text("import pkg\n\nY = pkg.helper.X\n")
    in_order = subprocess.run([sys.executable, "-c", "import pkg.good, pkg.late"], cwd=tmp_path,
                              capture_output=True, text=True)
    assert in_order.returncode == 0, in_order.stderr
    run = subprocess.run([sys.executable, "-c", FORK_EACH, "numpy", "pkg.good", "pkg.helper", "pkg.late"],
                         cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(tmp_path)}, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert run.stdout.splitlines()[-1] == "failed: pkg.late" and "--- import pkg.late failed" in run.stderr
