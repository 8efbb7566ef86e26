"""Benchmark: env steps/s of the whole trainer on MinAtar, beside pgx's MinAtar PPO (the anchor's own code).

    python benchmarks/minatar_throughput.py                                 # CPU: minatar_cpu, Breakout
    python benchmarks/minatar_throughput.py --anchor-python VENV/bin/python --anchor-script train.py \\
        --anchor-pythonpath STUB_DIR                                        # and the anchor beside it
    python benchmarks/minatar_throughput.py --preset minatar --seeds 8     # one GPU, the anchor's own settings

Issue 52's speed records, measured side by side in one run on the current device, at the
``--preset``'s settings (``minatar_cpu``: 64 envs × 128 steps, 3 epochs of minibatches of 1,024,
PPO as pgx's ``examples/minatar-ppo/train.py`` runs it):

1. our whole trainer (the compiled program: rollout, GAE, PPO's update) on ``--env``, PPO, one seed;
2. φ_DCN against PPO, one seed each;
3. ``--seeds`` PPO seeds vmapped in one program against one at a time (aggregate env steps/s; the
   sequential time is the one-seed run's times ``--seeds``);
4. with ``--compare-conv``, 1 and 3 again with the trunk's other convolution
   (:data:`dcnjax.rl.policy.CONV_IMPLEMENTATIONS`; the default is
   :func:`~dcnjax.rl.policy.minatar_default_conv`'s, the matmul, on every backend);
5. with ``--evaluation``, PPO evaluated after every update (the config's ``--eval-envs`` episodes,
   sampled actions): the anchor's own schedule;
6. with ``--anchor-python`` and ``--anchor-script``, the anchor's ``train.py`` run as a subprocess
   at the same geometry (``env_name num_envs num_steps minibatch_size num_eval_envs seed``, its
   other settings at its defaults, which the ``minatar`` presets copy) for ``--anchor-updates``
   updates. train.py evaluates after every update and prints one ``{'sec', '<env>/eval_R',
   'steps'}`` line each (and one before the first); its ``sec`` clock leaves evaluation out but,
   JAX dispatching asynchronously, mostly counts dispatch, so the rate here is from the wall
   clock: the env steps between its first and last printed line over the wall time between them
   (updates and their evaluations; the start-up before the first line, imports, compilation,
   a warm-up update and the initial evaluation, is reported apart).

Our programs (1–5) are each lowered and compiled first (``jax.jit(...).lower(...).compile()``,
in parallel threads: compile times overlap, and are reported apart), called once untimed, then
timed in ``--repeats`` rounds of one call each, alternating between the programs so that a
shared machine's changing load falls on all of them alike; a call runs ``--iterations``
iterations (a fresh run from the seed's key: init included); steps/s from each one's median. Prints the tables and appends them to
benchmarks/RESULTS.md.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import hashlib
import json
import os
import subprocess
import tempfile
import threading
import time
from pathlib import Path
from typing import Annotated

import jax
import numpy as np
from recording import record_benchmark

from dcnjax.envs import minatar
from dcnjax.rl import config as config_lib, policy, trainer
from dcnjax.studies import cli, compilation, provenance

RESULTS = Path(__file__).with_name("RESULTS.md")

#: The anchor's packages whose versions the record gives (read in the anchor's interpreter).
ANCHOR_PACKAGES = ("jax", "jaxlib", "pgx", "dm-haiku", "distrax", "optax", "tfp-nightly", "tensorflow-probability",
                   "omegaconf", "pydantic", "numpy")


@dataclasses.dataclass(frozen=True)
class Args:
    """MinAtar throughput: our trainer (PPO, φ_DCN, vmapped seeds) beside the anchor's train.py."""

    env: str = "minatar-breakout"
    """The MinAtar env (minatar-breakout, minatar-asterix, …)."""
    preset: str = "minatar_cpu"
    """Hyper-parameter preset (minatar_cpu, minatar); the config flags below override it."""
    iterations: int = 2
    """Iterations (updates) per timed call of each of our programs."""
    seeds: int = 4
    """PPO seeds vmapped in one program, against the one-seed run times this many."""
    repeats: int = 3
    """Rounds of timed calls (one call of each of our programs a round) after the first; steps/s from their medians."""
    compare_conv: bool = True
    """Also time PPO, one seed and --seeds vmapped, with the trunk's other convolution (XLA's or the matmuls)."""
    evaluation: bool = True
    """Also time PPO evaluated after every update (--eval-envs episodes, sampled): the anchor's schedule."""
    anchor_python: str = ""
    """The interpreter that runs the anchor (a virtual environment with its packages); with --anchor-script."""
    anchor_script: str = ""
    """pgx's examples/minatar-ppo/train.py (run unchanged, as a subprocess)."""
    anchor_pythonpath: str = ""
    """Put first on the anchor's PYTHONPATH (e.g. the folder of a no-op `wandb` stand-in); WANDB_MODE=disabled is set."""
    anchor_updates: int = 0
    """The anchor's updates (total_timesteps = this × the batch); 0: the preset's whole run (minatar_cpu: 40)."""
    anchor_seed: int = 0
    """The anchor's seed= (our programs run seed 0, and seeds 0.. vmapped)."""
    anchor_timeout: float = 3600.0
    """Seconds before the anchor's process is stopped (and the benchmark fails)."""
    record: bool = True
    """Append the tables to benchmarks/RESULTS.md."""
    config: Annotated[config_lib.TrainConfig, cli.FLAT] = config_lib.PRESETS["minatar_cpu"]
    """Every run's configuration (its budget set by --iterations, its method by the benchmark)."""


