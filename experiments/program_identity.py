"""Whether a change of code changed what is learned: a hash of every study program's lowered text.

    python experiments/program_identity.py OUT.json               # at each commit, on one machine
    python experiments/program_identity.py --compare BEFORE.json AFTER.json

Each case below is a study's command line (``experiments/mujoco_delayed.py``'s or
``experiments/atari.py``'s flags): its programs are built as the study builds them
(:func:`dcnjax.studies.mujoco.study_programs`, :func:`dcnjax.studies.atari.study_programs`), lowered
(the ``init`` and ``run`` program of each) and their StableHLO text hashed, without debug
information (source lines move with any edit), as it is and up to the names of its private
functions (:func:`canonical`). Equal hashes mean equal programs, so every number they compute is
the same on a given machine and jaxlib; nothing is compiled or run. The cases
cover every preset's programs: ``cpu``, ``paper`` and ``reference`` with PPO, φ_GCN and φ_DCN
(``reference``: φ_GCN-ref and φ_DCN-ref), the controls (constant and shuffled Φ, PPO with λ = 1,
undelayed PPO) in programs of their own and shared, and Atari.
"""

from __future__ import annotations

import hashlib
import json
import re
import sys
import tempfile
from pathlib import Path

CONTROLS = ["--constant-phi", "dcn", "--ppo-gae-lambdas", "1.0", "--undelayed-ppo"]
#: name -> (study, flags). Every budget is small: the programs' shapes, not their length, are hashed
#: (a budget only sets the iteration count of ``run``'s scan bound, which a study checks anyway).
CASES: dict[str, tuple[str, list[str]]] = {
    "cpu": ("mujoco", ["--preset", "cpu", "--envs", "hopper", "--methods", "none", "gcn", "dcn", "--seeds", "2"]),
    "cpu_shared_controls": ("mujoco", ["--preset", "cpu", "--envs", "hopper", "--methods", "none", "gcn", "dcn",
                                       *CONTROLS, "--share-programs", "--seeds", "2"]),
    "paper": ("mujoco", ["--preset", "paper", "--envs", "hopper", "--methods", "none", "gcn", "dcn", "--seeds", "2"]),
    "paper_shuffled": ("mujoco", ["--preset", "paper", "--envs", "hopper", "--methods", "dcn",
                                  "--shaping.potential-control", "shuffled", "--seeds", "2"]),
    "paper_constant": ("mujoco", ["--preset", "paper", "--envs", "hopper", "--methods", "dcn",
                                  "--shaping.potential-control", "constant", "--seeds", "2"]),
    "paper_v5_shared": ("mujoco", ["--preset", "paper", "--envs", "Hopper-v5", "--methods", "none", "dcn",
                                   "--constant-phi", "dcn", "--share-programs", "--seeds", "2", "--eval-envs", "16"]),
    "reference_v5": ("mujoco", ["--preset", "reference", "--envs", "Hopper-v5", "--methods", "none", "gcn", "dcn",
                                "--seeds", "2"]),
    "reference_v5_block": ("mujoco", ["--preset", "reference", "--envs", "Walker2d-v5", "--methods", "none", "gcn",
                                      "dcn", *CONTROLS, "--share-programs", "--seeds", "2"]),
    "reference_v5_constant": ("mujoco", ["--preset", "reference", "--envs", "Hopper-v5", "--methods", "dcn",
                                         "--shaping.potential-control", "constant", "--seeds", "2"]),
    "atari": ("atari", ["--preset", "atari_cpu", "--games", "breakout", "--methods", "none", "gcn", "dcn",
                        "--seeds", "2"]),
}


def lowered_texts(study: str, flags: list[str]) -> dict[str, str]:
    """Each program of the study's command line, lowered, as StableHLO text without debug info."""
    from dcnjax.studies import atari, cli, mujoco

    module = {"mujoco": mujoco, "atari": atari}[study]
    args_type = mujoco.StudyArgs if study == "mujoco" else atari.AtariArgs
    with tempfile.TemporaryDirectory() as out:
        args = cli.parse(args_type, [*flags, "--total-steps", "100000", "--no-progress", "--out", out])
        configs = module.check_flags(args)
        seeds = list(range(args.seed_start, args.seed_start + args.seeds))
        resumable = module.study_programs(args, configs, seeds, Path(out))[-1]
        try:
            return {f"{name}/{part}": lower().as_text(debug_info=False)
                    for name, run in resumable.items() for part, lower in run.lower().items()}
        finally:
            for run in resumable.values():
                run.close()


