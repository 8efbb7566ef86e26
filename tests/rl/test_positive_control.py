"""A positive control of the whole shaping pathway, and its negative control.

On the delayed-reward corridor (:class:`dcnjax.envs.mujoco.Corridor`: the reward is the position,
paid every 20 steps, so the payouts do not say which actions moved the point), a potential
that grows with the position gives every forward step its credit at once. A short run of the
trainer must show φ_DCN learning faster than plain PPO with the same seeds — graph, return
labels, PageRank operator, DCN fit, Φ, F and the advantage mix all have to work for that —
and the same run with Φ permuted across the nodes (same values, no information) must not.

Settings: one critic (``shaped_critic=False``, so A_Φ = A + GAE(F; 0) carries the potential
into the advantage; a second critic trained on the shaped return learns V − Φ and cancels most
of it, as PBRS theory says it would with an exact critic), δ = 0.5, and centroid nodes, which cut
the one-dimensional state into a chain of intervals (the ``control`` preset). The figures of
these runs are recorded by ``experiments/positive_control.py``
(``experiments/results/positive_control_cpu/``), whose first three arms these are.
"""

import jax
import numpy as np
import pytest

from dcnjax.rl import trainer
from dcnjax.rl.config import preset, replace

CONTROL = preset("control")
SEEDS = list(range(8))  # development seeds
#: experiments/positive_control.py's first three arms, as dcnjax.rl.config.replace takes them.
ARMS = {
    "ppo": dict(method="none"),
    "dcn": dict(method="dcn"),
    "shuffled": dict(method="dcn", shaping=dict(potential_control="shuffled")),
}


def train(**changes):
    cfg = replace(CONTROL, **changes)
    _, metrics = jax.jit(jax.vmap(trainer.make_train(cfg)))(trainer.seed_keys(SEEDS))
    return {k: np.asarray(v) for k, v in metrics.items()}


@pytest.fixture(scope="module")
def runs():
    return {arm: train(**changes) for arm, changes in ARMS.items()}


def test_the_arms_are_the_control_presets():
    ppo, dcn, shuffled = (replace(CONTROL, **changes) for changes in ARMS.values())
    assert CONTROL.env == "corridor" and CONTROL.delay == 20 and CONTROL.num_iterations == 80
    assert ppo.shaping is None and dcn == CONTROL
    assert (dcn.delta, dcn.shaped_critic, dcn.shaping.graph_assignment) == (0.5, False, "centroids")
    assert shuffled.shaping == replace(CONTROL, shaping={"potential_control": "shuffled"}).shaping != dcn.shaping


def area(metrics):
    """Mean true return over the run, per seed: the area under the learning curve."""
    return np.nanmean(metrics["true_return"], axis=1)


def test_dcn_shaping_learns_faster_than_ppo_and_a_shuffled_potential_does_not(runs):
    ppo_area, dcn_area, shuffled_area = (area(runs[k]) for k in ("ppo", "dcn", "shuffled"))
    gain, control = dcn_area - ppo_area, shuffled_area - ppo_area
    # Paired by seed (the same initialisation and environment randomness).
    assert (gain > 0).sum() >= 7, gain
    assert gain.mean() > 0.08 * ppo_area.mean(), (gain, ppo_area)
    # The negative control: the same shaping values without their information do not help.
    assert control.mean() < 0.25 * gain.mean(), (control, gain)
    assert (dcn_area > shuffled_area).sum() >= 7, (dcn_area, shuffled_area)


def test_the_diagnostics_tell_the_informative_potential_from_the_shuffled_one(runs):
    late = slice(CONTROL.num_iterations // 2, None)
    informative = np.nanmean(runs["dcn"]["potential_return_spearman"][:, late])
    shuffled = np.nanmean(runs["shuffled"]["potential_return_spearman"][:, late])
    assert informative > 0.7 and abs(shuffled) < 0.3, (informative, shuffled)
    # The potential shapes: F is not negligible against the reward, nor A_Φ against A.
    assert np.nanmean(runs["dcn"]["shaping_to_reward_std"][:, late]) > 0.03
    assert np.nanmean(runs["dcn"]["shaping_advantage_share"][:, late]) > 0.1
    # Plain PPO has no shaping to measure.
    assert np.all(runs["ppo"]["shaping_advantage_share"] == 0)