def base_config(args: Args) -> config_lib.TrainConfig:
    """The config our runs share (method aside): ``--iterations`` updates, no evaluation;
    ``ValueError`` if a flag is invalid."""
    if not minatar.is_game(args.env):
        raise ValueError(f"--env must be a MinAtar env ({', '.join(minatar.PREFIX + g for g in minatar.GAMES)}), got {args.env!r}")
    for name in ("iterations", "seeds", "repeats"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name} must be >= 1, got {getattr(args, name)}")
    if bool(args.anchor_python) != bool(args.anchor_script):
        raise ValueError("--anchor-python and --anchor-script go together")
    if args.anchor_updates < 0:
        raise ValueError(f"--anchor-updates must be >= 0, got {args.anchor_updates}")
    if (args.evaluation or args.anchor_script) and args.config.eval_envs < 1:
        raise ValueError("--evaluation and the anchor evaluate --eval-envs episodes: needs --eval-envs >= 1")
    base = config_lib.replace(args.config, env=args.env, eval_envs=0)
    return config_lib.replace(base, total_steps=args.iterations * base.batch_size)


def planned_runs(args: Args, base: config_lib.TrainConfig) -> dict[str, tuple[config_lib.TrainConfig, int, str]]:
    """Our runs by row name: (config, seeds vmapped, the trunk's convolution)."""
    conv, other = default_and_other_conv()
    ppo = base.with_method("none")
    runs = {"PPO": (ppo, 1, conv), "φ_DCN": (base.with_method("dcn"), 1, conv), vmapped_name(args): (ppo, args.seeds, conv)}
    if args.compare_conv:
        runs[f"PPO, {other} convolution"] = (ppo, 1, other)
        runs[f"{vmapped_name(args)}, {other} convolution"] = (ppo, args.seeds, other)
    if args.evaluation:
        runs[evaluated_name(args)] = (config_lib.replace(ppo, eval_envs=args.config.eval_envs, eval_every=1), 1, conv)
    return runs


def default_and_other_conv() -> tuple[str, str]:
    """The trunk's default convolution (:func:`~dcnjax.rl.policy.minatar_default_conv`) and the other."""
    conv = policy.minatar_default_conv()
    return conv, next(c for c in policy.CONV_IMPLEMENTATIONS if c != conv)


def vmapped_name(args: Args) -> str:
    return f"PPO, {args.seeds} seeds vmapped"


def evaluated_name(args: Args) -> str:
    return f"PPO, evaluated after every update ({args.config.eval_envs} episodes, sampled)"


def program_keys(seeds: int) -> jax.Array:
    return trainer.seed_keys(range(seeds)) if seeds > 1 else jax.random.PRNGKey(0)


