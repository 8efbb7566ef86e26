"""Benchmark: whole-trainer env steps/s of Gymnasium's MuJoCo v5 tasks on EnvPool against their MJX ports.

    python benchmarks/native_throughput.py                                          # 3 pairs, PPO and φ_DCN, 5 seeds
    python benchmarks/native_throughput.py --pairs Hopper-v5 --methods none --seeds 1 --iterations 1 --no-record

Measured in one run on one machine, at the ``--preset`` (default ``paper``: 16 envs × 128 steps a
batch a seed) with evaluation off:

- **the trainer**, MJX and EnvPool side by side: for each ``--pairs`` entry (a Gymnasium v5 task and
  its MJX port, :data:`dcnjax.envs.native_mujoco.BRAX_PORTS`) and each ``--methods`` entry, the
  whole training program (``make_trainer``'s ``run``, ``--seeds`` seeds vmapped) on the MJX env
  and on the EnvPool one (:mod:`dcnjax.envs.native_mujoco`: a ``pure_callback`` per step inside
  the compiled program, :mod:`dcnjax.envs.host`);
- **bare EnvPool**: ``make_gymnasium`` pools alone, a Python loop of ``send``/``recv`` with random
  actions, no learning, for the same total env count (``--seeds`` × ``num_envs``), both as one
  pool, as the trainer lays them out (every seed's envs in one pool:
  :class:`dcnjax.envs.host.SharedVector`), and as one pool of ``num_envs`` a seed (each sent its
  actions, then each received), which is what sharing the pool saves;
- **the reference geometry** (``--reference``): 1 env a seed with the same batch (``num_envs`` ×
  ``unroll_length`` steps an unroll: 2,048 at ``paper``), ``--reference-seeds`` seeds, PPO, on
  ``--reference-task``: the trainer's steps/s over bare EnvPool's at as many envs (goal ≥ 0.5);
- **a breakdown of a native iteration** (``--breakdown``): the rollout alone (a compiled program of
  ``--iterations`` host rollouts, :func:`dcnjax.rl.host_rollout.collect` with the trainer's actor,
  vmapped over the seeds) and the host side of its steps alone (a Python loop of
  :meth:`~dcnjax.envs.host.HostEnvPool.step` on the same envs, random actions: EnvPool plus
  :class:`~dcnjax.envs.native_mujoco.NativeMujocoVector`'s reordering, delayed reward and
  resets), against bare physics and the whole iteration; the parts are differences of those
  medians (physics; host wrapper; callback + policy; PPO's update; the shaping).

Every program is lowered and compiled first (:func:`dcnjax.studies.compilation.compile_all`;
times reported apart). Each run is a call of ``--iterations`` iterations (or as many batches'
worth of env steps); every run is called once untimed (one-time costs; the trainer's call holds
the warm-up batch), then ``--repeats`` rounds time every run once each, alternating MJX,
EnvPool and the bare loops so that a machine's drift hits all alike; the figures are the
medians. Prints the tables and appends them to benchmarks/RESULTS.md (``--no-record``: only print).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Annotated, Callable

import jax
import jax.numpy as jnp
import numpy as np
from recording import record_benchmark

from dcnjax import validation
from dcnjax.envs import mujoco as mjx_envs, native_mujoco
from dcnjax.rl import config as config_lib, host_rollout, trainer
from dcnjax.studies import cli, compilation, provenance

RESULTS = Path(__file__).with_name("RESULTS.md")
#: Action arrays a bare loop cycles through (drawn before the clock starts).
ACTION_BANK = 64


@dataclasses.dataclass(frozen=True)
class Args:
    """EnvPool against MJX: whole-trainer throughput, bare EnvPool, and a native iteration's breakdown."""

    pairs: tuple[str, ...] = ("Hopper-v5", "HalfCheetah-v5", "Walker2d-v5")
    """Gymnasium v5 tasks, each timed against its MJX port (Hopper-v5: hopper; an MJX name such
    as hopper names the same pair); MJX=TASK pairs other envs (the tests': fast=Hopper-v5)."""
    methods: tuple[str, ...] = ("none", "dcn")
    """Methods to time (none: PPO, gcn, dcn: φ_DCN)."""
    seeds: int = 5
    """Seeds vmapped in each program (every seed's num_envs envs in one EnvPool pool)."""
    iterations: int = 4
    """Iterations (batches) of each timed call."""
    repeats: int = 3
    """Timed rounds (each run called once a round, after one untimed call); figures are medians."""
    preset: str = "paper"
    """Hyper-parameter preset; the config flags below override it."""
    reference: bool = True
    """Also the reference geometry: 1 env a seed (the same batch, in one unroll), PPO."""
    reference_task: str = "Hopper-v5"
    """The reference geometry's Gymnasium v5 task."""
    reference_seeds: int = 10
    """The reference geometry's seeds (as many envs in all)."""
    breakdown: bool = True
    """Also time each native geometry's rollout alone and the host side of its steps alone."""
    threads: int = 0
    """EnvPool's stepping threads per pool (0: its default), for the trainer's pool and the bare ones."""
    record: bool = True
    """Append the tables to benchmarks/RESULTS.md."""
    config: Annotated[config_lib.TrainConfig, cli.FLAT] = config_lib.PRESETS["paper"]
    """Every run's configuration (its env, method and budget set by the benchmark)."""


