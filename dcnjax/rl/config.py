"""Training configuration: one config tree, validated up front, and named presets.

:class:`TrainConfig` holds the environment, the budget and PPO's settings, and the shaping
method as a :class:`~dcnjax.shaping.ShapingConfig` (``None`` for plain PPO), which holds the
PageRank options (:class:`~dcnjax.pagerank.PageRankOptions`). Command lines are built from the
tree by tyro (:mod:`dcnjax.studies.cli`): ``--learning-rate``, ``--delta``, ``--shaping.eta``,
``--shaping.pagerank.mu``, …
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any, Literal

from dcnjax import validation
from dcnjax.envs import atari, minatar, native_mujoco
from dcnjax.envs.mujoco import ENVIRONMENTS
from dcnjax.rl import evaluation, health
from dcnjax.rl.policy import ACTIVATIONS
from dcnjax.rl.ppo import GRAD_CLIPS
from dcnjax.shaping import ShapingConfig, reference_recipe

METHODS: tuple[str, ...] = ("none", "gcn", "dcn")
SHAPED_ADVANTAGES: tuple[str, ...] = ("gae", "monte_carlo")
EVAL_POLICIES: tuple[str, ...] = ("deterministic", "sampled")
#: The fields of :class:`TrainConfig` that say how a shaping run's update uses F; plain PPO
#: ignores them (:mod:`dcnjax.rl.arms` lets its runs share a program whatever they hold).
SHAPED_UPDATE: tuple[str, ...] = ("delta", "shaped_advantage", "shaped_critic", "dcn_every")
#: The reference recipe's α (the weight of PPO's own A in the mix, our δ): what its README
#: passes (``--gcn_alpha 0.6``), and what its code uses (PPO's default 1.0: ``main.py`` never
#: passes ``gcn_alpha`` to ``algo.PPO``, so its φ_GCN trains as plain PPO).
ALPHA_SOURCES: dict[str, float] = {"intended": 0.6, "released": 1.0}
LEARNING_RATE_SCHEDULES: tuple[str, ...] = ("constant", "linear")
ADVANTAGE_NORMALIZATIONS: tuple[str, ...] = ("batch", "minibatch")
POLICY_DISTRIBUTIONS: tuple[str, ...] = ("tanh_normal", "gaussian")
Method = Literal["none", "gcn", "dcn"]


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything one training run depends on (hashable; the trainer closes over it).

    Budget and batch: ``total_steps`` counts agent steps across all parallel environments;
    each iteration collects ``num_envs × unroll_length × unrolls_per_batch`` of them
    (:attr:`batch_size`), so a run has ``total_steps // batch_size`` batches; with observation
    normalisation the first batch is a warm-up that only primes the statistics.

    Evaluation: every ``eval_every`` updates and after the last one, ``eval_envs`` fresh
    environments play one episode with the deterministic policy (:mod:`dcnjax.rl.evaluation`);
    the last evaluation is a run's final return.

    Reward: with ``normalize_rewards`` (the default, for every method) the reward PPO, the
    graph and the shaping see is the environment's (delayed) reward divided by a running std
    of its discounted return and clipped to ±``reward_clip``
    (:mod:`dcnjax.rl.reward_normalization`), then multiplied by ``reward_scale``.

    Method: ``shaping`` is the shaping method (``operator`` ``"dcn"``: φ_DCN, ``"gcn"``:
    φ_GCN) or ``None``, plain PPO on the delayed reward; :attr:`method` names it.
    """

    env: str = "halfcheetah"  # no flag of its own (dcnjax.studies.cli.MARKERS)
    """Environment name (Brax/MJX: :data:`dcnjax.envs.mujoco.ENVIRONMENTS`; Gymnasium's MuJoCo v5 on
    EnvPool: :data:`dcnjax.envs.native_mujoco.NATIVE_ENVS`); scripts set it from --envs."""
    delay: int = 20
    """Reward delay: the reward is accumulated and paid every ``delay`` steps and at episode ends (1 = undelayed)."""
    episode_length: int = 1000
    """Time limit of an episode (a truncation, not a termination)."""
    total_steps: int = 5_000_000
    """Agent steps per run, across all parallel envs (the warm-up batch included; on Atari each is 4
    emulator frames)."""
    num_envs: int = 2048
    """Parallel environments."""
    unroll_length: int = 20
    """Steps per env per unroll; each unroll is one GAE segment, bootstrapped at its end."""
    unrolls_per_batch: int = 1
    """Unrolls each env collects per iteration, one after another (Brax's batch_size ×
    num_minibatches / num_envs); a batch is num_envs × unroll_length × unrolls_per_batch."""
    num_minibatches: int = 32
    """Minibatches per PPO epoch."""
    update_epochs: int = 4
    """PPO epochs per batch."""
    learning_rate: float = 3e-4
    """Adam step size of the policy and critics."""
    learning_rate_schedule: Literal["constant", "linear"] = "constant"
    """constant, or linear: decayed linearly to 0 over the run's updates (the φ_GCN reference's
    --use_linear_lr_decay, which its MuJoCo command leaves off)."""
    gamma: float = 0.99
    """Discount γ (also of the shaping reward F = γΦ(s') − Φ(s))."""
    gae_lambda: float = 0.95
    """GAE λ."""
    clip_eps: float = 0.1
    """PPO's ratio clip ε (seed Table 1)."""
    entropy_coef: float = 0.01
    """Weight of the entropy bonus."""
    value_coef: float = 0.5
    """Weight of the value loss."""
    value_clip: bool = False
    """Clip the critic's change to ±clip_eps around its values at collection, its error the larger
    of the clipped and unclipped one (PureJaxRL's and pgx's MinAtar PPO; CleanRL's clip_vloss)."""
    max_grad_norm: float = 1.0
    """Global-norm clip of the gradient (inf: none, as Brax's PPO), of each network's or of all
    together (--grad-clip)."""
    grad_clip: Literal["per_network", "global"] = "per_network"
    """per_network: each network's gradient clipped on its own; global: all parameters' by one
    norm (CleanRL's and the PPO papers' code)."""
    adam_eps: float = 1e-8
    """Adam's ε (optax's default; CleanRL's Atari PPO 1e-5)."""
    advantage_normalization: Literal["batch", "minibatch"] = "batch"
    """batch: advantages standardised over the batch; minibatch: then again over each minibatch
    (CleanRL's PPO)."""
    reward_scale: float = 1.0
    """Multiplies the (normalised) reward."""
    normalize_observations: bool = True
    """Normalise observations by running statistics (the first batch is then a warm-up)."""
    observation_clip: float = float("inf")
    """Clip of the normalised observations, ±this (inf: none; the φ_GCN reference's VecNormalize: 5)."""
    normalize_rewards: bool = True
    """Divide the reward by a running std of its discounted return (every method)."""
    reward_clip: float = 10.0
    """Clip of the normalised reward (inf: none)."""
    policy_hidden: tuple[int, ...] = (32, 32, 32, 32)
    """Hidden layer widths of the policy MLP."""
    value_hidden: tuple[int, ...] = (256, 256, 256)
    """Hidden layer widths of the critic MLP(s)."""
    activation: Literal["swish", "tanh"] = "swish"
    """Hidden activation of the policy and critic MLPs (swish: Brax's; tanh: the PPO references')."""
    policy_distribution: Literal["tanh_normal", "gaussian"] = "tanh_normal"
    """Continuous actions from Brax's tanh-normal (a state-dependent std), or the PPO references'
    Gaussian with a state-independent log-std, normc-initialised networks (dcnjax.rl.policy.gaussian_actor_critic)."""
    time_limit_as_termination: bool = False
    """Treat a time-limit end as a termination: no bootstrap across it (the φ_GCN reference's
    masks, which zero at every done); off: a truncation bootstraps from its true successor."""
    eval_every: int = 0
    """Updates between evaluations of the deterministic policy (0: a tenth of the run's updates,
    so at least 10 evaluations); the last update is always evaluated."""
    eval_envs: int = 128
    """Fresh environments each evaluation plays one full episode in (0: no evaluation)."""
    eval_policy: Literal["deterministic", "sampled"] = "deterministic"
    """How the evaluated policy acts: its deterministic action (the mean or the likeliest), or
    sampled as in training (pgx's MinAtar PPO's evaluation)."""
    on_nonfinite: Literal["skip", "stop"] = "skip"
    """On a NaN/inf (or unconverged PageRank): skip the bad update and count it, or stop (dcnjax.rl.health)."""
    delta: float = 0.9
    """How a shaping run's update uses F: the advantage mix δ·norm(A) + (1 − δ)·norm(A_Φ) (seed
    Table 1: 0.9; Algorithm 1's μ; the reference's α, ALPHA_SOURCES). Plain PPO uses A alone."""
    shaped_advantage: Literal["gae", "monte_carlo"] = "gae"
    """A_Φ = GAE(r + F; V) (gae), or the reference's A_comb (monte_carlo): the λ = 1 sum of
    r_t + γΦ(s_{t+1}) − Φ(s_t), bootstrapped from V where a segment is cut, which telescopes to
    the discounted return minus Φ(s_t) (dcnjax.rl.advantages.monte_carlo_advantage)."""
    shaped_critic: bool = False
    """Bootstrap A_Φ from a second critic trained on r + F (off: A_Φ = GAE(r + F; V))."""
    dcn_every: int = 1
    """Fit the DCN every this many iterations (the shaping's fit_schedule="iteration")."""
    shaping: ShapingConfig | None = ShapingConfig()
    """The shaping method (seed Table 1: μ 0.01, λ = η 10); None: plain PPO. Scripts set it
    from --methods."""

    def __post_init__(self):
        if validation.is_deferred():
            return
        validate(self)

    @property
    def method(self) -> Method:
        """``"none"`` (plain PPO), ``"gcn"`` or ``"dcn"``."""
        return "none" if self.shaping is None else self.shaping.operator

    def with_method(self, method: Method) -> "TrainConfig":
        """This config for ``method``: plain PPO drops the shaping; ``"gcn"``/``"dcn"`` set the
        operator (of this config's shaping settings, or the defaults if it has none)."""
        validation.check_choice("method", method, METHODS)
        if method == "none":
            return dataclasses.replace(self, shaping=None)
        return dataclasses.replace(self, shaping=dataclasses.replace(self.shaping or ShapingConfig(), operator=method))

    @property
    def batch_size(self) -> int:
        """Agent steps per iteration, num_envs × unroll_length × unrolls_per_batch."""
        return self.num_envs * self.unroll_length * self.unrolls_per_batch

    @property
    def num_updates(self) -> int:
        """Iterations that update the policy (the warm-up batch excluded)."""
        return self.num_iterations - self.warmup_batches

    @property
    def evaluation_period(self) -> int:
        """Updates between evaluations: ``eval_every``, or a tenth of the run's updates."""
        return self.eval_every or evaluation.default_every(self.num_updates)

    @property
    def warmup_batches(self) -> int:
        """Rollouts before the first update (1 primes the observation statistics)."""
        return 1 if self.normalize_observations else 0

    @property
    def num_iterations(self) -> int:
        """Iterations (batches) of the run, the warm-up included."""
        return self.total_steps // self.batch_size


