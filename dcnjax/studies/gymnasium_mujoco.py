"""A MuJoCo study's final policies played on Gymnasium's MuJoCo v5 environments: how far our
MJX numbers are from the units of Gymnasium, and so of the papers, which report returns of
Gym's and Gymnasium's MuJoCo tasks.

A study (:mod:`dcnjax.studies.mujoco`) trains and evaluates on Brax's versions of the tasks. Where a
Brax env's observation has the layout of a Gymnasium v5 env's (:data:`COUNTERPARTS`, decided
by :func:`observation_difference`), its policy can play the Gymnasium env as it is:
:func:`load_policies` restores every run's final policy and observation statistics from the
study's checkpoints, :func:`play` plays a policy's deterministic action for some episodes of
the Gymnasium env (its own time limit: the run's ``episode_length``; its own reward, undelayed),
and :func:`main` writes ``gymnasium.jsonl`` and ``gymnasium.md`` into the study's folder: for
each (env, method) the MJX final return beside the Gymnasium return and their ratio.

The layouts match; the physics does not, exactly. Brax ships its own XML models: fewer solver
iterations (4), other contact settings, ant and swimmer without RK4; swimmer runs on Brax's
``generalized`` backend, not on MuJoCo at all; ant starts crouched in Brax (torso at 0.55 m,
legs bent at ±1 rad) and standing in Gymnasium (0.75 m, legs straight); the rewards are each
library's own. So a ratio near 1 says the policy transfers; one far from 1 measures how much of
a result belongs to Brax's version of the task. Envs without a counterpart
(:data:`UNMAPPED`) are listed with the reason.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
from importlib import metadata
from pathlib import Path
from typing import Any, NamedTuple

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from dcnjax.envs import mujoco as envs
from dcnjax.rl import arms, policy
from dcnjax.rl.config import TrainConfig
from dcnjax.studies import checkpoint, mujoco as study, provenance, records as records_lib, runs, tables
from dcnjax.studies.cli import fail


class Counterpart(NamedTuple):
    """The Gymnasium env that observes a state as a Brax env does.

    ``rescale_action``: the Brax env maps the policy's action in [−1, 1] onto the actuators'
    control range, where Gymnasium takes the control itself (inverted_pendulum: ±3).
    ``same_start``: both start (without noise) in the same state; where not, the layout is
    compared with Gymnasium put in Brax's start state.
    """

    id: str
    kwargs: dict[str, Any]
    rescale_action: bool = False
    same_start: bool = True
    note: str = ""


#: Our envs whose observation Gymnasium v5 lays out alike (max |Δobs| 0 at the start state,
#: tests/gymnasium/test_mujoco.py).
COUNTERPARTS: dict[str, Counterpart] = {
    "hopper": Counterpart("Hopper-v5", {}),
    "halfcheetah": Counterpart("HalfCheetah-v5", {}),
    "walker2d": Counterpart("Walker2d-v5", {}),
    "ant": Counterpart("Ant-v5", {"include_cfrc_ext_in_observation": False}, same_start=False,
                       note="Brax's ant observes no contact forces; it starts crouched (0.55 m, legs at ±1 rad), "
                            "Gymnasium's standing (0.75 m, legs straight)"),
    "swimmer": Counterpart("Swimmer-v5", {}, note="Brax runs swimmer on its generalized backend, not on MuJoCo"),
    "inverted_pendulum": Counterpart("InvertedPendulum-v5", {}, rescale_action=True),
}

#: Our envs without a Gymnasium counterpart, and why (the layouts measured by
#: :func:`observation_difference`).
UNMAPPED: dict[str, str] = {
    "humanoid": "Brax's humanoid has 11 bodies (no feet), Gymnasium's 13, so 244 observations against 270 "
                "(without contact forces): Brax lays each body's inertia out as its 3×3 matrix and mass, Gymnasium "
                "as MuJoCo's cinert (6 inertia entries, mass × centre offset, mass), and Brax keeps the actuator "
                "forces of all 23 dofs where Gymnasium drops the root's 6",
    "inverted_double_pendulum": "Gymnasium's observation adds the cart's constraint force (9 entries against "
                                "Brax's 8), and its step lasts 0.05 s against Brax's 0.02 s",
    "fast": "Brax's unit-test env: no Gymnasium counterpart",
    "corridor": "dcnjax's positive-control task: no Gymnasium counterpart",
}


# ---- the layouts ---------------------------------------------------------------------------------

def brax_observation(name: str, dq: np.ndarray | None = None, dqd: np.ndarray | None = None):
    """``(obs, q, qd)`` of Brax's env ``name`` in its start state without reset noise (its
    ``init_q``, at rest), moved by ``dq`` and given velocities ``dqd`` if given: the observation
    its reset gives at ``reset_noise_scale=0`` for a zero move, jitted without the reset's other
    work (1 s where a jitted reset takes 3 to 9 s on CPU, and the pendulums' resets have no noise
    setting)."""
    env = envs.brax_env(name)
    action = [jnp.zeros(env.action_size)] if "action" in inspect.signature(env._get_obs).parameters else []
    dq = jnp.zeros(env.sys.q_size()) if dq is None else jnp.asarray(dq, jnp.float32)
    dqd = jnp.zeros(env.sys.qd_size()) if dqd is None else jnp.asarray(dqd, jnp.float32)

    def observe(dq, dqd):
        state = env.pipeline_init(env.sys.init_q + dq, dqd)
        return env._get_obs(state, *action), state.q, state.qd

    return tuple(np.asarray(x, np.float64) for x in jax.jit(observe)(dq, dqd))


def brax_start(name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(obs, q, qd)`` of Brax's env ``name`` in its start state without reset noise."""
    return brax_observation(name)


