"""Diagnostics of the shaping signal: is F large enough, and Φ informative enough, to change
what PPO learns?

Potential-based shaping can only act through what it adds to the learning signal, so the
trainer records, every iteration, how big F is against the reward PPO learns from, how much
of the shaped advantage A_Φ comes from F, how far A_Φ is from A, and whether the potential
orders the graph's nodes like their returns. With exact critics PBRS leaves the advantage
unchanged (A_Φ = A, Ng et al. 1999): shaping acts through the critics' errors, hence early in
training and wherever the critic is wrong, which these quantities measure directly.

The potential's own diagnostics are the method's (:mod:`dcnjax.diagnostics`, re-exported
here). Every function is pure, jit-able and reduces to a scalar; a ratio or correlation whose
denominator is zero (a constant input) is NaN, not a made-up number.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from dcnjax.diagnostics import binary_entropy, mean_label_entropy, pearson, spearman, std_ratio  # noqa: F401 (re-exported)
from dcnjax.rl.advantages import gae

#: The per-iteration diagnostics the trainer records (:data:`dcnjax.rl.trainer.METRIC_NAMES`), in
#: report order: ``shaping_to_reward_std`` std F / std of the reward PPO learns from;
#: ``shaping_advantage_share`` std of GAE(F) with zero values / std A_Φ
#: (:func:`shaping_advantage_share`); ``advantage_correlation`` Pearson(A, A_Φ);
#: ``potential_return_spearman`` Spearman(Φ, mean return-to-go) over the nodes visited
#: ``label_min_visits`` times; ``dcn_supervised`` the DCN's eq.-15 cross-entropy;
#: ``label_entropy`` the labels' mean binary entropy (that cross-entropy's floor);
#: ``visited_node_fraction`` the share of nodes the batch's states fall in;
#: ``labelled_node_fraction`` the share of nodes labelled; in the reference recipe
#: (``graph_mode="episode"``) ``class1_share`` the share of class 1 among the labelled nodes of
#: the episodes fitted, ``episode_fits`` how many were (one step each), and Spearman(Φ, the
#: discounted return to the cut) over the batch's states. NaN where undefined (e.g. a
#: constant Φ).
NAMES: tuple[str, ...] = (
    "shaping_to_reward_std", "shaping_advantage_share", "advantage_correlation", "potential_return_spearman",
    "dcn_supervised", "label_entropy", "visited_node_fraction", "labelled_node_fraction", "class1_share",
    "episode_fits",
)


def shaping_advantage_share(
    shaping: jax.Array,
    terminated: jax.Array,
    done: jax.Array,
    shaped_advantages: jax.Array,
    gamma: float,
    lam: float,
) -> jax.Array:
    """std of the part of A_Φ that F contributes ÷ std(A_Φ) (``shaping_advantage_share``).

    GAE is linear in the rewards, so A_Φ = GAE(r + F; V_Φ) splits into GAE(r; V_Φ) plus
    GAE(F; 0), the generalised advantage of F alone with zero values, cut at episode ends:
    Σ_k (γλ)^k F_{t+k} within the episode and the rollout window. Its size against A_Φ's is
    how much of the shaped advantage the potential supplies, without the confound of the two
    critics' differences that a comparison of A with A_Φ has. Arrays are time-major ``(T, ...)``.
    """
    zeros = jnp.zeros_like(shaping)
    from_shaping, _ = gae(shaping, zeros, zeros, terminated, done, gamma, lam)
    return std_ratio(from_shaping, shaped_advantages)