def _positive(name: str, value) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive number, got {value!r}")


def validate(c: TrainConfig) -> None:
    """Raise ``ValueError`` with a one-line message for the first invalid field of ``c``."""
    if (c.env not in ENVIRONMENTS and not native_mujoco.is_native(c.env) and not atari.is_game(c.env)
            and not minatar.is_game(c.env)):
        raise ValueError(
            f"unknown environment {c.env!r}; valid names: {', '.join(sorted(ENVIRONMENTS))}, Gymnasium's "
            f"{', '.join(native_mujoco.NATIVE_ENVS)} (EnvPool), a MinAtar game "
            f"({', '.join(minatar.PREFIX + g for g in minatar.GAMES)}) or an Atari game of ale-py"
            + (f"; {note}" if (note := atari.missing_ale_py()) else "")
        )
    if not (c.shaping is None or isinstance(c.shaping, ShapingConfig)):
        raise ValueError(f"shaping must be a ShapingConfig or None (plain PPO), got {c.shaping!r}")
    validation.check_choice("on_nonfinite", c.on_nonfinite, health.POLICIES)
    validation.check_choice("learning_rate_schedule", c.learning_rate_schedule, LEARNING_RATE_SCHEDULES)
    validation.check_choice("activation", c.activation, tuple(ACTIVATIONS))
    validation.check_choice("grad_clip", c.grad_clip, GRAD_CLIPS)
    validation.check_choice("advantage_normalization", c.advantage_normalization, ADVANTAGE_NORMALIZATIONS)
    validation.check_choice("policy_distribution", c.policy_distribution, POLICY_DISTRIBUTIONS)
    validation.check_choice("shaped_advantage", c.shaped_advantage, SHAPED_ADVANTAGES)
    validation.check_choice("eval_policy", c.eval_policy, EVAL_POLICIES)
    if not isinstance(c.value_clip, bool):
        raise ValueError(f"value_clip must be True or False, got {c.value_clip!r}")
    validation.check_unit_interval("delta", c.delta)
    if not isinstance(c.shaped_critic, bool):
        raise ValueError(f"shaped_critic must be True or False, got {c.shaped_critic!r}")
    for name in ("delay", "episode_length", "total_steps", "num_envs", "unroll_length", "unrolls_per_batch",
                 "num_minibatches", "update_epochs", "dcn_every"):
        validation.check_positive_int(name, getattr(c, name))
    for name in ("eval_every", "eval_envs"):
        value = getattr(c, name)
        if not (isinstance(value, int) and not isinstance(value, bool) and value >= 0):
            raise ValueError(f"{name} must be an integer >= 0, got {value!r}")
    if c.num_iterations <= c.warmup_batches:
        raise ValueError(
            f"total_steps={c.total_steps} is less than one iteration's batch "
            f"(num_envs × unroll_length × unrolls_per_batch = {c.batch_size}) after {c.warmup_batches} warm-up batch(es)"
        )
    if c.batch_size % c.num_minibatches:
        raise ValueError(
            f"num_envs × unroll_length × unrolls_per_batch = {c.batch_size} must be divisible by "
            f"num_minibatches = {c.num_minibatches}"
        )
    for name in ("learning_rate", "clip_eps", "reward_scale", "adam_eps"):
        _positive(name, getattr(c, name))
    for name in ("max_grad_norm", "reward_clip", "observation_clip"):  # inf: no clipping
        value = getattr(c, name)
        if not (isinstance(value, (int, float)) and value > 0):
            raise ValueError(f"{name} must be a positive number (inf for none), got {value!r}")
    for name in ("entropy_coef", "value_coef"):
        value = getattr(c, name)
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be >= 0, got {value!r}")
    validation.check_unit_interval("gamma", c.gamma, closed_low=False)
    validation.check_unit_interval("gae_lambda", c.gae_lambda)
    for name in ("policy_hidden", "value_hidden"):
        sizes = getattr(c, name)
        if not sizes or any(not isinstance(h, int) or h < 1 for h in sizes):
            raise ValueError(f"{name} must be a non-empty tuple of positive layer widths, got {sizes!r}")
    if c.shaping is not None and c.shaping.recipe == "reference" and c.shaped_advantage != "monte_carlo":
        raise ValueError("the reference recipe's graph (shaping.graph_mode='episode') is learned from with its "
                         "A_comb: shaped_advantage='monte_carlo' (dcnjax.rl.config.with_reference_recipe sets both)")
    if c.shaping is not None and c.shaping.graph_mode == "trajectory" and c.shaping.graph_nodes < c.batch_size:
        raise ValueError(
            f"graph_mode='trajectory' needs graph_nodes >= the batch size (num_envs × unroll_length × unrolls_per_batch) "
            f"= {c.batch_size}, got {c.shaping.graph_nodes}"
        )


