"""The shaping step as one object: ``init`` and ``update``, in optax's shape (Algorithm 1, lines 4–8).

:func:`make_shaper` gives a :class:`Shaper` for a :class:`~dcnjax.shaping.ShapingConfig`; both
of its functions are pure, jit- and vmap-able, with fixed shapes::

    shaper = make_shaper(config, gamma=0.99)
    state = shaper.init(k_graph, k_dcn, statistics)           # empty G, fresh network, Φ = 0
    step = shaper.update(state, Transitions(s, s_next, ...), iteration)
    step.state, step.F, step.stats, step.ok                 # the next state, F, diagnostics, health

One update is the whole shaping of one batch of transitions, in the order of Algorithm 1, for
either recipe (``config.graph_mode``):

- **the transition graph** (ours, docs/method.md §1–§9): the batch's transitions, rewards and
  returns-to-go into the persistent graph G (line 4); PageRank, warm-started, and the operator
  of G (eq. 11 for φ_DCN, D̃^{-1/2} Ã D̃^{-1/2} for φ_GCN); ``dcn_steps`` Adam steps on eqs. 14–16
  when ``fit_due(iteration)`` (line 7); Φ at every node (eq. 9), its control
  (``potential_control``), and F = γΦ(s') − Φ(s) (eq. 8) for the batch;
- **the episode graph** (the φ_GCN reference's, ``graph_mode="episode"``,
  :mod:`dcnjax.episode_graph`): one network step on each episode's chain as it ends, then Φ of
  the batch's states through the identity adjacency, and F.

The states are given as the graph sees them (``Transitions.s``: normalised observations, or
features): normalising them is the caller's (:func:`graph_statistics` chooses the statistics).
A :class:`Variant` carries what a run of a shared program decides as data (φ_DCN's operator or
φ_GCN's, a constant Φ). Every update reports its diagnostics (:mod:`dcnjax.diagnostics`) and
the health of each stage (``ok``: finite and converged), so a caller can discard a bad update
whole. The trainer (:mod:`dcnjax.rl.trainer`) and the Gymnasium and SB3
wrappers (:mod:`dcnjax.gymnasium`) shape through this object alone.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import struct

from dcnjax import diagnostics, episode_graph, graph as graph_lib, shaping as shaping_lib, validation
from dcnjax.shaping import ShapingConfig

Metrics = dict[str, jax.Array]

#: The floor of a graph feature's std, and the clip of its normalised value (graph_features
#: "frame" or "embedding": pooled pixels in [0, 1], 1/100 is 2.5 grey levels).
FEATURE_STD_MIN, FEATURE_CLIP = 1e-2, 10.0


@struct.dataclass
class ShapingState:
    """The shaping's state: graph G (or the episodes' buffers), the DCN and its optimiser, Φ."""

    graph: graph_lib.TransitionGraph | episode_graph.EpisodeBuffer  # the latter with graph_mode="episode"
    params: Any
    opt_state: Any
    pagerank_pi: jax.Array  # last ξ, the next PageRank's warm start
    node_phi: jax.Array  # Φ at every node (the one that shapes: after potential_control)
    graph_statistics: Any  # the (Brax running) statistics that normalise the graph's states
    phi_permutation: jax.Array  # potential_control="shuffled": node i shapes with Φ[perm[i]]


class Transitions(NamedTuple):
    """A batch of transitions as the graph sees them, time-major ``(T, E, ...)``."""

    s: jax.Array  # states (normalised observations or features), (T, E, d)
    s_next: jax.Array  # true successors
    reward: jax.Array  # the reward learnt from (T, E)
    done: jax.Array  # episode ends (terminations and truncations)
    terminated: jax.Array  # true terminations (> 0; Φ(terminal) = 0)
    returns: jax.Array | None = None  # the labels' return-to-go (transition graph)
    weight: jax.Array | None = None  # 0 leaves a transition out (a reset step); None: all in


class Variant(NamedTuple):
    """What a run of a shared program decides as data (:mod:`dcnjax.rl.arms`): φ_DCN's operator
    (else φ_GCN's), a constant Φ (where ``potential_control="constant"``), and whether the run
    shapes at all (a plain-PPO run of a shared program does not: its stages' health is then not
    the run's, and reads ok). Python bools for a program of one method."""

    dcn: jax.Array | bool = True
    constant_potential: jax.Array | bool | None = None  # None: the config's (potential_control="constant")
    shaped: jax.Array | bool = True


def _for_shaped_runs(ok: dict[str, jax.Array], variant: Variant) -> dict[str, jax.Array]:
    """The health flags as a run of the variant sees them: always ok for a run that does not shape."""
    if isinstance(variant.shaped, bool):
        return ok if variant.shaped else {name: jnp.asarray(True) for name in ok}
    return {name: flag | ~variant.shaped for name, flag in ok.items()}


class ShapingStep(NamedTuple):
    """What one update gives: the new state, F for the batch, Φ(s) and Φ(s') as they shape,
    the diagnostics, and each stage's health flag (:data:`dcnjax.rl.health.QUANTITIES`' names)."""

    state: ShapingState
    F: jax.Array
    potentials: tuple[jax.Array, jax.Array]
    stats: Metrics
    ok: dict[str, jax.Array]


class Shaper(NamedTuple):
    """``init(k_graph, k_dcn, statistics, feature_size=None) -> ShapingState`` and
    ``update(state, transitions, iteration, variant=Variant()) -> ShapingStep`` (see the module
    docstring)."""

    init: Callable[..., ShapingState]
    update: Callable[..., ShapingStep]
    config: ShapingConfig


# ---- pure pieces ---------------------------------------------------------------------------------
def graph_statistics(config: ShapingConfig, state: ShapingState, normalizer, iteration):
    """The statistics that normalise the graph's states this iteration: the policy's, or a
    copy of them frozen after ``graph_freeze_iteration`` (``graph_statistics="frozen"``)."""
    if config.graph_statistics == "running":
        return normalizer
    follow = iteration <= config.graph_freeze_iteration
    return jax.tree.map(lambda new, old: jnp.where(follow, new, old), normalizer, state.graph_statistics)


def controlled_potential(config: ShapingConfig, state: ShapingState, node_phi: jax.Array,
                         constant: jax.Array | bool | None = None) -> jax.Array:
    """Φ as it shapes: the DCN's, or a negative control of it (``potential_control``).
    ``constant``: whether Φ is constant, where not the config but the run says
    (:func:`constant_of`); default: the config's ``potential_control == "constant"``."""
    if config.potential_control == "shuffled":
        return node_phi[state.phi_permutation]
    if constant is None:
        constant = config.potential_control == "constant"
    return constant_if(constant, node_phi, jnp.mean(node_phi))


def constant_of(config: ShapingConfig, variant: Variant) -> jax.Array | bool:
    """Whether a run shapes with a constant Φ: its variant's say in a program whose config allows
    one (``potential_control="constant"``: the run's own config, or the template of a shared
    program holding such a run), else a static no, so that a program without one compiles as
    it did before runs carried it."""
    if config.potential_control != "constant":
        return False
    return True if variant.constant_potential is None else variant.constant_potential


def constant_if(constant, phi: jax.Array, level: jax.Array) -> jax.Array:
    """``level`` everywhere in place of ``phi`` where ``constant`` (a Python bool, or a traced
    one: a shared program's run), else ``phi`` unchanged."""
    if isinstance(constant, bool):
        return jnp.full_like(phi, level) if constant else phi
    return jnp.where(constant, jnp.full_like(phi, level), phi)


def shaping_statistics(config: ShapingConfig, graph, node_phi, nodes, parts, pr) -> Metrics:
    """The transition graph's per-update metrics and diagnostics (:mod:`dcnjax.diagnostics`)."""
    labels, labelled = shaping_lib.labels_of(graph, config)
    n = graph.num_nodes
    return {
        "dcn_loss": parts.total, "dcn_supervised": parts.supervised, "dcn_propagation": parts.propagation,
        "pagerank_iterations": pr.iterations.astype(jnp.float32), "pagerank_residual": pr.residual,
        "potential_mean": jnp.mean(node_phi), "potential_std": jnp.std(node_phi),
        "visited_node_fraction": jnp.mean(jnp.zeros((n,)).at[nodes.reshape(-1)].set(1.0)),
        "labelled_node_fraction": jnp.mean(labelled.astype(jnp.float32)),
        "label_entropy": diagnostics.mean_label_entropy(labels, labelled),
        "potential_return_spearman": diagnostics.spearman(
            node_phi, graph_lib.mean_returns(graph), graph_lib.labelled_nodes(graph, "return", config.label_min_visits),
        ),
    }


def pick(variant: Variant, operators: tuple[str, ...], results: dict):
    """The result of the run's operator among ``results`` (one per entry of ``operators``)."""
    if len(results) == 1:
        return results[operators[0]]
    return jax.tree.map(lambda d, g: jnp.where(variant.dcn, d, g), results["dcn"], results["gcn"])


# ---- the object ------------------------------------------------------------------------------------
def make_shaper(
    config: ShapingConfig,
    *,
    gamma: float,
    operators: tuple[str, ...] | None = None,
    fit_due: Callable[[jax.Array], jax.Array | bool] | None = None,
    optimizer: optax.GradientTransformation | None = None,
    num_envs: int = 1,
    episode_length: int = 1000,
    potential_scale: Callable[[graph_lib.TransitionGraph], jax.Array] | None = None,
) -> Shaper:
    """The shaping step of ``config`` (see the module docstring).

    Args:
      config: the method.
      gamma: the discount of F = γΦ(s') − Φ(s).
      operators: the operators the runs of the program use (default: the config's own); with
        both ``"dcn"`` and ``"gcn"`` each update computes both and each run's
        :class:`Variant` picks its own.
      fit_due: ``iteration -> bool``, whether an update fits the network (transition graph;
        default: every update); between fits the loss reported is the current network's.
      optimizer: the network's (default :func:`dcnjax.shaping.dcn_optimizer`).
      num_envs, episode_length: the episode graph's buffers (one per env, ``episode_length``
        slots).
      potential_scale: ``graph -> scale`` multiplying the network's Φ before its control
        (transition graph; default: none).
    """
    operators = tuple(operators) if operators is not None else (config.operator,)
    if not operators or set(operators) - {"dcn", "gcn"}:
        raise ValueError(f"operators must name 'dcn' and/or 'gcn', got {operators!r}")
    optimizer = optimizer if optimizer is not None else shaping_lib.dcn_optimizer(config)
    fit_due = fit_due if fit_due is not None else (lambda iteration: True)
    if config.graph_mode == "episode":
        return Shaper(*_episode_steps(config, gamma, operators, optimizer, num_envs, episode_length), config=config)
    return Shaper(*_transition_steps(config, gamma, operators, optimizer, fit_due, potential_scale), config=config)


def _transition_steps(config, gamma, operators, optimizer, fit_due, potential_scale):
    def init(k_graph, k_dcn, statistics, feature_size=None) -> ShapingState:
        """An empty graph G over states of ``feature_size`` (default: the size of the Brax running
        ``statistics`` that normalise them, kept in the state; any pytree, or None, where the
        caller normalises), a fresh DCN and its optimiser state, Φ = 0, and the negative
        control's permutation of the nodes."""
        k_graph, k_perm = jax.random.split(k_graph)
        size = statistics.mean.shape[-1] if feature_size is None else feature_size
        graph = graph_lib.create_graph(
            config.graph_nodes, size, key=k_graph, mode=config.graph_mode,
            assignment=config.graph_assignment, decay=config.graph_decay,
        )
        dcn_params = shaping_lib.init_params(k_dcn, graph, config)
        n = config.graph_nodes
        return ShapingState(
            graph=graph, params=dcn_params, opt_state=optimizer.init(dcn_params),
            pagerank_pi=jnp.full((n,), 1.0 / n, jnp.float32), node_phi=jnp.zeros((n,)),
            graph_statistics=statistics, phi_permutation=jax.random.permutation(k_perm, n).astype(jnp.int32),
        )

    def operator_of(state: ShapingState, variant: Variant):
        """The operator of the run's method, its visitation, and the next PageRank's warm start
        (φ_DCN's ξ, also in a φ_GCN run of a shared program, whose own "PageRank" is the degree walk's)."""
        results = {op: shaping_lib.graph_operator(state.graph, dataclasses.replace(config, operator=op),
                                                  init=state.pagerank_pi) for op in operators}
        warm = results["dcn"][1].pi if "dcn" in results else state.pagerank_pi
        return (*pick(variant, operators, results), warm)

    def fit(state: ShapingState, operator, iteration):
        def fitted(st):
            params, opt_state, parts = shaping_lib.fit_network(
                st.params, st.opt_state, optimizer, st.graph, operator, config.dcn_steps, config)
            return st.replace(params=params, opt_state=opt_state), parts

        def kept(st):
            return st, shaping_lib.graph_loss(st.params, st.graph, operator, config)

        due = fit_due(iteration)
        if isinstance(due, bool):
            return fitted(state) if due else kept(state)
        return jax.lax.cond(due, fitted, kept, state)

    def update(state: ShapingState, batch: Transitions, iteration, variant: Variant = Variant()) -> ShapingStep:
        with jax.named_scope("graph_sums"):
            extra = () if batch.weight is None else (batch.weight,)
            graph = graph_lib.add_transitions(state.graph, batch.s, batch.s_next, batch.reward, batch.done,
                                              batch.returns, *extra)
            state = state.replace(graph=graph)
        with jax.named_scope("operator"):
            operator, pr, warm_start = operator_of(state, variant)
        with jax.named_scope("dcn_fit"):
            state, parts = fit(state, operator, iteration)
        with jax.named_scope("potentials"):
            graph = state.graph
            beta = shaping_lib.node_potentials(state.params, graph, config, operator=(operator, pr))
            if potential_scale is not None:
                beta = potential_scale(graph) * beta
            node_phi = controlled_potential(config, state, beta, constant_of(config, variant))
            nodes, next_nodes = graph_lib.assign_nodes(graph, batch.s), graph_lib.assign_nodes(graph, batch.s_next)
            phi, phi_next = node_phi[nodes], node_phi[next_nodes]
            F = config.scale * shaping_lib.shaping_reward(phi, phi_next, gamma, batch.terminated > 0)
        state = state.replace(pagerank_pi=warm_start, node_phi=node_phi)
        # φ_GCN's "PageRank" is the degree distribution, with residual 0.
        converged = pr.residual <= config.pagerank.tol if config.pagerank.solver == "power" else True
        ok = {
            "PageRank residual": validation.all_finite(pr) & converged,
            "DCN loss": validation.all_finite(parts),
            "DCN parameters": validation.all_finite(state.params, state.opt_state),
            "potentials": validation.all_finite(node_phi, F),
        }
        ok = _for_shaped_runs(ok, variant)
        if batch.weight is not None:  # a left-out transition's node is not visited
            kept_ = (batch.weight > 0).reshape(-1)
            flat = nodes.reshape(-1)
            nodes = jnp.where(kept_, flat, flat[jnp.argmax(kept_)])
        return ShapingStep(state=state, F=F, potentials=(phi, phi_next),
                           stats=shaping_statistics(config, graph, node_phi, nodes, parts, pr), ok=ok)

    return init, update


def _episode_steps(config, gamma, operators, optimizer, num_envs, capacity):
    def init(k_graph, k_dcn, statistics, feature_size=None) -> ShapingState:
        """Empty episode buffers of ``episode_length`` slots and a fresh network (the transition
        graph's fields are unused)."""
        dcn_params = config.model.init(k_dcn, episode_graph.identity(capacity), jnp.zeros((capacity, feature_size)))
        one = jnp.zeros((1,))
        return ShapingState(
            graph=episode_graph.empty_buffer(num_envs, capacity, feature_size), params=dcn_params,
            opt_state=optimizer.init(dcn_params), pagerank_pi=one, node_phi=one, graph_statistics=statistics,
            phi_permutation=jnp.zeros((1,), jnp.int32),
        )

    def update(state: ShapingState, batch: Transitions, iteration=None, variant: Variant = Variant()) -> ShapingStep:
        """One step of the network on each episode's chain as it ends (φ_DCN: eq. 11's operator on
        the directed chain; φ_GCN: D̃⁻¹(A + I) on the undirected one), then Φ of the batch's states
        through the identity adjacency with the newest network, and F = γΦ(s') − Φ(s)."""
        mu = config.pagerank.mu

        def chain(length, n):
            return pick(variant, operators, {op: episode_graph.chain_operator(op, length, n, mu) for op in operators})

        x, x_next = batch.s, batch.s_next
        with jax.named_scope("dcn_fit"):
            dcn_params, opt_state, buffer, fits = episode_graph.fit_episodes(
                state.params, state.opt_state, optimizer, config.model.apply, state.graph, x, batch.reward,
                batch.done, chain, config.eta, config.payout_threshold,
            )
        with jax.named_scope("potentials"):
            def potential_of(h):
                flat = h.reshape((-1, h.shape[-1]))
                logits = config.model.apply(dcn_params, episode_graph.identity(flat.shape[0]), flat)
                return jax.nn.softmax(logits, axis=-1)[:, 1].reshape(h.shape[:-1])

            own_phi, own_next = potential_of(x), potential_of(x_next)
            constant, level = constant_of(config, variant), jnp.mean(own_phi)  # a constant Φ's level
            phi, phi_next = constant_if(constant, own_phi, level), constant_if(constant, own_next, level)
            F = config.scale * shaping_lib.shaping_reward(phi, phi_next, gamma, batch.terminated > 0)
        state = state.replace(graph=buffer, params=dcn_params, opt_state=opt_state)
        ok = {
            "DCN loss": validation.all_finite(fits.loss),
            "DCN parameters": validation.all_finite(state.params, state.opt_state),
            "potentials": validation.all_finite(phi, F),
        }
        ok = _for_shaped_runs(ok, variant)
        count = jnp.maximum(fits.count, 1)
        zero = jnp.zeros(())
        stats = {
            "dcn_loss": fits.loss.total, "dcn_supervised": fits.supervised_sum / count,
            "dcn_propagation": fits.loss.propagation, "pagerank_iterations": zero, "pagerank_residual": zero,
            "potential_mean": jnp.mean(own_phi), "potential_std": jnp.std(own_phi),
            "visited_node_fraction": zero, "labelled_node_fraction": fits.labelled / jnp.maximum(fits.nodes, 1.0),
            "label_entropy": zero,  # hard 0/1 labels: the cross-entropy's floor is 0
            "class1_share": fits.class1 / jnp.maximum(fits.labelled, 1.0),
            "episode_fits": fits.count.astype(jnp.float32),
            "potential_return_spearman": zero,  # the trainer's, from A_comb
        }
        return ShapingStep(state=state, F=F, potentials=(phi, phi_next), stats=stats, ok=ok)

    return init, update

