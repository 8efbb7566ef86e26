"""The actor-critic: policy and value networks and the action distribution, behind one interface.

:class:`ActorCritic` is what the trainer (:mod:`dcnjax.trainer`) asks of a policy: fresh
parameters, an action sampled with its log-probability, the log-probability and entropy of a
stored action, and the critics' values. :func:`mlp_actor_critic` builds Brax's PPO networks
(MLPs, a tanh-normal distribution, observations normalised by Brax's running statistics); a
discrete policy or a CNN plugs into the trainer by building another :class:`ActorCritic`.

Parameters are a dict ``{"policy", "value", "shaped_value"}``; ``shaped_value`` is the second
critic that ``ShapingConfig.shaped_critic`` trains on r + F (always built, so every method's
state has one structure).
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
from brax.training import networks as brax_networks
from brax.training import types as brax_types
from brax.training.acme import running_statistics
from brax.training.agents.ppo import networks as ppo_networks

#: The hidden activations :func:`mlp_actor_critic` offers: Brax's default (swish) and the
#: tanh of the PPO references (Schulman et al. 2017; the φ_GCN reference's MuJoCo networks).
ACTIVATIONS: dict[str, Callable[[jax.Array], jax.Array]] = {"swish": jax.nn.swish, "tanh": jax.nn.tanh}

#: The networks of an actor-critic, the keys of its parameter dict.
NETWORKS: tuple[str, ...] = ("policy", "value", "shaped_value")


class Action(NamedTuple):
    """A sampled action: what the env is stepped with, what the log-probability is of, and it."""

    action: jax.Array
    raw_action: jax.Array
    log_prob: jax.Array


class ActorCritic(NamedTuple):
    """A policy and its critics as pure functions (``normalizer``: observation statistics).

    Attributes:
      init: ``(k_policy, k_value, k_shaped_value) -> params``.
      act: ``(params, normalizer, obs, key) -> Action``.
      evaluate: ``(params, normalizer, obs, raw_action, key) -> (log_prob, entropy)`` of stored
        actions under the current policy (``key``: for a sampled entropy estimate).
      values: ``(params, normalizer, obs, shaped) -> (V, V_shaped)``; ``V_shaped`` is the second
        critic's value when ``shaped`` (static) is true, else ``V`` again.
      deterministic: ``(params, normalizer, obs) -> action``, the action evaluation plays (the
        distribution's mode); optional, only :mod:`dcnjax.evaluation` needs it.
    """

    init: Callable[[jax.Array, jax.Array, jax.Array], Any]
    act: Callable[..., Action]
    evaluate: Callable[..., tuple[jax.Array, jax.Array]]
    values: Callable[..., tuple[jax.Array, jax.Array]]
    deterministic: Callable[..., jax.Array] | None = None


def mlp_actor_critic(
    obs_size: int,
    action_size: int,
    *,
    policy_hidden: tuple[int, ...],
    value_hidden: tuple[int, ...],
    normalize_observations: bool = True,
    activation: str = "swish",
) -> ActorCritic:
    """Brax's PPO networks for continuous actions: MLP policy → tanh-normal, MLP critics, with
    hidden activation ``activation`` (:data:`ACTIVATIONS`)."""
    if activation not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {', '.join(ACTIVATIONS)}, got {activation!r}")
    hidden_activation = ACTIVATIONS[activation]
    normalize = running_statistics.normalize if normalize_observations else brax_types.identity_observation_preprocessor
    nets = ppo_networks.make_ppo_networks(
        obs_size,
        action_size,
        preprocess_observations_fn=normalize,
        policy_hidden_layer_sizes=policy_hidden,
        value_hidden_layer_sizes=value_hidden,
        activation=hidden_activation,
    )
    shaped_value = brax_networks.make_value_network(
        obs_size, preprocess_observations_fn=normalize, hidden_layer_sizes=value_hidden, activation=hidden_activation,
    )
    dist = nets.parametric_action_distribution

    def init(k_policy, k_value, k_shaped_value):
        return {
            "policy": nets.policy_network.init(k_policy),
            "value": nets.value_network.init(k_value),
            "shaped_value": shaped_value.init(k_shaped_value),
        }

    def act(params, normalizer, obs, key) -> Action:
        logits = nets.policy_network.apply(normalizer, params["policy"], obs)
        raw = dist.sample_no_postprocessing(logits, key)
        return Action(action=dist.postprocess(raw), raw_action=raw, log_prob=dist.log_prob(logits, raw))

    def evaluate(params, normalizer, obs, raw_action, key):
        logits = nets.policy_network.apply(normalizer, params["policy"], obs)
        return dist.log_prob(logits, raw_action), dist.entropy(logits, key)

    def values(params, normalizer, obs, shaped: bool):
        v = nets.value_network.apply(normalizer, params["value"], obs)
        if not shaped:
            return v, v
        return v, shaped_value.apply(normalizer, params["shaped_value"], obs)

    def deterministic(params, normalizer, obs):
        return dist.mode(nets.policy_network.apply(normalizer, params["policy"], obs))

    return ActorCritic(init=init, act=act, evaluate=evaluate, values=values, deterministic=deterministic)
