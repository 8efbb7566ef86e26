"""The delayed-reward study behind ``experiments/mujoco_delayed.py``: every (env, method) of a
list (and, with ``undelayed_ppo``, plain PPO on the undelayed reward; with ``constant_phi``, the
constant-Φ control of shaping methods; with ``ppo_gae_lambdas``, plain PPO of other GAE λ), all
seeds in vmapped programs, resumable, written to one folder.

:func:`main` validates every run's config, prepares (or, with ``resume``, checks) the output
folder, groups the runs into programs (one per (env, method); with ``share_programs``, each
env's methods and seeds side by side in one vmapped program, :mod:`dcnjax.rl.arms`), compiles all programs in parallel threads (:mod:`dcnjax.studies.compilation`), trains each in
checkpointed chunks (:class:`dcnjax.studies.runs.ResumableRun`) with a progress bar (:class:`Progress`),
appends one record per run and seed to ``results.jsonl`` (:func:`run_records`) and ends with
``table.md``, ``curves.png`` and ``diagnostics.png``. With ``stop_after_s`` it stops at a
checkpoint when its time slot is up, before ``table.md``: ``resume`` continues it, and the study
is finished when ``table.md`` is written.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import sys
import time
from pathlib import Path
from typing import Annotated

import numpy as np
from tqdm import tqdm

from dcnjax.envs import atari, minatar, native_mujoco
from dcnjax.envs.mujoco import ENVIRONMENTS
from dcnjax.rl import arms, health
from dcnjax.rl.config import PRESETS, Method, TrainConfig, from_json, lift_shaped_update, replace
from dcnjax.studies import compilation, provenance, published, records as records_lib, report, runs, tables
from dcnjax.studies.cli import FLAT, fail

#: A run of the study: (env, method, delay, variant); the variant is "" for a method as the flags
#: set it, else the setting its control or variant changes (:data:`CONSTANT_PHI`, ``gae_lambda=1.0``).
RunKey = tuple[str, str, int, str]

#: The variant of a shaping method whose Φ is constant (its negative control, ``--constant-phi``).
CONSTANT_PHI = "shaping.potential_control=constant"


@dataclasses.dataclass(frozen=True)
class StudyArgs:
    """Delayed-reward MuJoCo study: PPO, φ_GCN and φ_DCN."""

    envs: tuple[str, ...] = ("hopper",)
    """Environments (halfcheetah hopper walker2d ant swimmer humanoid, or a small test env)."""
    methods: tuple[Method, ...] = ("none", "gcn", "dcn")
    """Methods: none = plain PPO on the delayed reward, gcn = φ_GCN, dcn = φ_DCN."""
    seeds: int = 4
    """Number of seeds per (env, method), trained together in one vmapped program."""
    seed_start: int = 100
    """First evaluation seed (seeds below 100 are for development and tuning)."""
    undelayed_ppo: bool = False
    """Also train plain PPO on the undelayed reward (delay 1): how much of the delay's damage
    shaping recovers (the table's recovery share)."""
    constant_phi: tuple[Method, ...] = ()
    """Also train these shaping methods (of --methods) with a constant Φ
    (shaping.potential-control constant): the negative control a gain of theirs must beat,
    tabled as an ablation; with --share-programs in their method's program."""
    ppo_gae_lambdas: tuple[float, ...] = ()
    """Also train plain PPO with each of these GAE λ (1.0: the textbook fix for a delayed reward,
    which a shaping gain in credit assignment must beat), tabled as ablations; with
    --share-programs in the env's program."""
    share_programs: bool = False
    """Train an env's runs that differ only in method, δ, a constant Φ, plain PPO's GAE λ or an
    undelayed reward side by side in one vmapped program (dcnjax.rl.arms), for a GPU; off: one program per (env, method), for a CPU,
    where MJX slows down per env beyond about a hundred envs a program (docs/training.md)."""
    preset: str = "cpu"
    """Hyper-parameter preset: cpu (laptop, minutes), brax (one GPU, MJX-parallel), paper (seed
    Table 1), control (the corridor positive control). The flags below override it."""
    out: Path | None = None
    """Output folder (default: runs/mujoco_delayed-<time>); refused if it already holds results."""
    progress: bool = True
    """Show a progress bar with env steps/s."""
    compile_workers: int | None = None
    """Threads compiling the (env, method) programs before any runs (default: one per program,
    at most one per CPU core)."""
    checkpoint_every: int = 25
    """Iterations between checkpoints of the training state (and the compiled chunk length)."""
    resume: bool = False
    """Continue the study in --out from its checkpoints (the flags must match the original's)."""
    stop_after_s: float | None = None
    """Stop cleanly at the first checkpoint after which another chunk would end more than this
    many seconds after the start (compiling included), for a time slot; --resume continues.
    Every run advances at least one chunk."""
    config: Annotated[TrainConfig, FLAT] = PRESETS["cpu"]
    """The training configuration (the preset's, with any flag below changed)."""

    def identity(self) -> dict:
        """The flags that define the study's results (those a resume must repeat), as JSON."""
        ignored = {"out", "progress", "compile_workers", "resume", "stop_after_s"}
        flags = {k: v for k, v in dataclasses.asdict(self).items() if k not in ignored}
        return json.loads(json.dumps(flags))

    def run_config(self, env: str, method: Method, delay: int | None = None, variant: str = "") -> TrainConfig:
        """The config of one run of the study (``delay``: another than the study's; ``variant``:
        a :data:`RunKey`'s)."""
        changes = {} if delay is None else {"delay": delay}
        if variant == CONSTANT_PHI:
            changes["shaping"] = {"potential_control": "constant"}
        elif variant:
            name, value = variant.split("=")
            changes[name] = float(value)
        return replace(self.config, env=env, method=method, **changes)

    def run_keys(self) -> list[RunKey]:
        """The study's runs: each env's methods at the study's delay, then its undelayed PPO, its
        constant-Φ controls and its PPO of other GAE λ."""
        delay = self.config.delay
        extra = [("none", 1, "")] if self.undelayed_ppo else []
        extra += [(m, delay, CONSTANT_PHI) for m in self.constant_phi]
        extra += [("none", delay, f"gae_lambda={lam!r}") for lam in self.ppo_gae_lambdas]
        return [(e, *run) for e in self.envs for run in [(m, delay, "") for m in self.methods] + extra]


def variant_of(key: tuple) -> str:
    """A run key's variant ("" for a key of three, (env, method, delay))."""
    return key[3] if len(key) > 3 else ""


def run_label(key: tuple, delay: int) -> str:
    """A run's name in the progress bar and the log: ``hopper/φ_DCN``, ``hopper/PPO · delay=1``,
    ``hopper/φ_DCN · shaping.potential_control=constant``."""
    env, method, run_delay = key[:3]
    changed = ([] if run_delay == delay else [f"delay={run_delay}"]) + ([variant_of(key)] if variant_of(key) else [])
    return f"{env}/{tables.METHOD_NAMES[method]}" + (tables.ARM_SEPARATOR + ", ".join(changed) if changed else "")


#: How a variant shows in a program's name (its checkpoint folder).
VARIANT_NAMES = {CONSTANT_PHI: "constant"}


def program_name(keys: list[tuple], delay: int) -> str:
    """A shared program's name (its checkpoint folder): ``hopper-none+gcn+dcn+none_delay1``, a
    variant appended (``dcn_constant``, ``none_gae_lambda1.0``)."""
    def name(key):
        _, m, d = key[:3]
        variant = variant_of(key)
        return (m + ("" if d == delay else f"_delay{d}")
                + (f"_{VARIANT_NAMES.get(variant, variant.replace('=', ''))}" if variant else ""))
    return keys[0][0] + "-" + "+".join(name(k) for k in keys)


#: Shaping diagnostics shown in the progress bar (the last iteration's, of one seed), by label.
PROGRESS_DIAGNOSTICS = {"shaping_to_reward_std": "F/r", "shaping_advantage_share": "F_in_A"}


class Progress:
    """Host side of the compiled loop's per-iteration callback: a tqdm bar over all seeds."""

    def __init__(self, iterations: int, seeds: int, batch_size: int, label: str, enabled: bool):
        self.iterations, self.total = iterations, iterations * seeds
        self.batch_size, self.label, self.enabled = batch_size, label, enabled
        self.bar = None
        self.start = None
        self.steps = 0.0
        self.returns: dict[int, float] = {}
        self.evaluations: dict[int, float] = {}
        self.shaping: dict[str, float] = {}
        self.wall_time: dict[int, float] = {}  # seconds from the run's start to each iteration's end

    def open(self, done: int = 0):
        """Start the bar and its clock when the compiled run starts (a resumed run with ``done``
        iterations a seed behind it; its clock restarts)."""
        self.bar = tqdm(total=self.total, initial=done * self.total // self.iterations, desc=self.label,
                        unit="it", disable=not self.enabled, dynamic_ncols=True, file=sys.stdout)
        self.start = time.perf_counter()

    def __call__(self, metrics):
        self.steps += self.batch_size
        iteration, ret = int(metrics["iteration"]), float(metrics["true_return"])
        if np.isfinite(ret):
            self.returns[iteration] = ret
        evaluated = float(metrics["eval_return"])
        if np.isfinite(evaluated):
            self.evaluations[iteration] = evaluated
        self.shaping = {name: float(metrics[name]) for name in PROGRESS_DIAGNOSTICS}
        elapsed = time.perf_counter() - self.start
        self.wall_time[iteration] = max(self.wall_time.get(iteration, 0.0), elapsed)
        self.bar.update(1)
        if self.bar.n % 10 == 0:
            last = lambda d: d[max(d)] if d else float("nan")
            self.bar.set_postfix(steps_per_s=f"{self.steps / max(elapsed, 1e-9):,.0f}", eval=f"{last(self.evaluations):.1f}",
                                 train=f"{last(self.returns):.1f}",
                                 **{label: f"{self.shaping[name]:.2f}" for name, label in PROGRESS_DIAGNOSTICS.items()})

    def close(self):
        self.bar.close()


def run_seeds(cfg: TrainConfig, run: runs.ResumableRun, programs: dict, tracker: Progress, deadline: float | None = None):
    """Train (or finish) all seeds of one config; returns the final (vmapped) state, the
    metrics and the timings. Raises :class:`dcnjax.studies.runs.Stopped` at a checkpoint if the
    ``deadline`` (:meth:`dcnjax.studies.runs.ResumableRun.execute`) comes first."""
    previous = run.checkpointer.latest_step() or 0
    tracker.open(previous)
    try:
        state, metrics = run.execute(programs, deadline)
    finally:
        tracker.close()
    wall = np.array([tracker.wall_time.get(i, np.nan) for i in range(cfg.num_iterations)])
    metrics["wall_time_s"] = np.broadcast_to(wall, metrics["iteration"].shape).copy()
    lower_s = sum(p.lower_s for p in programs.values())
    compile_s = sum(p.compile_s for p in programs.values())
    return state, metrics, {"lower_s": lower_s, "compile_s": compile_s, "run_s": run.run_s,
                     "resumed_at_iteration": previous or None,
                     "steps_per_s": len(run.seeds) * cfg.num_iterations * cfg.batch_size / run.run_s,
                     "program_bytes": max(p.memory_bytes for p in programs.values())}


def run_records(cfg: TrainConfig, seeds: list[int], metrics: dict, timing: dict, provenance_info: dict,
                variant: str = "") -> list[dict]:
    """One JSON record per seed of a finished run: identity (with its ``variant``, a
    :data:`RunKey`'s, where it has one), final return (the last
    evaluation) and training-episode return, diagnostics, the evaluations and training
    curves, every metric, timings (of the whole program, which ``timing["program"]`` names when
    runs of several methods shared it), the config and where it ran."""
    batch = []
    kept_apart = ("true_return", "delayed_return", "env_steps", "eval_return", "eval_return_std")
    for i, seed in enumerate(seeds):
        per_seed = {k: v[i] for k, v in metrics.items()}
        evaluated = tables.evaluations(per_seed, cfg)
        batch.append({
            "env": cfg.env, "method": cfg.method, "seed": seed, "budget": cfg.total_steps,
            **({"variant": variant} if variant else {}),
            "final_return": evaluated["eval_returns"][-1] if evaluated["eval_returns"] else float("nan"),
            "final_train_return": tables.final_train_return(per_seed["true_return_sum"], per_seed["episodes"]),
            "last100_return": float(per_seed["recent_return"][-1]),
            "diagnostics": tables.final_diagnostics(per_seed),
            **evaluated,
            "true_returns": per_seed["true_return"], "delayed_returns": per_seed["delayed_return"],
            "env_steps": per_seed["env_steps"],
            "metrics": {k: v for k, v in per_seed.items() if k not in kept_apart},
            "timing": timing, "config": dataclasses.asdict(cfg), **provenance_info,
        })
    return batch


def prepare_out(args, seeds: list[int], name: str = "mujoco_delayed") -> Path:
    """Create (or, with --resume, check) the output folder before anything compiles (``args``:
    a study's flags, with ``out``, ``resume`` and ``identity()``; ``name``: the default folder's)."""
    out = args.out or Path("runs") / f"{name}-{datetime.datetime.now():%Y%m%d-%H%M%S}"
    study_file = out / "study.json"
    identity = {"flags": args.identity(), "seeds": seeds}
    if args.resume:
        if not study_file.exists():
            raise fail(f"--resume: {out} holds no study (no study.json) to resume")
        saved = json.loads(study_file.read_text(encoding="utf-8"))
        diff = changed_flags(saved["flags"], identity["flags"])
        if diff or saved["seeds"] != seeds:
            raise fail(f"--resume: {out} was written with different flags ({', '.join(diff) or 'seeds'}); "
                       f"repeat the original flags or choose another --out")
        return out
    if study_file.exists() or (out / "results.jsonl").exists():
        raise fail(f"{out} already holds a study; pass --resume to continue it or choose another --out")
    try:
        out.mkdir(parents=True, exist_ok=True)
        records_lib.write_atomic(study_file, json.dumps(identity, indent=1))
    except OSError as e:
        raise fail(f"cannot write to --out {out}: {e.strerror or e}") from None
    return out


def changed_flags(saved: dict, now: dict) -> list[str]:
    """The flags (flattened, ``config.gamma``) in which a study's ``now`` differs from ``saved``
    (its ``study.json``). A flag or config field that ``saved`` lacks, one added since the study
    was written, differs only where ``now`` sets it otherwise than its default: the default is
    what the code that wrote the study did. A ``saved`` config of the layout before 2026-12-25
    (``shaping.delta``) is read in today's (``delta``: :func:`dcnjax.rl.config.lift_shaped_update`)."""
    saved = {**saved, "config": lift_shaped_update(saved["config"])} if isinstance(saved.get("config"), dict) else saved
    before, after = records_lib.flatten(saved), records_lib.flatten(now)
    flags = {f.name: f.default for f in dataclasses.fields(StudyArgs) if f.default is not dataclasses.MISSING}
    defaults = records_lib.flatten(json.loads(json.dumps({**flags, "config": dataclasses.asdict(TrainConfig())},
                                                         default=str)))
    missing = object()
    return sorted(k for k in set(before) | set(after)
                  if before.get(k, missing) != after.get(k, missing)
                  and not (k not in before and k in defaults and after[k] == defaults[k]))


def load_args(out: Path) -> tuple[StudyArgs, list[int]]:
    """The flags and seeds of the study in ``out``, rebuilt from its ``study.json``
    (:func:`prepare_out`), with ``out`` set to it; a one-line error if ``out`` holds no study, or
    one whose flags this version of the study no longer reads back to the same identity."""
    study_file = Path(out) / "study.json"
    if not study_file.is_file():
        raise fail(f"{out} holds no study (no study.json)")
    try:
        saved = json.loads(study_file.read_text(encoding="utf-8"))
        args = dataclasses.replace(from_json(StudyArgs, saved["flags"]), out=Path(out), progress=False)
    except (ValueError, KeyError, TypeError) as e:  # JSONDecodeError is a ValueError
        raise fail(f"{study_file} is not a study's flags: {e}") from None
    if changed_flags(saved["flags"], args.identity()):
        raise fail(f"{study_file} does not read back to the same flags (written by another version of the study?)")
    return args, list(saved["seeds"])


def deadline_of(args) -> float | None:
    """The :func:`time.perf_counter` time at which a study's ``--stop-after-s`` slot ends, or None."""
    return None if args.stop_after_s is None else time.perf_counter() + args.stop_after_s


def check_common_flags(args, counts: tuple[str, ...], lists: tuple[str, ...]) -> None:
    """A study's flags that every study checks alike: each of ``counts`` >= 1, ``--seed-start``
    >= 0, ``--stop-after-s`` > 0 if given, each of ``lists`` non-empty and without repeats
    (one-line errors)."""
    if args.stop_after_s is not None and not args.stop_after_s > 0:
        raise fail("--stop-after-s must be > 0")
    for name in counts:
        if getattr(args, name) < 1:
            raise fail(f"--{name.replace('_', '-')} must be >= 1")
    if args.seed_start < 0:
        raise fail("--seed-start must be >= 0")
    for name in lists:
        values = getattr(args, name)
        if not values:
            raise fail(f"--{name} needs at least one value")
        if len(set(values)) < len(values):
            raise fail(f"--{name} lists a value twice: {' '.join(values)}")


def check_flags(args: StudyArgs) -> dict[RunKey, TrainConfig]:
    """Every run's config, or a one-line error for the first bad flag (before anything compiles)."""
    check_common_flags(args, counts=("seeds", "checkpoint_every"), lists=("envs", "methods"))
    if args.compile_workers is not None and args.compile_workers < 1:
        raise fail("--compile-workers must be >= 1")
    for env in args.envs:
        if env not in ENVIRONMENTS and not native_mujoco.is_native(env) and not minatar.is_game(env):
            raise fail(f"unknown environment {env!r} for this study; valid names: {', '.join(sorted(ENVIRONMENTS))}, "
                       f"Gymnasium's {', '.join(native_mujoco.NATIVE_ENVS)} (EnvPool), or MinAtar's "
                       f"{', '.join(minatar.PREFIX + g for g in minatar.GAMES)}"
                       + ("; Atari games run in experiments/atari.py" if atari.is_game(env) else ""))
        if native_mujoco.is_native(env):
            try:
                native_mujoco.envpool_module()
            except ImportError as e:
                raise fail(str(e)) from None
    if args.undelayed_ppo and args.config.delay == 1:
        raise fail("--undelayed-ppo adds plain PPO at delay 1, which --delay 1 already trains: drop one of them")
    check_variant_flags(args)
    try:
        return {key: args.run_config(*key) for key in args.run_keys()}
    except ValueError as e:
        raise fail(str(e)) from None


def check_variant_flags(args: StudyArgs) -> None:
    """``--constant-phi`` and ``--ppo-gae-lambdas``: one-line errors for a method that is not a
    shaping method of ``--methods``, a λ outside (0, 1] or the study's own, or a repeat."""
    for name, values in (("constant-phi", args.constant_phi), ("ppo-gae-lambdas", args.ppo_gae_lambdas)):
        if len(set(values)) < len(values):
            raise fail(f"--{name} lists a value twice: {' '.join(map(str, values))}")
    for method in args.constant_phi:
        if method == "none" or method not in args.methods:
            raise fail(f"--constant-phi {method}: the constant-Φ control is of a shaping method of --methods "
                       f"({', '.join(m for m in args.methods if m != 'none') or 'none given'})")
    for lam in args.ppo_gae_lambdas:
        if not 0.0 < lam <= 1.0:
            raise fail(f"--ppo-gae-lambdas {lam:g}: a GAE λ is in (0, 1]")
        if lam == args.config.gae_lambda and "none" in args.methods:
            raise fail(f"--ppo-gae-lambdas {lam:g} is the study's own --gae-lambda, which --methods none already trains")


def programs_of(args: StudyArgs, configs: dict[RunKey, TrainConfig]) -> list[list[RunKey]]:
    """The study's runs by compiled program: each env's shareable runs together
    (:func:`dcnjax.rl.arms.groups`), or one program per run without ``share_programs``."""
    if not args.share_programs:
        return [[key] for key in configs]
    return [group for env in args.envs for group in arms.groups({k: c for k, c in configs.items() if k[0] == env})]


def write_summary(out: Path, args: StudyArgs, seeds: list[int], records: list[dict], info: dict, command: str) -> None:
    """``table.md`` and the figures (:func:`dcnjax.studies.report.write`); prints the tables."""
    cfg = args.config
    # The seed's Table 3 (delay 20 MuJoCo) beside ours, where every env is one of its tasks.
    beside = "seed_table3" if cfg.delay > 1 and set(args.envs) <= set(published.SEED_TABLE3) else None
    main_runs, variants = records_lib.split_variants(records)
    report.write(
        out, main_runs, ablations=variants, title=f"{study_name(args.envs)} (delay {cfg.delay}): return of the final policy",
        header=f"Command: `{command}`  \nSeeds: {seeds}; preset {args.preset}; device {info['device']}; "
        f"jax {info['versions']['jax']}; dcnjax commit {info['commit'] or 'unknown'}.  \n" + final_return_note(cfg),
        published=beside,
    )


def study_name(envs) -> str:
    """The tables' title: the env family the study ran on (the script's name says MuJoCo)."""
    return "MinAtar" if all(minatar.is_game(e) for e in envs) else "Delayed-reward MuJoCo"


def final_return_note(cfg: TrainConfig) -> str:
    """What a study's final return is, for its table's header."""
    if not cfg.eval_envs:
        return "No evaluation (--eval-envs 0): only the training episodes' return is known."
    return (f"Final return: the last evaluation, after the last update: {cfg.eval_envs} fresh environments play one "
            f"episode (up to {cfg.episode_length} steps) with the {'sampled' if cfg.eval_policy == 'sampled' else 'deterministic'} "
            "policy, undelayed reward.")


def study_programs(args: StudyArgs, todo: dict[RunKey, TrainConfig], seeds: list[int], out: Path):
    """The study's programs for the runs ``todo``: each program's run keys, template config,
    label, progress tracker and :class:`~dcnjax.studies.runs.ResumableRun` (checkpoints under
    ``out``), by program name. ``experiments/program_identity.py`` lowers them as :func:`main` does."""
    delay = args.config.delay
    programs = {program_name(keys, delay): keys for keys in programs_of(args, todo)}
    templates = {name: arms.template([todo[k] for k in keys]) for name, keys in programs.items()}
    labels = {name: " + ".join(run_label(k, delay) for k in keys) for name, keys in programs.items()}
    trackers = {name: Progress(templates[name].num_iterations, len(seeds) * len(keys), templates[name].batch_size,
                               labels[name], args.progress) for name, keys in programs.items()}
    resumable = {
        name: runs.ResumableRun(
            templates[name], seeds * len(keys), out / "checkpoints" / name, args.checkpoint_every,
            progress=trackers[name], meta={"program": name},
            arms=[arms.arm_of(todo[k], templates[name]) for k in keys for _ in seeds],
            operators=arms.operators([todo[k] for k in keys]),
        )
        for name, keys in programs.items()
    }  # a Gymnasium task's envs are made by its trainer (dcnjax.envs.native_mujoco), and restart on --resume
    return programs, templates, labels, trackers, resumable


def main(args: StudyArgs) -> Path:
    """Run the study of ``args`` (see the module docstring); returns the output folder."""
    deadline = deadline_of(args)
    configs = check_flags(args)
    seeds = list(range(args.seed_start, args.seed_start + args.seeds))
    out = prepare_out(args, seeds)
    info = provenance.environment_info()
    command = provenance.command_line()
    print(f"device {info['device']}, jax {info['versions']['jax']}; writing to {out}")
    records = records_lib.read_records(out / "results.jsonl") if records_lib.stored(out / "results.jsonl") else []
    finished = {records_lib.run_key(r)[:4] for r in records}
    todo = {key: cfg for key, cfg in configs.items() if key not in finished}
    if finished:
        print(f"resuming: {len(finished)} finished run(s) kept, {len(todo)} to go")
    programs, templates, labels, trackers, resumable = study_programs(args, todo, seeds, out)
    workers = args.compile_workers or compilation.default_workers(2 * len(programs))
    try:
        print(f"compiling {2 * len(programs)} programs for {len(todo)} runs on {workers} threads ...", flush=True)
        t0 = time.perf_counter()
        compiled = compilation.compile_all(
            {(name, part): lower for name, run in resumable.items() for part, lower in run.lower().items()}, workers
        )
        print(f"compiled in {time.perf_counter() - t0:.1f} s", flush=True)
        for name, keys in programs.items():
            label = labels[name]
            parts = {part: compiled[name, part] for part in ("init", "run")}
            try:
                _, metrics, timing = run_seeds(templates[name], resumable[name], parts, trackers[name], deadline)
            except health.NumericalError as e:
                raise fail(f"{label}: {e}; the newest checkpoint under {out / 'checkpoints'} is intact") from None
            except runs.Stopped as e:
                print(f"{label}: {e} (--stop-after-s {args.stop_after_s:g}); rerun with --resume to continue", flush=True)
                return out
            skipped = int(metrics["skipped_updates"][:, -1].sum())
            print(f"{label}: lower {timing['lower_s']:.1f} s, compile {timing['compile_s']:.1f} s, run {timing['run_s']:.1f} s, "
                  f"{timing['steps_per_s']:,.0f} env steps/s, program memory {timing['program_bytes'] / 2**30:.2f} GiB"
                  + (f", {skipped} skipped update(s)" if skipped else ""))
            timing.update(program=name, program_runs=len(keys) * len(seeds))
            batch = []
            for i, key in enumerate(keys):  # the program's rows: run-major, seeds within
                rows = {k: v[i * len(seeds):(i + 1) * len(seeds)] for k, v in metrics.items()}
                batch += run_records(todo[key], seeds, rows, timing, {"command": command, **info}, variant_of(key))
            if not np.isfinite([r["final_train_return"] for r in batch]).all():
                print(f"warning: {label}: some seed finished no training episode; raise --total-steps or lower --episode-length")
            records_lib.append_records(out / "results.jsonl", batch)
            records += batch
    finally:
        for run in resumable.values():
            run.close()
    write_summary(out, args, seeds, records, info, command)
    return out
