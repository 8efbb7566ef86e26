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
recipe (``ShapingConfig.graph_mode="episode"``, :func:`dcnjax.rl.config.with_reference_recipe`)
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

import functools
import math
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import optax
from brax.training.acme import running_statistics, specs
from flax import struct

from dcnjax import episode_graph, graph as graph_lib, shaper as shaper_lib, shaping as shaping_lib
from dcnjax.shaper import FEATURE_CLIP, FEATURE_STD_MIN, Shaper, ShapingState, ShapingStep, Transitions, Variant, make_shaper
from dcnjax.envs import factory
from dcnjax.rl import arms as arms_lib, devices as devices_lib, diagnostics, evaluation, health, host_rollout, ppo
from dcnjax.rl import reward_normalization as reward_norm, rollout as rollout_lib
from dcnjax.rl.advantages import gae, mix_advantages, monte_carlo_advantage, standardize
from dcnjax.rl.config import TrainConfig
from dcnjax.rl.policy import (
    ActorCritic,
    cnn_actor_critic,
    gaussian_actor_critic,
    minatar_actor_critic,
    mlp_actor_critic,
)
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
    #: On host envs: ``step(state, index, batch)``, one iteration on a batch stepped around the
    #: program (:class:`~dcnjax.rl.host_loop.HostLoop`'s :class:`~dcnjax.rl.host_rollout.HostBatch`).
    step: Callable[["TrainState", jax.Array, Any], tuple["TrainState", Metrics]] | None = None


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