def _brax_published(**settings) -> TrainConfig:
    """Brax's published PPO settings for one env (Brax's training notebook), in our terms.

    Brax's ``batch_size × num_minibatches`` trajectories of ``unroll_length`` steps per update
    are ``num_envs`` envs × ``unrolls_per_batch`` consecutive unrolls here; its policy (4×32)
    and value (5×256) networks, clip 0.3, no gradient clipping, no reward normalisation (its
    ``reward_scaling`` multiplies the reward) and its own discount, entropy cost and epochs
    (``num_updates_per_batch``). What our loop does differently (docs/choices.md): GAE once
    per batch, not per minibatch with the current critic; truncated steps bootstrapped, not
    masked out; the observation statistics updated after the update, not before.
    """
    return TrainConfig(
        learning_rate=3e-4, clip_eps=0.3, max_grad_norm=float("inf"), normalize_rewards=False,
        gae_lambda=0.95, policy_hidden=(32,) * 4, value_hidden=(256,) * 5, num_minibatches=32,
        total_steps=50_000_000, **settings,
    )


def _atari(**settings) -> TrainConfig:
    """PPO on Atari with the seed's Table 1 settings (those of the PPO paper and CleanRL's
    ``ppo_atari``): 8 envs × 128 steps, 4 epochs of 4 minibatches, lr 2.5e-4 decayed linearly,
    γ 0.99, λ 0.95, clip 0.1, entropy 0.01, gradient norm 0.5; and CleanRL's optimiser: Adam's
    ε 1e-5, one global gradient norm over all parameters, advantages standardised per
    minibatch; clipped rewards, pixels scaled by 1/255 (no observation or reward
    normalisation), no in-program evaluation (the host plays the final policy:
    experiments/atari.py), no delay."""
    table1 = dict(
        env="breakout", delay=1, num_envs=8, unroll_length=128, num_minibatches=4, update_epochs=4,
        learning_rate=2.5e-4, learning_rate_schedule="linear", gamma=0.99, gae_lambda=0.95, clip_eps=0.1,
        entropy_coef=0.01, value_coef=0.5, max_grad_norm=0.5, grad_clip="global", adam_eps=1e-5,
        advantage_normalization="minibatch", normalize_observations=False, normalize_rewards=False, eval_envs=0,
    )
    return TrainConfig(**{**table1, **settings})


