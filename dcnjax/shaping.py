"""The potential Φ and the shaping reward F = γΦ(s') − Φ(s) (docs/method.md §8–§9, eqs. 7–9).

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
    ASSIGNMENTS,
    GRAPH_MODES,
    LABEL_MODES,
    LABEL_SOURCES,
    TransitionGraph,
    adjacency,
    assign_nodes,
    node_features,
    node_labels,
    propagation_weights,
)
from dcnjax.episode_graph import SIGMOID_THRESHOLD
from dcnjax.losses import DCNLoss, dcn_loss
from dcnjax.model import DCN
from dcnjax.operators import DIGRAPH_VARIANTS, digraph_operator_and_pagerank, gcn_operator
from dcnjax.pagerank import PageRankOptions, PageRankResult

OPERATORS: tuple[str, ...] = ("dcn", "gcn")
POTENTIALS: tuple[str, ...] = ("beta", "alpha_beta")
GRAPH_STATISTICS: tuple[str, ...] = ("running", "frozen")
GRAPH_FEATURES: tuple[str, ...] = ("observation", "frame", "embedding", "flattened")
POTENTIAL_CONTROLS: tuple[str, ...] = ("none", "shuffled", "constant")
SHAPING_GRAPH_MODES: tuple[str, ...] = GRAPH_MODES + ("episode",)
SHAPING_LABEL_MODES: tuple[str, ...] = LABEL_MODES + ("payout",)
PROPAGATIONS: tuple[str, ...] = ("normalized", "laplacian")
FIT_SCHEDULES: tuple[str, ...] = ("iteration", "episode")
NETWORK_INITS: tuple[str, ...] = ("lecun", "uniform")
POTENTIAL_OPERATORS: tuple[str, ...] = ("graph", "identity")


@dataclasses.dataclass(frozen=True)
class ShapingConfig:
    """Every choice of the shaping method (hashable, so usable as a static jit argument).

    The first fields define the potential that :func:`shape` and :func:`potential` read; the
    rest say how the graph is built and the DCN fitted (:mod:`dcnjax.shaper`). How an agent uses
    F (the advantage mix δ, A_Φ's form, a second critic, how often the trainer fits) is the
    agent's: :class:`dcnjax.rl.config.TrainConfig`'s. The seed paper's Table 1 sets μ = 0.01
    and η (its λ) = 10.
    """

    operator: Literal["dcn", "gcn"] = "dcn"  # no flag of its own (dcnjax.studies.cli.MARKERS)
    """"dcn": PageRank digraph operator M_d (φ_DCN); "gcn": undirected M_u (φ_GCN). Set by --methods."""
    variant: Literal["self_loops", "teleport"] = "self_loops"
    """M_d's form: eq. 11's self loops, or eq. 10's teleport inside the propagated matrix."""
    pagerank: PageRankOptions = PageRankOptions()
    """How ξ is computed: teleport μ and the solver. (Algorithm 1's other μ, the advantage mix, is
    the trainer's ``TrainConfig.delta``.)"""
    binary_edges: bool = False
    """Build the operator and Ã from the 0/1 edge pattern instead of visit counts."""
    potential: Literal["beta", "alpha_beta"] = "beta"
    """Φ = β, the DCN's class-1 probability; or eq. 9's Φ = α·β with α = ξ / max ξ."""
    eta: float = 10.0
    """Weight η of the propagation loss (eq. 16; Table 1's λ)."""
    propagation: Literal["normalized", "laplacian"] = "normalized"
    """ℓ_prop: eq. 16 over the counts normalised to sum 1 (normalized), or the reference's
    unnormalised φ₁ᵀ(D − A)φ₁ of the class-1 probability over the chain (laplacian, a sum over
    edges; graph_mode="episode" only)."""
    hidden: int = 64
    """Hidden width of the two-layer DCN (eq. 13)."""
    network_bias: bool = False
    """Biases in the network's two layers (eq. 13 has none; the reference's pygcn GCN has them)."""
    network_init: Literal["lecun", "uniform"] = "lecun"
    """Initial weights: lecun normal with zero biases, or pygcn's U(±1/√width) for both."""
    potential_operator: Literal["graph", "identity"] = "graph"
    """Φ read through the graph's operator (graph), or through the identity adjacency, the
    network as an MLP on a state's features (identity: the reference's Φ = exp(GCN(H, I))[:, 1];
    graph_mode="episode" only)."""
    classes: int = 2
    """Output classes of the DCN (Φ reads class 1)."""
    label_source: Literal["return", "reward"] = "return"
    """Label each node by its mean return-to-go or its mean reward (dcnjax.graph.node_labels)."""
    label_mode: Literal["rank", "minmax", "positive", "payout"] = "rank"
    """How the nodes' values become labels in [0, 1]; payout (graph_mode="episode" only): the
    reference's, node 0 class 0 and every paying or last node class 1 where its payout ≥
    payout_threshold (dcnjax.episode_graph.payout_labels)."""
    payout_threshold: float = SIGMOID_THRESHOLD
    """label_mode="payout": a payout's class is 1 from this on (8.31777: where the reference's
    long(sigmoid(2r)) turns 1 in float32)."""
    label_prior: float = 10.0
    """Visits' worth of shrinkage of each node's value towards the overall mean."""
    label_min_visits: float = 10.0
    """Visits a node needs to be labelled."""
    graph_nodes: int = 256
    """Nodes of the transition graph (a power of two for simhash)."""
    graph_mode: Literal["abstract", "trajectory", "episode"] = "abstract"
    """Nodes are cells of state space (abstract), the batch's own states (trajectory), or the
    steps of each env's current episode, a chain rebuilt every episode (episode: the φ_GCN
    reference's graph, dcnjax.episode_graph; its features are not normalised again)."""
    graph_assignment: Literal["simhash", "centroids"] = "simhash"
    """How a state finds its node in abstract mode: random-projection signs or nearest centroid."""
    graph_decay: float = 1.0
    """Per-iteration decay of the graph's counts (1: none)."""
    graph_features: Literal["observation", "frame", "embedding", "flattened"] = "observation"
    """What a state is to the graph: its observation (normalised as the policy sees it), or for
    pixels the newest frame average-pooled to graph_frame_size² cells, or the policy's embedding
    (the CNN trunk's features, as φ_GCN's reference), or the observation flattened (MinAtar's
    10×10 grids of channels); frame, embedding and flattened features are normalised by running
    statistics of their own (graph_statistics applies)."""
    graph_frame_size: int = 12
    """Side of the pooled frame (graph_features="frame"); it must divide the frame's side (84)."""
    graph_statistics: Literal["running", "frozen"] = "frozen"
    """Normalise the graph's states by running statistics (the policy's, or with graph_features frame/embedding their own), or by a copy frozen after graph_freeze_iteration (then an observation or frame keeps its node; an embedding still moves as the policy learns)."""
    graph_freeze_iteration: int = 10
    """Iteration after which "frozen" statistics stop following the policy's."""
    fit_schedule: Literal["iteration", "episode"] = "iteration"
    """Fit the network dcn_steps steps at the iterations its caller names (iteration: the
    trainer's every ``TrainConfig.dcn_every``), or one step on each episode's chain as it ends
    (episode: graph_mode="episode" only, the reference's)."""
    dcn_steps: int = 20
    """Adam steps per DCN fit (fit_schedule="iteration")."""
    dcn_learning_rate: float = 3e-3
    """Adam step size of the DCN fit."""
    label_lambda: float = 1.0
    """λ of the λ-return that labels a node's return-to-go (1: the window's discounted return, bootstrapped)."""
    scale: float = 1.0
    """Multiplies F before it enters the shaped advantage."""
    potential_control: Literal["none", "shuffled", "constant"] = "none"
    """Negative control: shape with Φ permuted across nodes once per run, or with its mean everywhere
    (with the trainer's shaped_advantage="monte_carlo" a constant Φ leaves the mix of A with the normalised
    Monte-Carlo return: the reference recipe's control)."""

    def __post_init__(self):
        if validation.is_deferred():
            return
        validation.check_choice("operator", self.operator, OPERATORS)
        validation.check_choice("variant", self.variant, DIGRAPH_VARIANTS)
        validation.check_choice("potential", self.potential, POTENTIALS)
        validation.check_choice("label_source", self.label_source, LABEL_SOURCES)
        validation.check_choice("label_mode", self.label_mode, SHAPING_LABEL_MODES)
        validation.check_choice("graph_mode", self.graph_mode, SHAPING_GRAPH_MODES)
        validation.check_choice("propagation", self.propagation, PROPAGATIONS)
        validation.check_choice("fit_schedule", self.fit_schedule, FIT_SCHEDULES)
        validation.check_choice("network_init", self.network_init, NETWORK_INITS)
        validation.check_choice("potential_operator", self.potential_operator, POTENTIAL_OPERATORS)
        validation.check_choice("graph_assignment", self.graph_assignment, ASSIGNMENTS)
        validation.check_choice("graph_statistics", self.graph_statistics, GRAPH_STATISTICS)
        validation.check_choice("graph_features", self.graph_features, GRAPH_FEATURES)
        validation.check_choice("potential_control", self.potential_control, POTENTIAL_CONTROLS)
        if not isinstance(self.pagerank, PageRankOptions):
            raise ValueError(f"pagerank must be a PageRankOptions, got {self.pagerank!r}")
        for name in ("label_prior", "label_min_visits"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value >= 0 and value < float("inf")):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        for name in ("hidden", "graph_nodes", "graph_frame_size", "dcn_steps"):
            validation.check_positive_int(name, getattr(self, name))
        if not (isinstance(self.classes, int) and self.classes >= 2):
            raise ValueError(f"classes must be an integer >= 2, got {self.classes!r}")
        if not self.eta >= 0:
            raise ValueError(f"eta must be >= 0, got {self.eta!r}")
        if not (isinstance(self.dcn_learning_rate, (int, float)) and 0 < self.dcn_learning_rate < float("inf")):
            raise ValueError(f"dcn_learning_rate must be a positive number, got {self.dcn_learning_rate!r}")
        if not (isinstance(self.scale, (int, float)) and 0 <= self.scale < float("inf")):
            raise ValueError(f"scale must be >= 0, got {self.scale!r}")
        if not (isinstance(self.graph_freeze_iteration, int) and self.graph_freeze_iteration >= 0):
            raise ValueError(f"graph_freeze_iteration must be an integer >= 0, got {self.graph_freeze_iteration!r}")
        validation.check_unit_interval("label_lambda", self.label_lambda)
        validation.check_unit_interval("graph_decay", self.graph_decay, closed_low=False)
        if not (isinstance(self.payout_threshold, (int, float)) and abs(self.payout_threshold) < float("inf")):
            raise ValueError(f"payout_threshold must be a finite number, got {self.payout_threshold!r}")
        episode = self.graph_mode == "episode"
        needs_episode = {"label_mode": ("payout", self.label_mode), "propagation": ("laplacian", self.propagation),
                         "fit_schedule": ("episode", self.fit_schedule),
                         "potential_operator": ("identity", self.potential_operator)}
        for name, (value, got) in needs_episode.items():
            if episode != (got == value):
                raise ValueError(
                    f"graph_mode='episode' and {name}={value!r} go together (the reference recipe, "
                    f"dcnjax.shaping.reference_recipe), got graph_mode={self.graph_mode!r}, {name}={got!r}")
        if episode and self.potential_control == "shuffled":
            raise ValueError("potential_control='shuffled' needs a graph of fixed nodes; with graph_mode='episode' "
                             "use 'constant' (the Monte-Carlo-mix control)")
        if self.graph_mode == "abstract" and self.graph_assignment == "simhash" and self.graph_nodes & (self.graph_nodes - 1):
            raise ValueError(f"graph_assignment='simhash' needs graph_nodes to be a power of two, got {self.graph_nodes}")

    @property
    def model(self) -> DCN:
        """The eq.-13 network these settings describe."""
        return DCN(hidden=self.hidden, classes=self.classes, use_bias=self.network_bias, weight_init=self.network_init)

    @property
    def recipe(self) -> str:
        """``"reference"`` for the φ_GCN reference's graph and training (graph_mode="episode",
        :func:`reference_recipe`), else ``"ours"``."""
        return "reference" if self.graph_mode == "episode" else "ours"


def reference_recipe(**overrides) -> ShapingConfig:
    """The φ_GCN reference's shaping (github:mklissa/phi_gcn at 7666abe; docs/method.md §14) as
    named options, each a field of its own: the per-episode chain graph of the actor's hidden
    features (graph_mode="episode", graph_features="embedding"), the payout labels with their
    sigmoid threshold, the unnormalised ℓ_prop (η = 10), a two-layer GCN of 64 hidden units with
    biases and pygcn's initialisation, one Adam step (lr 1e-3) per finished episode, and Φ
    through the identity adjacency. ``operator`` "dcn" (the default, as everywhere) is
    φ_DCN-ref, eq. 11's operator on the directed chain; "gcn" φ_GCN-ref, D̃⁻¹(A + I) on the
    undirected chain.

    How the reference's PPO uses F (A_comb mixed with A at its α) is the trainer's:
    :func:`dcnjax.rl.config.with_reference_recipe` sets both."""
    settings = dict(
        operator="dcn", graph_mode="episode", graph_features="embedding", label_mode="payout",
        payout_threshold=SIGMOID_THRESHOLD, propagation="laplacian", eta=10.0, hidden=64, network_bias=True,
        network_init="uniform", fit_schedule="episode", dcn_learning_rate=1e-3, potential_operator="identity",
    )
    return ShapingConfig(**{**settings, **overrides})


DEFAULT_CONFIG = ShapingConfig()


def dcn_optimizer(config: ShapingConfig = DEFAULT_CONFIG) -> optax.GradientTransformation:
    """The DCN's optimiser: Adam at ``config.dcn_learning_rate`` (Algorithm 1, line 7)."""
    return optax.adam(config.dcn_learning_rate)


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
        return digraph_operator_and_pagerank(A, config.pagerank, variant=config.variant, init=init)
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
