"""One compiled training program: PPO + transition graph + DCN shaping (Algorithm 1).

``make_train(config)`` returns a pure ``train(key)``: the whole run, every iteration of

1. a rollout of ``unroll_length`` steps in ``num_envs`` auto-resetting environments (``lax.scan``),
   whose episodes restart from start states drawn afresh for each batch; the reward PPO
   learns from is the (delayed) reward divided by a running std of the discounted return
   (:mod:`dcnjax.reward_normalization`, for every method);
2. the rollout's transitions, rewards and returns-to-go (``label_lambda``-returns) added to the
   persistent graph G (Algorithm 1, line 4);
3. PageRank warm-started from the last iteration, the operator of G, and every ``dcn_every``
   iterations ``dcn_steps`` Adam steps on the DCN loss (line 7); then Φ at every node;
4. GAE for the environment (delayed) reward and for the shaped reward r + F, mixed as
   δ·norm(A) + (1 − δ)·norm(A_Φ) (line 9, SPEC item 8);
5. PPO epochs over shuffled minibatches (line 10), per-network gradient clipping, Adam;
6. the observation normaliser's update (Brax running statistics) with the batch; everything
   above used the statistics the rollout acted with, so PPO's ratio starts at exactly 1
   (the first iteration is a warm-up that only primes them, compiled as a branch of the same
   loop body);

runs inside one ``lax.scan`` under one ``jax.jit``. ``jax.vmap(train)`` over keys trains several
seeds in one program. Per-iteration metrics are returned and, if a ``progress`` callback is
given, streamed to the host with ``jax.debug.callback`` without leaving the compiled loop;
they include the diagnostics of :data:`dcnjax.diagnostics.NAMES`, which say
whether the shaping is large and informative enough to change what PPO learns.
Every iteration checks its inputs, losses, gradients, potentials and PageRank for NaN/inf in
the program and skips (or stops on) a bad update: see :mod:`dcnjax.health`.
Each stage runs under a ``jax.named_scope`` (:data:`STAGES`), so a profile of the compiled
program splits its device time by stage (:func:`dcnjax.profiling.profile`).

With a ``mesh`` (:func:`dcnjax.devices.env_mesh`), the environments, rollout and PPO batch are
split over several devices and everything else is replicated; XLA's SPMD partitioner averages
the gradients and sums the graph's counts across devices (:mod:`dcnjax.devices`).

For checkpointing, :func:`make_trainer` exposes the same loop in parts: ``init(key)`` and
``run(state, start, length)``, ``length`` iterations from iteration ``start`` (iterations past
the budget are no-ops, so one compiled ``run`` serves every chunk of a run). A run in chunks
computes exactly what ``train`` does.

Networks, the tanh-normal policy distribution and the observation normaliser are Brax's
(``brax.training``); the loop is ours, because Brax's ``ppo.train`` cannot be fused into (and
is broken on JAX >= 0.10).
"""

from __future__ import annotations

import functools
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import optax
from brax.training import networks as brax_networks
from brax.training import types as brax_types
from brax.training.acme import running_statistics, specs
from brax.training.agents.ppo import networks as ppo_networks
from flax import struct

from dcnjax import devices as devices_lib
from dcnjax import envs as dcn_envs
from dcnjax import graph as graph_lib
from dcnjax import diagnostics, health
from dcnjax import reward_normalization as reward_norm
from dcnjax import shaping as shaping_lib
from dcnjax.advantages import gae, mix_advantages, standardize
from dcnjax.config import TrainConfig

Metrics = dict[str, jax.Array]
ProgressFn = Callable[[dict[str, Any]], None]

