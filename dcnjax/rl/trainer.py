"""One compiled training program: PPO + transition graph + DCN shaping (Algorithm 1).

``make_train(config)`` returns a pure ``train(key)``: the whole run, every iteration being
these stages, in Algorithm 1's order (docs/method.md §11):

1. **rollout** (:func:`dcnjax.rl.rollout.collect`): ``unroll_length`` steps of ``num_envs``
   auto-resetting environments, whose episodes restart from start states drawn afresh for each
   batch; then the reward PPO learns from: the (delayed) reward divided by a running std of
   the discounted return (:mod:`dcnjax.rl.reward_normalization`, for every method);
2. **graph update**: the transitions, rewards and returns-to-go (λ-returns) added to the
   persistent graph G (Algorithm 1, line 4);
3. **operator**: PageRank, warm-started from the last iteration, and the operator of G;
4. **DCN fit**: every ``dcn_every`` iterations ``dcn_steps`` Adam steps on the DCN loss (line 7);
5. **potentials and F**: Φ at every node, F = γΦ(s') − Φ(s) for the batch;
6. **advantages**: GAE for the environment reward and for the shaped reward r + F, mixed as
   δ·norm(A) + (1 − δ)·norm(A_Φ) (line 9);
7. **PPO epochs** (:func:`dcnjax.rl.ppo.update`, line 10);
8. **normaliser**: the observation statistics (Brax running statistics) absorb the batch.
   Everything above used the statistics the rollout acted with, so PPO's ratio starts at
   exactly 1. The first iteration is a warm-up that only primes them (a branch of the same
   loop body);
9. **evaluation** (:mod:`dcnjax.rl.evaluation`): every ``eval_every`` updates and after the last,
   ``eval_envs`` fresh environments play one episode with the updated policy's deterministic
   action and frozen observation statistics (``eval_return``, ``eval_return_std``; NaN in the
   iterations between). Its keys are folded off the iteration's, so it changes no training.

With ``unrolls_per_batch`` > 1 the rollout collects that many consecutive unrolls per env,
and stages 2–7 see them side by side as separate GAE segments (Brax's PPO batch).

Plain PPO (``config.shaping is None``) skips stages 2–5 and the mix. The φ_GCN reference's
recipe (``ShapingConfig.graph_mode="episode"``, :func:`dcnjax.shaping.reference_recipe`)
replaces stages 2–5 by :mod:`dcnjax.episode_graph`'s: one network step on each episode's chain
as it ends, then Φ of the batch's states through the identity adjacency; and, with
``shaped_advantage="monte_carlo"``, A_Φ by the reference's A_comb. Runs of several methods
can share one program (:mod:`dcnjax.rl.arms`): the state holds each run's :class:`~dcnjax.rl.arms.Arm`
(plain PPO or not, operator, δ, which reward it learns from), read where those settings act.
The whole run is one
``lax.scan`` under one ``jax.jit``; ``jax.vmap(train)`` over keys trains several seeds in one
program. Per-iteration metrics (:data:`METRIC_NAMES`, the shaping diagnostics of
:data:`dcnjax.rl.diagnostics.NAMES` among them) are returned and, with a ``progress`` callback,
streamed to the host by ``jax.debug.callback`` without leaving the compiled loop.

Every iteration checks its inputs, losses, gradients, potentials and PageRank for NaN/inf and
discards (or stops on) a bad update (:mod:`dcnjax.rl.health`). Each stage runs under a
``jax.named_scope`` (:data:`STAGES`), so a profile splits device time by stage
(``benchmarks/device_profile.py``). With a ``mesh`` (:func:`dcnjax.rl.devices.env_mesh`) the
environments, rollout and PPO batch are split over devices and the rest is replicated
(:mod:`dcnjax.rl.devices`).

For checkpointing, :func:`make_trainer` exposes the loop in parts: ``init(key)`` and
``run(state, start, length)``; a run in chunks computes exactly what ``train`` does.

The environment, the policy and the rollout are arguments: any unbatched Brax-style env built
like :func:`dcnjax.envs.mujoco.make_env`'s, or a vector env stepped on the host
(:mod:`dcnjax.envs.host`: Atari's frames, whose states reach the graph as
``ShapingConfig.graph_features``, or Gymnasium's MuJoCo v5 tasks on EnvPool, built from the
config's env name as an MJX env is), any :class:`dcnjax.rl.policy.ActorCritic` (default: Brax's
MLP networks with a tanh-normal policy), and any ``collect`` with the signature of
:func:`dcnjax.rl.rollout.collect` (the only function that steps the env: another kind of
environment brings its own).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import optax
from brax.training.acme import running_statistics, specs
from flax import struct

from dcnjax import episode_graph, graph as graph_lib, shaping as shaping_lib
from dcnjax.envs import mujoco as dcn_envs, native_mujoco
from dcnjax.rl import arms as arms_lib, devices as devices_lib, diagnostics, evaluation, health, host_rollout, ppo
from dcnjax.rl import reward_normalization as reward_norm, rollout as rollout_lib
from dcnjax.rl.advantages import gae, mix_advantages, monte_carlo_advantage, standardize
from dcnjax.rl.config import TrainConfig
from dcnjax.rl.policy import ActorCritic, cnn_actor_critic, gaussian_actor_critic, mlp_actor_critic
from dcnjax.rl.rollout import FinishedEpisodes, RecentReturns, Rollout, RunningReturns

Metrics = dict[str, jax.Array]
ProgressFn = Callable[[dict[str, Any]], None]

#: Per-iteration metrics of the update (zeros where a method has no such quantity, and in the
#: warm-up iteration).
LEARN_METRICS: tuple[str, ...] = (
    "shaping_mean", "shaping_std", "potential_mean", "potential_std",
    "dcn_loss", "dcn_propagation", "pagerank_iterations", "pagerank_residual",
) + ppo.METRICS + diagnostics.NAMES
#: Every per-iteration metric a run reports. ``return_std`` is the running std of the
#: discounted return that the reward is divided by (1 without reward normalisation);
#: ``recent_return`` the mean undelayed return of the last 100 training episodes (the φ_GCN
#: reference's score, :class:`~dcnjax.rl.rollout.RecentReturns`);
#: ``nonfinite`` the iteration's :mod:`dcnjax.rl.health` bit mask (0 when healthy),
#: ``skipped_updates`` the run's count so far.
METRIC_NAMES: tuple[str, ...] = (
    "iteration", "env_steps", "true_return", "delayed_return", "episodes", "true_return_sum", "recent_return", "reward_mean",
    "return_std", "nonfinite", "skipped_updates", "eval_return", "eval_return_std",
) + LEARN_METRICS
#: Folded into an iteration's key for its evaluation's key.
EVALUATION_STREAM = 0x0E7A1

#: The ``jax.named_scope`` of each stage of an iteration: the rollout and, inside it, the start
#: states, policy sampling and physics; the reward normaliser; the graph sums, PageRank + the
#: operator, the DCN's Adam steps, and Φ and F; values and GAE; the PPO epochs; the observation
#: statistics; and the iteration's own bookkeeping between them (``iteration``).
STAGES: tuple[str, ...] = (
    "rollout", "reset_states", "policy", "env_step", "reward_normalizer", "graph_sums", "operator", "dcn_fit",
    "potentials", "advantages", "ppo_update", "normalizer", "evaluation", "iteration",
)


class Trainer(NamedTuple):
    """A training run in parts (see :func:`make_trainer`)."""

    init: Callable[..., "TrainState"]  # init(key, arm=None)
    run: Callable[["TrainState", jax.Array, int], tuple["TrainState", Metrics]]
    train: Callable[..., tuple["TrainState", Metrics]]  # train(key, arm=None)
    num_iterations: int
    actor: ActorCritic  # the policy and critics the run trains
    env: Any = None  # the training env (a host vector env's handle has ``restart``)


@struct.dataclass
class ShapingState:
    """The shaping half of the training state: graph G, the DCN and its optimiser, Φ."""

    graph: graph_lib.TransitionGraph | episode_graph.EpisodeBuffer  # the latter with graph_mode="episode"
    params: Any
    opt_state: Any
    pagerank_pi: jax.Array  # last ξ, the next PageRank's warm start
    node_phi: jax.Array  # Φ at every node (the one that shapes: after potential_control)
    graph_statistics: running_statistics.RunningStatisticsState  # what normalises the graph's states
    phi_permutation: jax.Array  # potential_control="shuffled": node i shapes with Φ[perm[i]]


@struct.dataclass
class TrainState:
    """Everything a run carries from one iteration to the next (a pytree)."""

    params: Any  # the ActorCritic's {"policy", "value", "shaped_value"}
    opt_state: Any
    normalizer: running_statistics.RunningStatisticsState
    reward_normalizer: reward_norm.RewardNormalizerState | None
    shaping: ShapingState | None
    env_state: Any
    key: jax.Array
    env_steps: jax.Array
    episode_returns: RunningReturns  # each env's running (undelayed and delayed) return
    last_true_return: jax.Array  # mean return of the most recently completed episodes
    last_delayed_return: jax.Array
    recent_returns: RecentReturns  # the last 100 training episodes' undelayed returns
    skipped_updates: jax.Array  # iterations whose update was discarded (dcnjax.rl.health)
    halted: jax.Array  # set by a bad update under on_nonfinite="stop"
    arm: arms_lib.Arm  # the run's method settings, as data (dcnjax.rl.arms)


class Shaped(NamedTuple):
    """What the shaping stages give one batch: the new shaping state, F, metrics, health."""

    state: ShapingState
    F: jax.Array
    potentials: tuple[jax.Array, jax.Array]  # Φ(s) and Φ(s') of the batch's steps, as they shape
    stats: Metrics
    ok: dict[str, jax.Array]  # health flags of the stages (dcnjax.rl.health.QUANTITIES)


def iteration_keys(key: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """An iteration's keys from the state's: the next state's key, the rollout's, PPO's."""
    key, k_roll, k_ppo = jax.random.split(key, 3)
    return key, k_roll, k_ppo