def lower(cfg: config_lib.TrainConfig, seeds: int, conv: str) -> jax.stages.Lowered:
    """``cfg``'s whole run, jitted for one seed or vmapped over ``seeds`` seeds' keys, its trunk
    convolving with ``conv``."""
    env = minatar.make_env(cfg.env)
    train = trainer.make_train(cfg, actor_critic=policy.minatar_actor_critic(env.observation_shape, env.num_actions, conv))
    return jax.jit(jax.vmap(train) if seeds > 1 else train).lower(program_keys(seeds))


def measure(runs: dict[str, tuple[config_lib.TrainConfig, int]], programs: dict[str, compilation.Compiled],
            repeats: int, log=print) -> dict[str, dict]:
    """Time every program of ``runs`` (name: config, seeds): one untimed call each, then
    ``repeats`` rounds of one timed call each, alternating between the programs (a shared
    machine's load then falls on all alike); figures from each program's median."""
    keys = {name: program_keys(seeds) for name, (_, seeds, _) in runs.items()}

    def call(name: str) -> float:
        t0 = time.perf_counter()
        jax.block_until_ready(programs[name].executable(keys[name]))
        return time.perf_counter() - t0

    first = {name: call(name) for name in runs}  # the first call also pays one-time costs
    times = {name: [] for name in runs}
    for round_ in range(repeats):
        for name in runs:
            times[name].append(call(name))
        log(f"round {round_ + 1} of {repeats}: " + ", ".join(f"{n} {t[-1]:.1f} s" for n, t in times.items()), flush=True)
    rows = {}
    for name, (cfg, seeds, _) in runs.items():
        run_s = float(np.median(times[name]))
        rows[name] = {"compile_s": programs[name].lower_s + programs[name].compile_s, "first_s": first[name],
                      "run_s": run_s, "spread": (max(times[name]) - min(times[name])) / run_s,
                      "steps_per_s": seeds * cfg.num_iterations * cfg.batch_size / run_s,
                      "memory_mib": programs[name].memory_bytes / 2**20, "times": times[name]}
    return rows


# ---- the anchor ----------------------------------------------------------------------------------------

def anchor_command(args: Args, cfg: config_lib.TrainConfig) -> list[str]:
    """train.py's command line at ``cfg``'s geometry (OmegaConf's ``key=value`` arguments)."""
    updates = args.anchor_updates or config_lib.replace(args.config, env=args.env).num_updates
    return [args.anchor_python, args.anchor_script, f"env_name={cfg.env}", f"num_envs={cfg.num_envs}",
            f"num_steps={cfg.unroll_length}", f"minibatch_size={cfg.batch_size // cfg.num_minibatches}",
            f"total_timesteps={updates * cfg.batch_size}", f"num_eval_envs={args.config.eval_envs}",
            f"seed={args.anchor_seed}"]


def anchor_environment(args: Args) -> dict[str, str]:
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "WANDB_MODE": "disabled"}  # unbuffered: each line timed as printed
    if args.anchor_pythonpath:
        env["PYTHONPATH"] = os.pathsep.join(p for p in (args.anchor_pythonpath, os.environ.get("PYTHONPATH")) if p)
    return env


def parse_log(line: str) -> dict | None:
    """train.py's per-update line, ``{'sec': …, '<env>/eval_R': …, 'steps': …}``, as
    ``{"steps", "eval_R", "sec"}``; None for any other line."""
    line = line.strip()
    if not (line.startswith("{") and line.endswith("}")):
        return None
    try:
        record = ast.literal_eval(line)
    except (ValueError, SyntaxError):
        return None
    returns = [v for k, v in record.items() if isinstance(k, str) and k.endswith("/eval_R")] if isinstance(record, dict) else []
    if not returns or "steps" not in record:
        return None
    return {"steps": int(record["steps"]), "eval_R": float(returns[0]), "sec": float(record.get("sec", float("nan")))}