def iteration_keys(key: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """An iteration's keys from the state's: the next state's key, the rollout's, PPO's."""
    key, k_roll, k_ppo = jax.random.split(key, 3)
    return key, k_roll, k_ppo


def graph_features(shaping: shaping_lib.ShapingConfig, actor: ActorCritic, obs_shape: tuple[int, ...]):
    """``graph_features``' function ``(params, normalizer, obs) -> features``, or ``None`` for
    the observations themselves (which must then be vectors)."""
    if shaping.graph_features == "observation":
        if len(obs_shape) != 1:
            raise ValueError(
                f"graph_features='observation' needs vector observations, got shape {obs_shape}; "
                "use 'frame' or 'embedding' for pixels, 'flattened' for MinAtar's grids"
            )
        return None
    if shaping.graph_features == "frame":
        if len(obs_shape) < 3:
            raise ValueError(f"graph_features='frame' needs frame stacks (stack, H, W), got shape {obs_shape}")
        graph_lib.pooled_frame(jnp.zeros((1, *obs_shape), jnp.uint8), shaping.graph_frame_size)  # checks the size
        return lambda params, normalizer, obs: graph_lib.pooled_frame(obs, shaping.graph_frame_size)
    if shaping.graph_features == "flattened":
        size = len(obs_shape)
        return lambda params, normalizer, obs: jnp.asarray(obs, jnp.float32).reshape(obs.shape[:obs.ndim - size] + (-1,))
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
    a new process whose host envs restart their episodes (:func:`with_new_envs`) needs it too: else the first new episode of each env would be chained onto the lost one's
    nodes and fitted as one episode."""
    if state.shaping is None or not isinstance(state.shaping.graph, episode_graph.EpisodeBuffer):
        return state
    buffer = state.shaping.graph
    return state.replace(shaping=state.shaping.replace(graph=buffer.replace(length=jnp.zeros_like(buffer.length))))


def with_new_envs(state: TrainState, env) -> TrainState:
    """A (seed-vmapped) training state restored in a new process, with ``env``'s new host envs
    (:meth:`dcnjax.envs.host.HostVectorEnv.restart`, seeded by each seed's key), no episode in
    flight, and none in the shaping's episode buffers (:func:`without_episodes_in_flight`).
    Jitted: call on the host."""
    def fresh(ts):
        zeros = jnp.zeros_like(ts.episode_returns.true)
        return ts.replace(env_state=env.restart(ts.key), episode_returns=ts.episode_returns.replace(true=zeros, delayed=zeros))

    return without_episodes_in_flight(jax.jit(jax.vmap(fresh))(state))


def seed_keys(seeds) -> jax.Array:
    """Stacked raw PRNG keys, one per seed, for ``jax.vmap(train)``."""
    return jnp.stack([jax.random.PRNGKey(int(s)) for s in seeds])


def variant_of(arm: arms_lib.Arm) -> Variant:
    """What the shaping step reads of a run's arm."""
    return Variant(dcn=arm.dcn, constant_potential=arm.constant_potential, shaped=arm.shaped)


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
    envs = factory.training_envs(config.env, config.num_envs, delay=config.delay, episode_length=config.episode_length,
                                 eval_envs=config.eval_envs, env=env, normalize_observations=config.normalize_observations,
                                 split_over_devices=mesh is not None)
    obs_shape = envs.observation_shape
    if envs.observations == "minatar":  # 10×10 grids of channels and discrete actions
        actor = actor_critic or minatar_actor_critic(obs_shape, envs.num_actions)
    elif envs.num_actions is not None:  # frames and discrete actions (Atari)
        actor = actor_critic or cnn_actor_critic(obs_shape, envs.num_actions)
    else:
        actor = actor_critic or continuous_actor_critic(config, obs_shape[0], envs.action_size)
    shaping = config.shaping
    operators = tuple(operators) if operators is not None else arms_lib.operators([config])
    optimizer = ppo.optimizer(
        ppo.learning_rate(config.learning_rate, config.learning_rate_schedule,
                          config.num_updates * config.update_epochs * config.num_minibatches),
        config.max_grad_norm, eps=config.adam_eps, grad_clip=config.grad_clip,
    )
    dcn_optimizer = shaping_lib.dcn_optimizer(shaping) if shaping is not None else None
    setup = Setup(
        config=config, actor=actor, train_env=envs.train, eval_env=envs.evaluation, env_delay=envs.delay,
        obs_shape=obs_shape,
        collect=collect or (host_rollout.collect if envs.host else rollout_lib.collect),
        split=functools.partial(devices_lib.split_envs, mesh=mesh), optimizer=optimizer,
        loss_fn=functools.partial(
            ppo.loss, actor=actor, clip_eps=config.clip_eps, value_coef=config.value_coef,
            entropy_coef=config.entropy_coef, shaped_critic=shaping is not None and config.shaped_critic,
            minibatch_advantages=config.advantage_normalization == "minibatch",
            value_clip=config.clip_eps if config.value_clip else None,
        ),
        features=graph_features(shaping, actor, obs_shape) if shaping is not None else None,
        shaper=make_shaper(
            shaping, gamma=config.gamma, operators=operators, optimizer=dcn_optimizer, num_envs=config.num_envs,
            episode_length=config.episode_length,
            fit_due=lambda iteration: (iteration - config.warmup_batches) % config.dcn_every == 0,
        ) if shaping is not None else None,
        progress=progress,
    )
    return Trainer(init=functools.partial(init, setup), run=functools.partial(run, setup),
                   train=functools.partial(train, setup), num_iterations=config.num_iterations, actor=actor,
                   env=envs.train, step=functools.partial(host_step, setup) if envs.host else None)


class Setup(NamedTuple):
    """What every stage of a run reads and none changes: built once by :func:`make_trainer`."""

    config: TrainConfig
    actor: ActorCritic
    train_env: Any
    eval_env: Any  # or None: no evaluation
    env_delay: int  # the delay train_env pays its reward with (the env's own: dcnjax.envs.factory)
    obs_shape: tuple[int, ...]
    collect: Callable  # the rollout that steps train_env
    split: Callable  # devices_lib.split_envs over the run's mesh (identity without one)
    optimizer: optax.GradientTransformation  # PPO's
    loss_fn: Callable  # PPO's loss, its coefficients bound
    features: Callable | None  # graph_features' function, or None for the observations
    shaper: Shaper | None  # the shaping step (dcnjax.shaper), or None for plain PPO
    progress: ProgressFn | None  # the host's per-iteration callback

    @property
    def episodic(self) -> bool:
        return self.config.shaping is not None and self.config.shaping.graph_mode == "episode"

    @property
    def shaped_critic(self) -> bool:
        return self.config.shaping is not None and self.config.shaped_critic


def values(setup: Setup, params, normalizer, obs):
    return setup.actor.values(params, normalizer, obs, setup.shaped_critic)


def normalized(setup: Setup, normalizer, obs):
    """The observations as the policy sees them (Brax's running statistics, clipped)."""
    config = setup.config
    if not config.normalize_observations:
        return obs
    observation_clip = None if math.isinf(config.observation_clip) else config.observation_clip
    return running_statistics.normalize(obs, normalizer, max_abs_value=observation_clip)


def node_features(setup: Setup, params, normalizer, obs):
    """graph_mode="episode": a state's features as a node, unnormalised (the actor's hidden
    activations, the reference's), or the observation as the policy sees it."""
    return normalized(setup, normalizer, obs) if setup.features is None else setup.features(params, normalizer, obs)


# ---- initial state ------------------------------------------------------------------------------
def init_shaping(setup: Setup, k_graph, k_dcn, normalizer, params) -> ShapingState:
    """An empty graph (or episode buffers) and a fresh network, over the states as the graph sees them."""
    example = lambda: jnp.zeros((1, *setup.obs_shape), jnp.float32)  # noqa: E731 (made only where needed)
    if setup.episodic:
        feature_size = jax.eval_shape(functools.partial(node_features, setup), params, normalizer, example()).shape[-1]
        return setup.shaper.init(k_graph, k_dcn, normalizer, feature_size)
    if setup.features is not None:  # the graph's own statistics of its features
        feature_size = jax.eval_shape(setup.features, params, normalizer, example()).shape[-1]
        normalizer = running_statistics.init_state(specs.Array((feature_size,), jnp.float32))
    return setup.shaper.init(k_graph, k_dcn, normalizer)


def init(setup: Setup, key, arm: arms_lib.Arm | None = None) -> TrainState:
    """A run's first state: fresh networks, statistics, envs (reset by the key) and shaping."""
    config = setup.config
    k_env, k_pol, k_val, k_sval, k_graph, k_dcn, key = jax.random.split(key, 7)
    params = setup.actor.init(k_pol, k_val, k_sval)
    normalizer = running_statistics.init_state(specs.Array(setup.obs_shape, jnp.float32))
    reward_normalizer = None
    if config.normalize_rewards:
        reward_normalizer = reward_norm.init(config.num_envs)
        reward_normalizer = reward_normalizer.replace(discounted_return=setup.split(reward_normalizer.discounted_return))
    zeros = jnp.zeros((config.num_envs,))
    return TrainState(
        params=params,
        opt_state=setup.optimizer.init(params),
        normalizer=normalizer,
        reward_normalizer=reward_normalizer,
        shaping=init_shaping(setup, k_graph, k_dcn, normalizer, params) if setup.shaper is not None else None,
        env_state=setup.split(setup.train_env.reset(k_env)),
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


# ---- 1. rollout and the reward PPO learns from ---------------------------------------------------
def rollout(setup: Setup, ts: TrainState, key) -> tuple[TrainState, Rollout, FinishedEpisodes]:
    """``unroll_length × unrolls_per_batch`` steps of every env under the state's policy."""
    config = setup.config
    env_state, running, finished, traj = setup.collect(
        setup.train_env, setup.actor, ts.params, ts.normalizer, ts.env_state, ts.episode_returns, key,
        config.unroll_length * config.unrolls_per_batch, setup.split,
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


def learning_reward(setup: Setup, ts: TrainState, traj: Rollout) -> tuple[TrainState, jax.Array, jax.Array]:
    """The reward PPO, the graph and the shaping learn from, and the return std it is
    divided by. The statistics absorb the batch before it is normalised (Gymnasium's
    order); a non-finite reward leaves them as they were (the update is skipped anyway)."""
    config = setup.config
    if not config.normalize_rewards:
        return ts, traj.reward, jnp.ones(())
    updated = reward_norm.update(ts.reward_normalizer, traj.reward, traj.done, config.gamma)
    ts = ts.replace(reward_normalizer=health.select(health.all_finite(traj.reward), updated, ts.reward_normalizer))
    reward = reward_norm.normalize(ts.reward_normalizer, traj.reward, config.reward_clip)
    return ts, reward, ts.reward_normalizer.statistics.std


# ---- 2.–5. graph, operator, DCN fit, potentials and F (dcnjax.shaper) ----------------------------
def graph_inputs(setup: Setup, state: ShapingState, params, traj: Rollout, normalizer, iteration):
    """The batch's states and successors as the graph sees them, and the statistics that
    normalised them: the observations by the policy's (``graph_statistics``), or the
    ``graph_features`` by their own running (or frozen) statistics."""
    shaping, features = setup.config.shaping, setup.features
    if features is None:
        statistics = shaper_lib.graph_statistics(shaping, state, normalizer, iteration)
        return (statistics, normalized(setup, statistics, traj.obs), normalized(setup, statistics, traj.next_obs))
    x, x_next = features(params, normalizer, traj.obs), features(params, normalizer, traj.next_obs)
    # A feature constant until the statistics freeze (a score digit) must not be divided
    # by a vanishing std when it changes later: its std is floored, its value clipped.
    updated = running_statistics.update(state.graph_statistics, x, std_min_value=FEATURE_STD_MIN)
    statistics = shaper_lib.graph_statistics(shaping, state, updated, iteration)
    normalize = functools.partial(running_statistics.normalize, mean_std=statistics, max_abs_value=FEATURE_CLIP)
    return statistics, normalize(x), normalize(x_next)


def shape(setup: Setup, ts: TrainState, traj: Rollout, reward, returns, iteration) -> ShapingStep:
    """Stages 2–5 on one batch (``reward``: the one PPO learns from, ``returns``: its
    λ-returns, the labels' return-to-go): the states as the graph sees them, then the shaping
    step (:mod:`dcnjax.shaper`; graph_mode="episode", the φ_GCN reference's recipe: the nodes'
    features, then one network step on each episode's chain as it ends)."""
    state, normalizer = ts.shaping, ts.normalizer
    if setup.episodic:
        with jax.named_scope("graph_sums"):
            x = node_features(setup, ts.params, normalizer, traj.obs)
            x_next = node_features(setup, ts.params, normalizer, traj.next_obs)
        return setup.shaper.update(state, Transitions(x, x_next, reward, traj.done, traj.terminated), None,
                                   variant_of(ts.arm))
    with jax.named_scope("graph_sums"):
        statistics, s, s_next = graph_inputs(setup, state, ts.params, traj, normalizer, iteration)
    batch = Transitions(s, s_next, reward, traj.done, traj.terminated, returns)
    return setup.shaper.update(state.replace(graph_statistics=statistics), batch, iteration, variant_of(ts.arm))


# ---- 6. advantages -------------------------------------------------------------------------------
def gae_of(setup: Setup, reward, v, v_next, traj: Rollout, lam):
    return gae(reward, v, v_next, traj.terminated, traj.done, setup.config.gamma, lam)


def mixed_advantages(setup: Setup, advantages, traj: Rollout, reward, F, potentials, v_next, v_shaped, v_shaped_next,
                     arm: arms_lib.Arm):
    """A_Φ (GAE(r + F), or the reference's A_comb), the δ-mix with the environment's A, and
    the diagnostics of F's effect on them."""
    config, shaping = setup.config, setup.config.shaping
    stats = {}
    if config.shaped_advantage == "monte_carlo":
        def a_comb(phi, phi_next):
            return monte_carlo_advantage(reward, phi, phi_next, v_next, traj.terminated, traj.done, config.gamma)

        phi, phi_next = potentials
        shaped_adv = a_comb(shaping.scale * phi, shaping.scale * phi_next)
        unshaped = a_comb(jnp.zeros_like(phi), jnp.zeros_like(phi_next))  # the discounted return to the cut
        shaped_targets = shaped_adv + v_shaped
        share = diagnostics.std_ratio(shaped_adv - unshaped, shaped_adv)
        if setup.episodic:
            stats["potential_return_spearman"] = diagnostics.spearman(phi.ravel(), unshaped.ravel(), jnp.ones(phi.size, bool))
    else:
        shaped_adv, shaped_targets = gae_of(setup, reward + F, v_shaped, v_shaped_next, traj, config.gae_lambda)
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


# ---- the update of one batch (stages 2–7) --------------------------------------------------------
def learn(setup: Setup, ts: TrainState, traj: Rollout, reward, index, k_ppo):
    """Stages 2–7 on one batch; returns the new state, the iteration's metrics and its
    health code. Values, the graph's inputs and the PPO update all use the normaliser that
    acted in the rollout."""
    config, shaping = setup.config, setup.config.shaping
    normalizer = ts.normalizer
    ok = input_health(traj)
    reward = reward * config.reward_scale
    with jax.named_scope("advantages"):
        v, v_shaped = values(setup, ts.params, normalizer, traj.obs)
        v_next, v_shaped_next = values(setup, ts.params, normalizer, traj.next_obs)
        # The run's own λ (its arm's: a plain-PPO run of a shared program may have another);
        # shaping runs share the template's, which their labels and A_Φ read.
        advantages, targets = gae_of(setup, reward, v, v_next, traj, ts.arm.gae_lambda)
    stats = {name: jnp.zeros(()) for name in LEARN_METRICS}
    if shaping is None:
        shaped_targets = targets
        with jax.named_scope("advantages"):
            advantage = standardize(advantages)
    else:
        returns_to_go = None
        if not setup.episodic:
            returns_to_go = targets if shaping.label_lambda == config.gae_lambda else gae_of(
                setup, reward, v, v_next, traj, shaping.label_lambda
            )[1]
        shaped = shape(setup, ts, traj, reward, returns_to_go, index)
        ok.update(shaped.ok)
        # A bad shaping update is discarded whole (graph, DCN, ξ, Φ) and shapes nothing.
        ts, F, potentials = accept_shaping(ts, shaped, ok)
        shaping_stats = {**shaped.stats, "shaping_mean": jnp.mean(F), "shaping_std": jnp.std(F)}
        with jax.named_scope("advantages"):
            advantage, shaped_targets, advantage_stats = mixed_advantages(
                setup, advantages, traj, reward, F, potentials, v_next, v_shaped, v_shaped_next, ts.arm
            )
        shaping_stats.update(advantage_stats)
        # A plain-PPO run of a shared program reports no shaping, as a plain-PPO program.
        stats.update({k: jnp.where(ts.arm.shaped, v, 0.0) for k, v in shaping_stats.items()})
    batch = to_batch(config, traj, advantage, targets, shaped_targets, v)
    with jax.named_scope("ppo_update"):
        params, opt_state, ppo_info = ppo.update(
            ts.params, ts.opt_state, normalizer, setup.split(batch), k_ppo, optimizer=setup.optimizer,
            loss_fn=setup.loss_fn, update_epochs=config.update_epochs, num_minibatches=config.num_minibatches,
            split=setup.split,
        )
    ts, ok = accept_ppo(ts, params, opt_state, ppo_info, ok)
    stats.update(ppo_info)
    return ts, stats, health.mask(ok)


def to_batch(config: TrainConfig, traj: Rollout, advantage, targets, shaped_targets, v) -> ppo.PPOBatch:
    flat = lambda x: x.reshape((config.batch_size,) + x.shape[2:])
    return ppo.PPOBatch(
        obs=flat(traj.obs), raw_action=flat(traj.raw_action), log_prob=flat(traj.log_prob),
        advantage=flat(advantage), target=flat(targets), shaped_target=flat(shaped_targets),
        value=flat(v) if config.value_clip else None,
    )


# ---- health: what a bad value discards (dcnjax.rl.health) ----------------------------------------
def input_health(traj: Rollout) -> dict[str, jax.Array]:
    return {"observation": health.all_finite(traj.obs, traj.next_obs), "reward": health.all_finite(traj.reward)}


def accept_shaping(ts: TrainState, shaped: ShapingStep, ok):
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


# ---- 8. observation normaliser -------------------------------------------------------------------
def update_normalizer(config: TrainConfig, ts: TrainState, traj: Rollout, code):
    if not config.normalize_observations:
        return ts
    obs_ok = (code & health.BITS["observation"]) == 0
    return ts.replace(normalizer=health.select(obs_ok, running_statistics.update(ts.normalizer, traj.obs), ts.normalizer))


def count_failures(config: TrainConfig, before: TrainState, ts: TrainState, code):
    """Count a bad iteration; under ``on_nonfinite="stop"`` a halted run keeps its last good
    state and its later iterations change nothing."""
    bad = code != 0
    ts = ts.replace(skipped_updates=ts.skipped_updates + bad.astype(jnp.int32))
    if config.on_nonfinite == "stop":
        ts = health.select(before.halted, before, ts.replace(halted=bad))
        code = jnp.where(before.halted, 0, code)
    return ts, code


# ---- 9. evaluation of the updated policy (dcnjax.rl.evaluation) ----------------------------------
def evaluate(setup: Setup, ts: TrainState, index, key) -> Metrics:
    """``eval_return`` and ``eval_return_std`` at the scheduled iterations, NaN between."""
    config = setup.config
    nan = {"eval_return": jnp.full((), jnp.nan), "eval_return_std": jnp.full((), jnp.nan)}
    if setup.eval_env is None:
        return nan

    def play(ts):
        mean, std = evaluation.evaluate(setup.eval_env, setup.actor, ts.params, ts.normalizer, key, config.episode_length,
                                        sampled=config.eval_policy == "sampled")
        return {"eval_return": mean, "eval_return_std": std}

    due = evaluation.schedule(index, warmup=config.warmup_batches, num_iterations=config.num_iterations,
                              every=config.evaluation_period)
    # `index` is unbatched under vmap over seeds, so this is a real branch.
    return jax.lax.cond(due, play, lambda ts: nan, ts)


# ---- one iteration (Algorithm 1's loop body) -----------------------------------------------------
@jax.named_scope("iteration")
def iteration(setup: Setup, ts: TrainState, index):
    config = setup.config
    before = ts
    k_eval = jax.random.fold_in(ts.key, EVALUATION_STREAM)  # leaves the training's keys as they are
    key, k_roll, k_ppo = iteration_keys(ts.key)
    ts = ts.replace(key=key)
    with jax.named_scope("rollout"):
        running = ts.episode_returns.true
        ts, traj, finished = rollout(setup, ts, k_roll)
        ts = ts.replace(recent_returns=rollout_lib.record_returns(ts.recent_returns, running, traj.true_reward, traj.done))
        if config.time_limit_as_termination:  # the reference's masks: no bootstrap across any end
            traj = traj.replace(terminated=traj.done)
        if setup.env_delay != 1:  # an undelayed run of a delayed program learns from the per-step reward
            traj = traj.replace(reward=jnp.where(ts.arm.undelayed, traj.true_reward, traj.reward))
    with jax.named_scope("reward_normalizer"):
        ts, reward, return_std = learning_reward(setup, ts, traj)
    # Each env's consecutive unrolls side by side: (unroll_length, num_envs · unrolls_per_batch).
    traj, reward = setup.split(rollout_lib.as_segments((traj, reward), config.unrolls_per_batch), axis=1)
    # `index` comes from the scan, not from the (vmapped) state: the cond stays a branch.
    ts, stats, code = jax.lax.cond(index < config.warmup_batches, warm_up, functools.partial(learn, setup),
                                   ts, traj, reward, index, k_ppo)
    with jax.named_scope("normalizer"):
        ts = update_normalizer(config, ts, traj, code)
    ts, code = count_failures(config, before, ts, code)
    with jax.named_scope("evaluation"):
        stats.update(evaluate(setup, ts, index, k_eval))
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
    if setup.progress is not None:
        jax.debug.callback(setup.progress, stats)
    return ts, stats


def past_budget(ts: TrainState, index):
    # Every metric is a float32 scalar (lax.cond checks that this branch matches).
    return ts, {**{name: jnp.zeros((), jnp.float32) for name in METRIC_NAMES}, "iteration": index.astype(jnp.float32)}


def run(setup: Setup, ts: TrainState, start, length: int) -> tuple[TrainState, Metrics]:
    """``length`` iterations from ``start`` (those past the budget change nothing)."""
    num_iterations = setup.config.num_iterations

    def guarded(ts, index):
        # `start` is unbatched, so this is a real branch even under vmap over seeds.
        return jax.lax.cond(index < num_iterations, functools.partial(iteration, setup), past_budget, ts, index)

    return jax.lax.scan(guarded, ts, jnp.asarray(start, jnp.int32) + jnp.arange(length, dtype=jnp.int32))


def host_step(setup: Setup, ts: TrainState, index, batch) -> tuple[TrainState, Metrics]:
    """One iteration of a run on host envs on ``batch``, which the host loop stepped around the
    program (:mod:`dcnjax.rl.host_loop`): its rollout replays the batch
    (:func:`dcnjax.rl.host_rollout.replay`), the rest is :func:`iteration`'s."""
    return iteration(setup._replace(collect=functools.partial(host_rollout.replay, batch=batch)), ts, index)


def train(setup: Setup, key: jax.Array, arm: arms_lib.Arm | None = None) -> tuple[TrainState, Metrics]:
    """The whole run: every iteration from :func:`init`."""
    return jax.lax.scan(functools.partial(iteration, setup), init(setup, key, arm),
                        jnp.arange(setup.config.num_iterations, dtype=jnp.int32))