# ---- what is measured -----------------------------------------------------------------------
def pair_of(name: str) -> tuple[str, str]:
    """``(MJX env, Gymnasium v5 task)`` of a ``--pairs`` entry; ``ValueError`` if it names none."""
    ports = native_mujoco.BRAX_PORTS
    if "=" in name:
        mjx, native = name.split("=", 1)
    elif native_mujoco.is_native(name):
        mjx, native = ports[name], name
    else:
        native = next((task for task, port in ports.items() if port == name), None)
        mjx = name
    if native is None or not native_mujoco.is_native(native):
        raise ValueError(f"--pairs {name!r}: not a Gymnasium v5 task, its MJX port or MJX=TASK; tasks: "
                         f"{', '.join(f'{t} ({p})' for t, p in ports.items())}")
    if mjx not in mjx_envs.ENVIRONMENTS:
        raise ValueError(f"--pairs {name!r}: {mjx!r} is not an MJX env; valid: {', '.join(sorted(mjx_envs.ENVIRONMENTS))}")
    return mjx, native


def budget(cfg: config_lib.TrainConfig, args: Args) -> config_lib.TrainConfig:
    """``cfg`` with the budget of its runs: the untimed call and ``--repeats`` timed ones, of
    ``--iterations`` iterations each (so that no call runs past the budget)."""
    return config_lib.replace(cfg, total_steps=cfg.batch_size * args.iterations * (args.repeats + 1))


def base_config(args: Args) -> config_lib.TrainConfig:
    """The config the trainer runs share (env and method aside); ``ValueError`` if a flag is invalid."""
    for name in ("seeds", "iterations", "repeats", "reference_seeds"):
        validation.check_positive_int(f"--{name.replace('_', '-')}", getattr(args, name))
    if args.threads < 0:
        raise ValueError(f"--threads must be >= 0, got {args.threads}")
    for method in args.methods:
        validation.check_choice("--methods", method, config_lib.METHODS)
    for name in args.pairs:
        pair_of(name)
    if args.reference and not native_mujoco.is_native(args.reference_task):
        raise ValueError(f"--reference-task {args.reference_task!r}: not one of {', '.join(native_mujoco.NATIVE_ENVS)}")
    return budget(config_lib.replace(args.config, eval_envs=0), args)


def reference_config(base: config_lib.TrainConfig, args: Args) -> config_lib.TrainConfig:
    """The reference geometry: PPO on ``--reference-task`` with 1 env a seed, the batch in one unroll."""
    cfg = config_lib.replace(base, env=args.reference_task, method="none", num_envs=1,
                             unroll_length=base.num_envs * base.unroll_length)
    return budget(cfg, args)


