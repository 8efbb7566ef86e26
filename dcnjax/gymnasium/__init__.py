"""φ_DCN shaping for any Gymnasium environment, on top of the method's shaping step
(:mod:`dcnjax.shaper`; docs/gymnasium.md).

- :mod:`dcnjax.gymnasium.wrappers`: :class:`DCNShaping`, :class:`VectorDCNShaping`,
  :class:`DelayedReward` and the graph they share (:class:`GraphShaper`); their names are
  importable from here;
- :mod:`dcnjax.gymnasium.sb3`: :class:`SB3VecDCNShaping` for a Stable-Baselines3 ``VecEnv``,
  imported on first use (Stable-Baselines3 is needed only for it).

A MuJoCo study's final policies played on Gymnasium's MuJoCo v5 environments are a study's
(:mod:`dcnjax.studies.gymnasium_mujoco`, ``experiments/evaluate_gymnasium.py``).
"""

from dcnjax import extras

extras.require("gymnasium", "dcnjax.gymnasium (the Gymnasium wrappers)", "gymnasium")

from dcnjax.gymnasium.wrappers import (  # noqa: E402
    DCNShaping,
    DelayedReward,
    GraphShaper,
    HostPotential,
    VectorDCNShaping,
    potentials,
    refit,
)

__all__ = [
    "DCNShaping",
    "DelayedReward",
    "GraphShaper",
    "HostPotential",
    "SB3VecDCNShaping",
    "VectorDCNShaping",
    "potentials",
    "refit",
]


def __getattr__(name: str):
    """:class:`dcnjax.gymnasium.sb3.SB3VecDCNShaping`, imported on first use (Stable-Baselines3
    is needed only for it)."""
    if name == "SB3VecDCNShaping":
        from dcnjax.gymnasium.sb3 import SB3VecDCNShaping

        return SB3VecDCNShaping
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
