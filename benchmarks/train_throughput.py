"""Benchmark: env steps/s of the fused training program for shaping = none, gcn, dcn.

    python benchmarks/train_throughput.py                                  # CPU, small
    python benchmarks/train_throughput.py --preset brax --env halfcheetah --seeds 8   # one GPU
    python benchmarks/train_throughput.py --preset brax --env halfcheetah --devices 4 # 4 GPUs

Same env, batch and budget for every method, measured in one run: compile time (reported
apart), run time, env steps/s and the memory each compiled program needs (XLA's memory
analysis: arguments, outputs, scratch); then the shaping overhead (dcn / none steps/s) and
the seed-vmapping gain: ``--seeds`` vmapped dcn seeds in one program against the same number
of sequential single-seed runs (aggregate steps/s ratio; the sequential time is the
single-seed run's time times ``--seeds``). Each program is called once untimed for the table's
"first call" (it also pays one-time costs), then ``--repeats`` more times; the figures are the
median of those (the programs' times vary by a few percent from call to call). With
``--profile``, one more call of each program runs under JAX's profiler and a second table
splits its device time by stage of the iteration (:data:`dcnjax.rl.trainer.STAGES`, see
:mod:`device_profile`, this folder's ``device_profile.py``), with the operations that took most. With ``--physics``, the bare
environment (the same envs stepped as often, random actions, no learning) is timed for one
seed and vmapped seeds too: the gain from vmapping that the physics alone allows. With
``--shared``, a study's four runs of one env (PPO, φ_GCN, φ_DCN and undelayed PPO, ``--seeds``
each) side by side in one program (:mod:`dcnjax.rl.arms`) against the four programs of
``--seeds`` vmapped seeds the study would otherwise run one after another. Prints the tables
and appends them to benchmarks/RESULTS.md.
"""

from __future__ import annotations

import dataclasses
import functools
import shlex
import time
from pathlib import Path
from typing import Annotated

import device_profile
import jax
import numpy as np
import tyro
from recording import record_benchmark

from dcnjax.envs import mujoco as envs
from dcnjax.rl import arms, config as config_lib, devices, trainer
from dcnjax.studies import cli, compilation, provenance

RESULTS = Path(__file__).with_name("RESULTS.md")


@dataclasses.dataclass(frozen=True)
class Args:
    """Fused-loop throughput benchmark."""

    env: str = "hopper"
    """Environment."""
    preset: str = "cpu"
    """Hyper-parameter preset (cpu, brax, paper, control); the config flags below override it."""
    iterations: int = 10
    """Iterations (batches) per run, the warm-up included."""
    seeds: int = 4
    """Seeds of the vmapped run (and sequential runs it is compared with)."""
    devices: int = 1
    """Also run dcn data-parallel on this many devices with devices × num_envs envs (weak
    scaling), for the scaling efficiency steps/s(N devices) / (N × steps/s(1 device))."""
    ablations: tyro.conf.UseAppendAction[tuple[str, ...]] = ()
    """Also a one-seed dcn run with other settings, given as one string of config flags after
    an '=' (repeat the flag for more runs), e.g. --ablations="--shaping.pagerank.solver solve"
    --ablations="--shaping.dcn-steps 1 --shaped-critic": what a setting costs or saves,
    measured in the same run as the others."""
    profile: bool = False
    """Also profile one more call of each program: device ms per iteration by stage."""
    top_ops: int = 8
    """With --profile: how many of the vmapped run's costliest operations to list."""
    repeats: int = 3
    """Timed calls of each program after the first; steps/s from their median."""
    evaluation: bool = True
    """Also a none run that evaluates the policy after every update (--eval-envs envs; the other
    runs evaluate never): the cost of one evaluation, and its share of a run of the preset's
    --total-steps under the default schedule."""
    physics: bool = False
    """Also time the bare environment (its step in a scan, random actions, no learning) for one
    seed's envs and for the vmapped seeds': the seed-vmapping gain the physics alone allows."""
    shared: bool = False
    """Also time a study's four runs (PPO, φ_GCN, φ_DCN, undelayed PPO; --seeds each) in one
    shared program (dcnjax.rl.arms) against four programs of --seeds vmapped seeds."""
    record: bool = True
    """Append the table to benchmarks/RESULTS.md."""
    config: Annotated[config_lib.TrainConfig, cli.FLAT] = config_lib.PRESETS["cpu"]
    """Every run's configuration (its budget set by --iterations, its method by the benchmark)."""