def run_anchor(command: list[str], env: dict[str, str], timeout: float) -> dict:
    """Run the anchor, timing each of its log lines as it is printed: start-up (to the first
    line), the rate between its first and last line, and per-update intervals."""
    with tempfile.TemporaryFile(mode="w+") as stderr:
        t0 = time.perf_counter()
        proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=stderr, text=True, env=env)
        timer = threading.Timer(timeout, proc.kill)  # a child that hangs without printing is stopped too
        timer.start()
        logs = []
        try:
            for line in proc.stdout:  # each line as it comes (the child's output is unbuffered)
                record = parse_log(line)
                if record is not None:
                    logs.append({**record, "t": time.perf_counter() - t0})
                    print(f"anchor: {line.strip()} at {logs[-1]['t']:.1f} s", flush=True)
            returncode = proc.wait()
        finally:
            timer.cancel()
        wall_s = time.perf_counter() - t0
        stderr.seek(0)
        tail = stderr.read()[-3000:]
    if wall_s >= timeout:
        raise RuntimeError(f"the anchor ran past --anchor-timeout {timeout:g} s and was stopped")
    if returncode != 0 or len(logs) < 2:
        raise RuntimeError(f"the anchor exited {returncode} with {len(logs)} log lines; its stderr ends:\n{tail}")
    intervals = np.diff([r["t"] for r in logs])
    per_update = (logs[-1]["steps"] - logs[0]["steps"]) / (len(logs) - 1)
    train_s = logs[-1]["t"] - logs[0]["t"]
    return {"startup_s": logs[0]["t"], "updates": len(logs) - 1, "steps": logs[-1]["steps"] - logs[0]["steps"],
            "train_s": train_s, "steps_per_s": (logs[-1]["steps"] - logs[0]["steps"]) / train_s,
            "median_update_s": float(np.median(intervals)), "median_steps_per_s": per_update / float(np.median(intervals)),
            "spread": float((intervals.max() - intervals.min()) / np.median(intervals)),
            "final_eval_R": logs[-1]["eval_R"], "first_eval_R": logs[0]["eval_R"], "wall_s": wall_s, "logs": logs}


def anchor_versions(python: str, env: dict[str, str]) -> dict:
    """The anchor interpreter's Python, device and package versions."""
    probe = ("import json, platform, importlib.metadata as m\n"
             "def v(p):\n    try: return m.version(p)\n    except m.PackageNotFoundError: return None\n"
             f"out = {{'python': platform.python_version(), **{{p: v(p) for p in {ANCHOR_PACKAGES!r}}}}}\n"
             "import jax; d = jax.devices()[0]; out['device'] = d.platform + ':' + getattr(d, 'device_kind', '')\n"
             "print(json.dumps(out))")
    proc = subprocess.run([python, "-c", probe], capture_output=True, text=True, env=env, timeout=600)
    if proc.returncode != 0:
        raise RuntimeError(f"the anchor's interpreter failed to report its versions:\n{proc.stderr[-2000:]}")
    return {k: v for k, v in json.loads(proc.stdout.strip().splitlines()[-1]).items() if v is not None}


def sha256(path: str) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


# ---- the run -------------------------------------------------------------------------------------------