#: Per-iteration metrics of the update (zeros where a method has no such quantity, and in the
#: warm-up iteration). ``return_std`` is the running std of the discounted return that the
#: reward is divided by (1 without reward normalisation).
LEARN_METRICS: tuple[str, ...] = (
    "shaping_mean", "shaping_std", "potential_mean", "potential_std",
    "dcn_loss", "dcn_propagation", "pagerank_iterations", "pagerank_residual",
    "policy_loss", "value_loss", "entropy", "approx_kl",
) + diagnostics.NAMES
#: Every per-iteration metric a run reports. ``nonfinite`` is the iteration's
#: :mod:`dcnjax.health` bit mask (0 when healthy), ``skipped_updates`` the run's count so far.
METRIC_NAMES: tuple[str, ...] = (
    "iteration", "env_steps", "true_return", "delayed_return", "episodes", "true_return_sum", "reward_mean",
    "return_std", "nonfinite", "skipped_updates",
) + LEARN_METRICS


class Trainer(NamedTuple):
    """A training run in parts (see :func:`make_trainer`)."""

    init: Callable[[jax.Array], "TrainState"]
    run: Callable[["TrainState", jax.Array, int], tuple["TrainState", Metrics]]
    train: Callable[[jax.Array], tuple["TrainState", Metrics]]
    num_iterations: int


NETWORKS: tuple[str, ...] = ("policy", "value", "shaped_value")

#: The ``jax.named_scope`` of each stage of an iteration, for :func:`dcnjax.profiling.profile`:
#: the rollout (its own loop's bookkeeping and copies) and, inside it, the start states, policy
#: sampling and physics; the reward normaliser; the graph sums, PageRank + the operator, the DCN's Adam steps, and Φ
#: and F (shaping); values and GAE; the PPO epochs; the observation statistics; and what lies
#: between them, the iteration's own bookkeeping (``iteration``).
STAGES: tuple[str, ...] = (
    "rollout", "reset_states", "policy", "env_step", "reward_normalizer", "graph_sums", "operator", "dcn_fit",
    "potentials", "advantages", "ppo_update", "normalizer", "iteration",
)


@struct.dataclass
class ShapingState:
    """The shaping half of the training state: graph G, the DCN and its optimiser, Φ."""

    graph: graph_lib.TransitionGraph
    params: Any
    opt_state: Any
    pagerank_pi: jax.Array  # last ξ, the next PageRank's warm start
    node_phi: jax.Array  # Φ at every node (the one that shapes: after potential_control)
    graph_statistics: running_statistics.RunningStatisticsState  # what normalises the graph's states
    phi_permutation: jax.Array  # potential_control="shuffled": node i shapes with Φ[perm[i]]


@struct.dataclass
class TrainState:
    """Everything a run carries from one iteration to the next (a pytree)."""

    params: Any  # {"policy", "value", "shaped_value"}
    opt_state: Any
    normalizer: running_statistics.RunningStatisticsState
    reward_normalizer: reward_norm.RewardNormalizerState | None
    shaping: ShapingState | None
    env_state: Any
    key: jax.Array
    env_steps: jax.Array
    episode_true: jax.Array  # running (undelayed) return of each env's current episode
    episode_delayed: jax.Array
    last_true_return: jax.Array  # mean return of the most recently completed episodes
    last_delayed_return: jax.Array
    skipped_updates: jax.Array  # iterations whose update was discarded (dcnjax.health)
    halted: jax.Array  # set by a bad update under on_nonfinite="stop"


@struct.dataclass
class Rollout:
    """One iteration's experience, time-major ``(unroll_length, num_envs, ...)``."""

    obs: jax.Array
    next_obs: jax.Array  # the true successor (terminal observation at episode ends)
    raw_action: jax.Array  # pre-tanh action, what the log-probability is of
    log_prob: jax.Array
    reward: jax.Array  # the (delayed) reward the env pays, before normalisation (true returns are tallied in the rollout)
    terminated: jax.Array
    done: jax.Array  # terminated or truncated