def observation_difference(name: str, *, same_state: bool = False, moved: int | None = None,
                           scale: float = 0.1) -> float:
    """Max |Brax observation − Gymnasium observation| at the start states without noise of
    Brax's env ``name`` and its Gymnasium counterpart (``inf`` if the sizes differ). With
    ``same_state``, Gymnasium is put in Brax's start state first (``set_state(q, qd)``): a
    comparison of the layouts where the start states differ; it needs Brax's ``q`` to be
    MuJoCo's ``qpos`` (not so for hopper's and walker2d's height, which Gymnasium's model
    measures from a reference).

    With ``moved`` (a seed), both are moved from there by the same random ``Δq`` and given the
    same random velocities (each entry normal, std ``scale``): at rest most entries of an
    observation are 0 (hopper's: 10 of 11), so only a moving state tells whether every entry
    is the same function of the state on both sides."""
    counterpart = COUNTERPARTS.get(name) or _candidate(name)
    env = gymnasium.make(counterpart.id, reset_noise_scale=0.0, **counterpart.kwargs)
    theirs, _ = env.reset(seed=0)
    base = env.unwrapped
    q0, qd0 = base.data.qpos.copy(), base.data.qvel.copy()
    dq = dqd = None
    if moved is not None:
        rng = np.random.default_rng(moved)
        dq, dqd = rng.normal(0.0, scale, q0.shape), rng.normal(0.0, scale, qd0.shape)
    obs, q, qd = brax_observation(name, dq, dqd)
    if obs.shape != theirs.shape:
        env.close()
        return float("inf")
    if same_state:
        base.set_state(q, qd)
    elif moved is not None:
        base.set_state(q0 + dq, qd0 + dqd)
    theirs = base._get_obs()
    env.close()
    return float(np.max(np.abs(obs - theirs)))


def _candidate(name: str) -> Counterpart:
    """The Gymnasium env an unmapped env was measured against (its negative control)."""
    candidates = {"humanoid": Counterpart("Humanoid-v5", {"include_cfrc_ext_in_observation": False}),
                  "inverted_double_pendulum": Counterpart("InvertedDoublePendulum-v5", {})}
    if name not in candidates:
        raise ValueError(f"{name!r} has no Gymnasium counterpart to compare with")
    return candidates[name]


# ---- the study's policies -------------------------------------------------------------------------

class Policy(NamedTuple):
    """One finished run's final policy, restored from its program's newest checkpoint."""

    env: str
    method: str
    delay: int
    seed: int
    config: TrainConfig
    params: Any  # the ActorCritic's {"policy", "value", "shaped_value"}
    normalizer: Any  # the observation statistics the policy reads
    actor: policy.ActorCritic
    mjx_return: float  # the run's final return in results.jsonl (the last in-program evaluation)


