"""Runs of different methods in one compiled program: the settings a run takes as data.

A study's arms of one environment — plain PPO, φ_GCN, φ_DCN, plain PPO on the undelayed
reward or with another GAE λ, φ_DCN with another advantage mix or a constant Φ — differ in a
few settings only. Their programs are
otherwise the same, and at the ``paper`` preset (16 envs a run) each is latency-bound: an
iteration's hundreds of small physics and SGD kernels take about as long for 40 runs as for
one. So a study trains such arms side by side, vmapped with the seeds, in one program built
from their shared :func:`template`; each run reads its own :class:`Arm`:

- ``shaped``: False for plain PPO, whose update then uses A alone (``delta`` is 1) and whose
  shaping metrics read 0, as a plain-PPO program's do. The graph, the operator and the DCN are
  still computed for it, because its vmapped neighbours need them; its policy never sees them
  (``tests/rl/test_trainer.py`` checks that its update is plain PPO's);
- ``dcn``: φ_DCN's PageRank digraph operator, else φ_GCN's undirected one (a program whose
  runs use both computes both and each run reads its own);
- ``delta``: the advantage mix δ·norm(A) + (1 − δ)·norm(A_Φ) (and 1 − δ beside it, rounded
  from the Python float, so that a run's own program and a shared one weigh A_Φ alike);
- ``undelayed``: learn from the per-step reward instead of the delayed one the template's env
  pays (a delay-1 run in a delayed program);
- ``constant_potential``: shape with a constant Φ (``shaping.potential_control="constant"``, the
  negative control of a shaping method: the mean of its network's Φ at every state,
  :func:`dcnjax.shaper.controlled_potential`);
- ``gae_lambda``: the λ of the GAE advantages A the run's PPO learns from (a plain-PPO run of
  another λ, say λ = 1, the textbook fix for a delayed reward). Shaping runs of one program share
  their λ (their labels and A_Φ read the template's); only plain-PPO runs may differ in it.

:func:`groups` partitions a study's configs into such programs; configs that differ in any
other setting (the budget, the graph, μ, the network) get programs of their own.
"""

from __future__ import annotations

import dataclasses
from typing import Hashable, Mapping, Sequence

import jax
import jax.numpy as jnp
from flax import struct

from dcnjax.rl.config import SHAPED_UPDATE, TrainConfig
from dcnjax.shaping import ShapingConfig


@struct.dataclass
class Arm:
    """The settings one run of a shared program takes as data (see the module docstring).
    Scalars for one run; stacked along a leading axis for a vmapped program's runs."""

    shaped: jax.Array  # bool: a shaping method (False: plain PPO)
    dcn: jax.Array  # bool: φ_DCN's operator (False: φ_GCN's)
    delta: jax.Array  # float32: the advantage mix δ (1 for plain PPO)
    shaped_weight: jax.Array  # float32: 1 − δ, rounded once from the Python float (dcnjax.rl.advantages.mix_advantages)
    undelayed: jax.Array  # bool: learn from the per-step reward, not the env's delayed one
    constant_potential: jax.Array  # bool: a constant Φ (shaping.potential_control="constant")
    gae_lambda: jax.Array  # float32: the λ of the run's GAE advantages


def arm_of(config: TrainConfig, template: TrainConfig | None = None) -> Arm:
    """The :class:`Arm` of ``config`` in the program of ``template`` (default: its own)."""
    template = template or config
    shaping = config.shaping
    delta = 1.0 if shaping is None else config.delta
    return Arm(
        shaped=jnp.asarray(shaping is not None),
        dcn=jnp.asarray(shaping is not None and shaping.operator == "dcn"),
        delta=jnp.asarray(delta, jnp.float32),
        shaped_weight=jnp.asarray(1.0 - delta, jnp.float32),
        undelayed=jnp.asarray(config.delay == 1 and template.delay != 1),
        constant_potential=jnp.asarray(shaping is not None and shaping.potential_control == "constant"),
        gae_lambda=jnp.asarray(config.gae_lambda, jnp.float32),
    )