class Run:
    """One timed run: ``call()`` does ``steps`` env steps (all seeds' envs counted); ``lower()``,
    where there is a program, gives what :func:`~dcnjax.studies.compilation.compile_all` compiles."""

    steps: int
    compiled: compilation.Compiled | None = None
    lower: Callable[[], jax.stages.Lowered] | None = None

    def call(self) -> None:
        raise NotImplementedError

    def close(self) -> None:
        pass


class TrainerRun(Run):
    """``--iterations`` iterations of the training program a call (``make_trainer``'s ``run``,
    vmapped over ``seeds`` seeds), each call going on from where the last one stopped."""

    def __init__(self, cfg: config_lib.TrainConfig, seeds: int, iterations: int, threads: int = 0):
        env = None
        if native_mujoco.is_native(cfg.env):
            env = native_mujoco.host_env(cfg.env, cfg.num_envs, delay=cfg.delay, episode_length=cfg.episode_length,
                                         threads=threads)
        self.cfg, self.seeds, self.iterations = cfg, seeds, iterations
        self.trainer = trainer.make_trainer(cfg, env=env)
        self.state = jax.jit(jax.vmap(self.trainer.init))(trainer.seed_keys(range(seeds)))
        self.program = self.build()
        self.steps = seeds * cfg.batch_size * iterations
        self.start = 0

    def build(self):
        return jax.jit(jax.vmap(self.trainer.run, in_axes=(0, None, None)), static_argnums=2)

    def lower(self) -> jax.stages.Lowered:
        return self.program.lower(self.state, jnp.asarray(0, jnp.int32), self.iterations)

    def call(self) -> None:
        self.state, _ = self.compiled.executable(self.state, jnp.asarray(self.start, jnp.int32))
        jax.block_until_ready(self.state)
        self.start += self.iterations

    def check(self) -> None:
        """Every call trained: the env steps each seed counted are the calls' (none past the budget)."""
        counted = np.asarray(self.state.env_steps)
        if not (counted == self.start * self.cfg.batch_size).all():
            raise RuntimeError(f"{self.cfg.env}: the seeds counted {counted} env steps, not {self.start * self.cfg.batch_size}")

    def close(self) -> None:
        if native_mujoco.is_native(self.cfg.env):
            self.trainer.env.close()


class RolloutRun(TrainerRun):
    """The rollout alone: ``--iterations`` host rollouts a call (:func:`dcnjax.rl.host_rollout.collect`
    with the trainer's actor and freshly initialised parameters, vmapped over the seeds, their
    trajectories the program's output), without PPO's update or the shaping."""

    def build(self):
        tr, unroll = self.trainer, self.cfg.unroll_length * self.cfg.unrolls_per_batch

        def rollouts(ts, start, length: int):
            def one(ts, _):
                key, k_roll = jax.random.split(ts.key)
                env_state, running, _, traj = host_rollout.collect(
                    tr.env, tr.actor, ts.params, ts.normalizer, ts.env_state, ts.episode_returns, k_roll, unroll)
                return ts.replace(key=key, env_state=env_state, episode_returns=running), traj

            return jax.lax.scan(one, ts, None, length=length)

        return jax.jit(jax.vmap(rollouts, in_axes=(0, None, None)), static_argnums=2)

    def check(self) -> None:
        pass


class BarePools(Run):
    """Bare EnvPool: ``pools`` pools of ``num_envs`` envs of ``task`` stepped ``steps_per_env``
    times a call with random actions (each pool sent its actions, then each received: the
    trainer's order), no learning, EnvPool's own auto-reset."""

    def __init__(self, task: str, num_envs: int, pools: int, steps_per_env: int, *, episode_length: int = 1000,
                 threads: int = 0):
        envpool = native_mujoco.envpool_module()
        self.envs = [envpool.make_gymnasium(task, num_envs=num_envs, seed=native_mujoco.pool_seed(i),
                                            max_episode_steps=episode_length, num_threads=threads)
                     for i in range(pools)]
        space = self.envs[0].action_space
        rng = np.random.default_rng(0)
        self.actions = rng.uniform(space.low, space.high, size=(ACTION_BANK, num_envs, *space.shape)).astype(space.dtype)
        for env in self.envs:
            env.reset()
        self.steps_per_env, self.steps = steps_per_env, pools * num_envs * steps_per_env

    def call(self) -> None:
        for t in range(self.steps_per_env):
            action = self.actions[t % ACTION_BANK]
            for env in self.envs:
                env.send(action)
            for env in self.envs:
                env.recv()

    def close(self) -> None:
        for env in self.envs:
            env.close()


