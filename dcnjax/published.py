"""Published scores our tables are set beside: the seed paper's Table 3 (delayed-reward
MuJoCo, φ_DCN and φ_GCN, means of 10 runs, no spread or budget given) and plain-PPO anchors on
Gym's undelayed tasks. They are other people's numbers on other simulators (Gym's MuJoCo v2
models, not Brax's MJX ones): a table labels them as theirs."""

from __future__ import annotations

#: The seed's Table 3: mean return over 10 runs on 20-step delayed-reward MuJoCo (Gym v2),
#: by environment and method; the φ_GCN reference trains 3M steps on these tasks.
SEED_TABLE3: dict[str, dict[str, float]] = {
    "halfcheetah": {"dcn": 4496.8, "gcn": 3543.9},
    "hopper": {"dcn": 2630.6, "gcn": 1550.4},
    "walker2d": {"dcn": 4620.9, "gcn": 2413.5},
    "ant": {"dcn": 3722.5, "gcn": 3660.1},
    "swimmer": {"dcn": 115.0, "gcn": 116.6},
    "humanoid": {"dcn": 633.3, "gcn": 625.7},
}

#: Plain PPO on Gym's undelayed tasks after 1M steps (CleanRL's ``ppo_continuous_action``,
#: v4 environments, 3 seeds): the bar issue 16 sets for our baseline (hopper ≈ 2,400, walker2d
#: ≈ 2,300 as the issue quotes them; CleanRL's table gives hopper 2382.9 ± 271.7 and
#: halfcheetah 1442.6 ± 46.0).
CLEANRL_PPO_1M: dict[str, float] = {"hopper": 2382.9, "walker2d": 2300.0, "halfcheetah": 1442.6}

#: The seed's Table 2: mean score over 10 runs on Atari (φ_GCN and φ_DCN; "10M frames", which
#: the φ_GCN reference counts as agent steps), by ale-py game id. The paper's text gives 15 of
#: the 18 games' rows; Seaquest, WizardOfWor and Zaxxon are in its Figure 3 only.
SEED_TABLE2: dict[str, dict[str, float]] = {
    "alien": {"gcn": 1385.2, "dcn": 1423.6},
    "amidar": {"gcn": 406.2, "dcn": 549.5},
    "assault": {"gcn": 4845.1, "dcn": 4403.4},
    "beam_rider": {"gcn": 2357.9, "dcn": 2631.1},
    "berzerk": {"gcn": 818.7, "dcn": 973.3},
    "breakout": {"gcn": 150.2, "dcn": 164.2},
    "demon_attack": {"gcn": 9807.9, "dcn": 12448.6},
    "fishing_derby": {"gcn": -13.1, "dcn": 12.5},
    "frostbite": {"gcn": 296.3, "dcn": 305.2},
    "gopher": {"gcn": 1010.4, "dcn": 1045.8},
    "ice_hockey": {"gcn": -5.4, "dcn": -5.7},
    "jamesbond": {"gcn": 511.2, "dcn": 519.2},
    "ms_pacman": {"gcn": 1422.3, "dcn": 1754.4},
    "qbert": {"gcn": 8968.0, "dcn": 8551.5},
    "robotank": {"gcn": 19.4, "dcn": 18.9},
}

#: Plain PPO at 10M agent steps (40M frames): CleanRL's ``ppo_atari_envpool_xla_jax``, 3 seeds,
#: mean of the last 100 episodes (the bar issue 18 sets for our PPO before any shaping gain).
CLEANRL_PPO_ATARI_10M: dict[str, float] = {
    "alien": 1745.0, "amidar": 617.0, "assault": 5734.0, "beam_rider": 2448.0, "berzerk": 1083.0,
    "breakout": 432.0, "demon_attack": 22825.0, "fishing_derby": 21.6, "frostbite": 904.0, "gopher": 11370.0,
    "ice_hockey": -4.9, "jamesbond": 504.0, "ms_pacman": 2462.0, "qbert": 16431.0, "robotank": 15.5,
    "seaquest": 1230.0, "wizard_of_wor": 6248.0, "zaxxon": 6016.0,
}