FUNCTION = re.compile(r"^  func\.func (?:(private|public) )?@([\w.$-]+)\(", re.M)
CALLEE = re.compile(r"@([\w.$-]+)")


def canonical(text: str) -> str:
    """``text`` up to the names and sharing of its private functions: each is named by a hash of
    its body (callees named so first), identical ones merged, and they are listed sorted.

    JAX lowers a jitted helper it meets twice (``jnp.where`` inside ``remainder``, say) as one
    private function or as two identical ones numbered apart (``@_where``, ``@_where_82``),
    depending on whether its tracing cache hit, which moves with unrelated code traced before.
    XLA inlines every private function, so two texts equal here are the same program; the
    public function's ops, and each private body, must still match op for op."""
    starts = [m.start() for m in FUNCTION.finditer(text)]
    if not starts:
        return text
    head, tail = text[:starts[0]], text[text.rindex("\n}") :]
    chunks = [text[a:b].rstrip() + "\n" for a, b in zip(starts, starts[1:] + [len(text) - len(tail)])]
    private = {FUNCTION.match(c).group(2): c for c in chunks if FUNCTION.match(c).group(1) == "private"}
    names: dict[str, str] = {}
    while len(names) < len(private):
        resolved = len(names)
        for name, chunk in private.items():
            callees = set(CALLEE.findall(chunk)) & set(private) - {name}
            if name not in names and callees <= set(names):
                body = CALLEE.sub(lambda m: names.get(m.group(1), "@" + m.group(1)), chunk.replace(f"@{name}(", "@SELF(", 1))
                names[name] = "@f" + hashlib.sha256(body.encode()).hexdigest()[:16]
        if len(names) == resolved:  # a cycle: leave the rest named as they are
            break
    rename = lambda chunk: CALLEE.sub(lambda m: names.get(m.group(1), "@" + m.group(1)), chunk)
    public = [rename(c) for c in chunks if FUNCTION.match(c).group(2) not in private]
    return head + "".join(public) + "".join(sorted({rename(c) for c in private.values()})) + tail


def digests(text: str) -> dict[str, str]:
    """The text's hash, and its :func:`canonical` form's."""
    sha = lambda t: hashlib.sha256(t.encode()).hexdigest()
    return {"text": sha(text), "canonical": sha(canonical(text))}


def record(path: str) -> None:
    hashes = {}
    for case, (study, flags) in CASES.items():
        for program, text in lowered_texts(study, flags).items():
            hashes[f"{case}:{program}"] = digests(text)
            print(f"{case}:{program} {hashes[f'{case}:{program}']['text'][:16]}", flush=True)
    Path(path).write_text(json.dumps(hashes, indent=1, sort_keys=True) + "\n")
    print(f"{len(hashes)} programs to {path}")


def compare(before: str, after: str) -> int:
    """Each program: the same text, the same up to its private functions' names, or differs."""
    a, b = json.loads(Path(before).read_text()), json.loads(Path(after).read_text())
    if set(a) != set(b):
        print(f"different programs: only before {sorted(set(a) - set(b))}, only after {sorted(set(b) - set(a))}")
    common = sorted(set(a) & set(b))
    renamed = [k for k in common if a[k]["text"] != b[k]["text"] and a[k]["canonical"] == b[k]["canonical"]]
    differ = [k for k in common if a[k]["canonical"] != b[k]["canonical"]]
    for k in renamed:
        print(f"{k}: the same program, its private functions named or shared otherwise")
    for k in differ:
        print(f"{k}: differs")
    print(f"{len(common)} programs compared: {len(common) - len(renamed) - len(differ)} the same text, "
          f"{len(renamed)} the same up to private function names, {len(differ)} differ")
    return int(bool(differ) or set(a) != set(b))


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "--compare":
        sys.exit(compare(sys.argv[2], sys.argv[3]))
    if len(sys.argv) != 2 or sys.argv[1].startswith("-"):
        sys.exit(__doc__.split("\n\n")[1])
    record(sys.argv[1])