def _minatar(*, num_envs: int = 4096, total_steps: int = 20_000_000, minibatch_size: int = 4096, eval_envs: int = 100,
             eval_every: int = 1, **settings) -> TrainConfig:
    """pgx's MinAtar PPO (``examples/minatar-ppo/train.py``, PureJaxRL's PPO; the anchor of issue
    52) in our terms: 4096 envs × 128 steps, 3 epochs of minibatches of 4,096, lr 3e-4 (Adam ε
    1e-5), γ 0.99, λ 0.95, clip 0.2 (the critic's too), entropy 0.01, value 0.5, one global
    gradient norm of 0.5, advantages standardised per minibatch; no observation or reward
    normalisation, MinAtar's sticky actions (0.1) and no delay; 100 fresh episodes after every
    update, the policy sampled; 20M env steps. The policy is pgx's network
    (:func:`dcnjax.rl.policy.minatar_actor_critic`, picked by the env); the graph reads the
    observations (10×10 grids of channels). MinAtar's games end on their own; the time limit
    of 100,000 steps is far beyond any episode of them (experiments/results/minatar_fidelity)."""
    unroll = 128
    anchor = dict(
        env="minatar-breakout", delay=1, episode_length=100_000, num_envs=num_envs, unroll_length=unroll,
        num_minibatches=num_envs * unroll // minibatch_size, update_epochs=3, learning_rate=3e-4, gamma=0.99,
        gae_lambda=0.95, clip_eps=0.2, value_clip=True, entropy_coef=0.01, value_coef=0.5, max_grad_norm=0.5,
        grad_clip="global", adam_eps=1e-5, advantage_normalization="minibatch", normalize_observations=False,
        normalize_rewards=False, eval_envs=eval_envs, eval_every=eval_every, eval_policy="sampled",
        total_steps=total_steps, shaping=ShapingConfig(graph_features="flattened"),
    )
    return TrainConfig(**{**anchor, **settings})


