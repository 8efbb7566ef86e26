"""The φ_GCN reference's graph: one chain per episode, fitted once when the episode ends.

Klissarov & Precup's code (github:mklissa/phi_gcn at 7666abe, ``control/main.py:172-187``,
``pygcn/train.py``; docs/method.md §14) builds, for each environment, a graph of the current
episode: one node per time step, the undirected chain t – t+1, no edge across an episode's end,
the actor's hidden activations as node features. When the episode ends the GCN takes one Adam
step on it, and the graph is dropped. This module is that graph as a masked fixed-size buffer,
so that it fits one jit-compiled program:

- :class:`EpisodeBuffer` holds each env's unfinished episode, right-aligned in ``capacity``
  slots (an episode can span rollouts);
- :class:`Tridiagonal` is a chain's operator (three diagonals), applied in O(n) instead of as
  an n×n matrix; :func:`chain_gcn_operator` is the reference's D̃⁻¹(A + I) on the undirected
  chain, :func:`chain_digraph_operator` eq. 11's PageRank digraph operator on the *directed*
  chain t → t+1 (φ_DCN in this recipe; ξ in closed form, :func:`chain_pagerank`);
- :func:`payout_labels` the reference's labels, :func:`episode_loss` its loss (NLL on the
  labelled nodes + η φ₁ᵀ(D − A)φ₁), :func:`fit_episodes` one optimiser step per episode that
  a batch finishes, in the order they finish.

Everything is pure and jit-able, and works under ``jax.vmap`` over runs.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
import optax
from flax import struct

from dcnjax.losses import DCNLoss

#: ``long(sigmoid(2r))`` is 1 in float32 from this payout on (torch 2.13 CPU: sigmoid(2 · 8.31776)
#: = 0.99999988, sigmoid(2 · 8.31777) = 1.0): the reference's class-1 threshold.
SIGMOID_THRESHOLD = 8.31777


@struct.dataclass
class EpisodeBuffer:
    """Each env's unfinished episode: its nodes' features and payouts in the last ``length``
    of ``capacity`` slots (older slots are stale and masked).

    Attributes:
      features: ``(num_envs, capacity, feature_size)`` node features (the state of each step).
      rewards: ``(num_envs, capacity)`` the (delayed) reward paid at each step.
      length: ``(num_envs,)`` int32, the episode's steps so far.
    """

    features: jax.Array
    rewards: jax.Array
    length: jax.Array

    @property
    def capacity(self) -> int:
        return self.features.shape[1]


def empty_buffer(num_envs: int, capacity: int, feature_size: int) -> EpisodeBuffer:
    """Buffers of ``capacity`` slots (the longest episode) with no episode begun."""
    return EpisodeBuffer(
        features=jnp.zeros((num_envs, capacity, feature_size), jnp.float32),
        rewards=jnp.zeros((num_envs, capacity), jnp.float32),
        length=jnp.zeros((num_envs,), jnp.int32),
    )


@struct.dataclass
class Tridiagonal:
    """An n×n matrix with three diagonals: ``(M x)_t = lower_t x_{t−1} + diag_t x_t + upper_t x_{t+1}``.
    ``operator @ x`` multiplies ``(n, c)`` features, as a dense operator would (:class:`~dcnjax.model.DCN`
    takes either)."""

    lower: jax.Array  # M[t, t − 1]; lower[0] unused
    diag: jax.Array
    upper: jax.Array  # M[t, t + 1]; upper[n − 1] unused

    @property
    def shape(self) -> tuple[int, int]:
        n = self.diag.shape[-1]
        return (n, n)

    ndim = 2

    def __matmul__(self, x: jax.Array) -> jax.Array:
        zero = jnp.zeros_like(x[:1])
        previous = jnp.concatenate([zero, x[:-1]])
        following = jnp.concatenate([x[1:], zero])
        return self.diag[:, None] * x + self.lower[:, None] * previous + self.upper[:, None] * following

    def dense(self) -> jax.Array:
        """The matrix itself, ``(n, n)`` (for tests and inspection)."""
        return jnp.diag(self.diag) + jnp.diag(self.lower[1:], -1) + jnp.diag(self.upper[:-1], 1)


def identity(n: int) -> Tridiagonal:
    """I as a :class:`Tridiagonal`: the reference reads Φ through it (``potential_operator="identity"``)."""
    return Tridiagonal(lower=jnp.zeros((n,)), diag=jnp.ones((n,)), upper=jnp.zeros((n,)))


def _chain_edges(length, n: int):
    t = jnp.arange(n)
    valid = t < length
    return t, valid, (t >= 1) & valid, t < length - 1  # node, left edge, right edge


def chain_gcn_operator(length, n: int) -> Tridiagonal:
    """D̃⁻¹(A + I) of the undirected chain 0 – 1 – … – (length − 1) in ``n`` slots, D̃ = the degree
    of A + I (``pygcn/utils.py`` ``normalize`` after ``+ sp.eye``): each valid node averages
    itself and its chain neighbours; slots from ``length`` on are zero rows."""
    _, valid, left, right = _chain_edges(length, n)
    degree = 1.0 + left + right
    return Tridiagonal(lower=left / degree, diag=valid / degree, upper=right / degree)


def chain_pagerank(length, n: int, mu: float) -> jax.Array:
    """ξ, the PageRank (teleport μ, uniform over the ``length`` valid nodes) of the walk P̃ =
    D̃⁻¹(A + I) on the directed chain t → t + 1, in closed form; 0 in the slots from ``length``.

    P̃ stays (½) or steps on (½) at every node but the last, which only stays. Stationarity,
    ξ_t = (1 − μ) Σ_i ξ_i P̃_it + μ / L, gives ξ_t = a ξ_{t−1} + b with a = (1 − μ)/(1 + μ),
    b = 2μ / (L(1 + μ)), ξ_{−1} = 0, so ξ_t = (1 − a^{t+1}) / L for t < L − 1, and at the last
    node ξ_{L−1} = ((1 − μ) ξ_{L−2} / 2 + μ / L) / μ (ξ = 1 for L = 1). Tested against the
    direct solve of :func:`dcnjax.pagerank_solve` on the dense chain."""
    t, valid, _, _ = _chain_edges(length, n)
    L = jnp.maximum(length, 1).astype(jnp.float32)
    log_a = jnp.log((1.0 - mu) / (1.0 + mu))
    inner = -jnp.expm1((t + 1) * log_a) / L
    before_last = -jnp.expm1(jnp.maximum(length - 1, 0) * log_a) / L  # ξ_{L−2}
    last = jnp.where(length > 1, ((1.0 - mu) * before_last / 2.0 + mu / L) / mu, 1.0)
    xi = jnp.where(t == length - 1, last, jnp.where(valid, inner, 0.0))
    return xi / jnp.sum(xi)


def chain_digraph_operator(length, n: int, mu: float) -> Tridiagonal:
    """Eq. 11's PageRank digraph operator ½(Π^½ P̃ Π^-½ + Π^-½ P̃ᵀ Π^½) of the directed chain
    t → t + 1 (:func:`chain_pagerank` for Π): diagonal P̃_tt (½, and 1 at the last node), and
    ¼ √(ξ_t / ξ_{t+1}) between t and t + 1. φ_DCN's operator in the reference recipe: the same
    as :func:`dcnjax.digraph_operator` (``variant="self_loops"``) of the dense chain."""
    t, valid, left, right = _chain_edges(length, n)
    xi = chain_pagerank(length, n, mu)
    safe = jnp.where(valid, xi, 1.0)
    following = jnp.concatenate([safe[1:], jnp.ones((1,))])
    upper = jnp.where(right, 0.25 * jnp.sqrt(safe / following), 0.0)
    lower = jnp.concatenate([jnp.zeros((1,)), upper[:-1]])
    diag = jnp.where(t == length - 1, 1.0, jnp.where(valid, 0.5, 0.0))
    return Tridiagonal(lower=lower, diag=diag, upper=upper)


def chain_operator(kind: str, length, n: int, mu: float) -> Tridiagonal:
    """The episode chain's operator: ``"gcn"`` (:func:`chain_gcn_operator`) or ``"dcn"``
    (:func:`chain_digraph_operator`)."""
    if kind == "gcn":
        return chain_gcn_operator(length, n)
    if kind == "dcn":
        return chain_digraph_operator(length, n, mu)
    raise ValueError(f"operator must be 'dcn' or 'gcn', got {kind!r}")


def payout_labels(rewards: jax.Array, length, threshold: float = SIGMOID_THRESHOLD) -> tuple[jax.Array, jax.Array]:
    """The reference's labels of one episode (``pygcn/train.py:18-26``), as class-1 indicators
    and weights (how often a node is in its training set).

    Node 0 is labelled class 0. Every node whose payout r is non-zero, and the last node, is
    labelled class 1 where r ≥ ``threshold`` (``long(sigmoid(2r))``: 1 only where sigmoid
    rounds to 1.0 in float32, :data:`SIGMOID_THRESHOLD`), else 0; node 0 among them takes its
    payout's label and counts twice, as in the reference's ``idx_train``. A one-node episode
    is node 0 alone, class 0."""
    n = rewards.shape[-1]
    t = jnp.arange(n)
    paid = (t < length) & ((rewards != 0) | (t == length - 1)) & (length > 1)
    labels = jnp.where(paid, (rewards >= threshold).astype(jnp.float32), 0.0)
    weights = paid.astype(jnp.float32) + (t == 0)
    return labels, weights


def chain_laplacian_quadratic(p: jax.Array, length) -> jax.Array:
    """φ₁ᵀ(D − A)φ₁ of the undirected chain: Σ_{t < length − 1} (p_t − p_{t+1})² (unnormalised:
    it grows with the episode's length, as the reference's)."""
    right = jnp.arange(p.shape[0] - 1) < length - 1
    return jnp.sum(jnp.where(right, (p[:-1] - p[1:]) ** 2, 0.0))


def episode_loss(logits: jax.Array, rewards: jax.Array, length, eta: float,
                 threshold: float = SIGMOID_THRESHOLD) -> DCNLoss:
    """The reference's GCN loss on one episode (``pygcn/train.py:53-56``): the NLL of
    :func:`payout_labels`, a (weighted) mean over the labelled nodes, plus η times
    :func:`chain_laplacian_quadratic` of the class-1 probability."""
    labels, weights = payout_labels(rewards, length, threshold)
    log_probs = jax.nn.log_softmax(logits, axis=-1)
    nll = -jnp.where(labels > 0, log_probs[:, 1], log_probs[:, 0])
    supervised = jnp.sum(weights * nll) / jnp.maximum(jnp.sum(weights), 1.0)
    propagation = chain_laplacian_quadratic(jnp.exp(log_probs[:, 1]), length)
    return DCNLoss(total=supervised + eta * propagation, supervised=supervised, propagation=propagation)


class EpisodeFits(struct.PyTreeNode):
    """What :func:`fit_episodes` did: the fits, and the last fit's loss and label counts summed
    over the fits (for the diagnostics)."""

    count: jax.Array  # episodes fitted (one optimiser step each)
    loss: DCNLoss  # the last fit's (zeros if none)
    nodes: jax.Array  # Σ nodes of the fitted episodes
    labelled: jax.Array  # Σ label weights over the fitted episodes
    class1: jax.Array  # Σ weights of the class-1 labels
    supervised_sum: jax.Array  # Σ over fits of ℓ₀


def fit_episodes(
    params: Any,
    opt_state: Any,
    optimizer: optax.GradientTransformation,
    apply: Callable[[Any, Any, jax.Array], jax.Array],
    buffer: EpisodeBuffer,
    features: jax.Array,
    rewards: jax.Array,
    done: jax.Array,
    operator: Callable[[jax.Array, int], Any],
    eta: float,
    threshold: float = SIGMOID_THRESHOLD,
) -> tuple[Any, Any, EpisodeBuffer, EpisodeFits]:
    """One ``optimizer`` step on :func:`episode_loss` for every episode that ends in this batch,
    in the order they end (time-major, env by env within a step), each on its own chain
    (``control/main.py:178-183``); the unfinished episodes carry on in the returned buffer.

    Args:
      params, opt_state: the network's and its optimiser's state.
      apply: ``(params, operator, features (n, f)) -> logits (n, classes)``.
      buffer: the envs' unfinished episodes before the batch.
      features, rewards, done: the batch's, time-major ``(T, num_envs, ...)``.
      operator: ``(length, n) ->`` the chain operator of an episode of ``length`` nodes in
        ``n = capacity`` slots.
      eta, threshold: :func:`episode_loss`'s.

    An episode longer than the buffer keeps its last ``capacity`` steps. Each episode is
    sliced out of the buffer and batch into a window of ``capacity`` slots, so a fit costs
    O(capacity) whatever the episode's length.
    """
    T, N = done.shape
    C = buffer.capacity
    pad = lambda x: jnp.zeros((N, C) + x.shape[2:], x.dtype)
    batch_f, batch_r = jnp.swapaxes(features, 0, 1), jnp.swapaxes(rewards, 0, 1).astype(jnp.float32)
    seq_f = jnp.concatenate([buffer.features, batch_f, pad(batch_f)], axis=1)
    seq_r = jnp.concatenate([buffer.rewards, batch_r, pad(batch_r)], axis=1)

    def mark(start, step):  # the start of the episode each step belongs to
        t, d = step
        return jnp.where(d, C + t + 1, start), start

    final_start, starts = jax.lax.scan(mark, C - buffer.length, (jnp.arange(T), done.astype(bool)))
    ends = done.reshape(-1).astype(bool)
    order = jnp.nonzero(ends, size=T * N, fill_value=0)[0]
    count = jnp.sum(ends).astype(jnp.int32)

    def loss_of(p, x, r, length):
        return episode_loss(apply(p, operator(length, C), x), r, length, eta, threshold)

    def fit(k, carry):
        p, opt, fits = carry
        index = order[k]
        t, n = index // N, index % N
        end = C + t
        start = jnp.maximum(starts[t, n], end - C + 1)
        length = end - start + 1
        x = jax.lax.dynamic_slice_in_dim(seq_f[n], start, C, axis=0)
        r = jax.lax.dynamic_slice_in_dim(seq_r[n], start, C, axis=0)
        def objective(q):
            parts = loss_of(q, x, r, length)
            return parts.total, parts

        (_, parts), grads = jax.value_and_grad(objective, has_aux=True)(p)
        updates, opt = optimizer.update(grads, opt, p)
        labels, weights = payout_labels(r, length, threshold)
        fits = EpisodeFits(count=fits.count + 1, loss=parts, nodes=fits.nodes + length.astype(jnp.float32),
                           labelled=fits.labelled + jnp.sum(weights),
                           class1=fits.class1 + jnp.sum(weights * labels),
                           supervised_sum=fits.supervised_sum + parts.supervised)
        return optax.apply_updates(p, updates), opt, fits

    zero = jnp.zeros((), jnp.float32)
    none = EpisodeFits(count=jnp.zeros((), jnp.int32), loss=DCNLoss(zero, zero, zero), nodes=zero, labelled=zero,
                       class1=zero, supervised_sum=zero)
    params, opt_state, fits = jax.lax.fori_loop(0, count, fit, (params, opt_state, none))
    carried = EpisodeBuffer(
        features=seq_f[:, T:T + C], rewards=seq_r[:, T:T + C],
        length=jnp.minimum(C + T - final_start, C).astype(jnp.int32),
    )
    return params, opt_state, carried, fits
