"""Delayed-reward MuJoCo study (seed Table 3 and Figure 4): PPO, φ_GCN and φ_DCN.

    python experiments/mujoco_delayed.py                       # CPU default: hopper, 3 methods, 4 seeds
    python experiments/mujoco_delayed.py --preset brax --envs halfcheetah hopper walker2d ant swimmer humanoid
    python experiments/mujoco_delayed.py --delta 0.5 --shaping.pagerank.mu 0.05 --gamma 0.995

For every environment and method, the seeds train in one compiled program (``jax.vmap`` over
keys). Writes to ``--out``: ``results.jsonl`` (one record per run), ``table.md`` (mean and IQM of
the final return, the last evaluation of the deterministic policy, with 95% bootstrap CIs; the
training episodes' return; the shaping diagnostics), ``curves.png`` (evaluation and training
returns vs env steps) and ``diagnostics.png`` (the shaping diagnostics per iteration), and
prints the tables. Seeds ``--seed-start`` … are evaluation seeds: tune on others.

Long runs are safe to interrupt: every ``--checkpoint-every`` iterations the full training
state is checkpointed (orbax, atomically) under ``--out``/checkpoints, and ``--resume``
continues an interrupted study where it stopped, refusing a folder written with different
flags. ``--help`` lists every flag; the study itself is :mod:`dcnjax.studies.mujoco`.
"""

from dcnjax.studies import cli, mujoco as study

if __name__ == "__main__":
    study.main(cli.parse(study.StudyArgs, description=__doc__.split("\n")[0]))