#: Named presets. ``brax``: massively parallel MJX settings (many envs, short unrolls) for one
#: GPU, the shaping study's so far. ``brax_halfcheetah``, ``brax_ant``, ``brax_humanoid``:
#: Brax's published PPO settings for those envs (:func:`_brax_published`). ``paper``: our PPO at
#: the φ_GCN reference's MuJoCo batch geometry (2,048 steps per update, 10 epochs of 32
#: minibatches, lr 3e-4, entropy 0, gradient norm 0.5, 64×64 tanh networks, 3M steps), its
#: 2,048 steps from 16 envs × 128 instead of 1 env × 2,048; not the reference's recipe, which
#: keeps the lr constant, clips at 0.1 and leaves rewards raw, where ``paper`` decays the lr
#: linearly, clips at 0.2 and normalises rewards (docs/choices.md).
#: ``reference``: the φ_GCN reference's own protocol (github:mklissa/phi_gcn's README command,
#: docs/method.md §14): 1 env × 2,048 steps, 10 epochs of 32 minibatches, clip 0.1, a constant lr
#: 3e-4, entropy 0, one global gradient norm of 0.5, Adam ε 1e-5, observations normalised and
#: clipped at ±5, raw rewards, a state-independent log-std Gaussian over 64×64 tanh networks,
#: every episode end a termination, 3M steps; value_coef 1.0 because our value loss carries the
#: ½ its MSE lacks (1.0 · ½E[(G − V)²] = its 0.5 · E[(G − V)²]); and its shaping
#: (:func:`with_reference_recipe`: A_comb at α = 0.6). The score it reports, the last 100
#: training episodes' mean, is every run's ``recent_return``.
#: ``cpu``: a small configuration that finishes on a laptop-class CPU in minutes. ``control``:
#: the positive control on the delayed-reward corridor (small enough for a test). ``atari``: the
#: seed's Atari setting (:func:`_atari`), 10M agent steps; ``atari_cpu``: the same at 32 steps
#: an unroll and 6,144 agent steps, for a laptop-class CPU. ``minatar``: pgx's MinAtar PPO
#: (:func:`_minatar`), 20M env steps; ``minatar_cpu``: the same at 64 envs, minibatches of 1,024
#: and 40 updates (327,680 env steps), evaluated on 32 episodes every 4th update, for a CPU.
PRESETS: dict[str, TrainConfig] = {
    "brax": TrainConfig(),
    "brax_halfcheetah": _brax_published(
        num_envs=2048, unroll_length=20, unrolls_per_batch=8, update_epochs=8, gamma=0.95, entropy_coef=1e-3,
        reward_scale=1.0,
    ),
    "brax_ant": _brax_published(
        num_envs=4096, unroll_length=5, unrolls_per_batch=16, update_epochs=4, gamma=0.97, entropy_coef=1e-2,
        reward_scale=10.0,
    ),
    "brax_humanoid": _brax_published(
        num_envs=2048, unroll_length=10, unrolls_per_batch=16, update_epochs=8, gamma=0.97, entropy_coef=1e-3,
        reward_scale=0.1,
    ),
    "paper": TrainConfig(
        num_envs=16, unroll_length=128, num_minibatches=32, update_epochs=10, learning_rate=3e-4,
        learning_rate_schedule="linear", entropy_coef=0.0, clip_eps=0.2, max_grad_norm=0.5, gamma=0.99,
        gae_lambda=0.95, total_steps=3_000_000, policy_hidden=(64, 64), value_hidden=(64, 64), activation="tanh",
    ),
    "reference": TrainConfig(
        num_envs=1, unroll_length=2048, num_minibatches=32, update_epochs=10, learning_rate=3e-4,
        learning_rate_schedule="constant", clip_eps=0.1, entropy_coef=0.0, gamma=0.99, gae_lambda=0.95,
        value_coef=1.0, max_grad_norm=0.5, grad_clip="global", adam_eps=1e-5, observation_clip=5.0,
        normalize_rewards=False, policy_hidden=(64, 64), value_hidden=(64, 64), activation="tanh",
        policy_distribution="gaussian", time_limit_as_termination=True, total_steps=3_000_000, eval_envs=16,
        shaping=reference_recipe(), shaped_advantage="monte_carlo", delta=ALPHA_SOURCES["intended"],
    ),
    "atari": _atari(total_steps=10_000_000, shaping=ShapingConfig(graph_features="frame")),
    "atari_cpu": _atari(
        unroll_length=32, total_steps=8 * 32 * 24, shaping=ShapingConfig(graph_features="frame", graph_nodes=128),
    ),
    "minatar": _minatar(),
    "minatar_cpu": _minatar(num_envs=64, total_steps=64 * 128 * 40, minibatch_size=1024, eval_envs=32, eval_every=4),
    "cpu": TrainConfig(
        num_envs=24, unroll_length=32, num_minibatches=4, update_epochs=4, total_steps=150_000,
        policy_hidden=(64, 64), value_hidden=(64, 64), shaping=ShapingConfig(graph_nodes=128), eval_envs=16,
    ),
    # The positive control's settings (tests/rl/test_positive_control.py,
    # experiments/positive_control.py): the corridor task, one critic, δ = 0.5, centroid nodes.
    "control": TrainConfig(
        env="corridor", episode_length=400, delay=20, num_envs=16, unroll_length=32, num_minibatches=4,
        update_epochs=4, total_steps=16 * 32 * 80, policy_hidden=(32, 32), value_hidden=(32, 32),
        shaping=ShapingConfig(graph_nodes=64, graph_assignment="centroids"), delta=0.5, shaped_critic=False,
        eval_envs=16,
    ),
}