def program_keys(seeds: int) -> jax.Array:
    return trainer.seed_keys(range(seeds)) if seeds > 1 else jax.random.PRNGKey(0)


def lower_for_seeds(fn, seeds: int) -> jax.stages.Lowered:
    """``fn(key)`` jitted for one seed, or vmapped over ``seeds`` seeds' keys."""
    return jax.jit(jax.vmap(fn) if seeds > 1 else fn).lower(program_keys(seeds))


def lower(cfg: config_lib.TrainConfig, seeds: int, mesh=None):
    return lower_for_seeds(trainer.make_train(cfg, mesh=mesh), seeds)


def study_runs(base: config_lib.TrainConfig) -> list[config_lib.TrainConfig]:
    """A study's runs of one env: PPO, φ_GCN, φ_DCN (at ``base``'s delay) and undelayed PPO."""
    return [base.with_method(m) for m in ("none", "gcn", "dcn")] + [config_lib.replace(base, method="none", delay=1)]


def shared_inputs(configs: list[config_lib.TrainConfig], seeds: int) -> tuple:
    """The keys and arms of ``configs``' runs, ``seeds`` each, in one shared program."""
    template = arms.template(configs)
    return (trainer.seed_keys(list(range(seeds)) * len(configs)),
            arms.stack([arms.arm_of(c, template) for c in configs for _ in range(seeds)]))


def lower_shared(configs: list[config_lib.TrainConfig], seeds: int) -> jax.stages.Lowered:
    """``configs``' runs, ``seeds`` each, vmapped in one program built from their template."""
    train = trainer.make_train(arms.template(configs), operators=arms.operators(configs))
    return jax.jit(jax.vmap(train)).lower(*shared_inputs(configs, seeds))


def lower_physics(cfg: config_lib.TrainConfig, seeds: int):
    """The trainer's environment (``num_envs`` auto-resetting copies, vmapped over ``seeds`` as
    the trainer is) stepped ``num_iterations × unroll_length`` times with uniform random actions:
    the physics of a training run without the learning (or the per-batch start-state refresh)."""
    env = envs.training_env(envs.make_env(cfg.env, delay=cfg.delay, episode_length=cfg.episode_length),
                            cfg.num_envs)

    def run(key):
        k_reset, k_actions = jax.random.split(key)

        def step(state, k):
            action = jax.random.uniform(k, (cfg.num_envs, env.action_size), minval=-1.0, maxval=1.0)
            return env.step(state, action), None

        keys = jax.random.split(k_actions, cfg.num_iterations * cfg.unroll_length)
        return jax.lax.scan(step, env.reset(k_reset), keys)[0].obs

    return lower_for_seeds(run, seeds)


def measure(steps: int, seeds: int, program: compilation.Compiled, repeats: int, inputs: tuple | None = None) -> dict:
    """Time ``program`` (``steps`` env steps a run, ``seeds`` runs; called on ``inputs``,
    default the seeds' keys): a first call, then the median of ``repeats``."""
    inputs = inputs or (program_keys(seeds),)
    t0 = time.perf_counter()
    jax.block_until_ready(program.executable(*inputs))  # the first call also pays one-time costs
    first_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(program.executable(*inputs))
        times.append(time.perf_counter() - t0)
    run_s = float(np.median(times))
    return {
        "compile_s": program.lower_s + program.compile_s,
        "first_s": first_s,
        "run_s": run_s,
        "spread": (max(times) - min(times)) / run_s,
        "steps_per_s": seeds * steps / run_s,
        "memory_mib": program.memory_bytes / 2**20,
    }