def main(args: Args) -> dict:
    try:
        base = base_config(args)
    except ValueError as e:  # a bad flag: one line, not a traceback
        raise cli.fail(str(e)) from None
    info = provenance.environment_info()
    runs = planned_runs(args, base)
    print(f"device {info['device']}, jax {info['versions']['jax']}; {args.env}, {base.num_envs} envs × "
          f"{base.unroll_length} steps, {args.iterations} iterations a call", flush=True)
    programs = compilation.compile_all({name: functools.partial(lower, *run) for name, run in runs.items()})
    rows = measure(runs, programs, args.repeats)
    for name, row in rows.items():
        print(name, row, flush=True)
    anchor = None
    if args.anchor_script:
        env = anchor_environment(args)
        command = anchor_command(args, base)
        versions = anchor_versions(args.anchor_python, env)
        print("anchor:", " ".join(command[1:]), versions, flush=True)
        anchor = {**run_anchor(command, env, args.anchor_timeout), "command": command, "versions": versions,
                  "sha256": sha256(args.anchor_script)}

    lines = [f"| run | lower + compile s | first call s | run s (median of {args.repeats}) | spread (max − min) / median "
             f"| env steps/s | program memory MiB |", "|---|---|---|---|---|---|---|"]
    for name, r in rows.items():
        lines.append(f"| {name} | {r['compile_s']:.1f} | {r['first_s']:.2f} | {r['run_s']:.2f} | {r['spread']:.1%} "
                     f"| {r['steps_per_s']:,.0f} | {r['memory_mib']:,.1f} |")
    ppo, vmapped = rows["PPO"], rows[vmapped_name(args)]
    lines += ["", f"φ_DCN / PPO env steps/s: **{rows['φ_DCN']['steps_per_s'] / ppo['steps_per_s']:.2f}**; "
                  f"{args.seeds} vmapped PPO seeds over {args.seeds} one at a time (aggregate env steps/s): "
                  f"**{vmapped['steps_per_s'] / ppo['steps_per_s']:.2f}×**"]
    conv, other = default_and_other_conv()
    if args.compare_conv:
        lines[-1] += (f"; the {conv} convolution (the default) over the {other}, one seed: **"
                      f"{ppo['steps_per_s'] / rows[f'PPO, {other} convolution']['steps_per_s']:.2f}×**, {args.seeds} "
                      f"vmapped seeds: **{vmapped['steps_per_s'] / rows[f'{vmapped_name(args)}, {other} convolution']['steps_per_s']:.2f}×**")
    if anchor is not None:
        lines += ["", "| anchor's train.py | start-up to its first line s | updates | first → last line s | env steps/s "
                      "(first → last) | env steps/s (median update) | spread of the updates (max − min) / median "
                      "| eval_R first → last | process wall s |", "|---|---|---|---|---|---|---|---|---|",
                  f"| {' '.join(anchor['command'][2:])} | {anchor['startup_s']:.1f} | {anchor['updates']} | "
                  f"{anchor['train_s']:.1f} | {anchor['steps_per_s']:,.0f} | {anchor['median_steps_per_s']:,.0f} | "
                  f"{anchor['spread']:.1%} | {anchor['first_eval_R']:.2f} → {anchor['final_eval_R']:.2f} | {anchor['wall_s']:.1f} |",
                  ""]
        ratio = f"our PPO without evaluation over the anchor's updates and evaluations: **{ppo['steps_per_s'] / anchor['steps_per_s']:.2f}**"
        if args.evaluation:
            ratio = (f"our PPO evaluated after every update, as the anchor is, over the anchor (env steps/s): "
                     f"**{rows[evaluated_name(args)]['steps_per_s'] / anchor['steps_per_s']:.2f}**; " + ratio)
        lines.append(ratio)
    cfg = runs["PPO"][0]
    details = (f"{args.env}, preset {args.preset} ({cfg.num_envs} envs × {cfg.unroll_length} steps, {cfg.update_epochs} "
               f"epochs of {cfg.num_minibatches} minibatches of {cfg.batch_size // cfg.num_minibatches}); the trunk's "
               f"convolution {conv} unless a row names it; our programs: "
               f"{args.iterations} updates a call (a fresh run from the seed's key), one untimed call of each, then "
               f"{args.repeats} rounds of one timed call of each, alternating between them, steps/s from their medians; compiled in parallel threads before any runs "
               f"(compile times overlap)")
    if anchor is not None:
        v = anchor["versions"]
        details += (f". The anchor: `{Path(args.anchor_script).name}` (sha256 {anchor['sha256'][:12]}…), unchanged, run "
                    f"after our programs as `python {Path(args.anchor_script).name} {' '.join(anchor['command'][2:])}` "
                    f"(its other settings its defaults) in Python {v.get('python')} with "
                    + ", ".join(f"{p} {v[p]}" for p in ANCHOR_PACKAGES if p in v)
                    + f" on {v.get('device')}; its rate is the env steps between its first and last printed line over "
                      f"the wall time between them: its updates with an evaluation of {args.config.eval_envs} episodes "
                      f"after each, start-up (imports, compilation, a warm-up update, the initial evaluation) apart. "
                      f"Its policy learns over its {anchor['updates']} updates, so its later evaluations play longer "
                      f"episodes than ours of {args.iterations} updates from scratch.")
    record_benchmark(RESULTS, "minatar_throughput.py", details, "\n".join(lines), append=args.record)
    return {"rows": rows, "anchor": anchor}


if __name__ == "__main__":
    main(cli.parse(Args, description=__doc__.split("\n")[0]))
