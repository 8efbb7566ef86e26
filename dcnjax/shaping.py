"""The potential Φ and the shaping reward F = γΦ(s') − Φ(s) (SPEC item 7, eqs. 7–9).

The public entry points, ``dcnjax.potential(params, graph, s)`` and
``dcnjax.shape(params, graph, s, s_next)``, run the whole chain: operator of the graph (PageRank
digraph operator for φ_DCN, GCN operator for φ_GCN), the two-layer network of eq. 13 on the
node features, class-1 probability per node, and a look-up at each state's node. All method
choices live in one hashable :class:`ShapingConfig`, so every function here is jit-able with
the config closed over or passed as a static argument.

Computing the operator costs a PageRank and an n×n product per call. A training loop that
shapes many batches with the same parameters should compute :func:`node_potentials` once and
pass it as ``node_phi=`` to :func:`potential` / :func:`shape`, which then cost one node
assignment per state.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

import jax
import jax.numpy as jnp
import optax

from dcnjax import validation
from dcnjax.graph import (
    LABEL_MODES,
    LABEL_SOURCES,
    TransitionGraph,
    adjacency,
    assign_nodes,
    node_features,
    node_labels,
    propagation_weights,
)
from dcnjax.losses import DCNLoss, dcn_loss
from dcnjax.model import DCN
from dcnjax.operators import (
    DIGRAPH_VARIANTS,
    PAGERANK_SOLVERS,
    digraph_operator_and_pagerank,
    gcn_operator,
)
from dcnjax.pagerank import PageRankResult

OPERATORS: tuple[str, ...] = ("dcn", "gcn")
POTENTIALS: tuple[str, ...] = ("beta", "alpha_beta")


@dataclasses.dataclass(frozen=True)
class ShapingConfig:
    """Every choice of the shaping method (hashable, so usable as a static jit argument).

    Attributes:
      operator: ``"dcn"`` (PageRank digraph operator M_d, φ_DCN) or ``"gcn"`` (M_u, φ_GCN).
      mu: PageRank teleport μ (Table 1: 0.01). Only the teleport: the seed's Algorithm 1 also
        writes μ for the advantage mix, which is δ here (see the README).
      variant: ``"self_loops"`` (eq. 11, default) or ``"teleport"`` (eq. 10's P_pr inside M_d).
      solver: PageRank by ``"power"`` iteration (warm-startable) or direct ``"solve"``.
      tol, max_iters: power-iteration tolerance (L1) and cap.
      check_every: power steps per convergence test (see :func:`~dcnjax.pagerank`).
      binary_edges: build operators and Ã from the 0/1 edge pattern instead of counts.
      potential: ``"beta"`` (Φ = φ class 1, the default) or ``"alpha_beta"`` (eq. 9,
        Φ = α·β with α = ξ / max ξ the forward visitation and β the network output).
      eta: weight η of the propagation loss (Table 1's λ: 10).
      hidden, classes: network widths (64 and 2).
      label_source: label each node by its mean return-to-go (``"return"``) or mean reward
        (``"reward"``); see :func:`~dcnjax.graph.node_labels`.
      label_mode: how those values become labels in [0, 1] (``"rank"``, ``"minmax"``,
        ``"positive"``).
      label_prior: visits' worth of shrinkage of each node's value towards the overall mean.
      label_min_visits: visits a node needs to be labelled.
    """

    operator: Literal["dcn", "gcn"] = "dcn"
    mu: float = 0.01
    variant: Literal["self_loops", "teleport"] = "self_loops"
    solver: Literal["power", "solve"] = "power"
    tol: float = 1e-6
    max_iters: int = 10_000
    check_every: int = 8
    binary_edges: bool = False
    potential: Literal["beta", "alpha_beta"] = "beta"
    eta: float = 10.0
    hidden: int = 64
    classes: int = 2
    label_source: Literal["return", "reward"] = "return"
    label_mode: Literal["rank", "minmax", "positive"] = "rank"
    label_prior: float = 10.0
    label_min_visits: float = 10.0

    def __post_init__(self):
        validation.check_choice("operator", self.operator, OPERATORS)
        validation.check_open_unit_interval("mu", self.mu)
        validation.check_choice("variant", self.variant, DIGRAPH_VARIANTS)
        validation.check_choice("solver", self.solver, PAGERANK_SOLVERS)
        validation.check_choice("potential", self.potential, POTENTIALS)
        validation.check_choice("label_source", self.label_source, LABEL_SOURCES)
        validation.check_choice("label_mode", self.label_mode, LABEL_MODES)
        for name in ("label_prior", "label_min_visits"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value >= 0 and value < float("inf")):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        validation.check_positive_int("max_iters", self.max_iters)
        validation.check_positive_int("check_every", self.check_every)
        validation.check_positive_int("hidden", self.hidden)
        if not (isinstance(self.classes, int) and self.classes >= 2):
            raise ValueError(f"classes must be an integer >= 2, got {self.classes!r}")
        if not self.tol > 0:
            raise ValueError(f"tol must be > 0, got {self.tol!r}")
        if not self.eta >= 0:
            raise ValueError(f"eta must be >= 0, got {self.eta!r}")

    @property
    def model(self) -> DCN:
        """The eq.-13 network these settings describe."""
        return DCN(hidden=self.hidden, classes=self.classes)


DEFAULT_CONFIG = ShapingConfig()


def graph_operator(
    graph: TransitionGraph, config: ShapingConfig = DEFAULT_CONFIG, *, init: jax.Array | None = None
) -> tuple[jax.Array, PageRankResult]:
    """The operator M of the configured method on ``graph``, and the visitation it implies.

    φ_DCN: ``(M_d, PageRank result)`` (``init`` warm-starts the power iteration). φ_GCN:
    ``(M_u, r)`` where ``r.pi`` is the stationary distribution of the undirected walk,
    degree / Σ degree, with 0 iterations, so both methods return the same structure.
    """
    A = adjacency(graph, binary=config.binary_edges)
    if config.operator == "dcn":
        return digraph_operator_and_pagerank(
            A,
            config.mu,
            variant=config.variant,
            solver=config.solver,
            tol=config.tol,
            max_iters=config.max_iters,
            check_every=config.check_every,
            init=init,
        )
    degree = jnp.sum(A + A.T, axis=1) + 1.0
    pi = degree / jnp.sum(degree)
    zero = jnp.asarray(0, jnp.int32)
    return gcn_operator(A), PageRankResult(pi=pi, iterations=zero, residual=jnp.zeros((), pi.dtype))


def init_params(key: jax.Array, graph: TransitionGraph, config: ShapingConfig = DEFAULT_CONFIG) -> Any:
    """Fresh parameters of ``config.model`` for graphs shaped like ``graph``."""
    n = graph.num_nodes
    return config.model.init(key, jnp.eye(n, dtype=graph.counts.dtype), node_features(graph))


def node_logits(params, graph: TransitionGraph, operator: jax.Array, config: ShapingConfig = DEFAULT_CONFIG):
    """Eq. 13's logits for every node of ``graph`` under the given operator, ``(n, classes)``."""
    return config.model.apply(params, operator, node_features(graph))


def labels_of(graph: TransitionGraph, config: ShapingConfig = DEFAULT_CONFIG) -> tuple[jax.Array, jax.Array]:
    """The configured labels P(O | S) of ``graph``'s nodes and their mask
    (:func:`~dcnjax.graph.node_labels`)."""
    return node_labels(
        graph, config.label_mode, source=config.label_source, prior=config.label_prior,
        min_visits=config.label_min_visits,
    )


def graph_loss(
    params, graph: TransitionGraph, operator: jax.Array, config: ShapingConfig = DEFAULT_CONFIG
) -> DCNLoss:
    """Eqs. 14–16 on ``graph``: labels from :func:`~dcnjax.graph.node_labels`, Ã from
    :func:`~dcnjax.graph.propagation_weights`, η from the config. Differentiable in ``params``."""
    return _loss(params, operator, _loss_inputs(graph, config), config)


def _loss_inputs(graph: TransitionGraph, config: ShapingConfig):
    """What eqs. 14–16 read from the graph: features X, labels and their mask, Ã."""
    labels, mask = labels_of(graph, config)
    return node_features(graph), labels, mask, propagation_weights(graph, binary=config.binary_edges)


def _loss(params, operator: jax.Array, inputs, config: ShapingConfig) -> DCNLoss:
    features, labels, mask, weights = inputs
    return dcn_loss(config.model.apply(params, operator, features), labels, mask, weights, config.eta)


def fit_network(
    params,
    opt_state,
    optimizer: optax.GradientTransformation,
    graph: TransitionGraph,
    operator: jax.Array,
    steps: int,
    config: ShapingConfig = DEFAULT_CONFIG,
) -> tuple[Any, Any, DCNLoss]:
    """``steps`` steps of ``optimizer`` on :func:`graph_loss` (eqs. 14–16) with the operator
    fixed, in one ``lax.scan`` (Algorithm 1's DCN training on the current graph).

    Returns the new parameters and optimiser state, and the loss parts of the last step.
    The graph's features, labels and Ã are computed once, outside the steps.
    """
    inputs = _loss_inputs(graph, config)

    def loss(p):
        parts = _loss(p, operator, inputs, config)
        return parts.total, parts

    def step(carry, _):
        p, opt = carry
        (_, parts), grads = jax.value_and_grad(loss, has_aux=True)(p)
        updates, opt = optimizer.update(grads, opt, p)
        return (optax.apply_updates(p, updates), opt), parts

    (params, opt_state), parts = jax.lax.scan(step, (params, opt_state), None, length=steps)
    return params, opt_state, jax.tree.map(lambda x: x[-1], parts)


def node_potentials(
    params,
    graph: TransitionGraph,
    config: ShapingConfig = DEFAULT_CONFIG,
    *,
    operator: tuple[jax.Array, PageRankResult] | None = None,
) -> jax.Array:
    """Φ at every node, ``(n,)`` (eqs. 9 and 13).

    ``potential="beta"``: Φ = φ(X)[:, 1] = P(O = 1 | S), the class-1 probability.
    ``potential="alpha_beta"``: Φ = α·β (eq. 9) with α = ξ / max ξ (forward visitation
    scaled to (0, 1]) and β = φ(X)[:, 1].

    ``operator`` may pass a precomputed :func:`graph_operator` result.
    """
    M, visitation = graph_operator(graph, config) if operator is None else operator
    beta = jax.nn.softmax(node_logits(params, graph, M, config), axis=-1)[:, 1]
    if config.potential == "alpha_beta":
        return beta * visitation.pi / jnp.max(visitation.pi)
    return beta


def potential(
    params,
    graph: TransitionGraph,
    s: jax.Array,
    *,
    config: ShapingConfig = DEFAULT_CONFIG,
    node_phi: jax.Array | None = None,
) -> jax.Array:
    """Φ(s) for states ``s`` of shape ``(..., d)``, read at each state's node; returns ``(...)``.

    ``node_phi`` (from :func:`node_potentials`) skips recomputing the network on the graph.
    """
    if node_phi is None:
        node_phi = node_potentials(params, graph, config)
    elif jnp.shape(node_phi) != (graph.num_nodes,):
        raise ValueError(f"node_phi must have shape ({graph.num_nodes},), got {jnp.shape(node_phi)}")
    return node_phi[assign_nodes(graph, s)]


def shaping_reward(phi_s: jax.Array, phi_next: jax.Array, gamma, terminated: jax.Array) -> jax.Array:
    """F(s, s') = γ Φ(s') − Φ(s) with Φ(terminal) = 0 (eq. 8, Ng et al. 1999).

    ``terminated`` marks true terminations only; on a time-limit truncation s' keeps its
    potential, since the episode would have continued.
    """
    return gamma * jnp.where(terminated, 0.0, phi_next) - phi_s


def shape(
    params,
    graph: TransitionGraph,
    s: jax.Array,
    s_next: jax.Array,
    *,
    gamma: float | jax.Array = 0.99,
    terminated: jax.Array | None = None,
    config: ShapingConfig = DEFAULT_CONFIG,
    node_phi: jax.Array | None = None,
) -> jax.Array:
    """Potential-based shaping reward F = γ Φ(s') − Φ(s) (eqs. 7–8) for a batch of transitions.

    Args:
      params: network parameters (from :func:`init_params` or training).
      graph: the transition graph the potential is read on.
      s, s_next: states of shape ``(..., d)``, any leading batch axes; ``s_next`` is the true
        successor (the terminal observation at a termination).
      gamma: discount γ in (0, 1].
      terminated: bool ``(...)``, true where s' is terminal (Φ(s') = 0); ``None`` = no
        termination. Truncated (time-limit) steps must *not* be marked.
      config: the method (operator, μ, potential form, ...).
      node_phi: optional precomputed :func:`node_potentials`.

    Returns:
      F of shape ``(...)``; add it to the reward, R = r + F (eq. 7).
    """
    if jnp.shape(s) != jnp.shape(s_next):
        raise ValueError(f"s and s_next must have the same shape, got {jnp.shape(s)} and {jnp.shape(s_next)}")
    batch = tuple(jnp.shape(s)[:-1])
    if terminated is None:
        terminated = jnp.zeros(batch, bool)
    elif tuple(jnp.shape(terminated)) != batch:
        raise ValueError(f"terminated must have shape {batch} (s without its last axis), got {jnp.shape(terminated)}")
    validation.check_unit_interval("gamma", gamma, closed_low=False)
    if node_phi is None:
        node_phi = node_potentials(params, graph, config)
    phi_s = potential(params, graph, s, config=config, node_phi=node_phi)
    phi_next = potential(params, graph, s_next, config=config, node_phi=node_phi)
    return shaping_reward(phi_s, phi_next, gamma, jnp.asarray(terminated, bool))
