"""The GPU queue: our full-scale runs as an ordered list of short steps, each taken up where the
last one stopped.

    python experiments/gpu_queue.py --list                               # every step and its state
    python experiments/gpu_queue.py --next 4 --budget-s 540 --out $OUT   # on a GPU machine: the next steps
    python experiments/gpu_queue.py --collect <folder>                   # back here: what came back, put in place
    python experiments/gpu_queue.py --print                              # the commands, for your own GPU

GPU time comes in short slots (a lent machine here gives 10 minutes a command, and preemptible or
shared GPUs are much the same), so every step is one command of our own scripts that fits a slot
and leaves something worth keeping. Three kinds of step (:class:`Step`):

- ``benchmark``: a benchmark script that appends a section to ``benchmarks/RESULTS.md``; the
  section comes back and is appended here under a marker naming the step. Done when the marker
  is in the committed ``RESULTS.md``.
- ``records``: a script writing one JSON-lines file; it comes back to the step's ``lands`` path.
  Done when that file is committed.
- ``study``: ``experiments/mujoco_delayed.py`` or ``experiments/atari.py``, sliced: each slot
  runs it with ``--stop-after-s`` (it stops cleanly at a checkpoint when the slot is up) and
  ``--resume``. An unfinished study comes back as its state (``results.jsonl`` of the finished
  runs and the newest checkpoint of the others, a few MB), kept committed under
  ``experiments/gpu_queue_state/`` so that any checkout with a GPU continues it; a finished one
  comes back as its folder (``table.md``, ``results.jsonl``, figures), which lands under
  ``experiments/results/`` (its records compressed, ``results.jsonl.xz``). Done when ``<lands>/table.md`` is committed.

``--next N`` runs the next N steps not done, in order, within ``--budget-s`` seconds: a benchmark
or records step starts only if its estimate fits what is left, a study slice only if at least
``--min-slice-s`` are left (it compiles first). Each step's output is one file,
``<out>/<step>.tar.gz`` (its folder, packed, with the step's log), for a machine that sends back
only a few files. Nothing is decided on the GPU machine: ``--collect`` here unpacks what came back,
and what is committed is what is done.

Records carry their device, library versions and commit; a study continued on another card (an
H200 after an H100) says so in its records' device only for its last slice.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Literal, Sequence

import tyro

from dcnjax.studies.archive import compress_records, pack, unpack

ROOT = Path(__file__).resolve().parents[1]
#: Where unfinished studies' states are committed, one ``<step>.tar.gz`` each.
STATE = Path("experiments/gpu_queue_state")
RESULTS_MD = Path("benchmarks/RESULTS.md")
#: Seconds kept back from each slot for packing the step's output.
MARGIN_S = 20.0
#: Lines of a step's log printed when it ends (the whole log is in its archive).
LOG_TAIL = 15

Kind = Literal["benchmark", "records", "study"]


@dataclasses.dataclass(frozen=True)
class Step:
    """One step of the queue.

    ``argv``: the command, a script of ours and its flags, run with this Python from the
    repository's root; ``{out}`` stands for the step's own folder. ``lands``: where its result is
    committed (a study's folder under ``experiments/results/``, a records file, or
    ``benchmarks/RESULTS.md``). ``estimate_s``: the expected seconds on one H100, compiling
    included (a study's slices need none: they stop when the slot is up)."""

    name: str
    about: str
    kind: Kind
    argv: tuple[str, ...]
    lands: str
    estimate_s: float | None = None

    def command(self, out: Path | str) -> list[str]:
        return [a.replace("{out}", str(out)) for a in self.argv]


def marker(step: Step) -> str:
    """The line that opens a benchmark step's section in ``RESULTS.md``."""
    return f"<!-- gpu_queue step: {step.name} -->"


# ---- the steps ------------------------------------------------------------------------------

TABLE3_ENVS = ("hopper", "walker2d", "halfcheetah", "ant", "swimmer", "humanoid")
#: The Table 3 study at full scale: the CPU study's six arms (experiments/results/table3_cpu/)
#: at the φ_GCN reference's budget, 3M steps, and 10 seeds.
TABLE3 = ("experiments/mujoco_delayed.py", "--preset", "paper", "--delay", "20", "--total-steps", "3000000",
          "--seeds", "10", "--seed-start", "100", "--eval-envs", "16", "--checkpoint-every", "25", "--no-progress")
TABLE3_ARMS = {  # folder suffix -> (the arms, their flags)
    "": ("PPO, φ_GCN, φ_DCN and undelayed PPO in one program",
         ("--methods", "none", "gcn", "dcn", "--undelayed-ppo", "--share-programs")),
    "_constant": ("φ_DCN with a constant Φ (the termination-penalty control)",
                  ("--methods", "dcn", "--shaping.potential-control", "constant")),
    "_shuffled": ("φ_DCN with Φ shuffled across nodes (the ranking control)",
                  ("--methods", "dcn", "--shaping.potential-control", "shuffled")),
}
#: Issue 41's reference block at full scale (its CPU study: experiments/results/table3_v5/): the
#: φ_GCN reference's PPO and shaping, with its Monte-Carlo-mix control (a constant Φ) and PPO with
#: GAE λ = 1, all six arms in one program as the CPU study's steps 2–4 train them (a program of
#: this geometry pays its sequential rollout once an iteration, whatever its runs).
TABLE3_REFERENCE = ("experiments/mujoco_delayed.py", "--preset", "reference", "--delay", "20", "--total-steps",
                    "3000000", "--seeds", "10", "--seed-start", "100", "--checkpoint-every", "25", "--no-progress")
TABLE3_REFERENCE_ARMS = {
    "_reference": ("PPO, φ_GCN-ref, φ_DCN-ref, undelayed PPO, the constant-Φ control (the Monte-Carlo mix) and "
                   "PPO with GAE λ = 1 in the reference's recipe, one program",
                   ("--methods", "none", "gcn", "dcn", "--undelayed-ppo", "--constant-phi", "dcn",
                    "--ppo-gae-lambdas", "1.0", "--share-programs")),
}
#: Issue 52, Table 2 in miniature: MinAtar's five games in the program (dcnjax.envs.minatar).
MINATAR_GAMES = ("breakout", "space_invaders", "asterix", "seaquest", "freeway")
#: Our PPO at the anchor's settings (pgx's examples/minatar-ppo; experiments/results/minatar_anchor/),
#: undelayed and unshaped, on the anchor's seeds 0–4 (development seeds), one program a game.
MINATAR_PPO = ("experiments/mujoco_delayed.py", "--preset", "minatar", "--methods", "none", "--seeds", "5",
               "--seed-start", "0", "--checkpoint-every", "4", "--no-progress")
#: The study: 10 evaluation seeds at the anchor's 20M steps. PPO, φ_GCN, φ_DCN and φ_DCN with a
#: constant Φ share a program (in two blocks of 5 seeds, 20 runs: a batch of 4096 envs × 128 steps
#: is 524,288 samples; a PPO run's program needs 0.95 GiB, a φ_DCN run's 2.8 GiB, on XLA:CPU, so
#: about 47 GiB for the 20: benchmarks/program_memory.py), φ_DCN with a shuffled Φ has its own
#: (experiments/merge_results.py joins them).
MINATAR_STUDY = ("experiments/mujoco_delayed.py", "--preset", "minatar", "--seeds", "5", "--checkpoint-every", "4",
                 "--no-progress")
MINATAR_ARMS = {  # folder suffix -> (the arms, their flags)
    "_100": ("PPO, φ_GCN, φ_DCN and φ_DCN with a constant Φ in one program, seeds 100–104",
             ("--methods", "none", "gcn", "dcn", "--constant-phi", "dcn", "--share-programs", "--seed-start", "100")),
    "_105": ("the same, seeds 105–109",
             ("--methods", "none", "gcn", "dcn", "--constant-phi", "dcn", "--share-programs", "--seed-start", "105")),
    "_shuffled_100": ("φ_DCN with Φ shuffled across nodes, seeds 100–104",
                      ("--methods", "dcn", "--shaping.potential-control", "shuffled", "--seed-start", "100")),
    "_shuffled_105": ("the same, seeds 105–109",
                      ("--methods", "dcn", "--shaping.potential-control", "shuffled", "--seed-start", "105")),
}


def minatar_steps() -> list[Step]:
    """Our PPO against the anchor on its three quoted games, the programs' memory and speed on the
    card, then the study, game by game."""
    steps = [Step(f"minatar_ppo_{game}", f"our PPO at pgx's MinAtar PPO settings, {game}, seeds 0–4 (20M steps)",
                  "study", (*MINATAR_PPO, "--envs", f"minatar-{game}", "--out", "{out}"),
                  f"experiments/results/minatar_ppo/{game}") for game in MINATAR_GAMES[:3]]
    benchmarks = [
        Step("memory_minatar", "the device memory of the MinAtar study's programs on the card: PPO, φ_GCN and φ_DCN at "
             "4096 envs × 128 steps, 5 seeds vmapped each (compiled, not run)", "benchmark",
             ("benchmarks/program_memory.py", "--preset", "minatar", "--methods", "none", "gcn", "dcn", "--seeds", "5"),
             str(RESULTS_MD), 300),
        Step("throughput_minatar", "our MinAtar trainer's env steps/s on the card at the anchor's settings: PPO, φ_DCN, "
             "5 vmapped seeds, XLA's convolution against the matmuls", "benchmark",
             ("benchmarks/minatar_throughput.py", "--preset", "minatar", "--seeds", "5", "--repeats", "2"),
             str(RESULTS_MD), 420),
    ]
    return steps + benchmarks + [Step(f"minatar_{game}{suffix}", f"Table 2 in miniature, {game}: {arms} (20M steps)", "study",
                         (*MINATAR_STUDY, "--envs", f"minatar-{game}", *flags, "--out", "{out}"),
                         f"experiments/results/minatar/{game}{suffix}")
                    for game in MINATAR_GAMES for suffix, (arms, flags) in MINATAR_ARMS.items()]


PARITY_ENVS = {"halfcheetah": "brax_halfcheetah", "ant": "brax_ant"}
PILOT_GAMES = ("ms_pacman", "gopher", "demon_attack", "amidar", "fishing_derby")


def table3_steps() -> list[Step]:
    """Per env, our recipe's arms (the `paper` preset), then the reference block's."""
    blocks = ((TABLE3, TABLE3_ARMS), (TABLE3_REFERENCE, TABLE3_REFERENCE_ARMS))
    return [Step(f"table3_{env}{suffix}", f"Table 3 at full scale, {env}: {arms} (3M steps × 10 seeds, delay 20)",
                 "study", (*common, "--envs", env, *flags, "--out", "{out}"), f"experiments/results/table3/{env}{suffix}")
            for env in TABLE3_ENVS for common, block in blocks for suffix, (arms, flags) in block.items()]


def parity_steps() -> list[Step]:
    steps = []
    for env, preset in PARITY_ENVS.items():
        common = ("benchmarks/brax_ppo_parity.py", "--env", env, "--preset", preset, "--no-record")
        lands = f"benchmarks/results/brax_ppo_parity/{env}"
        steps.append(Step(f"parity_{env}_ours", f"our PPO on {env}, 3 seeds (Brax's settings, 20M steps)", "records",
                          (*common, "--implementations", "ours", "--out", "{out}/records.jsonl"), f"{lands}/ours.jsonl", 480))
        steps += [Step(f"parity_{env}_brax_{seed}", f"Brax's ppo.train on {env}, seed {seed}", "records",
                       (*common, "--implementations", "brax", "--seeds", "1", "--seed-start", str(seed),
                        "--out", "{out}/records.jsonl"), f"{lands}/brax_{seed}.jsonl", 480) for seed in range(3)]
        steps.append(Step(f"parity_{env}_table", f"the parity table of {env} from its four records files", "benchmark",
                          ("benchmarks/brax_ppo_parity.py", "--env", env, "--preset", preset, "--tabulate", "--out", lands),
                          str(RESULTS_MD), 60))
    return steps


STEPS: tuple[Step, ...] = (
    Step("throughput_paper_hopper", "the GPU cost of the `paper` preset: a study's 4 runs × 10 seeds in one shared "
         "program against four programs", "benchmark",
         ("benchmarks/train_throughput.py", "--preset", "paper", "--env", "hopper", "--seeds", "10", "--shared",
          "--iterations", "5", "--repeats", "2"),
         str(RESULTS_MD), 420),  # 10 iterations × 3 repeats did not finish in 500 s on an H200; this took 360 s (2026-12-21)
    *table3_steps()[:1],  # table3_hopper (done 2026-12-25)
    # Issue 52 next: MinAtar's questions are open, MJX's Table 3 is answered on the v5 tasks.
    *minatar_steps(),
    *table3_steps()[1:],
    *parity_steps(),
    Step("throughput_atari_ms_pacman", "the Atari loop on the GPU, in the program and around it (ms_pacman, 3 seeds)",
         "benchmark", ("benchmarks/atari_throughput.py", "--preset", "atari", "--game", "ms_pacman", "--seeds", "3"),
         str(RESULTS_MD), 420),
    *(Step(f"atari_pilot_{game}", f"Atari pilot, {game}: PPO, φ_GCN, φ_DCN × 3 seeds, 2.5M agent steps (10M frames)",
           "study", ("experiments/atari.py", "--preset", "atari", "--games", game, "--seeds", "3", "--total-steps",
                     "2500000", "--no-progress", "--out", "{out}"), f"experiments/results/atari_pilot/{game}")
      for game in PILOT_GAMES),
)


# ---- state: what is committed ---------------------------------------------------------------

#: ``--next`` runs on a copy of the tree sent to a GPU machine, whose ``.git``, if any, may be a
#: stale one left there by an earlier copy (the device keeps ignored paths between calls): it
#: reads what is done from the files as they are, which are what was committed here.
READ_TREE = False


@contextlib.contextmanager
def reading_tree():
    """Within: :func:`committed` reads the files as they are (:data:`READ_TREE`)."""
    global READ_TREE
    READ_TREE = True
    try:
        yield
    finally:
        READ_TREE = False


def committed(repo: Path, path: Path | str) -> bytes | None:
    """The committed content of ``path`` (relative to ``repo``) at HEAD, or None; where ``repo``
    is no git checkout or :data:`READ_TREE` is set (a copy of one sent to a GPU machine), the
    file as it is there."""
    if READ_TREE or subprocess.run(["git", "-C", str(repo), "rev-parse", "--git-dir"], capture_output=True).returncode:
        file = repo / path
        return file.read_bytes() if file.is_file() else None
    got = subprocess.run(["git", "-C", str(repo), "show", f"HEAD:{Path(path).as_posix()}"], capture_output=True)
    return got.stdout if got.returncode == 0 else None


def state_of(step: Step, repo: Path) -> str:
    """``done`` (its result is committed), ``in progress`` (a study's state is committed) or ``to do``."""
    if step.kind == "benchmark":
        text = committed(repo, RESULTS_MD) or b""
        return "done" if marker(step).encode() in text else "to do"
    if step.kind == "records":
        return "done" if committed(repo, step.lands) is not None else "to do"
    if committed(repo, Path(step.lands) / "table.md") is not None:
        return "done"
    return "in progress" if committed(repo, STATE / f"{step.name}.tar.gz") is not None else "to do"


def list_steps(steps: Sequence[Step], repo: Path) -> str:
    lines = []
    for i, step in enumerate(steps, 1):
        estimate = f"~{step.estimate_s:.0f} s" if step.estimate_s else "sliced"
        lines.append(f"{i:2d}. [{state_of(step, repo)}] {step.name} ({step.kind}, {estimate}) → {step.lands}\n"
                     f"    {step.about}")
    return "\n".join(lines)


def print_commands(steps: Sequence[Step]) -> str:
    """The steps' commands as a user with a GPU of their own runs them: each study whole, into its
    ``lands`` folder (``--resume`` continues it if interrupted), each records file to its path."""
    lines = []
    for step in steps:
        if step.kind == "study":
            out = step.lands
        elif step.kind == "records":
            out = str(Path(step.lands).with_suffix(""))
        else:
            out = "."
        command = [a.replace("{out}/records.jsonl", step.lands) if step.kind == "records" else a for a in step.argv]
        lines.append(f"python {shlex.join([a.replace('{out}', out) for a in command])}")
    return "\n".join(lines)


# ---- running the next steps (on the GPU machine) ---------------------------------------------

def run_step(step: Step, repo: Path, out: Path, seconds: float) -> dict:
    """Run one step in ``seconds`` at most; its folder is packed into ``out``/<name>.tar.gz."""
    work = Path(tempfile.mkdtemp(prefix="gpu_queue_")) / step.name
    argv = step.command(work)
    state = repo / STATE / f"{step.name}.tar.gz"
    if step.kind == "study":
        if state.exists():
            unpack(state, work.parent)
            argv.append("--resume")
        argv += ["--stop-after-s", f"{max(seconds - MARGIN_S, 1.0):.0f}"]
    work.mkdir(parents=True, exist_ok=True)
    results_md = repo / RESULTS_MD
    before = results_md.read_text(encoding="utf-8") if results_md.exists() else ""
    print(f"=== {step.name}: {shlex.join(argv)}", flush=True)
    t0 = time.perf_counter()
    try:
        with open(work / "step.log", "w", encoding="utf-8") as log:
            status = subprocess.run([sys.executable, *argv], cwd=repo, stdout=log, stderr=subprocess.STDOUT,
                                    timeout=seconds).returncode
    except subprocess.TimeoutExpired:
        status = "timeout"
    wall = time.perf_counter() - t0
    if step.kind == "benchmark":
        after = results_md.read_text(encoding="utf-8") if results_md.exists() else ""
        if status == 0 and after.startswith(before) and after[len(before):].strip():
            (work / "RESULTS_section.md").write_text(after[len(before):], encoding="utf-8")
        results_md.write_text(before, encoding="utf-8")  # the tree stays as it came
    report = {"step": step.name, "status": status, "wall_s": round(wall, 1), "argv": argv,
              "finished": finished(step, work, status)}
    (work / "step.json").write_text(json.dumps(report, indent=1), encoding="utf-8")
    pack(work, out / f"{step.name}.tar.gz")
    tail = (work / "step.log").read_text(encoding="utf-8", errors="replace").splitlines()[-LOG_TAIL:]
    shutil.rmtree(work.parent, ignore_errors=True)
    print("\n".join(tail), flush=True)
    print(f"=== {step.name}: status {status}, {wall:.0f} s, {'finished' if report['finished'] else 'not finished'}",
          flush=True)
    return report


def finished(step: Step, work: Path, status) -> bool:
    """Whether a step's run left its whole result in ``work``."""
    if step.kind == "study":
        return (work / "table.md").exists()
    if step.kind == "benchmark":
        return (work / "RESULTS_section.md").exists()
    return status == 0 and (work / "records.jsonl").exists()


def run_next(steps: Sequence[Step], repo: Path, out: Path, count: int, budget_s: float, min_slice_s: float) -> list[dict]:
    """Run up to ``count`` of the steps not done, in order, within ``budget_s`` seconds; stops
    before a step that would not fit, or after one that did not finish (a study's slice that
    stopped at its checkpoint is not a failure: the next call continues it)."""
    out.mkdir(parents=True, exist_ok=True)
    start, reports = time.perf_counter(), []
    for step in [s for s in steps if state_of(s, repo) != "done"][:count]:
        left = budget_s - (time.perf_counter() - start)
        need = min_slice_s if step.kind == "study" else (step.estimate_s or 0.0) + MARGIN_S
        if left < need:
            print(f"stopping: {step.name} needs {need:.0f} s, {left:.0f} s of the budget left", flush=True)
            break
        report = run_step(step, repo, out, left if step.kind == "study" else left - MARGIN_S)
        reports.append(report)
        if not report["finished"]:
            if step.kind != "study" or report["status"] not in (0, "timeout"):
                print(f"stopping: {step.name} failed (status {report['status']}); its log is in its archive", flush=True)
            break  # a study slice used the slot
    return reports


# ---- collecting what came back (here) --------------------------------------------------------

def collect(steps: Sequence[Step], folder: Path, repo: Path) -> list[str]:
    """Put each ``<step>.tar.gz`` in ``folder`` in place in ``repo``: a finished study's folder
    (no checkpoints) at its ``lands``, an unfinished one's state under :data:`STATE`, a
    benchmark's section appended to ``RESULTS.md`` under its marker, a records file at its
    ``lands``. Returns what changed, for the commit."""
    by_name, changed = {s.name: s for s in steps}, []
    for archive in sorted(Path(folder).glob("*.tar.gz")):
        step = by_name.get(archive.name[: -len(".tar.gz")])
        if step is None:
            print(f"skipping {archive.name}: no such step")
            continue
        with tempfile.TemporaryDirectory() as tmp:
            work = unpack(archive, Path(tmp))
            report = json.loads((work / "step.json").read_text(encoding="utf-8"))
            state = repo / STATE / f"{step.name}.tar.gz"
            if step.kind == "study" and not report["finished"]:
                state.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(archive, state)
                changed.append(str(state.relative_to(repo)))
            elif step.kind == "study":
                lands = repo / step.lands
                if lands.exists():
                    shutil.rmtree(lands)
                shutil.copytree(work, lands, ignore=shutil.ignore_patterns("checkpoints", "step.json"))
                compress_records(lands)  # committed as results.jsonl.xz
                state.unlink(missing_ok=True)
                changed += [step.lands, str(state.relative_to(repo))]
            elif not report["finished"]:
                print(f"{step.name}: not finished (status {report['status']}); nothing collected")
                continue
            elif step.kind == "benchmark":
                section = (work / "RESULTS_section.md").read_text(encoding="utf-8")
                with open(repo / RESULTS_MD, "a", encoding="utf-8") as f:
                    f.write(f"\n{marker(step)}\n{section.lstrip(chr(10))}")
                changed.append(str(RESULTS_MD))
            else:
                (repo / step.lands).parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(work / "records.jsonl", repo / step.lands)
                changed.append(step.lands)
            print(f"{step.name}: {'finished' if report['finished'] else 'continued'} ({report['wall_s']:.0f} s); "
                  f"status {report['status']}")
    return sorted(set(changed))


# ---- command line ---------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Args:
    """The GPU queue: list, run or collect its steps."""

    list: bool = False
    """Print every step and its state (done when its result is committed)."""
    next: int = 0
    """Run the next N steps not done (on a GPU machine), within --budget-s."""
    budget_s: float = 540.0
    """Seconds --next may take in all."""
    min_slice_s: float = 240.0
    """A study slice starts only with this many seconds left (it compiles first)."""
    out: Path = Path("runs/gpu_queue")
    """Where --next writes each step's <name>.tar.gz."""
    collect: Path | None = None
    """Put the archives in this folder (what came back from --next) in place; then commit."""
    print: bool = False
    """Print every step's command, for a user's own GPU machine."""


def main(args: Args, steps: Sequence[Step] = STEPS, repo: Path = ROOT) -> None:
    if args.list or not (args.next or args.collect or args.print):
        print(list_steps(steps, repo))
    if args.print:
        print(print_commands(steps))
    if args.next:
        with reading_tree():
            run_next(steps, repo, args.out, args.next, args.budget_s, args.min_slice_s)
    if args.collect:
        changed = collect(steps, args.collect, repo)
        if changed:
            print("to commit:\n" + "\n".join(f"  {c}" for c in changed))


if __name__ == "__main__":
    main(tyro.cli(Args, description=__doc__.split("\n")[0]))