def load_policies(study_dir: Path, env_names: tuple[str, ...] | None = None) -> list[Policy]:
    """Every run of the study in ``study_dir`` (of ``env_names``, default all; its controls and
    variants, ``--constant-phi`` and ``--ppo-gae-lambdas``, left out), in the study's order,
    seeds within: its config and final policy (each program's template rebuilt as
    :func:`dcnjax.studies.mujoco.main` built it, its newest checkpoint restored into it; nothing is
    compiled) and its recorded final return. A one-line error for a folder without a study, or
    a run without its record or whose checkpoint is missing or short of the final iteration."""
    args, seeds = study.load_args(Path(study_dir))
    configs = {key: cfg for key, cfg in study.check_flags(args).items() if env_names is None or key[0] in env_names}
    results = Path(study_dir) / "results.jsonl"
    recorded = {records_lib.run_key(r): r for r in (records_lib.read_records(results, per_iteration=False) if records_lib.has_records(results) else [])}
    out = []
    for keys in study.programs_of(args, configs):
        name = study.program_name(keys, args.config.delay)
        template = arms.template([configs[k] for k in keys])
        run = runs.ResumableRun(template, seeds * len(keys), Path(study_dir) / "checkpoints" / name, args.checkpoint_every,
                                arms=[arms.arm_of(configs[k], template) for k in keys for _ in seeds],
                                operators=arms.operators([configs[k] for k in keys]))
        try:
            step = run.checkpointer.latest_step()
            if step is None or step < template.num_iterations:
                raise fail(f"{name}: {'no checkpoint' if step is None else f'the checkpoint is at iteration {step}'} "
                           f"of {template.num_iterations}; finish the study with --resume first")
            state, _, _ = run.checkpointer.restore(run.template(), absent=("arm/",))  # the arm is unread here
        finally:
            run.close()
        for i, key in enumerate(keys):  # the program's rows: run-major, seeds within
            if study.variant_of(key):  # a control or variant trained beside the methods: not carried over
                continue
            for j, seed in enumerate(seeds):
                record = recorded.get((*key, seed))
                if record is None:
                    raise fail(f"{study.run_label(key, args.config.delay)} seed {seed}: no record in {results}")
                row = i * len(seeds) + j
                params, normalizer = jax.tree.map(lambda x: x[row], (state.params, state.normalizer))
                out.append(Policy(*key[:3], seed, configs[key], params, normalizer, run.trainer.actor,
                                  float(record["final_return"])))
    return out


# ---- playing on Gymnasium ------------------------------------------------------------------------

def gymnasium_action(action: np.ndarray, space: gymnasium.spaces.Box, rescale: bool) -> np.ndarray:
    """The policy's action in [−1, 1] as the Gymnasium env's control: mapped onto the action
    space's range where the Brax env does so (``rescale``), then clipped to it."""
    low, high = space.low, space.high
    if rescale:
        action = low + (action + 1.0) * 0.5 * (high - low)
    return np.clip(action, low, high)


def play(p: Policy, counterpart: Counterpart, episodes: int, seed: int) -> dict[str, np.ndarray]:
    """``episodes`` episodes of the Gymnasium counterpart, one per env of a vector env reset
    with ``seed`` (its envs seeded ``seed``, ``seed + 1``, …), played by ``p``'s deterministic
    action for all envs at once, up to the run's ``episode_length`` steps: each env's first
    episode's return (Gymnasium's undelayed reward), length and whether it terminated (float64
    arrays). After its episode an env plays on (auto-reset on the next step); that is not counted."""
    env = gymnasium.make_vec(counterpart.id, num_envs=episodes, vectorization_mode="sync",
                             max_episode_steps=p.config.episode_length, **counterpart.kwargs)
    act = jax.jit(p.actor.deterministic)
    obs, _ = env.reset(seed=seed)
    returns, lengths, terminated = np.zeros(episodes), np.zeros(episodes), np.zeros(episodes)
    active = np.ones(episodes, bool)
    while active.any():
        action = np.asarray(act(p.params, p.normalizer, jnp.asarray(obs, jnp.float32)), np.float64)
        obs, reward, term, trunc, _ = env.step(gymnasium_action(action, env.single_action_space, counterpart.rescale_action))
        returns += np.where(active, reward, 0.0)
        lengths += active
        terminated = np.where(active, term, terminated)
        active &= ~(term | trunc)
    env.close()
    return {"returns": returns, "lengths": lengths, "terminated": terminated}


# ---- the evaluation ------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class EvaluateArgs:
    """A finished MuJoCo study's final policies played on Gymnasium's MuJoCo v5 envs."""

    study: Path
    """The study's folder (experiments/mujoco_delayed.py's --out)."""
    episodes: int = 10
    """Episodes each policy plays (one per env of a vector env)."""
    seed: int = 0
    """Seed of the Gymnasium envs: every policy plays from the same start states."""
    envs: tuple[str, ...] = ()
    """The study's envs to evaluate (default: all of them)."""
    progress: bool = True
    """Show a progress bar over the policies."""