class HostSteps(Run):
    """The host side of the trainer's steps: :meth:`~dcnjax.envs.host.HostEnvPool.step` of
    ``seeds`` seeds' ``cfg.num_envs`` envs, one :class:`~dcnjax.envs.native_mujoco.NativeMujocoVector`
    for all (what each callback runs), ``steps_per_env`` times a call, random actions in [−1, 1].
    ``by_seed``: the same envs and actions stepped through the seeds' views of the shared pool,
    each seed's view sent its actions, then each received and the seeds' steps stacked (what
    :meth:`~dcnjax.envs.host.HostEnvPool.step` did before it stepped a shared pool whole)."""

    def __init__(self, cfg: config_lib.TrainConfig, seeds: int, steps_per_env: int, threads: int = 0,
                 by_seed: bool = False):
        self.by_seed = by_seed
        self.env = native_mujoco.host_env(cfg.env, cfg.num_envs, delay=cfg.delay, episode_length=cfg.episode_length,
                                          threads=threads)
        _, self.slots = self.env.pool.reset(np.asarray(trainer.seed_keys(range(seeds))))
        rng = np.random.default_rng(0)
        shape = (ACTION_BANK, seeds, cfg.num_envs, self.env.action_size)
        self.actions = rng.uniform(-1.0, 1.0, size=shape).astype(np.float32)
        self.steps_per_env, self.steps = steps_per_env, seeds * cfg.num_envs * steps_per_env

    def call(self) -> None:
        pool = self.env.pool
        for t in range(self.steps_per_env):
            actions = self.actions[t % ACTION_BANK]
            if not self.by_seed:
                pool.step(self.slots, actions)
                continue
            for slot, action in zip(self.slots, actions):
                pool.env(slot).send(action)
            steps = [pool.transfer.pack(pool.env(slot).recv()) for slot in self.slots]
            type(steps[0])(*(np.stack(field) for field in zip(*steps)))

    def close(self) -> None:
        self.env.close()


def measure(runs: dict[str, Run], repeats: int, log=print) -> dict[str, dict]:
    """Call every run once untimed, then ``repeats`` rounds calling each once, timed (the runs
    alternate); per run: lower + compile s, first call s, median run s, spread, steps/s."""
    first, times = {}, {name: [] for name in runs}
    for name, run in runs.items():
        t0 = time.perf_counter()
        run.call()
        first[name] = time.perf_counter() - t0
    for r in range(repeats):
        for name, run in runs.items():
            t0 = time.perf_counter()
            run.call()
            times[name].append(time.perf_counter() - t0)
        log(f"round {r + 1}/{repeats}: " + ", ".join(f"{n} {t[-1]:.2f} s" for n, t in times.items()), flush=True)
    rows = {}
    for name, run in runs.items():
        if isinstance(run, TrainerRun):
            run.check()
        run_s = float(np.median(times[name]))
        compiled = run.compiled
        rows[name] = {
            "compile_s": compiled.lower_s + compiled.compile_s if compiled else None,
            "first_s": first[name],
            "run_s": run_s,
            "spread": (max(times[name]) - min(times[name])) / run_s,
            "steps_per_s": run.steps / run_s,
        }
    return rows


# ---- the runs' names ------------------------------------------------------------------------
def count(n: int, what: str) -> str:
    """``n`` ``what``, plural unless 1: ``count(1, "env")`` is ``"1 env"``."""
    return f"{n} {what}{'' if n == 1 else 's'}"


