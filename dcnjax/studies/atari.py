"""The Atari study behind ``experiments/atari.py``: PPO, φ_GCN and φ_DCN on ale-py's games
(seed Table 2, Figure 3), with the MuJoCo study's output contract (:mod:`dcnjax.studies.mujoco`).

Every (game, method) is one compiled program whose seeds are vmapped, each seed with its own
vector env stepped on the host from inside the program (:mod:`dcnjax.envs.host`), trained in
checkpointed chunks (:class:`dcnjax.studies.runs.ResumableRun`; a resumed run restarts the games it
had in flight). After training, each seed's final policy plays ``eval_games`` fresh games on
the host, one per env, all their lives, actions sampled as in training: the mean of their
true game scores is the run's final return (:func:`dcnjax.rl.host_rollout.play_episodes`). Learning
uses clipped rewards; every report uses game scores. Records count agent steps
(``env_steps``) and emulator frames (``frames``, 4 a step) apart.
"""

from __future__ import annotations

import dataclasses
import json
import time
import types
from pathlib import Path
from typing import Annotated

import jax
import numpy as np

from dcnjax.envs import atari, factory
from dcnjax.rl import health, host_rollout, policy, trainer
from dcnjax.rl.config import PRESETS, Method, TrainConfig, replace
from dcnjax.studies import compilation, mujoco as study, provenance, records as records_lib, report, runs
from dcnjax.studies.cli import FLAT, fail

#: Added to a run's seed for its evaluation games' seed (apart from every training seed).
EVALUATION_SEED_OFFSET = 1_000_003
#: The presets meant for Atari, and ale-py's frame stacks.
ATARI_PRESETS: tuple[str, ...] = ("atari", "atari_cpu")
FRAMES = (4, 84, 84)


@dataclasses.dataclass(frozen=True)
class AtariArgs:
    """Atari study: PPO, φ_GCN and φ_DCN on ale-py's games."""

    games: tuple[str, ...] = ("breakout",)
    """ale-py game ids (the seed's 18: dcnjax.envs.atari.TABLE2_GAMES)."""
    methods: tuple[Method, ...] = ("none", "gcn", "dcn")
    """Methods: none = plain PPO, gcn = φ_GCN, dcn = φ_DCN."""
    seeds: int = 2
    """Seeds per (game, method), vmapped in one program (each with its own envs)."""
    seed_start: int = 100
    """First training seed of the study (seeds below 100 are for development and tuning)."""
    eval_games: int = 8
    """Games the final policy plays after training (one per env, in parallel)."""
    episodic_life: bool = True
    """A lost life ends the learning episode (the game plays on; scores are whole games')."""
    sticky_actions: float = 0.0
    """ale-py's repeat_action_probability (0: the PPO paper's and CleanRL's setting; 0.25: Machado et al.)."""
    threads: int = 0
    """ale-py's stepping threads per vector env (0: its default)."""
    preset: str = "atari_cpu"
    """Hyper-parameter preset: atari_cpu (laptop, minutes), atari (the seed's Table 1, 10M agent steps)."""
    out: Path | None = None
    """Output folder (default: runs/atari-<time>); refused if it already holds results."""
    progress: bool = True
    """Show a progress bar with agent steps/s."""
    checkpoint_every: int = 25
    """Iterations between checkpoints of the training state (and the compiled chunk length)."""
    resume: bool = False
    """Continue the study in --out from its checkpoints (the flags must match the original's)."""
    stop_after_s: float | None = None
    """Stop cleanly at the first checkpoint after which another chunk would end more than this
    many seconds after the start (compiling included), for a time slot; --resume continues (its
    games restart). Every run advances at least one chunk."""
    config: Annotated[TrainConfig, FLAT] = PRESETS["atari_cpu"]
    """The training configuration (the preset's, with any flag below changed)."""

    def identity(self) -> dict:
        """The flags that define the study's results (those a resume must repeat), as JSON."""
        flags = {k: v for k, v in dataclasses.asdict(self).items() if k not in {"out", "progress", "resume", "stop_after_s"}}
        return json.loads(json.dumps(flags))

    def settings(self, episodic_life: bool | None = None) -> atari.AtariSettings:
        return atari.AtariSettings(
            episodic_life=self.episodic_life if episodic_life is None else episodic_life,
            repeat_action_probability=self.sticky_actions, num_threads=self.threads,
        )