def main(args: EvaluateArgs) -> Path:
    """Play every finished run's policy on Gymnasium (see the module docstring); writes
    ``gymnasium.jsonl`` and ``gymnasium.md`` into the study's folder, prints the table and
    returns the table's path."""
    if args.episodes < 1:
        raise fail("--episodes must be >= 1")
    study_args, _ = study.load_args(args.study)
    unknown = sorted(set(args.envs) - set(study_args.envs))
    if unknown:
        raise fail(f"--envs {' '.join(unknown)}: not in the study (its envs: {' '.join(study_args.envs)})")
    chosen = [e for e in study_args.envs if not args.envs or e in args.envs]
    mapped = tuple(e for e in chosen if e in COUNTERPARTS)
    policies = load_policies(args.study, mapped) if mapped else []
    versions = {p: metadata.version(p) for p in ("gymnasium", "mujoco")}
    command = provenance.command_line()
    records = []
    for p in tqdm(policies, desc="gymnasium", unit="policy", disable=not args.progress):
        counterpart = COUNTERPARTS[p.env]
        played = play(p, counterpart, args.episodes, args.seed)
        records.append({
            "env": p.env, "method": p.method, "delay": p.delay, "seed": p.seed,
            "gymnasium_id": counterpart.id, "gymnasium_kwargs": counterpart.kwargs, "episodes": args.episodes,
            "gymnasium_seed": args.seed, **{k: v.tolist() for k, v in played.items()}, "mjx_return": p.mjx_return, "versions": versions, "command": command,
        })
    records_lib.write_atomic(args.study / "gymnasium.jsonl",
                             "".join(json.dumps(r) + "\n" for r in records))
    text = report(records, study_args.config.delay, [e for e in chosen if e not in COUNTERPARTS], args, versions)
    path = args.study / "gymnasium.md"
    records_lib.write_atomic(path, text)
    print(text)
    return path


def ratio(a: float, b: float) -> str:
    """``a / b`` for a table cell, "–" where it is not a finite number."""
    value = a / b if b else float("nan")
    return f"{value:.2f}" if np.isfinite(value) else "–"


def report(records: list[dict], delay: int, unmapped: list[str], args: EvaluateArgs, versions: dict) -> str:
    """``gymnasium.md``: one row per (env, method) with the seeds' MJX final return and
    Gymnasium return (each seed's mean over its episodes), mean and IQM with 95% bootstrap CIs
    over seeds, and the ratio of the means; then each unmapped env's reason."""
    lines = [
        "# Final policies on Gymnasium MuJoCo v5\n",
        f"gymnasium {versions['gymnasium']}, mujoco {versions['mujoco']}; {args.episodes} episodes a policy "
        f"(seeds {args.seed}…{args.seed + args.episodes - 1}), deterministic action, Gymnasium's reward, undelayed; "
        "MJX: the study's final return. The layouts match, the physics and rewards are each library's own "
        "(dcnjax.studies.gymnasium_mujoco).\n",
        "| env | method | Gymnasium | seeds | MJX mean | MJX IQM | Gymnasium mean | Gymnasium IQM | Gymnasium / MJX |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    runs_of: dict[tuple, list[dict]] = {}
    for r in records:
        runs_of.setdefault((r["env"], r["method"], r["delay"]), []).append(r)
    for (env, method, run_delay), rs in runs_of.items():
        mjx = np.array([r["mjx_return"] for r in rs], np.float64)
        gym = np.array([np.mean(r["returns"]) for r in rs], np.float64)
        label = study.run_label((env, method, run_delay), delay).split("/", 1)[1]
        cells = [tables.estimate_cell(x, s) if np.isfinite(x).all() else "–" for x in (mjx, gym) for s in ("mean", "iqm")]
        lines.append(f"| {env} | {label} | {rs[0]['gymnasium_id']} | {len(rs)} | " + " | ".join(cells)
                     + f" | {ratio(np.mean(gym), np.mean(mjx))} |")
    notes = [f"- {env}: {c.note}." for env, c in COUNTERPARTS.items() if c.note and env in {r['env'] for r in records}]
    skipped = [f"- {env}: not evaluated: {UNMAPPED.get(env, 'no Gymnasium counterpart')}." for env in unmapped]
    return "\n".join(lines) + "\n" + ("\n" + "\n".join(notes + skipped) + "\n" if notes or skipped else "")