def trainer_name(env: str, method: str, seeds: int, cfg: config_lib.TrainConfig) -> str:
    return f"{env} {method}, {count(seeds, 'seed')} × {count(cfg.num_envs, 'env')} × {cfg.unroll_length} steps"


def bare_name(task: str, pools: int, num_envs: int) -> str:
    return f"bare EnvPool {task}, {count(pools, 'pool')} × {count(num_envs, 'env')}"


@dataclasses.dataclass(frozen=True)
class Geometry:
    """A native configuration whose iteration the breakdown splits, and the names of its runs."""

    label: str
    cfg: config_lib.TrainConfig  # PPO's
    seeds: int
    ppo: str
    dcn: str | None
    bare_pools: str  # the bare envs in one pool a seed
    bare_one: str  # the same envs in one pool, as the trainer lays them out
    host: str | None = None
    host_by_seed: str | None = None
    rollout: str | None = None


def plan(args: Args, base: config_lib.TrainConfig) -> tuple[dict[str, Callable[[], Run]], list, Geometry | None, list[Geometry]]:
    """The runs to make (name → constructor, in the order they alternate), the pairs' rows
    ``(mjx, task, method, MJX run, native run, bare run)``, the reference geometry and the
    geometries the breakdown splits."""
    makers: dict[str, Callable[[], Run]] = {}
    unroll = base.unroll_length * base.unrolls_per_batch
    steps_per_env = args.iterations * unroll
    rows, geometries = [], []

    def bare(task, cfg, seeds, steps):
        pools, one = bare_name(task, seeds, cfg.num_envs), bare_name(task, 1, seeds * cfg.num_envs)
        makers.setdefault(pools, lambda: BarePools(task, cfg.num_envs, seeds, steps, episode_length=cfg.episode_length,
                                                   threads=args.threads))
        makers.setdefault(one, lambda: BarePools(task, seeds * cfg.num_envs, 1, steps, episode_length=cfg.episode_length,
                                                 threads=args.threads))
        return pools, one

    def breakdown(geometry: Geometry) -> Geometry:
        if not args.breakdown:
            return geometry
        cfg, seeds = geometry.cfg, geometry.seeds
        host = f"host steps {cfg.env} (HostEnvPool.step), {count(seeds, 'seed')} × {count(cfg.num_envs, 'env')}"
        rollout = f"rollout only {cfg.env}, {count(seeds, 'seed')} × {count(cfg.num_envs, 'env')} × {cfg.unroll_length} steps"
        steps = args.iterations * cfg.unroll_length * cfg.unrolls_per_batch
        makers[host] = lambda: HostSteps(cfg, seeds, steps, args.threads)
        host_by_seed = None
        if seeds > 1:
            host_by_seed = host.replace("(HostEnvPool.step)", "through the views, seed by seed")
            makers[host_by_seed] = lambda: HostSteps(cfg, seeds, steps, args.threads, by_seed=True)
        makers[rollout] = lambda: RolloutRun(cfg, seeds, args.iterations, args.threads)
        return dataclasses.replace(geometry, host=host, host_by_seed=host_by_seed, rollout=rollout)

    for name in args.pairs:
        mjx, task = pair_of(name)
        pools, one = bare(task, base, args.seeds, steps_per_env)
        names = {}
        for method in args.methods:
            for env in (mjx, task):
                cfg = config_lib.replace(base, env=env, method=method)
                names[env, method] = trainer_name(env, method, args.seeds, cfg)
                makers[names[env, method]] = lambda cfg=cfg: TrainerRun(cfg, args.seeds, args.iterations, args.threads)
            rows.append((mjx, task, method, names[mjx, method], names[task, method], one))
        if any(m in args.methods for m in ("none", "dcn")):
            geometries.append(breakdown(Geometry(
                label=f"{task}, {count(args.seeds, 'seed')} × {count(base.num_envs, 'env')}", cfg=config_lib.replace(base, env=task, method="none"),
                seeds=args.seeds, ppo=names.get((task, "none")), dcn=names.get((task, "dcn")), bare_pools=pools, bare_one=one)))
    reference = None
    if args.reference:
        cfg = reference_config(base, args)
        name = trainer_name(cfg.env, "none", args.reference_seeds, cfg) + " (reference)"
        makers[name] = lambda cfg=cfg: TrainerRun(cfg, args.reference_seeds, args.iterations, args.threads)
        pools, one = bare(cfg.env, cfg, args.reference_seeds, args.iterations * cfg.unroll_length)
        reference = breakdown(Geometry(label=f"{cfg.env} reference, {count(args.reference_seeds, 'seed')} × 1 env", cfg=cfg,
                                       seeds=args.reference_seeds, ppo=name, dcn=None, bare_pools=pools, bare_one=one))
        geometries.append(reference)
    return makers, rows, reference, geometries