#: The floor of a graph feature's std, and the clip of its normalised value (graph_features
#: "frame" or "embedding": pooled pixels in [0, 1], 1/100 is 2.5 grey levels).
FEATURE_STD_MIN, FEATURE_CLIP = 1e-2, 10.0


def check_host_env(config: TrainConfig, env, mesh) -> None:
    """Refuse the settings a host env (:mod:`dcnjax.envs.host`) cannot run with."""
    if config.delay != env.delay:
        raise ValueError(f"delay must be {env.delay} with this host env, which applies the delay itself "
                         f"({'Atari is undelayed' if env.delay == 1 else 'it was built with that delay'}), got {config.delay}")
    if config.normalize_observations and env.frames:
        raise ValueError("normalize_observations must be off with a host env of frames (the CNN scales pixels by 1/255)")
    if env.num_envs != config.num_envs:
        raise ValueError(f"the host env has {env.num_envs} envs, the config's num_envs is {config.num_envs}")
    if config.eval_envs and env.evaluation is None:
        raise ValueError("eval_envs must be 0 with this host env: its policy is evaluated on the host (dcnjax.envs.host)")
    if mesh is not None:
        raise ValueError("a host env cannot be split over a device mesh")


def graph_features(shaping: shaping_lib.ShapingConfig, actor: ActorCritic, obs_shape: tuple[int, ...]):
    """``graph_features``' function ``(params, normalizer, obs) -> features``, or ``None`` for
    the observations themselves (which must then be vectors)."""
    if shaping.graph_features == "observation":
        if len(obs_shape) != 1:
            raise ValueError(
                f"graph_features='observation' needs vector observations, got shape {obs_shape}; "
                "use 'frame' or 'embedding' for pixels"
            )
        return None
    if shaping.graph_features == "frame":
        if len(obs_shape) < 3:
            raise ValueError(f"graph_features='frame' needs frame stacks (stack, H, W), got shape {obs_shape}")
        graph_lib.pooled_frame(jnp.zeros((1, *obs_shape), jnp.uint8), shaping.graph_frame_size)  # checks the size
        return lambda params, normalizer, obs: graph_lib.pooled_frame(obs, shaping.graph_frame_size)
    if actor.features is None:
        raise ValueError("graph_features='embedding' needs an actor-critic with features (cnn_actor_critic, or "
                         "gaussian_actor_critic: --policy-distribution gaussian)")
    return actor.features