def profile_table(profiles: dict[str, device_profile.Profile], iterations: int, per_seed: dict[str, int],
                  top_run: str, top: int) -> str:
    """Device ms per iteration by stage (one column per run), then ``top_run``'s costliest ops."""
    names = list(profiles)
    lines = ["| stage | " + " | ".join(f"{n} ms/iter" for n in names) + " |", "|---|" + "---|" * len(names)]
    for stage in (*trainer.STAGES, "other", "unnamed"):
        cells = [1e3 * p.by_scope[stage] / iterations for p in profiles.values()]
        if any(c >= 0.005 for c in cells):
            lines.append(f"| {stage} | " + " | ".join(f"{c:.2f}" for c in cells) + " |")
    for label, value in (("device total", lambda p: p.device_s), ("wall (profiled call)", lambda p: p.wall_s)):
        lines.append(f"| **{label}** | " + " | ".join(f"**{1e3 * value(p) / iterations:.1f}**" for p in profiles.values()) + " |")
    busy = ", ".join(f"{n} {p.device_s / p.wall_s:.0%}" for n, p in profiles.items())
    lines += ["", f"Device busy (device total / wall): {busy}. Seeds per run: "
              + ", ".join(f"{n} {per_seed[n]}" for n in names) + "."]
    if any(p.by_scope["unnamed"] > 0.1 * p.device_s for p in profiles.values()):
        lines.append("'unnamed' is time in operations the HLO does not name, on a GPU XLA's command "
                     "buffers (CUDA graphs); profile with XLA_FLAGS=--xla_gpu_enable_command_buffer= to "
                     "attribute them to stages (see benchmarks/device_profile.py).")
    lines += ["",
              f"Costliest operations of {top_run} (ms per iteration, launches per iteration, name stack):", "",
              "| op | stage | ms/iter | launches/iter | name stack |", "|---|---|---|---|---|"]
    for op in profiles[top_run].ops[:top]:
        stack = op.op_name.split("/", 1)[-1]
        stack = stack if len(stack) <= 110 else "…" + stack[-109:]
        lines.append(f"| {op.name} | {op.scope} | {1e3 * op.seconds / iterations:.2f} | {op.count / iterations:.0f} | `{stack}` |")
    return "\n".join(lines)


def base_config(args: Args) -> config_lib.TrainConfig:
    """The config every run shares (the method aside); ``ValueError`` if a flag is invalid."""
    if args.repeats < 1:
        raise ValueError(f"--repeats must be >= 1, got {args.repeats}")
    base = config_lib.replace(args.config, env=args.env, eval_envs=0)  # runs without evaluation but one
    return config_lib.replace(base, total_steps=args.iterations * base.batch_size)


def ablation_config(base: config_lib.TrainConfig, flags: str) -> config_lib.TrainConfig:
    """``base`` for φ_DCN with one ablation's config flags applied (its budget kept)."""
    try:
        changed = tyro.cli(config_lib.TrainConfig, default=base.with_method("dcn"),
                           args=cli.renamed_flags(shlex.split(flags)))
    except SystemExit:  # tyro has printed why
        raise ValueError(f"--ablations {flags!r}: not a valid list of config flags") from None
    return config_lib.replace(changed, total_steps=base.total_steps)


