"""Training configuration: one config tree, validated up front, and named presets.

:class:`TrainConfig` holds the environment, the budget and PPO's settings, and the shaping
method as a :class:`~dcnjax.shaping.ShapingConfig` (``None`` for plain PPO), which holds the
PageRank options (:class:`~dcnjax.pagerank.PageRankOptions`). Command lines are built from the
tree by tyro (:mod:`dcnjax.cli`): ``--learning-rate``, ``--shaping.delta``,
``--shaping.pagerank.mu``, …
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

import tyro

from dcnjax import health, validation
from dcnjax.envs import ENVIRONMENTS
from dcnjax.shaping import ShapingConfig

METHODS: tuple[str, ...] = ("none", "gcn", "dcn")
Method = Literal["none", "gcn", "dcn"]


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything one training run depends on (hashable; the trainer closes over it).

    Budget and batch: ``total_steps`` counts agent steps across all parallel environments;
    each iteration collects ``num_envs × unroll_length`` of them, so a run has
    ``total_steps // (num_envs · unroll_length)`` batches; with observation normalisation the
    first batch is a warm-up that only primes the statistics.

    Reward: with ``normalize_rewards`` (the default, for every method) the reward PPO, the
    graph and the shaping see is the environment's (delayed) reward divided by a running std
    of its discounted return and clipped to ±``reward_clip``
    (:mod:`dcnjax.reward_normalization`), then multiplied by ``reward_scale``.

    Method: ``shaping`` is the shaping method (``operator`` ``"dcn"``: φ_DCN, ``"gcn"``:
    φ_GCN) or ``None``, plain PPO on the delayed reward; :attr:`method` names it.
    """

    env: tyro.conf.Suppress[str] = "halfcheetah"
    """Environment name (:data:`dcnjax.envs.ENVIRONMENTS`); scripts set it from --envs."""
    delay: int = 20
    """Reward delay: the reward is accumulated and paid every ``delay`` steps and at episode ends (1 = undelayed)."""
    episode_length: int = 1000
    """Time limit of an episode (a truncation, not a termination)."""
    total_steps: int = 5_000_000
    """Agent steps per run, across all parallel envs (the warm-up batch included)."""
    num_envs: int = 2048
    """Parallel environments."""
    unroll_length: int = 20
    """Steps per env per iteration (a batch is num_envs × unroll_length)."""
    num_minibatches: int = 32
    """Minibatches per PPO epoch."""
    update_epochs: int = 4
    """PPO epochs per batch."""
    learning_rate: float = 3e-4
    """Adam step size of the policy and critics."""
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
    max_grad_norm: float = 1.0
    """Global-norm clip of each network's gradient."""
    reward_scale: float = 1.0
    """Multiplies the (normalised) reward."""
    normalize_observations: bool = True
    """Normalise observations by running statistics (the first batch is then a warm-up)."""
    normalize_rewards: bool = True
    """Divide the reward by a running std of its discounted return (every method)."""
    reward_clip: float = 10.0
    """Clip of the normalised reward (inf: none)."""
    policy_hidden: tuple[int, ...] = (32, 32, 32, 32)
    """Hidden layer widths of the policy MLP."""
    value_hidden: tuple[int, ...] = (256, 256, 256)
    """Hidden layer widths of the critic MLP(s)."""
    on_nonfinite: Literal["skip", "stop"] = "skip"
    """On a NaN/inf (or unconverged PageRank): skip the bad update and count it, or stop (dcnjax.health)."""
    shaping: tyro.conf.AvoidSubcommands[ShapingConfig | None] = ShapingConfig()
    """The shaping method (seed Table 1: μ 0.01, λ = η 10, δ 0.9); None: plain PPO. Scripts
    set it from --methods."""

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
        """Agent steps per iteration, num_envs × unroll_length."""
        return self.num_envs * self.unroll_length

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
    if c.env not in ENVIRONMENTS:
        raise ValueError(f"unknown environment {c.env!r}; valid names: {', '.join(sorted(ENVIRONMENTS))}")
    if not (c.shaping is None or isinstance(c.shaping, ShapingConfig)):
        raise ValueError(f"shaping must be a ShapingConfig or None (plain PPO), got {c.shaping!r}")
    validation.check_choice("on_nonfinite", c.on_nonfinite, health.POLICIES)
    for name in ("delay", "episode_length", "total_steps", "num_envs", "unroll_length",
                 "num_minibatches", "update_epochs"):
        validation.check_positive_int(name, getattr(c, name))
    if c.num_iterations <= c.warmup_batches:
        raise ValueError(
            f"total_steps={c.total_steps} is less than one iteration's batch "
            f"(num_envs × unroll_length = {c.batch_size}) after {c.warmup_batches} warm-up batch(es)"
        )
    if c.batch_size % c.num_minibatches:
        raise ValueError(
            f"num_envs × unroll_length = {c.batch_size} must be divisible by "
            f"num_minibatches = {c.num_minibatches}"
        )
    for name in ("learning_rate", "clip_eps", "max_grad_norm", "reward_scale"):
        _positive(name, getattr(c, name))
    if not (isinstance(c.reward_clip, (int, float)) and c.reward_clip > 0):  # inf: no clipping
        raise ValueError(f"reward_clip must be a positive number (inf for none), got {c.reward_clip!r}")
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
    if c.shaping is not None and c.shaping.graph_mode == "trajectory" and c.shaping.graph_nodes < c.batch_size:
        raise ValueError(
            f"graph_mode='trajectory' needs graph_nodes >= num_envs × unroll_length "
            f"= {c.batch_size}, got {c.shaping.graph_nodes}"
        )