def continuous_actor_critic(config: TrainConfig, obs_size: int, action_size: int) -> ActorCritic:
    """The config's actor-critic for continuous actions: Brax's tanh-normal MLPs, or the PPO
    references' Gaussian with a state-independent log-std (``policy_distribution``)."""
    make = gaussian_actor_critic if config.policy_distribution == "gaussian" else mlp_actor_critic
    return make(obs_size, action_size, policy_hidden=config.policy_hidden, value_hidden=config.value_hidden,
                normalize_observations=config.normalize_observations, observation_clip=config.observation_clip,
                activation=config.activation)


def without_episodes_in_flight(state: TrainState) -> TrainState:
    """``state`` (one run's or seed-vmapped) with no episode in flight in the shaping's episode
    buffers (``graph_mode="episode"``; any other state is returned as it is). A run restored in
    a new process whose host envs restart their episodes (:meth:`dcnjax.envs.host.HostVectorEnv.restart`)
    needs it too: else the first new episode of each env would be chained onto the lost one's
    nodes and fitted as one episode."""
    if state.shaping is None or not isinstance(state.shaping.graph, episode_graph.EpisodeBuffer):
        return state
    buffer = state.shaping.graph
    return state.replace(shaping=state.shaping.replace(graph=buffer.replace(length=jnp.zeros_like(buffer.length))))


def seed_keys(seeds) -> jax.Array:
    """Stacked raw PRNG keys, one per seed, for ``jax.vmap(train)``."""
    return jnp.stack([jax.random.PRNGKey(int(s)) for s in seeds])


# ---- pure pieces of the shaping stages ------------------------------------------------------
def graph_statistics(shaping: shaping_lib.ShapingConfig, state: ShapingState, normalizer, iteration):
    """The statistics that normalise the graph's states this iteration: the policy's, or a
    copy of them frozen after ``graph_freeze_iteration`` (``graph_statistics="frozen"``)."""
    if shaping.graph_statistics == "running":
        return normalizer
    follow = iteration <= shaping.graph_freeze_iteration
    return jax.tree.map(lambda new, old: jnp.where(follow, new, old), normalizer, state.graph_statistics)


def new_shaping_state(shaping: shaping_lib.ShapingConfig, k_graph: jax.Array, k_dcn: jax.Array, statistics,
                      dcn_optimizer: optax.GradientTransformation) -> ShapingState:
    """An empty graph G over states normalised by ``statistics`` (Brax running statistics of
    their size), a fresh DCN and its optimiser state, Φ = 0, and the negative control's
    permutation of the nodes."""
    k_graph, k_perm = jax.random.split(k_graph)
    graph = graph_lib.create_graph(
        shaping.graph_nodes, statistics.mean.shape[-1], key=k_graph, mode=shaping.graph_mode,
        assignment=shaping.graph_assignment, decay=shaping.graph_decay,
    )
    dcn_params = shaping_lib.init_params(k_dcn, graph, shaping)
    n = shaping.graph_nodes
    return ShapingState(
        graph=graph,
        params=dcn_params,
        opt_state=dcn_optimizer.init(dcn_params),
        pagerank_pi=jnp.full((n,), 1.0 / n, jnp.float32),
        node_phi=jnp.zeros((n,)),
        graph_statistics=statistics,
        phi_permutation=jax.random.permutation(k_perm, n).astype(jnp.int32),
    )


def controlled_potential(shaping: shaping_lib.ShapingConfig, state: ShapingState, node_phi: jax.Array,
                         constant: jax.Array | bool | None = None) -> jax.Array:
    """Φ as it shapes: the DCN's, or a negative control of it (``potential_control``).
    ``constant``: whether Φ is constant, where not the config but the run's arm says
    (:func:`constant_by_arm`); default: the config's ``potential_control == "constant"``."""
    if shaping.potential_control == "shuffled":
        return node_phi[state.phi_permutation]
    if constant is None:
        constant = shaping.potential_control == "constant"
    return constant_if(constant, node_phi, jnp.mean(node_phi))


def constant_by_arm(shaping: shaping_lib.ShapingConfig, arm: arms_lib.Arm) -> jax.Array | bool:
    """Whether a run shapes with a constant Φ: its arm's say (``constant_potential``) in a program
    whose config allows one (``potential_control="constant"``: the run's own config, or the
    template of a shared program holding such a run, :func:`dcnjax.rl.arms.template`), else a
    static no, so that a program without one compiles as it did before arms carried it."""
    return arm.constant_potential if shaping.potential_control == "constant" else False


def constant_if(constant, phi: jax.Array, level: jax.Array) -> jax.Array:
    """``level`` everywhere in place of ``phi`` where ``constant`` (a Python bool, or a traced
    one: a shared program's run), else ``phi`` unchanged."""
    if isinstance(constant, bool):
        return jnp.full_like(phi, level) if constant else phi
    return jnp.where(constant, jnp.full_like(phi, level), phi)


def shaping_statistics(shaping: shaping_lib.ShapingConfig, graph, node_phi, nodes, parts, pr) -> Metrics:
    """The shaping stages' per-iteration metrics and diagnostics (:mod:`dcnjax.rl.diagnostics`)."""
    labels, labelled = shaping_lib.labels_of(graph, shaping)
    n = graph.num_nodes
    return {
        "dcn_loss": parts.total, "dcn_supervised": parts.supervised, "dcn_propagation": parts.propagation,
        "pagerank_iterations": pr.iterations.astype(jnp.float32), "pagerank_residual": pr.residual,
        "potential_mean": jnp.mean(node_phi), "potential_std": jnp.std(node_phi),
        "visited_node_fraction": jnp.mean(jnp.zeros((n,)).at[nodes.reshape(-1)].set(1.0)),
        "labelled_node_fraction": jnp.mean(labelled.astype(jnp.float32)),
        "label_entropy": diagnostics.mean_label_entropy(labels, labelled),
        "potential_return_spearman": diagnostics.spearman(
            node_phi, graph_lib.mean_returns(graph), graph_lib.labelled_nodes(graph, "return", shaping.label_min_visits),
        ),
    }