def stack(arms: Sequence[Arm]) -> Arm:
    """Arms stacked along a new leading axis (one row per run of a vmapped program)."""
    return jax.tree.map(lambda *x: jnp.stack(x), *arms)


def operators(configs: Sequence[TrainConfig]) -> tuple[str, ...]:
    """The operators the shaping runs among ``configs`` use, in a fixed order."""
    used = {c.shaping.operator for c in configs if c.shaping is not None}
    return tuple(op for op in ("dcn", "gcn") if op in used)


def _shared(config: TrainConfig) -> dict:
    """Every setting of ``config`` but those an :class:`Arm` carries (method, δ, an
    undelayed reward, a constant Φ, and a plain-PPO run's GAE λ): what all configs of one
    program agree on. A plain-PPO run's is also free of the settings of a shaped update
    (:data:`~dcnjax.rl.config.SHAPED_UPDATE`), which it ignores."""
    settings = dataclasses.asdict(config)
    update = {name: settings.pop(name) for name in SHAPED_UPDATE if name != "delta"}
    del settings["delay"], settings["shaping"], settings["delta"]
    if config.shaping is None:
        del settings["gae_lambda"]
    else:
        control = "none" if config.shaping.potential_control == "constant" else config.shaping.potential_control
        settings["shaping"] = (dataclasses.replace(config.shaping, operator="dcn", potential_control=control), update)
    return settings


def template(configs: Sequence[TrainConfig]) -> TrainConfig:
    """The config one program of ``configs`` is built from: their shaping settings (the
    operator, δ and the other :data:`~dcnjax.rl.config.SHAPED_UPDATE` settings of the first
    shaping run; each run's own operator and δ come from its :class:`Arm`; the potential
    control ``"constant"`` if some run's is, and then each run's arm says whether its Φ is
    constant, :func:`dcnjax.shaper.constant_of`), its GAE λ (the shaping runs', which
    they share), and their delay (the delayed one, if some runs are undelayed). ``ValueError``
    if they cannot share one: if they differ in any other setting, or in the delay beyond some
    runs' being undelayed."""
    configs = list(configs)
    if not configs:
        raise ValueError("a program needs at least one config")
    shared = [_shared(c) for c in configs]
    shapings = [s.pop("shaping") for s in shared if "shaping" in s]
    lambdas = {s.pop("gae_lambda") for s in shared if "gae_lambda" in s}
    delays = {c.delay for c in configs} - {1}
    if any(s != shared[0] for s in shared) or any(s != shapings[0] for s in shapings) or len(lambdas) > 1 \
            or len(delays) > 1:
        raise ValueError("these configs differ in more than method, δ, a constant Φ, plain PPO's GAE λ and an "
                         "undelayed reward: they need programs of their own")
    first_shaped = next((c for c in configs if c.shaping is not None), None)
    shaping: ShapingConfig | None = first_shaped.shaping if first_shaped is not None else None
    if any(c.shaping is not None and c.shaping.potential_control == "constant" for c in configs):
        # A program holding a constant-Φ run: each run's arm says whether its Φ is constant.
        shaping = dataclasses.replace(shaping, potential_control="constant")
    update = {name: getattr(first_shaped, name) for name in SHAPED_UPDATE} if first_shaped is not None else {}
    return dataclasses.replace(configs[0], shaping=shaping, delay=delays.pop() if delays else 1,
                               **({"gae_lambda": lambdas.pop()} if lambdas else {}), **update)


def groups(configs: Mapping[Hashable, TrainConfig]) -> list[list[Hashable]]:
    """The keys of ``configs`` partitioned into programs, greedily in order: each config joins
    the first group whose configs it can share a :func:`template` with."""
    out: list[list[Hashable]] = []
    for name, config in configs.items():
        for group in out:
            try:
                template([configs[k] for k in group] + [config])
            except ValueError:
                continue
            group.append(name)
            break
        else:
            out.append([name])
    return out
