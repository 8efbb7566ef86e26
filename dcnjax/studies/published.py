"""Published scores our tables are set beside: the seed paper's Table 3 (delayed-reward
MuJoCo, φ_DCN and φ_GCN, means of 10 runs, no spread or budget given) and plain-PPO anchors on
Gym's undelayed tasks. They are other people's numbers on other simulators (Gym's MuJoCo v2
models, not Brax's MJX ones): a table labels them as theirs, and sets a run beside an anchor
only at the anchor's own budget."""

from __future__ import annotations

import dataclasses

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
#: Gymnasium's v5 tasks (:mod:`dcnjax.envs.native_mujoco`) are the maintained successors of the
#: Gym v2 tasks the seed ran: its rows stand beside them too, under their names.
SEED_TABLE3.update({v5: SEED_TABLE3[port] for v5, port in {
    "HalfCheetah-v5": "halfcheetah", "Hopper-v5": "hopper", "Walker2d-v5": "walker2d", "Ant-v5": "ant",
    "Swimmer-v5": "swimmer", "Humanoid-v5": "humanoid"}.items()})

@dataclasses.dataclass(frozen=True)
class Anchor:
    """A published score of one task: its mean (± its spread over seeds, where given), the
    budget it was measured at in agent steps (frames = 4 × agent steps on Atari), and where it
    comes from. A run is set beside it only at that budget (:func:`dcnjax.studies.tables.anchor_table`)."""

    mean: float
    spread: float | None
    agent_steps: int
    source: str

    def cell(self) -> str:
        """``mean ± spread`` as the source gives them."""
        show = lambda x: f"{x:.2f}".rstrip("0").rstrip(".")
        return show(self.mean) + (f" ± {show(self.spread)}" if self.spread is not None else "")


#: CleanRL's benchmark page for ``ppo_continuous_action`` (docs/benchmark/ppo_continuous_action.md
#: in vwxyzjn/cleanrl, tag pr-424): plain PPO on Gym's v4 tasks after 1M steps, 3 seeds, mean ± std
#: of the seeds' final episodic returns (the bar issue 16 sets for our undelayed baseline).
_CLEANRL_MUJOCO = "CleanRL ppo_continuous_action, Gym v4, 3 seeds"
CLEANRL_PPO_1M: dict[str, Anchor] = {
    "hopper": Anchor(2382.86, 271.74, 1_000_000, _CLEANRL_MUJOCO),
    "walker2d": Anchor(2287.95, 571.78, 1_000_000, _CLEANRL_MUJOCO),
    "halfcheetah": Anchor(1442.64, 46.03, 1_000_000, _CLEANRL_MUJOCO),
}
#: The same anchors beside Gymnasium's v5 tasks (v4's successors: the same models and rewards but
#: for v5's fixes, so closer than Brax's ports; still another version).
CLEANRL_PPO_1M.update({"Hopper-v5": CLEANRL_PPO_1M["hopper"], "Walker2d-v5": CLEANRL_PPO_1M["walker2d"],
                       "HalfCheetah-v5": CLEANRL_PPO_1M["halfcheetah"]})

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

#: CleanRL's benchmark page for ``ppo_atari_envpool_xla_jax`` (docs/benchmark/
#: ppo_atari_envpool_xla_jax.md in vwxyzjn/cleanrl): plain PPO at 10M agent steps (40M frames,
#: envpool's v5 games with the PPO paper's preprocessing, no sticky actions), 3 seeds, mean ± std
#: of the seeds' average episodic return; by ale-py game id. The bar our PPO must reach at that
#: budget before a shaping gain means anything.
_CLEANRL_ATARI = "CleanRL ppo_atari_envpool_xla_jax, 3 seeds"
CLEANRL_PPO_ATARI_10M: dict[str, Anchor] = {game: Anchor(mean, std, 10_000_000, _CLEANRL_ATARI) for game, (mean, std) in {
    "alien": (1736.39, 68.65), "amidar": (653.53, 44.06), "assault": (6791.74, 420.03), "beam_rider": (2478.44, 336.55),
    "berzerk": (992.88, 196.90), "breakout": (430.09, 8.12), "demon_attack": (29283.83, 7007.31),
    "fishing_derby": (21.21, 6.73), "frostbite": (1137.34, 1192.05), "gopher": (6505.29, 7655.20),
    "ice_hockey": (-4.33, 0.43), "jamesbond": (496.08, 24.60), "ms_pacman": (2345.67, 185.94),
    "qbert": (17246.27, 605.40), "robotank": (14.43, 4.98), "seaquest": (1240.30, 419.36),
    "wizard_of_wor": (6353.58, 116.59), "zaxxon": (3689.67, 2477.25),
}.items()}

#: The PPO paper's Table 6 (Schulman et al. 2017, appendix): PPO's mean final score after 40M frames
#: (10M agent steps), no spread given. Only the games whose rows issue 31 quotes from the paper
#: are carried; the others are left out, not guessed.
_PPO_PAPER = "Schulman et al. 2017, Table 6"
PPO_PAPER_ATARI_40M_FRAMES: dict[str, Anchor] = {game: Anchor(mean, None, 10_000_000, _PPO_PAPER) for game, mean in {
    "ms_pacman": 2096.5, "gopher": 2932.9, "demon_attack": 11378.4, "amidar": 674.6, "fishing_derby": 17.8,
    "breakout": 274.8,
}.items()}
