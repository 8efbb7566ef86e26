"""Evaluation of the current policy inside the compiled training program (docs/training.md, "Evaluation").

:func:`evaluate` plays ``num_envs`` fresh environments for one episode each (up to
``max_steps`` steps, an episode's time limit) with the policy's deterministic action, and
returns the mean and std over them of the undelayed return, ``Σ_t info['true_reward']``. The
observation statistics are the ones passed in: evaluation reads them and never updates them.
Nothing of the training state changes, so a run with evaluation trains exactly as one
without. The model is Brax's evaluator (``brax.training.acting.Evaluator``), in-program and
stopping as soon as every episode has ended.

:func:`schedule` says which iterations evaluate: every ``eval_every`` updates and always
after the last one.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from dcnjax.rl.policy import ActorCritic


def evaluate(
    eval_env, actor: ActorCritic, params: Any, normalizer: Any, key: jax.Array, max_steps: int, sampled: bool = False
) -> tuple[jax.Array, jax.Array]:
    """Mean and std over ``eval_env``'s environments of one episode's undelayed return.

    ``eval_env`` is :func:`dcnjax.envs.mujoco.evaluation_env`'s (or a host env's); an episode ends at its first ``done`` (a
    termination or the time limit), and steps after it add nothing. The loop stops when every
    episode has ended, or after ``max_steps`` steps. The policy acts deterministically, or with
    ``sampled`` as in training (step ``t`` with ``fold_in(key, t)``; pgx's MinAtar PPO's protocol).
    """
    if actor.deterministic is None:
        raise ValueError("evaluation needs the actor-critic's deterministic action (ActorCritic.deterministic)")
    if sampled:
        key, k_act = jax.random.split(key)
        policy = lambda obs, t: actor.act(params, normalizer, obs, jax.random.fold_in(k_act, t)).action
    else:
        policy = lambda obs, t: actor.deterministic(params, normalizer, obs)
    state = eval_env.reset(key)
    zeros = jnp.zeros(state.reward.shape)

    def running(carry):
        _, _, active, t = carry
        return (t < max_steps) & jnp.any(active)

    def step(carry):
        state, returns, active, t = carry
        state = eval_env.step(state, policy(state.obs, t))
        # A finished episode's state may go on to anything (even NaN): select, do not multiply.
        returns = returns + jnp.where(active, state.info["true_reward"], 0.0)
        return state, returns, active & (state.done == 0), t + 1

    _, returns, _, _ = jax.lax.while_loop(running, step, (state, zeros, jnp.ones(zeros.shape, bool), 0))
    return jnp.mean(returns), jnp.std(returns)


def default_every(num_updates: int, evaluations: int = 10) -> int:
    """The evaluation period (in updates) that gives at least ``evaluations`` evaluations."""
    return max(1, num_updates // evaluations)


def schedule(index: jax.Array, *, warmup: int, num_iterations: int, every: int) -> jax.Array:
    """True at the iterations that evaluate (after their update): every ``every``-th update
    (the ``every``-th, the ``2·every``-th, …) and the run's last iteration; never in warm-up."""
    update = index - warmup + 1  # 1 for the first update
    return (index >= warmup) & ((update % every == 0) | (index == num_iterations - 1))