def _networks(config: TrainConfig, obs_size: int, action_size: int):
    normalize = running_statistics.normalize if config.normalize_observations else brax_types.identity_observation_preprocessor
    nets = ppo_networks.make_ppo_networks(
        obs_size,
        action_size,
        preprocess_observations_fn=normalize,
        policy_hidden_layer_sizes=config.policy_hidden,
        value_hidden_layer_sizes=config.value_hidden,
    )
    shaped_value = brax_networks.make_value_network(
        obs_size, preprocess_observations_fn=normalize, hidden_layer_sizes=config.value_hidden,
        activation=jax.nn.swish,
    )
    return nets, shaped_value


def seed_keys(seeds) -> jax.Array:
    """Stacked raw PRNG keys, one per seed, for ``jax.vmap(train)``."""
    return jnp.stack([jax.random.PRNGKey(int(s)) for s in seeds])


def make_train(
    config: TrainConfig,
    *,
    env=None,
    progress: ProgressFn | None = None,
    mesh: jax.sharding.Mesh | None = None,
) -> Callable[[jax.Array], tuple[TrainState, Metrics]]:
    """Build ``train(key) -> (final TrainState, per-iteration metrics)`` for ``config``.

    The arguments are :func:`make_trainer`'s; this is its ``train``.
    """
    return make_trainer(config, env=env, progress=progress, mesh=mesh).train