def check_flags(args: AtariArgs) -> dict[tuple[str, str], TrainConfig]:
    """Every run's config, or a one-line error for the first bad flag (before anything compiles)."""
    study.check_common_flags(args, counts=("seeds", "checkpoint_every", "eval_games"), lists=("games", "methods"))
    try:
        atari.require_ale_py()
    except ImportError as e:
        raise fail(str(e)) from None
    unknown = [g for g in args.games if not atari.is_game(g)]
    if unknown:
        raise fail(f"unknown game(s) {' '.join(unknown)}; ale-py's games include {', '.join(atari.TABLE2_GAMES)}")
    if args.preset not in ATARI_PRESETS:
        raise fail(f"--preset {args.preset} is not an Atari preset; valid: {', '.join(ATARI_PRESETS)}")
    if args.config.eval_envs:
        raise fail("--eval-envs must be 0 on Atari: the final policy plays --eval-games games on the host")
    try:
        args.settings()
        configs = {(g, m): replace(args.config, env=g, method=m) for g in args.games for m in args.methods}
        for cfg in configs.values():  # what the trainer would refuse, refused before anything is written
            factory.check_host_env(types.SimpleNamespace(num_envs=cfg.num_envs, delay=1, frames=True, evaluation=None),
                                   cfg.num_envs, cfg.delay, cfg.eval_envs, cfg.normalize_observations, False)
            if cfg.shaping is not None:
                trainer.graph_features(cfg.shaping, policy.cnn_actor_critic(FRAMES, 4), FRAMES)
        return configs
    except ValueError as e:
        raise fail(str(e)) from None


def evaluate_seeds(actor, state, seeds: list[int], game: str, args: AtariArgs, max_steps: int) -> list[np.ndarray]:
    """Each seed's final policy: ``eval_games`` game scores (:func:`dcnjax.rl.host_rollout.play_episodes`)."""
    scores = []
    for i, seed in enumerate(seeds):
        params, normalizer = jax.tree.map(lambda x: x[i], (state.params, state.normalizer))
        env = atari.AtariVector(game, args.eval_games, args.settings(episodic_life=False),
                                seed=seed + EVALUATION_SEED_OFFSET)
        key = jax.random.PRNGKey(seed + EVALUATION_SEED_OFFSET)
        scores.append(host_rollout.play_episodes(actor, params, normalizer, env, key, max_steps))
        env.close()
    return scores


def final_records(batch: list[dict], scores: list[np.ndarray], args: AtariArgs) -> list[dict]:
    """The study's records with the final policy's scores as their evaluation and final return."""
    for record, s in zip(batch, scores):
        steps = float(record["env_steps"][-1])
        finite = s[np.isfinite(s)]  # a game past the frame limit's margin is NaN (none so far)
        mean, std = (float(np.mean(finite)), float(np.std(finite))) if finite.size else (float("nan"),) * 2
        record.update(
            final_return=mean, eval_returns=[mean], eval_returns_std=[std], eval_env_steps=[steps],
            eval_scores=[float(x) for x in s], frames=steps * atari.FRAME_SKIP,
            atari=dataclasses.asdict(args.settings()),
        )
    return batch


def study_programs(args: AtariArgs, todo: dict, seeds: list[int], out: Path):
    """Each (game, method) run's progress tracker and :class:`~dcnjax.studies.runs.ResumableRun`
    (its own host env; checkpoints under ``out``), as :func:`main` trains them."""
    resumable, trackers = {}, {}
    for (game, method), cfg in todo.items():
        label = f"{game}/{method}"
        env = atari.host_env(game, cfg.num_envs, args.settings())
        trackers[game, method] = study.Progress(cfg.num_iterations, len(seeds), cfg.batch_size, label, args.progress)
        resumable[game, method] = runs.ResumableRun(
            cfg, seeds, out / "checkpoints" / f"{game}-{method}", args.checkpoint_every,
            progress=trackers[game, method], env=env, meta={"program": label},
        )
    return trackers, resumable