#: Named presets. ``brax``: massively parallel MJX settings (many envs, short unrolls) for one
#: GPU. ``paper``: the seed paper's Table 1 (8 processes, 128 steps, 4 minibatches, lr 2.5e-4).
#: ``cpu``: a small configuration that finishes on a laptop-class CPU in minutes. ``control``:
#: the positive control on the delayed-reward corridor (small enough for a test).
PRESETS: dict[str, TrainConfig] = {
    "brax": TrainConfig(),
    "paper": TrainConfig(
        num_envs=8, unroll_length=128, num_minibatches=4, update_epochs=4, learning_rate=2.5e-4,
        total_steps=1_000_000,
    ),
    "cpu": TrainConfig(
        num_envs=24, unroll_length=32, num_minibatches=4, update_epochs=4, total_steps=150_000,
        policy_hidden=(64, 64), value_hidden=(64, 64), shaping=ShapingConfig(graph_nodes=128),
    ),
    # The positive control's settings (tests/test_positive_control.py,
    # experiments/positive_control.py): the corridor task, one critic, δ = 0.5, centroid nodes.
    "control": TrainConfig(
        env="corridor", episode_length=400, delay=20, num_envs=16, unroll_length=32, num_minibatches=4,
        update_epochs=4, total_steps=16 * 32 * 80, policy_hidden=(32, 32), value_hidden=(32, 32),
        shaping=ShapingConfig(graph_nodes=64, graph_assignment="centroids", delta=0.5, shaped_critic=False),
    ),
}


def preset(name: str, **overrides) -> TrainConfig:
    """The named preset with ``overrides`` applied (validated). ``method=`` sets the method
    (:meth:`TrainConfig.with_method`); ``shaping=`` takes a dict of
    :class:`~dcnjax.shaping.ShapingConfig` fields to replace (``pagerank=`` inside it a dict of
    :class:`~dcnjax.pagerank.PageRankOptions` fields)."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; valid presets: {', '.join(PRESETS)}")
    return replace(PRESETS[name], **overrides)


def replace(config: TrainConfig, *, method: Method | None = None, **changes) -> TrainConfig:
    """``dataclasses.replace`` through the tree: ``shaping={"delta": 0.5, "pagerank": {"mu":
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
