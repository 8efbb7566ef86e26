"""A finished MuJoCo study's final policies played on Gymnasium's MuJoCo v5 environments.

    python experiments/evaluate_gymnasium.py --study experiments/results/<folder> --episodes 10
    python experiments/evaluate_gymnasium.py --study runs/mujoco_delayed-<time> --envs hopper ant --seed 1

Restores every run's final policy and observation statistics from the study's checkpoints
(``experiments/mujoco_delayed.py``'s ``--out``; the study must be finished), plays
``--episodes`` episodes of each env's Gymnasium counterpart with the deterministic action, and
writes into the study's folder ``gymnasium.jsonl`` (one record per run: each episode's return
and length, the MJX final return, the versions) and ``gymnasium.md`` (per env and method: MJX
and Gymnasium returns, mean and IQM with 95% bootstrap CIs over seeds, and their ratio; the
envs without a counterpart and why), and prints the table. Which envs map, and what differs
even where they do (the XML models, ant's start state, swimmer's backend), is
:mod:`dcnjax.studies.gymnasium_mujoco`'s docstring.
"""

import tyro

from dcnjax.studies import gymnasium_mujoco

if __name__ == "__main__":
    gymnasium_mujoco.main(tyro.cli(gymnasium_mujoco.EvaluateArgs, description=__doc__.split("\n")[0]))
