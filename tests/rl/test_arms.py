"""Runs of several methods in one program (dcnjax.rl.arms): which configs may share one, the
template they share, and each run's Arm. (That a shared program trains each run as its own
program would: tests/rl/test_trainer.py.)"""

import numpy as np
import pytest

from dcnjax.rl import arms
from dcnjax.rl.config import preset, replace


@pytest.fixture
def study():
    base = preset("cpu", env="hopper")
    return {"ppo": base.with_method("none"), "gcn": base.with_method("gcn"), "dcn": base.with_method("dcn"),
            "ppo_undelayed": replace(base, method="none", delay=1)}


def test_the_methods_and_an_undelayed_ppo_share_one_program(study):
    assert arms.groups(study) == [["ppo", "gcn", "dcn", "ppo_undelayed"]]
    template = arms.template(list(study.values()))
    assert template.delay == 20 and template.shaping == study["gcn"].shaping  # the first shaping run's
    assert arms.operators(list(study.values())) == ("dcn", "gcn")
    # Plain PPO alone (delayed and undelayed) needs no shaping at all.
    alone = arms.template([study["ppo"], study["ppo_undelayed"]])
    assert alone.shaping is None and alone.delay == 20 and arms.operators([alone]) == ()
    # Only undelayed runs: the template is the undelayed config.
    assert arms.template([study["ppo_undelayed"]]).delay == 1


def test_each_run_reads_its_own_arm(study):
    template = arms.template(list(study.values()))
    fields = ("shaped", "dcn", "delta", "undelayed")
    got = {k: {f: np.asarray(getattr(arms.arm_of(c, template), f)).item() for f in fields} for k, c in study.items()}
    assert got["ppo"] == {"shaped": False, "dcn": False, "delta": 1.0, "undelayed": False}
    assert got["gcn"] == {"shaped": True, "dcn": False, "delta": pytest.approx(0.9), "undelayed": False}
    assert got["dcn"] == {"shaped": True, "dcn": True, "delta": pytest.approx(0.9), "undelayed": False}
    assert got["ppo_undelayed"] == {"shaped": False, "dcn": False, "delta": 1.0, "undelayed": True}
    # In its own program an undelayed run's env already pays the per-step reward.
    assert not arms.arm_of(study["ppo_undelayed"]).undelayed
    stacked = arms.stack([arms.arm_of(c, template) for c in study.values()])
    np.testing.assert_array_equal(stacked.shaped, [False, True, True, False])
    # δ is an arm's own: a φ_DCN of another mix joins the program.
    other_mix = replace(study["dcn"], delta=0.5)
    assert arms.groups({**study, "mix": other_mix}) == [["ppo", "gcn", "dcn", "ppo_undelayed", "mix"]]
    assert float(arms.arm_of(other_mix, template).delta) == 0.5


@pytest.mark.parametrize("change", [
    {"total_steps": 300_000},  # another budget
    {"shaping": {"pagerank": {"mu": 0.1}}},  # another μ: the operator differs
    {"shaping": {"graph_nodes": 256}},  # another graph
    {"delay": 10},  # another delay (not the undelayed reward)
    {"learning_rate": 1e-3},
])
def test_runs_of_other_settings_get_programs_of_their_own(study, change):
    other = replace(study["dcn"], **change)
    assert arms.groups({**study, "other": other}) == [["ppo", "gcn", "dcn", "ppo_undelayed"], ["other"]]
    with pytest.raises(ValueError, match="programs of their own"):
        arms.template([study["dcn"], other])


def test_plain_ppo_joins_the_first_program_it_fits(study):
    mu = replace(study["dcn"], shaping={"pagerank": {"mu": 0.1}})
    assert arms.groups({"mu": mu, **study}) == [["mu", "ppo", "ppo_undelayed"], ["gcn", "dcn"]]
    with pytest.raises(ValueError, match="at least one"):
        arms.template([])


def test_a_constant_phi_control_and_ppo_of_another_lambda_join_the_program(study):
    """The constant-Φ control of a shaping method and plain PPO of another GAE λ differ from the
    study's runs only in what their Arm carries; a shaping run of another λ, or a shuffled Φ
    (a permutation the program holds), still needs a program of its own."""
    constant = replace(study["dcn"], shaping={"potential_control": "constant"})
    lambda1 = replace(study["ppo"], gae_lambda=1.0)
    configs = {**study, "constant": constant, "lambda1": lambda1}
    assert arms.groups(configs) == [list(configs)]
    template = arms.template(list(configs.values()))
    assert template.gae_lambda == 0.95
    # The first shaping run's settings, its potential control "constant": each arm then says.
    assert template.shaping == replace(study["gcn"], shaping={"potential_control": "constant"}).shaping
    # The template's λ is the shaping runs' even when a PPO of another λ comes first.
    assert arms.template([lambda1, study["dcn"]]).gae_lambda == 0.95
    assert arms.template([lambda1, study["ppo"]]).gae_lambda == 1.0  # plain PPO alone: the first's
    got = {k: (bool(arms.arm_of(c, template).constant_potential), float(arms.arm_of(c, template).gae_lambda))
           for k, c in configs.items()}
    lam = float(np.float32(0.95))
    assert got == {"ppo": (False, lam), "gcn": (False, lam), "dcn": (False, lam), "ppo_undelayed": (False, lam),
                   "constant": (True, lam), "lambda1": (False, 1.0)}
    assert bool(arms.arm_of(constant).constant_potential)  # in its own program too
    shuffled = replace(study["dcn"], shaping={"potential_control": "shuffled"})
    dcn_lambda1 = replace(study["dcn"], gae_lambda=1.0)
    assert arms.groups({**configs, "shuffled": shuffled, "dcn_lambda1": dcn_lambda1}) == [
        list(configs), ["shuffled"], ["dcn_lambda1"]]
    with pytest.raises(ValueError, match="programs of their own"):
        arms.template([study["dcn"], dcn_lambda1])