def make_trainer(
    config: TrainConfig,
    *,
    env=None,
    progress: ProgressFn | None = None,
    mesh: jax.sharding.Mesh | None = None,
) -> Trainer:
    """Build the run's parts: ``init(key) -> state``, ``run(state, start, length) -> (state,
    metrics)`` and ``train(key) = run(init(key), 0, num_iterations)``.

    ``run`` scans ``length`` (static) iterations numbered ``start, start + 1, …`` (``start`` may
    be traced, and must be unbatched under ``vmap``); those at or past ``num_iterations`` leave
    the state unchanged and report zero metrics, with ``iteration`` still numbered.

    Args:
      config: the run's :class:`~dcnjax.config.TrainConfig` (validated on construction).
      env: optional unbatched environment to use instead of ``make_env(config.env, ...)``
        (``config.delay`` and ``config.episode_length`` are then not applied); it must be built
        like :func:`~dcnjax.envs.make_env`'s, with ``info['truncation']`` and
        ``info['true_reward']``.
      progress: optional host function called once per iteration (per seed under ``vmap``)
        with a dict of scalar metrics; it must not block for long.
      mesh: optional one-axis (``"envs"``) device mesh to split the environments over
        (data parallelism, see :mod:`dcnjax.devices`); ``num_envs`` and the minibatch size must
        be divisible by its size.

    ``key`` is a raw ``jax.random.PRNGKey`` (Brax's environments expect that form). The
    returned metrics are arrays of shape ``(num_iterations,)``, one entry per iteration.
    """
    if mesh is not None:
        devices_lib.check_mesh(mesh, {"num_envs": config.num_envs,
                                      "the minibatch size": config.batch_size // config.num_minibatches})
    split = functools.partial(devices_lib.split_envs, mesh=mesh)
    base_env = env if env is not None else dcn_envs.make_env(
        config.env, delay=config.delay, episode_length=config.episode_length
    )
    train_env = dcn_envs.training_env(base_env, config.num_envs)
    obs_size, action_size = dcn_envs.observation_size(base_env), base_env.action_size
    nets, shaped_value_net = _networks(config, obs_size, action_size)
    dist = nets.parametric_action_distribution
    use_shaping = config.shaping != "none"
    sconfig = config.shaping_config
    # Each network's gradient is clipped on its own: the critics' (delayed, unnormalised) value
    # targets must not set the scale of the policy's step.
    per_network = optax.chain(optax.clip_by_global_norm(config.max_grad_norm), optax.adam(config.learning_rate))
    optimizer = optax.multi_transform(
        {name: per_network for name in NETWORKS}, {name: name for name in NETWORKS}
    )
    dcn_optimizer = optax.adam(config.dcn_learning_rate)
    num_iterations = config.num_iterations
    minibatch = config.batch_size // config.num_minibatches

    def policy_logits(params, normalizer, obs):
        return nets.policy_network.apply(normalizer, params["policy"], obs)

    separate_critic = use_shaping and config.shaped_critic

    def values(params, normalizer, obs):
        """V(s) for the environment reward, and the critic A_Φ uses (the same one unless
        ``shaped_critic``)."""
        v = nets.value_network.apply(normalizer, params["value"], obs)
        if not separate_critic:
            return v, v
        return v, shaped_value_net.apply(normalizer, params["shaped_value"], obs)

    def normalized(normalizer, obs):
        return running_statistics.normalize(obs, normalizer) if config.normalize_observations else obs

    def init_reward_normalizer() -> reward_norm.RewardNormalizerState:
        state = reward_norm.init(config.num_envs)
        return state.replace(discounted_return=split(state.discounted_return))

    # ---- initial state ------------------------------------------------------------------
    def init(key) -> TrainState:
        k_env, k_pol, k_val, k_sval, k_graph, k_dcn, key = jax.random.split(key, 7)
        params = {
            "policy": nets.policy_network.init(k_pol),
            "value": nets.value_network.init(k_val),
            "shaped_value": shaped_value_net.init(k_sval),
        }
        normalizer = running_statistics.init_state(specs.Array((obs_size,), jnp.float32))
        shaping_state = None
        if use_shaping:
            k_graph, k_perm = jax.random.split(k_graph)
            graph = graph_lib.create_graph(
                config.graph_nodes, obs_size, key=k_graph, mode=config.graph_mode,
                assignment=config.graph_assignment, decay=config.graph_decay,
            )
            dcn_params = shaping_lib.init_params(k_dcn, graph, sconfig)
            n = config.graph_nodes
            shaping_state = ShapingState(
                graph=graph,
                params=dcn_params,
                opt_state=dcn_optimizer.init(dcn_params),
                pagerank_pi=jnp.full((n,), 1.0 / n),
                node_phi=jnp.zeros((n,)),
                graph_statistics=normalizer,
                phi_permutation=jax.random.permutation(k_perm, n).astype(jnp.int32),
            )
        zeros = jnp.zeros((config.num_envs,))
        ts = TrainState(
            params=params,
            opt_state=optimizer.init(params),
            normalizer=normalizer,
            reward_normalizer=init_reward_normalizer() if config.normalize_rewards else None,
            shaping=shaping_state,
            env_state=split(train_env.reset(k_env)),
            key=key,
            env_steps=jnp.zeros((), jnp.int32),
            episode_true=zeros,
            episode_delayed=zeros,
            last_true_return=jnp.full((), jnp.nan),  # NaN until the first episode ends
            last_delayed_return=jnp.full((), jnp.nan),
            skipped_updates=jnp.zeros((), jnp.int32),
            halted=jnp.zeros((), jnp.bool_),
        )
        return ts

    # ---- 1. rollout ---------------------------------------------------------------------
    def rollout(ts: TrainState, key):
        """Collect one batch; the auto-reset start states are drawn afresh for this batch."""
        k_reset, key = jax.random.split(key)
        with jax.named_scope("reset_states"):
            env_state = split(dcn_envs.refresh_reset_states(train_env, ts.env_state, k_reset))

        def step(carry, k):
            env_state, ep_true, ep_delayed, done_true, done_delayed, done_count = carry
            with jax.named_scope("policy"):
                logits = policy_logits(ts.params, ts.normalizer, env_state.obs)
                raw = dist.sample_no_postprocessing(logits, k)
                log_prob = dist.log_prob(logits, raw)
                action = dist.postprocess(raw)
            with jax.named_scope("env_step"):
                next_state = split(train_env.step(env_state, action))
            done = next_state.done
            truncated = next_state.info["truncation"]
            true_r = next_state.info["true_reward"]
            ep_true, ep_delayed = ep_true + true_r, ep_delayed + next_state.reward
            carry = (
                next_state,
                ep_true * (1 - done),
                ep_delayed * (1 - done),
                done_true + jnp.sum(ep_true * done),
                done_delayed + jnp.sum(ep_delayed * done),
                done_count + jnp.sum(done),
            )
            record = Rollout(
                obs=env_state.obs,
                next_obs=next_state.info["next_obs"],
                raw_action=raw,
                log_prob=log_prob,
                reward=next_state.reward,
                terminated=done * (1 - truncated),
                done=done,
            )
            return carry, split(record)

        zero = jnp.zeros(())
        init_carry = (env_state, ts.episode_true, ts.episode_delayed, zero, zero, zero)
        keys = jax.random.split(key, config.unroll_length)
        (env_state, ep_true, ep_delayed, s_true, s_delayed, count), traj = jax.lax.scan(step, init_carry, keys)
        finished = count > 0
        ts = ts.replace(
            env_state=env_state,
            episode_true=ep_true,
            episode_delayed=ep_delayed,
            env_steps=ts.env_steps + config.batch_size,
            last_true_return=jnp.where(finished, s_true / jnp.maximum(count, 1), ts.last_true_return),
            last_delayed_return=jnp.where(finished, s_delayed / jnp.maximum(count, 1), ts.last_delayed_return),
        )
        return ts, traj, count, s_true

    # ---- 3–4. graph, DCN, potentials ----------------------------------------------------
    def train_dcn(state: ShapingState, operator):
        params, opt_state, parts = shaping_lib.fit_network(
            state.params, state.opt_state, dcn_optimizer, state.graph, operator, config.dcn_steps, sconfig
        )
        return state.replace(params=params, opt_state=opt_state), parts

    def graph_statistics(state: ShapingState, normalizer, iteration):
        """The statistics that normalise the graph's states this iteration: the policy's, or a
        copy of them frozen after ``graph_freeze_iteration`` (``graph_statistics="frozen"``)."""
        if config.graph_statistics == "running":
            return normalizer
        follow = iteration <= config.graph_freeze_iteration
        return jax.tree.map(lambda new, old: jnp.where(follow, new, old), normalizer, state.graph_statistics)

    def controlled(state: ShapingState, node_phi):
        """Φ as it shapes: the DCN's, or a negative control of it (``potential_control``)."""
        if config.potential_control == "shuffled":
            return node_phi[state.phi_permutation]
        if config.potential_control == "constant":
            return jnp.full_like(node_phi, jnp.mean(node_phi))
        return node_phi

    def update_shaping(state: ShapingState, traj: Rollout, reward, returns, normalizer, iteration):
        """Graph, operator, DCN fit, Φ and F for one batch (``reward`` is the one PPO learns
        from, ``returns`` its λ-returns, the labels' return-to-go)."""
        statistics = graph_statistics(state, normalizer, iteration)
        with jax.named_scope("graph_sums"):
            s, s_next = normalized(statistics, traj.obs), normalized(statistics, traj.next_obs)
            graph = graph_lib.add_transitions(state.graph, s, s_next, reward, traj.done, returns)
        state = state.replace(graph=graph, graph_statistics=statistics)
        with jax.named_scope("operator"):
            operator, pr = shaping_lib.graph_operator(graph, sconfig, init=state.pagerank_pi)
        with jax.named_scope("dcn_fit"):
            # between fits (dcn_every > 1) the loss reported is the current network's on the new graph
            state, parts = jax.lax.cond(
                (iteration - config.warmup_batches) % config.dcn_every == 0,
                lambda st: train_dcn(st, operator),
                lambda st: (st, shaping_lib.graph_loss(st.params, st.graph, operator, sconfig)),
                state,
            )
        with jax.named_scope("potentials"):
            node_phi = controlled(state, shaping_lib.node_potentials(state.params, graph, sconfig, operator=(operator, pr)))
            nodes, next_nodes = graph_lib.assign_nodes(graph, s), graph_lib.assign_nodes(graph, s_next)
            F = config.shaping_scale * shaping_lib.shaping_reward(
                node_phi[nodes], node_phi[next_nodes], config.gamma, traj.terminated > 0
            )
        state = state.replace(pagerank_pi=pr.pi, node_phi=node_phi)
        labels, labelled = shaping_lib.labels_of(graph, sconfig)
        n = config.graph_nodes
        stats = {
            "dcn_loss": parts.total, "dcn_supervised": parts.supervised, "dcn_propagation": parts.propagation,
            "pagerank_iterations": pr.iterations.astype(jnp.float32), "pagerank_residual": pr.residual,
            "potential_mean": jnp.mean(node_phi), "potential_std": jnp.std(node_phi),
            "visited_node_fraction": jnp.mean(jnp.zeros((n,)).at[nodes.reshape(-1)].set(1.0)),
            "labelled_node_fraction": jnp.mean(labelled.astype(jnp.float32)),
            "label_entropy": diagnostics.mean_label_entropy(labels, labelled),
            "potential_return_spearman": diagnostics.spearman(
                node_phi, graph_lib.mean_returns(graph),
                graph_lib.labelled_nodes(graph, "return", sconfig.label_min_visits),
            ),
        }
        converged = pr.residual <= sconfig.tol if sconfig.operator == "dcn" and sconfig.solver == "power" else True
        ok = {
            "PageRank residual": health.all_finite(pr) & converged,
            "DCN loss": health.all_finite(parts),
            "DCN parameters": health.all_finite(state.params, state.opt_state),
            "potentials": health.all_finite(node_phi, F),
        }
        return state, F, stats, ok

    # ---- 6. PPO -------------------------------------------------------------------------
    def ppo_loss(params, normalizer, batch, key):
        logits = policy_logits(params, normalizer, batch["obs"])
        log_prob = dist.log_prob(logits, batch["raw_action"])
        ratio = jnp.exp(log_prob - batch["log_prob"])
        adv = batch["advantage"]
        clipped = jnp.clip(ratio, 1.0 - config.clip_eps, 1.0 + config.clip_eps)
        policy_loss = -jnp.mean(jnp.minimum(ratio * adv, clipped * adv))
        v, v_shaped = values(params, normalizer, batch["obs"])
        value_loss = 0.5 * jnp.mean((batch["target"] - v) ** 2)
        if separate_critic:
            value_loss = value_loss + 0.5 * jnp.mean((batch["shaped_target"] - v_shaped) ** 2)
        entropy = jnp.mean(dist.entropy(logits, key))
        total = policy_loss + config.value_coef * value_loss - config.entropy_coef * entropy
        approx_kl = jnp.mean(batch["log_prob"] - log_prob)
        return total, {"policy_loss": policy_loss, "value_loss": value_loss, "entropy": entropy, "approx_kl": approx_kl}

    def ppo_update(ts: TrainState, batch, key):
        def minibatch_step(carry, inputs):
            params, opt_state = carry
            mb, k = inputs
            grads, info = jax.grad(ppo_loss, has_aux=True)(params, ts.normalizer, mb, k)
            updates, opt_state = optimizer.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), info

        def epoch(carry, k):
            k_perm, k_loss = jax.random.split(k)
            perm = jax.random.permutation(k_perm, config.batch_size)
            shuffled = jax.tree.map(lambda x: x[perm].reshape((config.num_minibatches, minibatch) + x.shape[1:]), batch)
            shuffled = split(shuffled, axis=1)
            keys = jax.random.split(k_loss, config.num_minibatches)
            return jax.lax.scan(minibatch_step, carry, (shuffled, keys))

        (params, opt_state), info = jax.lax.scan(
            epoch, (ts.params, ts.opt_state), jax.random.split(key, config.update_epochs)
        )
        return ts.replace(params=params, opt_state=opt_state), jax.tree.map(jnp.mean, info)

    # ---- one iteration ------------------------------------------------------------------
    def learn(ts: TrainState, traj: Rollout, reward, index, k_ppo):
        """Steps 2–6 on one batch (``reward``: the one PPO learns from); returns the new state
        and the iteration's statistics."""
        # Values, the graph's inputs and the PPO update all use the normaliser that acted in the
        # rollout, so the importance ratio starts at exactly 1; the statistics absorb the batch after.
        normalizer = ts.normalizer
        ok = input_health(traj)
        reward = reward * config.reward_scale
        with jax.named_scope("advantages"):
            v, v_shaped = values(ts.params, normalizer, traj.obs)
            v_next, v_shaped_next = values(ts.params, normalizer, traj.next_obs)
            advantages, targets = gae(reward, v, v_next, traj.terminated, traj.done, config.gamma, config.gae_lambda)
        stats = {name: jnp.zeros(()) for name in LEARN_METRICS}
        if use_shaping:
            # the labels' return-to-go: the label_lambda-return (1: the discounted return within
            # the rollout window, bootstrapped from the critic where the window ends)
            returns_to_go = targets if config.label_lambda == config.gae_lambda else gae(
                reward, v, v_next, traj.terminated, traj.done, config.gamma, config.label_lambda
            )[1]
            shaping_state, F, shaping_stats, shaping_ok = update_shaping(
                ts.shaping, traj, reward, returns_to_go, normalizer, index
            )
            ok.update(shaping_ok)
            # A bad shaping update is discarded whole (graph, DCN, ξ, Φ) and shapes nothing.
            keep = health.all_ok(ok, ("observation", "reward", *shaping_ok))
            ts = ts.replace(shaping=health.select(keep, shaping_state, ts.shaping))
            F = jnp.where(keep, F, 0.0)
            stats.update(shaping_stats, shaping_mean=jnp.mean(F), shaping_std=jnp.std(F))
            with jax.named_scope("advantages"):
                shaped_adv, shaped_targets = gae(
                    reward + F, v_shaped, v_shaped_next, traj.terminated, traj.done, config.gamma, config.gae_lambda
                )
                advantage = mix_advantages(advantages, shaped_adv, config.delta)
                stats.update(
                    shaping_to_reward_std=diagnostics.std_ratio(F, reward),
                    shaping_advantage_share=diagnostics.shaping_advantage_share(
                        F, traj.terminated, traj.done, shaped_adv, config.gamma, config.gae_lambda
                    ),
                    advantage_correlation=diagnostics.pearson(advantages, shaped_adv),
                )
        else:
            shaped_targets = targets
            with jax.named_scope("advantages"):
                advantage = standardize(advantages)
        flat = lambda x: x.reshape((config.batch_size,) + x.shape[2:])
        batch = {
            "obs": flat(traj.obs), "raw_action": flat(traj.raw_action), "log_prob": flat(traj.log_prob),
            "advantage": flat(advantage), "target": flat(targets), "shaped_target": flat(shaped_targets),
        }
        with jax.named_scope("ppo_update"):
            updated, ppo_info = ppo_update(ts, split(batch), k_ppo)
        ok.update({"PPO loss": health.all_finite(ppo_info),
                   "PPO gradients": health.all_finite(updated.params, updated.opt_state)})
        keep = health.all_ok(ok, ("observation", "reward", "PPO loss", "PPO gradients"))
        ts = ts.replace(
            params=health.select(keep, updated.params, ts.params),
            opt_state=health.select(keep, updated.opt_state, ts.opt_state),
        )
        stats.update(ppo_info)
        return ts, stats, health.mask(ok)

    def warm_up(ts: TrainState, traj: Rollout, reward, index, k_ppo):
        """The first batch only primes the observation statistics (no update trains on raw
        observations); it counts towards the budget."""
        return ts, {name: jnp.zeros(()) for name in LEARN_METRICS}, health.mask(input_health(traj))

    def input_health(traj: Rollout) -> dict[str, jax.Array]:
        return {"observation": health.all_finite(traj.obs, traj.next_obs), "reward": health.all_finite(traj.reward)}

    @jax.named_scope("iteration")
    def iteration(ts: TrainState, index):
        before = ts
        key, k_roll, k_ppo = jax.random.split(ts.key, 3)
        ts = ts.replace(key=key)
        with jax.named_scope("rollout"):
            ts, traj, episodes, return_sum = rollout(ts, k_roll)
        reward, return_std = traj.reward, jnp.ones(())
        if config.normalize_rewards:
            with jax.named_scope("reward_normalizer"):
                # statistics updated with the batch before it is normalised (Gymnasium's order);
                # a non-finite reward leaves them as they were (the update is skipped anyway)
                updated = reward_norm.update(ts.reward_normalizer, traj.reward, traj.done, config.gamma)
                ts = ts.replace(reward_normalizer=health.select(
                    health.all_finite(traj.reward), updated, ts.reward_normalizer
                ))
                reward = reward_norm.normalize(ts.reward_normalizer, traj.reward, config.reward_clip)
                return_std = ts.reward_normalizer.statistics.std
        # `index` comes from the scan, not from the (vmapped) state: the cond stays a branch.
        ts, stats, code = jax.lax.cond(index < config.warmup_batches, warm_up, learn, ts, traj, reward, index, k_ppo)
        if config.normalize_observations:
            obs_ok = (code & health.BITS["observation"]) == 0
            with jax.named_scope("normalizer"):
                ts = ts.replace(normalizer=health.select(
                    obs_ok, running_statistics.update(ts.normalizer, traj.obs), ts.normalizer
                ))
        bad = code != 0
        ts = ts.replace(skipped_updates=ts.skipped_updates + bad.astype(jnp.int32))
        if config.on_nonfinite == "stop":
            # A halted run keeps its last good state; its later iterations change nothing.
            ts = health.select(before.halted, before, ts.replace(halted=bad))
            code = jnp.where(before.halted, 0, code)
        stats.update(
            iteration=index.astype(jnp.float32),
            env_steps=ts.env_steps.astype(jnp.float32),
            true_return=ts.last_true_return,
            delayed_return=ts.last_delayed_return,
            episodes=episodes,
            true_return_sum=return_sum,
            reward_mean=jnp.mean(traj.reward),
            return_std=return_std,
            nonfinite=code.astype(jnp.float32),
            skipped_updates=ts.skipped_updates.astype(jnp.float32),
        )
        if progress is not None:
            jax.debug.callback(progress, stats)
        return ts, stats

    def past_budget(ts: TrainState, index):
        # Every metric is a float32 scalar (lax.cond checks that this branch matches).
        return ts, {**{name: jnp.zeros((), jnp.float32) for name in METRIC_NAMES}, "iteration": index.astype(jnp.float32)}

    def run(ts: TrainState, start, length: int) -> tuple[TrainState, Metrics]:
        def guarded(ts, index):
            # `start` is unbatched, so this is a real branch even under vmap over seeds.
            return jax.lax.cond(index < num_iterations, iteration, past_budget, ts, index)

        return jax.lax.scan(guarded, ts, jnp.asarray(start, jnp.int32) + jnp.arange(length, dtype=jnp.int32))

    def train(key: jax.Array) -> tuple[TrainState, Metrics]:
        return jax.lax.scan(iteration, init(key), jnp.arange(num_iterations, dtype=jnp.int32))

    return Trainer(init=init, run=run, train=train, num_iterations=num_iterations)