def with_reference_recipe(config: TrainConfig, alpha_source: str = "intended", **shaping) -> TrainConfig:
    """``config`` in the φ_GCN reference's recipe: its shaping (:func:`dcnjax.shaping.reference_recipe`,
    with ``shaping``'s fields replaced) and how its PPO uses F: A_comb (``shaped_advantage``
    "monte_carlo", no second critic) mixed with A at α = ``ALPHA_SOURCES[alpha_source]``
    (``"intended"`` 0.6, ``"released"`` 1.0). The method stays ``config``'s operator ("dcn" if
    it has none)."""
    validation.check_choice("alpha_source", alpha_source, tuple(ALPHA_SOURCES))
    operator = config.shaping.operator if config.shaping is not None else "dcn"
    return dataclasses.replace(config, shaping=reference_recipe(**{"operator": operator, **shaping}),
                               shaped_advantage="monte_carlo", shaped_critic=False, delta=ALPHA_SOURCES[alpha_source])


def preset(name: str, **overrides) -> TrainConfig:
    """The named preset with ``overrides`` applied (validated). ``method=`` sets the method
    (:meth:`TrainConfig.with_method`); ``shaping=`` takes a dict of
    :class:`~dcnjax.shaping.ShapingConfig` fields to replace (``pagerank=`` inside it a dict of
    :class:`~dcnjax.pagerank.PageRankOptions` fields)."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; valid presets: {', '.join(PRESETS)}")
    return replace(PRESETS[name], **overrides)


def replace(config: TrainConfig, *, method: Method | None = None, **changes) -> TrainConfig:
    """``dataclasses.replace`` through the tree: ``shaping={"eta": 5.0, "pagerank": {"mu":
    0.05}}`` replaces those fields of the nested configs; ``method=`` then sets the method."""
    shaping = changes.pop("shaping", dataclasses.MISSING)
    if isinstance(shaping, dict):
        shaping = dict(shaping)  # the caller's dict stays as it was
        base = config.shaping or ShapingConfig()
        pagerank = shaping.pop("pagerank", None)
        if isinstance(pagerank, dict):
            shaping["pagerank"] = dataclasses.replace(base.pagerank, **pagerank)
        elif pagerank is not None:
            shaping["pagerank"] = pagerank
        shaping = dataclasses.replace(base, **shaping)
    if shaping is not dataclasses.MISSING:
        changes["shaping"] = shaping
    config = dataclasses.replace(config, **changes)
    return config if method is None else config.with_method(method)


def lift_shaped_update(d: dict) -> dict:
    """A config's dict (``dataclasses.asdict``, a record's ``config``) in today's layout: the
    :data:`SHAPED_UPDATE` fields that a config written before 2026-12-25 kept in its ``shaping``
    (``shaping.delta``) lifted to the top (``delta``). Today's dicts come back as they are."""
    shaping = d.get("shaping")
    if not isinstance(shaping, dict) or not set(SHAPED_UPDATE) & set(shaping):
        return d
    lifted = {k: shaping[k] for k in SHAPED_UPDATE if k in shaping}
    return {**d, **lifted, "shaping": {k: v for k, v in shaping.items() if k not in lifted}}