def main(args: AtariArgs) -> Path:
    """Run the study of ``args`` (see the module docstring); returns the output folder."""
    deadline = study.deadline_of(args)
    configs = check_flags(args)
    seeds = list(range(args.seed_start, args.seed_start + args.seeds))
    out = study.prepare_out(args, seeds, name="atari")
    info, command = provenance.environment_info(), provenance.command_line()
    print(f"device {info['device']}, jax {info['versions']['jax']}; writing to {out}")
    records = records_lib.read_records(out / "results.jsonl") if records_lib.stored(out / "results.jsonl") else []
    finished = {records_lib.run_key(r)[:2] for r in records}
    todo = {key: cfg for key, cfg in configs.items() if key not in finished}
    if finished:
        print(f"resuming: {len(finished)} finished run(s) kept, {len(todo)} to go")
    resumable, trackers = {}, {}
    try:
        trackers, resumable = study_programs(args, todo, seeds, out)
        print(f"compiling {2 * len(todo)} programs for {len(todo)} runs ...", flush=True)
        t0 = time.perf_counter()
        compiled = compilation.compile_all(
            {(key, part): lower for key, run in resumable.items() for part, lower in run.lower().items()},
            compilation.default_workers(2 * len(todo)),
        )
        print(f"compiled in {time.perf_counter() - t0:.1f} s", flush=True)
        for (game, method), cfg in todo.items():
            run, label = resumable[game, method], f"{game}/{method}"
            parts = {part: compiled[(game, method), part] for part in ("init", "run")}
            try:
                state, metrics, timing = study.run_seeds(cfg, run, parts, trackers[game, method], deadline)
            except health.NumericalError as e:
                raise fail(f"{label}: {e}; the newest checkpoint under {out / 'checkpoints'} is intact") from None
            except runs.Stopped as e:
                print(f"{label}: {e} (--stop-after-s {args.stop_after_s:g}); rerun with --resume to continue", flush=True)
                return out
            t0 = time.perf_counter()
            # The frame limit bounds a game: max_episode_frames / 4 agent steps, and some to spare.
            scores = evaluate_seeds(run.trainer.actor, state, seeds, game, args,
                                    max_steps=args.settings().max_episode_frames // atari.FRAME_SKIP + 100)
            timing["evaluation_s"] = time.perf_counter() - t0
            print(f"{label}: compile {timing['compile_s']:.1f} s, run {timing['run_s']:.1f} s, "
                  f"{timing['steps_per_s']:,.0f} agent steps/s ({atari.FRAME_SKIP * timing['steps_per_s']:,.0f} frames/s); "
                  f"final policy {np.nanmean(np.concatenate(scores)):.1f} over {args.eval_games} games a seed "
                  f"({timing['evaluation_s']:.1f} s)")
            batch = final_records(study.run_records(cfg, seeds, metrics, timing, {"command": command, **info}), scores, args)
            records_lib.append_records(out / "results.jsonl", batch)
            records += batch
    finally:
        for run in resumable.values():
            run.close()
            run.env.pool.close()
    cfg = args.config
    report.write(
        out, records, title="Atari: score of the final policy",
        header=f"Command: `{command}`  \nSeeds: {seeds}; preset {args.preset}; {cfg.total_steps:,} agent steps "
        f"({atari.FRAME_SKIP * cfg.total_steps:,} frames) a run; device {info['device']}; jax {info['versions']['jax']}; "
        f"dcnjax commit {info['commit'] or 'unknown'}.  \nFinal return: the mean true score of {args.eval_games} "
        "fresh games (one per env, all lives, actions sampled from the final policy); learning used clipped rewards.",
        published="seed_table2" if set(args.games) & set(atari.TABLE2_GAMES) else None,
    )
    return out
