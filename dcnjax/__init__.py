"""dcnjax: potential-based reward shaping with directed graph convolution networks, in JAX.

The method of Sang et al. (Front. Phys. 2023), φ_DCN, and its undirected baseline φ_GCN
(Klissarov & Precup, NeurIPS 2020). Equation numbers refer to the seed paper; see the README
for the map from equations to functions.

The method is this package's own modules (``graph``, ``pagerank``, ``operators``, ``model``,
``losses``, ``shaping``, with ``validation``; ``episode_graph``, the φ_GCN reference's
per-episode graph, for its recipe; and ``shaper``, the whole shaping step as one object,
:func:`make_shaper`, which the trainer and the wrappers call); on top of it, each importing only those below:
:mod:`dcnjax.envs` (the environments), :mod:`dcnjax.rl` (PPO with the shaping),
:mod:`dcnjax.studies` (the experiments' studies, records and reports) and
:mod:`dcnjax.gymnasium` (the shaping as Gymnasium wrappers). ``tests/test_layout.py`` checks
the direction.

``pip install dcnjax`` installs the method with JAX, Flax, Optax and NumPy, and importing it
imports nothing more; the environments, the trainer, the wrappers' Gymnasium and the studies
need the extras of ``pyproject.toml`` (``dcnjax[mjx]``, ``[mujoco]``, ``[atari]``,
``[gymnasium]``, ``[sb3]``, ``[studies]``, ``[all]``), and say so in one line when used without
(:mod:`dcnjax.extras`).
"""

import importlib as _importlib
import importlib.util as _importlib_util

from dcnjax.graph import (
    TransitionGraph,
    add_transitions,
    adjacency,
    assign_nodes,
    create_graph,
    mean_returns,
    mean_rewards,
    node_features,
    node_labels,
    propagation_weights,
)
from dcnjax.losses import DCNLoss, dcn_loss, propagation_loss, supervised_loss
from dcnjax.model import DCN
from dcnjax.operators import (
    digraph_operator,
    digraph_operator_and_pagerank,
    gcn_operator,
    random_walk,
    random_walk_with_self_loops,
    symmetrized_operator,
    teleport_matrix,
)
from dcnjax.pagerank import PageRankOptions, PageRankResult, pagerank, pagerank_solve
from dcnjax.shaper import Shaper, ShapingState, ShapingStep, Transitions, Variant, make_shaper
from dcnjax.shaping import (
    ShapingConfig,
    fit_network,
    graph_loss,
    graph_operator,
    init_params,
    node_logits,
    node_potentials,
    potential,
    reference_recipe,
    shape,
    shaping_reward,
)

__version__ = "0.1.0"

__all__ = [
    "DCN",
    "DCNLoss",
    "PageRankOptions",
    "PageRankResult",
    "Shaper",
    "ShapingConfig",
    "ShapingState",
    "ShapingStep",
    "TransitionGraph",
    "Transitions",
    "Variant",
    "add_transitions",
    "adjacency",
    "assign_nodes",
    "create_graph",
    "dcn_loss",
    "digraph_operator",
    "digraph_operator_and_pagerank",
    "gcn_operator",
    "fit_network",
    "graph_loss",
    "graph_operator",
    "init_params",
    "make_shaper",
    "mean_returns",
    "mean_rewards",
    "node_features",
    "node_labels",
    "node_logits",
    "node_potentials",
    "pagerank",
    "pagerank_solve",
    "potential",
    "propagation_loss",
    "propagation_weights",
    "random_walk",
    "reference_recipe",
    "random_walk_with_self_loops",
    "shape",
    "shaping_reward",
    "supervised_loss",
    "symmetrized_operator",
    "teleport_matrix",
]


def __getattr__(name: str):
    """``dcnjax.rl``, ``dcnjax.envs``, …: a subpackage or module not imported yet is imported on first use."""
    if not name.startswith("_") and _importlib_util.find_spec(f"{__name__}.{name}") is not None:
        return _importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
