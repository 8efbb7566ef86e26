"""Training configuration: one frozen dataclass, validated up front, and named presets."""

from __future__ import annotations

import dataclasses
import math
from typing import Iterable, Literal, Mapping

from dcnjax import health, validation
from dcnjax.envs import ENVIRONMENTS
from dcnjax.graph import ASSIGNMENTS, GRAPH_MODES
from dcnjax.shaping import ShapingConfig

SHAPING_METHODS: tuple[str, ...] = ("none", "gcn", "dcn")
GRAPH_STATISTICS: tuple[str, ...] = ("running", "frozen")
POTENTIAL_CONTROLS: tuple[str, ...] = ("none", "shuffled", "constant")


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

    Graph input: states enter the graph normalised by the policy's running observation
    statistics (``graph_statistics="running"``) or by a copy of them that stops following
    them after iteration ``graph_freeze_iteration`` (``"frozen"``), so that a state keeps its
    node. ``potential_control`` replaces the Φ that shapes by a negative control: the DCN's
    Φ permuted across nodes once per run (``"shuffled"``: the same values, no information) or
    its mean at every node (``"constant"``).
    """

    # Environment
    env: str = "halfcheetah"
    delay: int = 20
    episode_length: int = 1000
    # Method
    shaping: Literal["none", "gcn", "dcn"] = "dcn"
    # Budget and batch
    total_steps: int = 5_000_000
    num_envs: int = 2048
    unroll_length: int = 20
    num_minibatches: int = 32
    update_epochs: int = 4
    # PPO (seed Table 1 where it applies)
    learning_rate: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_eps: float = 0.1
    entropy_coef: float = 0.01
    value_coef: float = 0.5
    max_grad_norm: float = 1.0
    reward_scale: float = 1.0
    normalize_observations: bool = True
    normalize_rewards: bool = True
    reward_clip: float = 10.0
    policy_hidden: tuple[int, ...] = (32, 32, 32, 32)
    value_hidden: tuple[int, ...] = (256, 256, 256)
    # Shaping (seed Table 1: μ 0.01, λ = η 10, δ 0.9)
    delta: float = 0.9
    shaped_critic: bool = False
    shaping_scale: float = 1.0
    graph_nodes: int = 256
    graph_mode: Literal["abstract", "trajectory"] = "abstract"
    graph_assignment: Literal["simhash", "centroids"] = "simhash"
    graph_decay: float = 1.0
    graph_statistics: Literal["running", "frozen"] = "frozen"
    graph_freeze_iteration: int = 10
    potential_control: Literal["none", "shuffled", "constant"] = "none"
    dcn_every: int = 1
    dcn_steps: int = 20
    dcn_learning_rate: float = 3e-3
    mu: float = ShapingConfig.mu
    eta: float = ShapingConfig.eta
    operator_variant: Literal["self_loops", "teleport"] = ShapingConfig.variant
    pagerank_solver: Literal["power", "solve"] = ShapingConfig.solver
    pagerank_tol: float = ShapingConfig.tol
    pagerank_max_iters: int = ShapingConfig.max_iters
    pagerank_check_every: int = ShapingConfig.check_every
    binary_edges: bool = ShapingConfig.binary_edges
    potential: Literal["beta", "alpha_beta"] = ShapingConfig.potential
    label_source: Literal["return", "reward"] = ShapingConfig.label_source
    label_mode: Literal["rank", "minmax", "positive"] = ShapingConfig.label_mode
    label_prior: float = ShapingConfig.label_prior
    label_min_visits: float = ShapingConfig.label_min_visits
    label_lambda: float = 1.0
    dcn_hidden: int = ShapingConfig.hidden
    # Reliability: what a NaN/inf (or unconverged PageRank) does, see dcnjax.health
    on_nonfinite: Literal["skip", "stop"] = "skip"

    def __post_init__(self):
        validate(self)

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

    @property
    def shaping_config(self) -> ShapingConfig:
        """The :class:`~dcnjax.ShapingConfig` of this run (``shaping`` must not be ``"none"``)."""
        return ShapingConfig(
            operator="dcn" if self.shaping == "none" else self.shaping,
            mu=self.mu,
            variant=self.operator_variant,
            solver=self.pagerank_solver,
            tol=self.pagerank_tol,
            max_iters=self.pagerank_max_iters,
            check_every=self.pagerank_check_every,
            binary_edges=self.binary_edges,
            potential=self.potential,
            eta=self.eta,
            hidden=self.dcn_hidden,
            label_source=self.label_source,
            label_mode=self.label_mode,
            label_prior=self.label_prior,
            label_min_visits=self.label_min_visits,
        )


def _positive(name: str, value) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive number, got {value!r}")


def validate(c: TrainConfig) -> None:
    """Raise ``ValueError`` with a one-line message for the first invalid field of ``c``."""
    if c.env not in ENVIRONMENTS:
        raise ValueError(f"unknown environment {c.env!r}; valid names: {', '.join(sorted(ENVIRONMENTS))}")
    validation.check_choice("shaping", c.shaping, SHAPING_METHODS)
    validation.check_choice("on_nonfinite", c.on_nonfinite, health.POLICIES)
    for name in ("delay", "episode_length", "total_steps", "num_envs", "unroll_length",
                 "num_minibatches", "update_epochs", "graph_nodes", "dcn_every", "dcn_steps"):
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
    for name in ("learning_rate", "clip_eps", "max_grad_norm", "reward_scale", "dcn_learning_rate"):
        _positive(name, getattr(c, name))
    if not (isinstance(c.reward_clip, (int, float)) and c.reward_clip > 0):  # inf: no clipping
        raise ValueError(f"reward_clip must be a positive number (inf for none), got {c.reward_clip!r}")
    validation.check_choice("graph_statistics", c.graph_statistics, GRAPH_STATISTICS)
    validation.check_choice("potential_control", c.potential_control, POTENTIAL_CONTROLS)
    if not (isinstance(c.graph_freeze_iteration, int) and c.graph_freeze_iteration >= 0):
        raise ValueError(f"graph_freeze_iteration must be an integer >= 0, got {c.graph_freeze_iteration!r}")
    for name in ("entropy_coef", "value_coef", "shaping_scale"):
        value = getattr(c, name)
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be >= 0, got {value!r}")
    validation.check_unit_interval("gamma", c.gamma, closed_low=False)
    validation.check_unit_interval("gae_lambda", c.gae_lambda)
    validation.check_unit_interval("label_lambda", c.label_lambda)
    validation.check_unit_interval("delta", c.delta)
    validation.check_choice("graph_mode", c.graph_mode, GRAPH_MODES)
    validation.check_choice("graph_assignment", c.graph_assignment, ASSIGNMENTS)
    validation.check_unit_interval("graph_decay", c.graph_decay, closed_low=False)
    for name in ("policy_hidden", "value_hidden"):
        sizes = getattr(c, name)
        if not sizes or any(not isinstance(h, int) or h < 1 for h in sizes):
            raise ValueError(f"{name} must be a non-empty tuple of positive layer widths, got {sizes!r}")
    if c.shaping != "none":
        if c.graph_mode == "trajectory" and c.graph_nodes < c.batch_size:
            raise ValueError(
                f"graph_mode='trajectory' needs graph_nodes >= num_envs × unroll_length "
                f"= {c.batch_size}, got {c.graph_nodes}"
            )
        if c.graph_mode == "abstract" and c.graph_assignment == "simhash" and c.graph_nodes & (c.graph_nodes - 1):
            raise ValueError(f"graph_assignment='simhash' needs graph_nodes to be a power of two, got {c.graph_nodes}")
    # μ, η, the operator variant, the potential and the labels: checked for every method, so a
    # config is valid or not whatever its `shaping`.
    c.shaping_config


def parse_overrides(items: Iterable[str], reserved: Mapping[str, str] | None = None, flag: str = "--overrides") -> dict:
    """``KEY=VALUE`` strings (a command line's ``--overrides``) as :class:`TrainConfig` field
    values, typed like the field's default (``true``/``false`` for booleans, ``64,64`` for
    tuples). ``reserved`` maps fields the caller sets itself to what to say instead (e.g.
    ``{"env": "use --envs"}``); ``flag`` names the option in error messages.

    Raises:
      ValueError: one line naming the bad item (no ``=``, a reserved or unknown field, a value
        of the wrong type).
    """
    reserved = reserved or {}
    fields = {f.name: f for f in dataclasses.fields(TrainConfig)}
    parsed = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep:
            raise ValueError(f"{flag} {item!r}: expected KEY=VALUE")
        if key in reserved:
            raise ValueError(f"{flag} {key}: {reserved[key]}")
        if key not in fields:
            raise ValueError(f"{flag} {key}: not a TrainConfig field; valid: {', '.join(sorted(set(fields) - set(reserved)))}")
        default = fields[key].default
        try:
            if isinstance(default, bool):
                if text.lower() not in ("true", "false", "1", "0"):
                    raise ValueError
                value = text.lower() in ("true", "1")
            elif isinstance(default, tuple):
                value = tuple(int(x) for x in text.split(",") if x)
            else:
                value = type(default)(text)
        except ValueError:
            raise ValueError(f"{flag} {key}={text!r}: expected a {type(default).__name__}") from None
        parsed[key] = value
    return parsed


#: Named presets. ``brax``: massively parallel MJX settings (many envs, short unrolls) for one
#: GPU. ``seed``: the seed paper's Table 1 (8 processes, 128 steps, 4 minibatches, lr 2.5e-4).
#: ``cpu``: a small configuration that finishes on a laptop-class CPU in minutes. ``control``:
#: the positive control on the delayed-reward corridor (seconds on a CPU).
PRESETS: dict[str, TrainConfig] = {
    "brax": TrainConfig(),
    "seed": TrainConfig(
        num_envs=8, unroll_length=128, num_minibatches=4, update_epochs=4, learning_rate=2.5e-4,
        total_steps=1_000_000,
    ),
    "cpu": TrainConfig(
        num_envs=24, unroll_length=32, num_minibatches=4, update_epochs=4, total_steps=150_000,
        graph_nodes=128, policy_hidden=(64, 64), value_hidden=(64, 64),
    ),
    # The positive control's settings (tests/test_positive_control.py,
    # experiments/positive_control.py): the corridor task, one critic, δ = 0.5, centroid nodes.
    "control": TrainConfig(
        env="corridor", episode_length=400, delay=20, num_envs=16, unroll_length=32, num_minibatches=4,
        update_epochs=4, total_steps=16 * 32 * 80, graph_nodes=64, graph_assignment="centroids",
        policy_hidden=(32, 32), value_hidden=(32, 32), delta=0.5, shaped_critic=False,
    ),
}


def preset(name: str, **overrides) -> TrainConfig:
    """The named preset with ``overrides`` applied (validated)."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; valid presets: {', '.join(PRESETS)}")
    return dataclasses.replace(PRESETS[name], **overrides)