# ---- the tables -----------------------------------------------------------------------------
def runs_table(results: dict[str, dict], repeats: int) -> list[str]:
    lines = [f"| run | lower + compile s | first call s | run s (median of {repeats}) | spread (max − min) / median | env steps/s |",
             "|---|---|---|---|---|---|"]
    for name, r in results.items():
        compile_s = "—" if r["compile_s"] is None else f"{r['compile_s']:.1f}"
        lines.append(f"| {name} | {compile_s} | {r['first_s']:.2f} | {r['run_s']:.2f} | {r['spread']:.1%} | {r['steps_per_s']:,.0f} |")
    return lines


def pairs_table(results: dict[str, dict], rows: list) -> list[str]:
    lines = ["| MJX env | Gymnasium task (EnvPool) | method | MJX steps/s | EnvPool steps/s | **EnvPool ÷ MJX** "
             "| EnvPool trainer ÷ bare EnvPool (one pool, as many envs) |", "|---|---|---|---|---|---|---|"]
    for mjx, task, method, mjx_run, native_run, bare in rows:
        m, n, b = (results[k]["steps_per_s"] for k in (mjx_run, native_run, bare))
        lines.append(f"| {mjx} | {task} | {method} | {m:,.0f} | {n:,.0f} | **{n / m:.2f}** | {n / b:.2f} |")
    return lines


def breakdown_table(results: dict[str, dict], geometries: list[Geometry]) -> list[str]:
    """ms per iteration of each geometry's measured runs (the time its rate takes for an
    iteration's env steps, all seeds' batches), and the parts their differences give."""
    def ms(name, g):
        return None if name is None else 1e3 * g.seeds * g.cfg.batch_size / results[name]["steps_per_s"]
    cells = lambda values: " | ".join("—" if v is None else f"{v:,.1f}" for v in values)
    diff = lambda a, b: None if a is None or b is None else a - b
    measured = [
        ("bare EnvPool physics, one pool, as the trainer's (random actions)", lambda g: ms(g.bare_one, g)),
        ("bare EnvPool physics, one pool a seed", lambda g: ms(g.bare_pools, g)),
        ("host side of the steps (HostEnvPool.step: EnvPool + NativeMujocoVector)", lambda g: ms(g.host, g)),
        ("host side, seed by seed through the shared pool's views", lambda g: ms(g.host_by_seed, g)),
        ("rollout program (a pure_callback per step + the policy)", lambda g: ms(g.rollout, g)),
        ("whole iteration, PPO", lambda g: ms(g.ppo, g)),
        ("whole iteration, φ_DCN", lambda g: ms(g.dcn, g)),
    ]
    parts = [
        ("physics (bare, one pool)", lambda g: ms(g.bare_one, g)),
        ("host wrapper (host side − physics)", lambda g: diff(ms(g.host, g), ms(g.bare_one, g))),
        ("what stepping the pool whole saves (seed by seed − host side)", lambda g: diff(ms(g.host_by_seed, g), ms(g.host, g))),
        ("callback + policy (rollout − host side)", lambda g: diff(ms(g.rollout, g), ms(g.host, g))),
        ("PPO's update, normalisers, GAE (PPO iteration − rollout)", lambda g: diff(ms(g.ppo, g), ms(g.rollout, g))),
        ("shaping (φ_DCN iteration − PPO iteration)", lambda g: diff(ms(g.dcn, g), ms(g.ppo, g))),
    ]
    lines = ["| ms per iteration | " + " | ".join(g.label for g in geometries) + " |", "|---|" + "---|" * len(geometries)]
    lines += [f"| {label} | {cells(f(g) for g in geometries)} |" for label, f in measured]
    lines += [f"| → {label} | {cells(f(g) for g in geometries)} |" for label, f in parts]
    share = [None if g.ppo is None else ms(g.bare_one, g) / ms(g.ppo, g) for g in geometries]
    lines.append("| physics' share of the PPO iteration | " + " | ".join("—" if s is None else f"{s:.0%}" for s in share) + " |")
    return lines