def make_train(config: TrainConfig, **kwargs) -> Callable[[jax.Array], tuple[TrainState, Metrics]]:
    """Build ``train(key) -> (final TrainState, per-iteration metrics)`` for ``config``.

    The keyword arguments are :func:`make_trainer`'s; this is its ``train``.
    """
    return make_trainer(config, **kwargs).train


def make_trainer(
    config: TrainConfig,
    *,
    env=None,
    actor_critic: ActorCritic | None = None,
    collect: Callable[..., tuple[Any, RunningReturns, FinishedEpisodes, Rollout]] | None = None,
    progress: ProgressFn | None = None,
    mesh: jax.sharding.Mesh | None = None,
    operators: tuple[str, ...] | None = None,
) -> Trainer:
    """Build the run's parts: ``init(key, arm=None) -> state``, ``run(state, start, length) ->
    (state, metrics)`` and ``train(key, arm=None) = run(init(key, arm), 0, num_iterations)``.

    ``arm`` (:class:`dcnjax.rl.arms.Arm`, default: ``config``'s own) carries the run's method
    settings as data, so runs of several methods can be vmapped in one program built from
    their :func:`dcnjax.rl.arms.template`.

    ``run`` scans ``length`` (static) iterations numbered ``start, start + 1, …`` (``start`` may
    be traced, and must be unbatched under ``vmap``); those at or past ``num_iterations`` leave
    the state unchanged and report zero metrics, with ``iteration`` still numbered.

    Args:
      config: the run's :class:`~dcnjax.rl.config.TrainConfig` (validated on construction).
      env: optional unbatched environment to use instead of ``make_env(config.env, ...)``
        (``config.delay`` and ``config.episode_length`` are then not applied); it must be built
        like :func:`~dcnjax.envs.mujoco.make_env`'s, with ``info['truncation']`` and
        ``info['true_reward']``. Or a vector env stepped on the host
        (:class:`dcnjax.envs.host.HostVectorEnv`, ``env.batched``) of ``config.num_envs`` envs,
        with the config's delay and no mesh; in-program evaluation only where it has an
        ``evaluation`` (Gymnasium's MuJoCo tasks: :func:`dcnjax.envs.native_mujoco.host_env`,
        which is built by default for those env names).
      actor_critic: optional policy and critics (default: :func:`~dcnjax.rl.policy.mlp_actor_critic`
        with ``config.policy_hidden`` / ``config.value_hidden``; for a host env of frames,
        :func:`~dcnjax.rl.policy.cnn_actor_critic`).
      collect: the rollout (default :func:`dcnjax.rl.rollout.collect` for on-device Brax-style
        envs, :func:`dcnjax.rl.host_rollout.collect` for host envs); called as ``collect(env, actor,
        params, normalizer, env_state, running, key, unroll_length, split)``.
      progress: optional host function called once per iteration (per seed under ``vmap``)
        with a dict of scalar metrics; it must not block for long.
      mesh: optional one-axis (``"envs"``) device mesh to split the environments over
        (data parallelism, see :mod:`dcnjax.rl.devices`); ``num_envs`` and the minibatch size must
        be divisible by its size.
      operators: the shaping operators the program's runs use (default: the config's); with
        both ``"dcn"`` and ``"gcn"`` each iteration computes both and each run's
        :class:`~dcnjax.rl.arms.Arm` picks its own.

    ``key`` is a raw ``jax.random.PRNGKey`` (Brax's environments expect that form). The
    returned metrics are arrays of shape ``(num_iterations,)``, one entry per iteration.
    """
    if mesh is not None:
        devices_lib.check_mesh(mesh, {"num_envs": config.num_envs,
                                      "the minibatch size": config.batch_size // config.num_minibatches})
    split = functools.partial(devices_lib.split_envs, mesh=mesh)
    if env is None and native_mujoco.is_native(config.env):  # Gymnasium's MuJoCo v5 on EnvPool
        env = native_mujoco.host_env(config.env, config.num_envs, delay=config.delay,
                                     episode_length=config.episode_length)
    if getattr(env, "batched", False):  # a host vector env (dcnjax.envs.host)
        check_host_env(config, env, mesh)
        train_env, obs_shape = env, tuple(env.observation_shape)
        if env.num_actions is not None:  # frames and discrete actions (Atari)
            actor = actor_critic or cnn_actor_critic(obs_shape, env.num_actions)
        else:
            actor = actor_critic or continuous_actor_critic(config, obs_shape[0], env.action_size)
        eval_env = env.evaluation_env(config.eval_envs) if config.eval_envs else None
        collect = collect or host_rollout.collect
    else:
        base_env = env if env is not None else dcn_envs.make_env(
            config.env, delay=config.delay, episode_length=config.episode_length
        )
        train_env = dcn_envs.training_env(base_env, config.num_envs)
        obs_shape = (dcn_envs.observation_size(base_env),)
        actor = actor_critic or continuous_actor_critic(config, obs_shape[0], base_env.action_size)
        eval_env = evaluation.evaluation_env(base_env, config.eval_envs) if config.eval_envs else None
        collect = collect or rollout_lib.collect
    shaping = config.shaping
    features = graph_features(shaping, actor, obs_shape) if shaping is not None else None
    episodic = shaping is not None and shaping.graph_mode == "episode"
    shaped_critic = shaping is not None and shaping.shaped_critic
    operators = tuple(operators) if operators is not None else arms_lib.operators([config])
    if shaping is not None and (not operators or set(operators) - {"dcn", "gcn"}):
        raise ValueError(f"operators must name 'dcn' and/or 'gcn', got {operators!r}")
    optimizer = ppo.optimizer(
        ppo.learning_rate(config.learning_rate, config.learning_rate_schedule,
                          config.num_updates * config.update_epochs * config.num_minibatches),
        config.max_grad_norm, eps=config.adam_eps, grad_clip=config.grad_clip,
    )
    dcn_optimizer = shaping_lib.dcn_optimizer(shaping) if shaping is not None else None
    num_iterations = config.num_iterations
    loss_fn = functools.partial(
        ppo.loss, actor=actor, clip_eps=config.clip_eps, value_coef=config.value_coef,
        entropy_coef=config.entropy_coef, shaped_critic=shaped_critic,
        minibatch_advantages=config.advantage_normalization == "minibatch",
    )

    def values(params, normalizer, obs):
        return actor.values(params, normalizer, obs, shaped_critic)

    observation_clip = None if math.isinf(config.observation_clip) else config.observation_clip

    def normalized(normalizer, obs):
        if not config.normalize_observations:
            return obs
        return running_statistics.normalize(obs, normalizer, max_abs_value=observation_clip)

    # ---- initial state ------------------------------------------------------------------
    def init_shaping(k_graph, k_dcn, normalizer, params) -> ShapingState:
        if episodic:
            return new_episode_state(k_dcn, normalizer, params)
        if features is not None:  # the graph's own statistics of its features
            feature_size = jax.eval_shape(features, params, normalizer, jnp.zeros((1, *obs_shape), jnp.float32)).shape[-1]
            normalizer = running_statistics.init_state(specs.Array((feature_size,), jnp.float32))
        return new_shaping_state(shaping, k_graph, k_dcn, normalizer, dcn_optimizer)

    def new_episode_state(k_dcn, normalizer, params) -> ShapingState:
        """graph_mode="episode": empty episode buffers of ``episode_length`` slots and a fresh
        network (the graph's other fields are unused)."""
        capacity = config.episode_length
        feature_size = jax.eval_shape(node_features, params, normalizer, jnp.zeros((1, *obs_shape), jnp.float32)).shape[-1]
        dcn_params = shaping.model.init(k_dcn, episode_graph.identity(capacity), jnp.zeros((capacity, feature_size)))
        one = jnp.zeros((1,))
        return ShapingState(
            graph=episode_graph.empty_buffer(config.num_envs, capacity, feature_size), params=dcn_params,
            opt_state=dcn_optimizer.init(dcn_params), pagerank_pi=one, node_phi=one, graph_statistics=normalizer,
            phi_permutation=jnp.zeros((1,), jnp.int32),
        )

    def node_features(params, normalizer, obs):
        """graph_mode="episode": a state's features as a node, unnormalised (the actor's hidden
        activations, the reference's), or the observation as the policy sees it."""
        return normalized(normalizer, obs) if features is None else features(params, normalizer, obs)

    def init(key, arm: arms_lib.Arm | None = None) -> TrainState:
        k_env, k_pol, k_val, k_sval, k_graph, k_dcn, key = jax.random.split(key, 7)
        params = actor.init(k_pol, k_val, k_sval)
        normalizer = running_statistics.init_state(specs.Array(obs_shape, jnp.float32))
        reward_normalizer = None
        if config.normalize_rewards:
            reward_normalizer = reward_norm.init(config.num_envs)
            reward_normalizer = reward_normalizer.replace(discounted_return=split(reward_normalizer.discounted_return))
        zeros = jnp.zeros((config.num_envs,))
        return TrainState(
            params=params,
            opt_state=optimizer.init(params),
            normalizer=normalizer,
            reward_normalizer=reward_normalizer,
            shaping=init_shaping(k_graph, k_dcn, normalizer, params) if shaping is not None else None,
            env_state=split(train_env.reset(k_env)),
            key=key,
            env_steps=jnp.zeros((), jnp.int32),
            episode_returns=RunningReturns(true=zeros, delayed=zeros),
            last_true_return=jnp.full((), jnp.nan),  # NaN until the first episode ends
            recent_returns=rollout_lib.no_recent_returns(),
            last_delayed_return=jnp.full((), jnp.nan),
            skipped_updates=jnp.zeros((), jnp.int32),
            halted=jnp.zeros((), jnp.bool_),
            arm=arm if arm is not None else arms_lib.arm_of(config),
        )

    # ---- 1. rollout and the reward PPO learns from ----------------------------------------
    def rollout(ts: TrainState, key) -> tuple[TrainState, Rollout, FinishedEpisodes]:
        env_state, running, finished, traj = collect(
            train_env, actor, ts.params, ts.normalizer, ts.env_state, ts.episode_returns, key,
            config.unroll_length * config.unrolls_per_batch, split,
        )
        count = finished.count
        any_finished = count > 0
        ts = ts.replace(
            env_state=env_state,
            episode_returns=running,
            env_steps=ts.env_steps + config.batch_size,
            last_true_return=jnp.where(any_finished, finished.true_sum / jnp.maximum(count, 1), ts.last_true_return),
            last_delayed_return=jnp.where(any_finished, finished.delayed_sum / jnp.maximum(count, 1), ts.last_delayed_return),
        )
        return ts, traj, finished

    def learning_reward(ts: TrainState, traj: Rollout) -> tuple[TrainState, jax.Array, jax.Array]:
        """The reward PPO, the graph and the shaping learn from, and the return std it is
        divided by. The statistics absorb the batch before it is normalised (Gymnasium's
        order); a non-finite reward leaves them as they were (the update is skipped anyway)."""
        if not config.normalize_rewards:
            return ts, traj.reward, jnp.ones(())
        updated = reward_norm.update(ts.reward_normalizer, traj.reward, traj.done, config.gamma)
        ts = ts.replace(reward_normalizer=health.select(health.all_finite(traj.reward), updated, ts.reward_normalizer))
        reward = reward_norm.normalize(ts.reward_normalizer, traj.reward, config.reward_clip)
        return ts, reward, ts.reward_normalizer.statistics.std

    # ---- 2.–5. graph, operator, DCN fit, potentials and F ---------------------------------
    def graph_inputs(state: ShapingState, params, traj: Rollout, normalizer, iteration):
        """The batch's states and successors as the graph sees them, and the statistics that
        normalised them: the observations by the policy's (``graph_statistics``), or the
        ``graph_features`` by their own running (or frozen) statistics."""
        if features is None:
            statistics = graph_statistics(shaping, state, normalizer, iteration)
            return statistics, normalized(statistics, traj.obs), normalized(statistics, traj.next_obs)
        x, x_next = features(params, normalizer, traj.obs), features(params, normalizer, traj.next_obs)
        # A feature constant until the statistics freeze (a score digit) must not be divided
        # by a vanishing std when it changes later: its std is floored, its value clipped.
        updated = running_statistics.update(state.graph_statistics, x, std_min_value=FEATURE_STD_MIN)
        statistics = graph_statistics(shaping, state, updated, iteration)
        normalize = functools.partial(running_statistics.normalize, mean_std=statistics, max_abs_value=FEATURE_CLIP)
        return statistics, normalize(x), normalize(x_next)

    def update_graph(state: ShapingState, params, traj: Rollout, reward, returns, normalizer, iteration):
        """Stage 2: the batch's transitions into G, states normalised as the graph sees them."""
        statistics, s, s_next = graph_inputs(state, params, traj, normalizer, iteration)
        graph = graph_lib.add_transitions(state.graph, s, s_next, reward, traj.done, returns)
        return state.replace(graph=graph, graph_statistics=statistics), s, s_next

    def fit_dcn(state: ShapingState, operator, iteration):
        """Stage 4: ``dcn_steps`` Adam steps every ``dcn_every`` iterations; between fits the
        loss reported is the current network's on the new graph."""
        def fit(st):
            params, opt_state, parts = shaping_lib.fit_network(
                st.params, st.opt_state, dcn_optimizer, st.graph, operator, shaping.dcn_steps, shaping
            )
            return st.replace(params=params, opt_state=opt_state), parts

        def keep(st):
            return st, shaping_lib.graph_loss(st.params, st.graph, operator, shaping)

        return jax.lax.cond((iteration - config.warmup_batches) % shaping.dcn_every == 0, fit, keep, state)

    def graph_operator(state: ShapingState, arm: arms_lib.Arm):
        """Stage 3: the operator of the run's method (of each method the program's runs use,
        the run's picked by its arm), its visitation, and the next PageRank's warm start (φ_DCN's
        ξ, also in a φ_GCN run of a shared program, whose own "PageRank" is the degree walk's)."""
        results = {op: shaping_lib.graph_operator(state.graph, dataclasses.replace(shaping, operator=op),
                                                  init=state.pagerank_pi) for op in operators}
        warm = results["dcn"][1].pi if "dcn" in results else state.pagerank_pi
        if len(results) == 1:
            return (*results[operators[0]], warm)
        picked = jax.tree.map(lambda d, g: jnp.where(arm.dcn, d, g), results["dcn"], results["gcn"])
        return (*picked, warm)

    def shape_batch(state: ShapingState, arm: arms_lib.Arm, params, traj: Rollout, reward, returns, normalizer,
                    iteration) -> Shaped:
        """Stages 2–5 on one batch (``reward``: the one PPO learns from, ``returns``: its
        λ-returns, the labels' return-to-go)."""
        with jax.named_scope("graph_sums"):
            state, s, s_next = update_graph(state, params, traj, reward, returns, normalizer, iteration)
        with jax.named_scope("operator"):
            operator, pr, warm_start = graph_operator(state, arm)
        with jax.named_scope("dcn_fit"):
            state, parts = fit_dcn(state, operator, iteration)
        with jax.named_scope("potentials"):
            graph = state.graph
            node_phi = controlled_potential(
                shaping, state, shaping_lib.node_potentials(state.params, graph, shaping, operator=(operator, pr)),
                constant_by_arm(shaping, arm),
            )
            nodes, next_nodes = graph_lib.assign_nodes(graph, s), graph_lib.assign_nodes(graph, s_next)
            phi, phi_next = node_phi[nodes], node_phi[next_nodes]
            F = shaping.scale * shaping_lib.shaping_reward(phi, phi_next, config.gamma, traj.terminated > 0)
        state = state.replace(pagerank_pi=warm_start, node_phi=node_phi)
        # φ_GCN's "PageRank" is the degree distribution, with residual 0.
        converged = pr.residual <= shaping.pagerank.tol if shaping.pagerank.solver == "power" else True
        ok = {
            "PageRank residual": health.all_finite(pr) & converged,
            "DCN loss": health.all_finite(parts),
            "DCN parameters": health.all_finite(state.params, state.opt_state),
            "potentials": health.all_finite(node_phi, F),
        }
        # A plain-PPO run of a shared program ignores the shaping: its health is not the run's.
        ok = {name: flag | ~arm.shaped for name, flag in ok.items()}
        return Shaped(state=state, F=F, potentials=(phi, phi_next),
                      stats=shaping_statistics(shaping, graph, node_phi, nodes, parts, pr), ok=ok)

    def shape_episodes(state: ShapingState, arm: arms_lib.Arm, params, normalizer, traj: Rollout, reward) -> Shaped:
        """graph_mode="episode" (the φ_GCN reference's recipe, :mod:`dcnjax.episode_graph`): one
        step of the network on each episode's chain as it ends (φ_DCN: eq. 11's operator on the
        directed chain; φ_GCN: D̃⁻¹(A + I) on the undirected one), then Φ of the batch's states
        through the identity adjacency with the newest network, and F = γΦ(s') − Φ(s)."""
        mu = shaping.pagerank.mu

        def chain(length, n):
            ops = {op: episode_graph.chain_operator(op, length, n, mu) for op in operators}
            if len(ops) == 1:
                return ops[operators[0]]
            return jax.tree.map(lambda d, g: jnp.where(arm.dcn, d, g), ops["dcn"], ops["gcn"])

        with jax.named_scope("graph_sums"):
            x, x_next = node_features(params, normalizer, traj.obs), node_features(params, normalizer, traj.next_obs)
        with jax.named_scope("dcn_fit"):
            dcn_params, opt_state, buffer, fits = episode_graph.fit_episodes(
                state.params, state.opt_state, dcn_optimizer, shaping.model.apply, state.graph, x, reward, traj.done,
                chain, shaping.eta, shaping.payout_threshold,
            )
        with jax.named_scope("potentials"):
            def potential_of(h):
                flat = h.reshape((-1, h.shape[-1]))
                logits = shaping.model.apply(dcn_params, episode_graph.identity(flat.shape[0]), flat)
                return jax.nn.softmax(logits, axis=-1)[:, 1].reshape(h.shape[:-1])

            own_phi, own_next = potential_of(x), potential_of(x_next)
            constant, level = constant_by_arm(shaping, arm), jnp.mean(own_phi)  # a constant Φ's level
            phi, phi_next = constant_if(constant, own_phi, level), constant_if(constant, own_next, level)
            F = shaping.scale * shaping_lib.shaping_reward(phi, phi_next, config.gamma, traj.terminated > 0)
        state = state.replace(graph=buffer, params=dcn_params, opt_state=opt_state)
        ok = {
            "DCN loss": health.all_finite(fits.loss),
            "DCN parameters": health.all_finite(state.params, state.opt_state),
            "potentials": health.all_finite(phi, F),
        }
        ok = {name: flag | ~arm.shaped for name, flag in ok.items()}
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
            "potential_return_spearman": zero,  # set from A_comb in the advantages stage
        }
        return Shaped(state=state, F=F, potentials=(phi, phi_next), stats=stats, ok=ok)

    # ---- 6. advantages ------------------------------------------------------------------
    def gae_of(reward, v, v_next, traj: Rollout, lam):
        return gae(reward, v, v_next, traj.terminated, traj.done, config.gamma, lam)

    def mixed_advantages(advantages, traj: Rollout, reward, F, potentials, v_next, v_shaped, v_shaped_next,
                         arm: arms_lib.Arm):
        """A_Φ (GAE(r + F), or the reference's A_comb), the δ-mix with the environment's A, and
        the diagnostics of F's effect on them."""
        stats = {}
        if shaping.shaped_advantage == "monte_carlo":
            def a_comb(phi, phi_next):
                return monte_carlo_advantage(reward, phi, phi_next, v_next, traj.terminated, traj.done, config.gamma)

            phi, phi_next = potentials
            shaped_adv = a_comb(shaping.scale * phi, shaping.scale * phi_next)
            unshaped = a_comb(jnp.zeros_like(phi), jnp.zeros_like(phi_next))  # the discounted return to the cut
            shaped_targets = shaped_adv + v_shaped
            share = diagnostics.std_ratio(shaped_adv - unshaped, shaped_adv)
            if episodic:
                stats["potential_return_spearman"] = diagnostics.spearman(phi.ravel(), unshaped.ravel(), jnp.ones(phi.size, bool))
        else:
            shaped_adv, shaped_targets = gae_of(reward + F, v_shaped, v_shaped_next, traj, config.gae_lambda)
            share = diagnostics.shaping_advantage_share(
                F, traj.terminated, traj.done, shaped_adv, config.gamma, config.gae_lambda
            )
        advantage = mix_advantages(advantages, shaped_adv, arm.delta, arm.shaped_weight)
        stats.update({
            "shaping_to_reward_std": diagnostics.std_ratio(F, reward),
            "shaping_advantage_share": share,
            "advantage_correlation": diagnostics.pearson(advantages, shaped_adv),
        })
        return advantage, shaped_targets, stats

    # ---- the update of one batch (stages 2–7) ----------------------------------------------
    def learn(ts: TrainState, traj: Rollout, reward, index, k_ppo):
        """Stages 2–7 on one batch; returns the new state, the iteration's metrics and its
        health code. Values, the graph's inputs and the PPO update all use the normaliser that
        acted in the rollout."""
        normalizer = ts.normalizer
        ok = input_health(traj)
        reward = reward * config.reward_scale
        with jax.named_scope("advantages"):
            v, v_shaped = values(ts.params, normalizer, traj.obs)
            v_next, v_shaped_next = values(ts.params, normalizer, traj.next_obs)
            # The run's own λ (its arm's: a plain-PPO run of a shared program may have another);
            # shaping runs share the template's, which their labels and A_Φ read.
            advantages, targets = gae_of(reward, v, v_next, traj, ts.arm.gae_lambda)
        stats = {name: jnp.zeros(()) for name in LEARN_METRICS}
        if shaping is None:
            shaped_targets = targets
            with jax.named_scope("advantages"):
                advantage = standardize(advantages)
        else:
            if episodic:
                shaped = shape_episodes(ts.shaping, ts.arm, ts.params, normalizer, traj, reward)
            else:
                returns_to_go = targets if shaping.label_lambda == config.gae_lambda else gae_of(
                    reward, v, v_next, traj, shaping.label_lambda
                )[1]
                shaped = shape_batch(ts.shaping, ts.arm, ts.params, traj, reward, returns_to_go, normalizer, index)
            ok.update(shaped.ok)
            # A bad shaping update is discarded whole (graph, DCN, ξ, Φ) and shapes nothing.
            ts, F, potentials = accept_shaping(ts, shaped, ok)
            shaping_stats = {**shaped.stats, "shaping_mean": jnp.mean(F), "shaping_std": jnp.std(F)}
            with jax.named_scope("advantages"):
                advantage, shaped_targets, advantage_stats = mixed_advantages(
                    advantages, traj, reward, F, potentials, v_next, v_shaped, v_shaped_next, ts.arm
                )
            shaping_stats.update(advantage_stats)
            # A plain-PPO run of a shared program reports no shaping, as a plain-PPO program.
            stats.update({k: jnp.where(ts.arm.shaped, v, 0.0) for k, v in shaping_stats.items()})
        batch = to_batch(traj, advantage, targets, shaped_targets)
        with jax.named_scope("ppo_update"):
            params, opt_state, ppo_info = ppo.update(
                ts.params, ts.opt_state, normalizer, split(batch), k_ppo, optimizer=optimizer, loss_fn=loss_fn,
                update_epochs=config.update_epochs, num_minibatches=config.num_minibatches, split=split,
            )
        ts, ok = accept_ppo(ts, params, opt_state, ppo_info, ok)
        stats.update(ppo_info)
        return ts, stats, health.mask(ok)

    def to_batch(traj: Rollout, advantage, targets, shaped_targets) -> ppo.PPOBatch:
        flat = lambda x: x.reshape((config.batch_size,) + x.shape[2:])
        return ppo.PPOBatch(
            obs=flat(traj.obs), raw_action=flat(traj.raw_action), log_prob=flat(traj.log_prob),
            advantage=flat(advantage), target=flat(targets), shaped_target=flat(shaped_targets),
        )

    # ---- health: what a bad value discards (dcnjax.rl.health) ----------------------------------
    def input_health(traj: Rollout) -> dict[str, jax.Array]:
        return {"observation": health.all_finite(traj.obs, traj.next_obs), "reward": health.all_finite(traj.reward)}

    def accept_shaping(ts: TrainState, shaped: Shaped, ok):
        keep = health.all_ok(ok, ("observation", "reward", *shaped.ok))
        potentials = tuple(jnp.where(keep, phi, 0.0) for phi in shaped.potentials)
        return ts.replace(shaping=health.select(keep, shaped.state, ts.shaping)), jnp.where(keep, shaped.F, 0.0), potentials

    def accept_ppo(ts: TrainState, params, opt_state, ppo_info, ok):
        ok = {**ok, "PPO loss": health.all_finite(ppo_info), "PPO gradients": health.all_finite(params, opt_state)}
        keep = health.all_ok(ok, ("observation", "reward", "PPO loss", "PPO gradients"))
        return ts.replace(
            params=health.select(keep, params, ts.params), opt_state=health.select(keep, opt_state, ts.opt_state)
        ), ok

    def warm_up(ts: TrainState, traj: Rollout, reward, index, k_ppo):
        """The first batch only primes the observation statistics (no update trains on raw
        observations); it counts towards the budget."""
        return ts, {name: jnp.zeros(()) for name in LEARN_METRICS}, health.mask(input_health(traj))

    # ---- 8. observation normaliser --------------------------------------------------------
    def update_normalizer(ts: TrainState, traj: Rollout, code):
        if not config.normalize_observations:
            return ts
        obs_ok = (code & health.BITS["observation"]) == 0
        return ts.replace(normalizer=health.select(obs_ok, running_statistics.update(ts.normalizer, traj.obs), ts.normalizer))

    def count_failures(before: TrainState, ts: TrainState, code):
        """Count a bad iteration; under ``on_nonfinite="stop"`` a halted run keeps its last good
        state and its later iterations change nothing."""
        bad = code != 0
        ts = ts.replace(skipped_updates=ts.skipped_updates + bad.astype(jnp.int32))
        if config.on_nonfinite == "stop":
            ts = health.select(before.halted, before, ts.replace(halted=bad))
            code = jnp.where(before.halted, 0, code)
        return ts, code

    # ---- evaluation of the updated policy (dcnjax.rl.evaluation) --------------------------------
    def evaluate(ts: TrainState, index, key) -> Metrics:
        """``eval_return`` and ``eval_return_std`` at the scheduled iterations, NaN between."""
        nan = {"eval_return": jnp.full((), jnp.nan), "eval_return_std": jnp.full((), jnp.nan)}
        if eval_env is None:
            return nan

        def play(ts):
            mean, std = evaluation.evaluate(eval_env, actor, ts.params, ts.normalizer, key, config.episode_length)
            return {"eval_return": mean, "eval_return_std": std}

        due = evaluation.schedule(index, warmup=config.warmup_batches, num_iterations=num_iterations,
                                  every=config.evaluation_period)
        # `index` is unbatched under vmap over seeds, so this is a real branch.
        return jax.lax.cond(due, play, lambda ts: nan, ts)

    # ---- one iteration ------------------------------------------------------------------
    @jax.named_scope("iteration")
    def iteration(ts: TrainState, index):
        before = ts
        k_eval = jax.random.fold_in(ts.key, EVALUATION_STREAM)  # leaves the training's keys as they are
        key, k_roll, k_ppo = iteration_keys(ts.key)
        ts = ts.replace(key=key)
        with jax.named_scope("rollout"):
            running = ts.episode_returns.true
            ts, traj, finished = rollout(ts, k_roll)
            ts = ts.replace(recent_returns=rollout_lib.record_returns(ts.recent_returns, running, traj.true_reward, traj.done))
            if config.time_limit_as_termination:  # the reference's masks: no bootstrap across any end
                traj = traj.replace(terminated=traj.done)
            if config.delay != 1:  # an undelayed run of a delayed program learns from the per-step reward
                traj = traj.replace(reward=jnp.where(ts.arm.undelayed, traj.true_reward, traj.reward))
        with jax.named_scope("reward_normalizer"):
            ts, reward, return_std = learning_reward(ts, traj)
        # Each env's consecutive unrolls side by side: (unroll_length, num_envs · unrolls_per_batch).
        traj, reward = split(rollout_lib.as_segments((traj, reward), config.unrolls_per_batch), axis=1)
        # `index` comes from the scan, not from the (vmapped) state: the cond stays a branch.
        ts, stats, code = jax.lax.cond(index < config.warmup_batches, warm_up, learn, ts, traj, reward, index, k_ppo)
        with jax.named_scope("normalizer"):
            ts = update_normalizer(ts, traj, code)
        ts, code = count_failures(before, ts, code)
        with jax.named_scope("evaluation"):
            stats.update(evaluate(ts, index, k_eval))
        stats.update(
            iteration=index.astype(jnp.float32),
            env_steps=ts.env_steps.astype(jnp.float32),
            true_return=ts.last_true_return,
            delayed_return=ts.last_delayed_return,
            episodes=finished.count,
            true_return_sum=finished.true_sum,
            recent_return=ts.recent_returns.mean(),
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

    def train(key: jax.Array, arm: arms_lib.Arm | None = None) -> tuple[TrainState, Metrics]:
        return jax.lax.scan(iteration, init(key, arm), jnp.arange(num_iterations, dtype=jnp.int32))

    return Trainer(init=init, run=run, train=train, num_iterations=num_iterations, actor=actor, env=train_env)