def from_dict(d: dict) -> TrainConfig:
    """The :class:`TrainConfig` that ``dataclasses.asdict`` turned into ``d``, also after a trip
    through JSON (a record's ``config``, a study's ``study.json``): the nested
    :class:`~dcnjax.shaping.ShapingConfig` (or ``None``) and
    :class:`~dcnjax.pagerank.PageRankOptions` rebuilt, lists back to tuples (:func:`from_json`);
    a dict of the layout before 2026-12-25 is read too (:func:`lift_shaped_update`)."""
    return from_json(TrainConfig, d)


def from_json(kind: Any, value: Any) -> Any:
    """``value``, JSON data, as a value of the type ``kind``, led by the type hints of the
    dataclass fields: a dataclass from the dict of its fields (a field the dict lacks, one added
    since it was written, takes its default; a key that is no field is a ``ValueError``), a
    tuple from a list, ``X | None`` as ``None`` or an ``X``; anything else as it is (strings,
    numbers, booleans, ``inf``)."""
    if value is None:
        return None
    if kind is TrainConfig:
        value = lift_shaped_update(value)
    if dataclasses.is_dataclass(kind):
        fields, hints = dataclasses.fields(kind), typing.get_type_hints(kind)
        unknown = sorted(set(value) - {f.name for f in fields})
        if unknown:
            raise ValueError(f"{kind.__name__} has no field(s) {', '.join(unknown)}")
        return kind(**{f.name: from_json(hints[f.name], value[f.name]) for f in fields if f.name in value})
    origin, args = typing.get_origin(kind), typing.get_args(kind)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in args if a is not type(None)]
        return from_json(options[0], value) if len(options) == 1 else value
    if origin is tuple:
        return tuple(from_json(args[0] if args else Any, v) for v in value)
    return value