def main(args: Args) -> None:
    try:
        base = base_config(args)
        ablation_configs = {"dcn, " + " ".join(a.split()): ablation_config(base, a) for a in args.ablations}
    except ValueError as e:  # a bad flag or config field: one line, not a traceback
        raise cli.fail(str(e)) from None
    info = provenance.environment_info()
    print(f"device {info['device']}, jax {info['versions']['jax']}; {args.env}, {base.num_envs} envs × "
          f"{base.unroll_length} steps, {base.num_iterations} iterations")
    runs = {method: (base.with_method(method), 1) for method in ("none", "gcn", "dcn")}
    runs.update({name: (cfg, 1) for name, cfg in ablation_configs.items()})
    vmapped_name = f"dcn, {args.seeds} seeds vmapped"
    runs[vmapped_name] = (base.with_method("dcn"), args.seeds)
    evaluated_name = f"none, evaluated after every update ({args.config.eval_envs} envs)"
    if args.evaluation:
        if args.config.eval_envs < 1:
            raise cli.fail("--evaluation needs --eval-envs >= 1")
        runs[evaluated_name] = (config_lib.replace(base, method="none", eval_envs=args.config.eval_envs, eval_every=1), 1)
    meshes = {}
    if args.devices > 1:
        parallel_name = f"dcn, {args.devices} devices × {base.num_envs} envs"
        runs[parallel_name] = (config_lib.replace(base, method="dcn", num_envs=args.devices * base.num_envs), 1)
        meshes[parallel_name] = devices.env_mesh(args.devices)
    lowering = {name: functools.partial(lower, *run, meshes.get(name)) for name, run in runs.items()}
    physics_runs, physics_vmapped = {}, f"physics only, {args.seeds} seeds vmapped"
    if args.physics:
        physics_runs = {"physics only": (base, 1), physics_vmapped: (base, args.seeds)}
        lowering.update({name: functools.partial(lower_physics, *run) for name, run in physics_runs.items()})
    shared_runs, shared_name = {}, f"none + gcn + dcn + none undelayed, {args.seeds} seeds each, one program"
    separate = {m: f"{m}, {args.seeds} seeds vmapped" for m in ("none", "gcn", "dcn")}
    if args.shared:
        if base.delay == 1:
            raise cli.fail("--shared compares delayed runs with an undelayed one: needs --delay > 1")
        shared_runs = {shared_name: (base, len(study_runs(base)) * args.seeds)}
        shared_runs.update({separate[m]: (base.with_method(m), args.seeds) for m in ("none", "gcn")})
        lowering[shared_name] = functools.partial(lower_shared, study_runs(base), args.seeds)
        lowering.update({separate[m]: functools.partial(lower, base.with_method(m), args.seeds) for m in ("none", "gcn")})
    programs = compilation.compile_all(lowering)
    rows = {}
    for name, (cfg, seeds) in {**runs, **physics_runs, **shared_runs}.items():
        inputs = shared_inputs(study_runs(base), args.seeds) if name == shared_name else None
        rows[name] = measure(cfg.num_iterations * cfg.batch_size, seeds, programs[name], args.repeats, inputs)
        print(name, rows[name], flush=True)
    vmapped = rows[vmapped_name]

    lines = [f"| run | lower + compile s | first call s | run s (median of {args.repeats}) | spread (max − min) / median "
             f"| env steps/s | program memory MiB |",
             "|---|---|---|---|---|---|---|"]
    for name, r in rows.items():
        lines.append(f"| {name} | {r['compile_s']:.1f} | {r['first_s']:.2f} | {r['run_s']:.2f} | {r['spread']:.1%} "
                     f"| {r['steps_per_s']:,.0f} | {r['memory_mib']:,.1f} |")
    overhead = rows["dcn"]["steps_per_s"] / rows["none"]["steps_per_s"]
    gain = vmapped["steps_per_s"] / rows["dcn"]["steps_per_s"]
    lines.append("")
    lines.append(f"dcn / none steps/s: **{overhead:.2f}**; gcn / none: {rows['gcn']['steps_per_s'] / rows['none']['steps_per_s']:.2f}; "
                 f"{args.seeds} vmapped dcn seeds over {args.seeds} sequential runs (aggregate steps/s): **{gain:.2f}×**")
    if ablation_configs:
        lines.append("\nablations, steps/s over none's: " + "; ".join(
            f"{name}: **{rows[name]['steps_per_s'] / rows['none']['steps_per_s']:.2f}**" for name in ablation_configs))
    if args.evaluation:
        evaluations = base.num_updates
        per_eval = (rows[evaluated_name]["run_s"] - rows["none"]["run_s"]) / evaluations
        full = config_lib.replace(args.config, env=args.env, method="none")
        full_evals = -(-full.num_updates // full.evaluation_period)  # the default schedule's count
        train_s = rows["none"]["run_s"] / base.num_iterations * full.num_iterations
        lines.append(f"\nevaluation ({args.config.eval_envs} envs, one episode of up to {base.episode_length} steps, deterministic policy): "
                     f"none's steps/s with an evaluation after every update over without: "
                     f"**{rows[evaluated_name]['steps_per_s'] / rows['none']['steps_per_s']:.2f}**; **{per_eval:.2f} s** per evaluation; "
                     f"a none run of --total-steps {full.total_steps:,} ({full.num_iterations} iterations) would spend "
                     f"{full_evals} × {per_eval:.2f} s, **{full_evals * per_eval / (train_s + full_evals * per_eval):.0%}** of its time, evaluating")
    if args.physics:
        physics_gain = rows[physics_vmapped]["steps_per_s"] / rows["physics only"]["steps_per_s"]
        lines.append(f"\nthe physics alone (env steps, random actions, no learning), {args.seeds} vmapped seeds over "
                     f"{args.seeds} sequential runs: **{physics_gain:.2f}×**; the physics takes "
                     f"{rows['physics only']['run_s'] / rows['dcn']['run_s']:.0%} of a one-seed dcn run's time and "
                     f"{rows[physics_vmapped]['run_s'] / vmapped['run_s']:.0%} of the vmapped run's")
    if args.shared:
        # The study's runs one program after another: PPO's program twice (delayed, undelayed).
        apart_s = 2 * rows[separate["none"]]["run_s"] + rows[separate["gcn"]]["run_s"] + rows[separate["dcn"]]["run_s"]
        lines.append(f"\nPPO, φ_GCN, φ_DCN and undelayed PPO ({args.seeds} seeds each) in one shared program over "
                     f"their four programs of {args.seeds} vmapped seeds run one after another (time ratio): "
                     f"**{apart_s / rows[shared_name]['run_s']:.2f}×** ({apart_s:.2f} s against "
                     f"{rows[shared_name]['run_s']:.2f} s)")
    if args.devices > 1:
        efficiency = rows[parallel_name]["steps_per_s"] / (args.devices * rows["dcn"]["steps_per_s"])
        lines.append(f"\nscaling efficiency on {args.devices} devices (steps/s over {args.devices} × one device's): **{efficiency:.2f}**")
    settings = (f"{args.env}, preset {args.preset}, {base.num_envs} envs × "
                f"{base.unroll_length} steps, {base.num_iterations} iterations (one a warm-up)")
    record_benchmark(
        RESULTS, "train_throughput.py",
        f"{settings}; each program is called once, then {args.repeats} timed calls, steps/s from their median; "
        f"the programs compile in parallel threads before any runs (so compile times overlap).",
        "\n".join(lines), append=args.record,
    )
    if args.profile:  # recorded on its own, after the timings are safe
        profiled = [name for name in runs if name != "gcn"]
        profiles = {}
        for name in profiled:
            _, profiles[name] = device_profile.profile(programs[name].executable, program_keys(runs[name][1]), scopes=trainer.STAGES)
            print(f"profiled {name}: {profiles[name].device_s:.2f} s of device time in {profiles[name].wall_s:.2f} s "
                  f"({profiles[name].kernels:,} operations)", flush=True)
        record_benchmark(
            RESULTS, "train_throughput.py (profile)",
            f"{settings}; one more call of each program (gcn aside) under JAX's profiler: device time by stage "
            f"of the iteration (kernels summed over seeds), ÷ {base.num_iterations} iterations.",
            profile_table(profiles, base.num_iterations, {n: runs[n][1] for n in profiled}, vmapped_name, args.top_ops),
            append=args.record,
        )


if __name__ == "__main__":
    main(cli.parse(Args, description=__doc__.split("\n")[0]))