def main(args: Args) -> dict[str, dict]:
    try:
        base = base_config(args)
    except ValueError as e:  # a bad flag: one line, not a traceback
        raise cli.fail(str(e)) from None
    info = provenance.environment_info()
    envpool_version = info["versions"].get("envpool")
    print(f"device {info['device']} ({info['cpu_count']} CPU cores), jax {info['versions']['jax']}, envpool "
          f"{envpool_version}; preset {args.preset}: {base.num_envs} envs × {base.unroll_length} steps a seed, "
          f"{count(args.seeds, 'seed')}; {count(args.iterations, 'iteration')} a call, 1 untimed call + {args.repeats} timed", flush=True)
    makers, rows, reference, geometries = plan(args, base)
    runs: dict[str, Run] = {}
    try:
        for name, make in makers.items():
            runs[name] = make()
        programs = compilation.compile_all({name: run.lower for name, run in runs.items() if run.lower is not None})
        for name, compiled in programs.items():
            runs[name].compiled = compiled
            print(f"compiled {name}: {compiled.lower_s + compiled.compile_s:.1f} s", flush=True)
        results = measure(runs, args.repeats)
    finally:
        for run in runs.values():
            run.close()
    for name, r in results.items():
        print(f"{name}: {r['steps_per_s']:,.0f} env steps/s (median {r['run_s']:.2f} s, spread {r['spread']:.1%})", flush=True)

    lines = []
    if rows:
        lines += pairs_table(results, rows) + [""]
    lines += runs_table(results, args.repeats)
    if reference is not None:
        trained, bare_one, bare_pools = (results[n]["steps_per_s"] for n in (reference.ppo, reference.bare_one, reference.bare_pools))
        lines += ["", f"reference geometry ({reference.cfg.env}, PPO, {reference.seeds} seeds × 1 env × "
                  f"{reference.cfg.unroll_length} steps a batch): the trainer's {trained:,.0f} env steps/s over bare "
                  f"EnvPool's {bare_one:,.0f} at {reference.seeds} envs in one pool, as the trainer steps them: "
                  f"**{trained / bare_one:.2f}** (goal ≥ 0.5); over {reference.seeds} pools of 1 env ({bare_pools:,.0f}): "
                  f"{trained / bare_pools:.2f}"]
    if geometries:
        lines += ["", *breakdown_table(results, geometries), "",
                  "Measured rows: an iteration's env steps (every seed's batch) at the run's median rate; → rows: differences of those medians "
                  "(each run timed on its own envs, so a part can come out negative within the noise)."]
    details = (f"preset {args.preset} ({base.num_envs} envs × {base.unroll_length} steps a seed, {base.update_epochs} "
               f"epochs of {base.num_minibatches} minibatches), eval off, delay {base.delay}; {args.seeds} seeds vmapped; "
               f"{args.iterations} iterations a call, one untimed call then {args.repeats} rounds of timed calls "
               f"alternating every run, medians; envpool {envpool_version}, threads {args.threads or 'default'} a pool; "
               f"the programs compile in parallel threads before any runs (so compile times overlap).")
    record_benchmark(RESULTS, "native_throughput.py", details, "\n".join(lines), append=args.record)
    return results


if __name__ == "__main__":
    main(cli.parse(Args, description=__doc__.split("\n")[0]))
