"""Command lines built from the config tree by tyro, with named presets.

A script declares its flags as a frozen dataclass with a ``preset: str`` field and a
``config: TrainConfig`` field annotated ``tyro.conf.arg(name="")``, so that every
:class:`~dcnjax.rl.config.TrainConfig` field is a flag of its own (``--total-steps``,
``--learning-rate``, ``--delta``) and the nested configs' fields are prefixed (``--shaping.eta``,
``--shaping.pagerank.mu``). :func:`parse` reads ``--preset`` first and hands tyro that preset
as the default (tyro's ``default=``), so ``--help`` shows the preset's values and every other
flag overrides them.

Bad input ends the program with a one-line ``error: …`` on stderr and exit status 1
(:func:`fail`); tyro's own parse errors (an unknown flag, a value of the wrong type) keep
tyro's message and its exit status 2.

tyro's markers on the config tree (:data:`MARKERS`) are applied here, when this module is
imported, so that neither the method nor the trainer imports tyro.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import typing
from typing import Any, Sequence, TypeVar

import tyro

from dcnjax import validation
from dcnjax.rl.config import PRESETS, TrainConfig
from dcnjax.shaping import ShapingConfig

Args = TypeVar("Args")

#: The annotation that lays a TrainConfig's fields out as top-level flags.
FLAT = tyro.conf.arg(name="")

#: tyro's markers on fields of the config tree: those a script sets from flags of its own
#: (``env`` from --envs, ``operator`` from --methods) are no flags, and ``shaping`` (a
#: ShapingConfig or None) is one group of flags, not a subcommand for each.
MARKERS: dict[tuple[type, str], Any] = {
    (TrainConfig, "env"): tyro.conf.Suppress,
    (TrainConfig, "shaping"): tyro.conf.AvoidSubcommands,
    (ShapingConfig, "operator"): tyro.conf.Suppress,
}


def apply_markers(markers: dict[tuple[type, str], Any] = MARKERS) -> None:
    """Annotate each field of ``markers`` with its marker, ``Annotated[its type, marker]``, as
    its class would if it imported tyro (idempotent)."""
    for (cls, name), marker in markers.items():
        hint = typing.get_type_hints(cls, include_extras=True)[name]
        if not (typing.get_origin(hint) is typing.Annotated and marker in typing.get_args(hint)[1:]):
            cls.__annotations__[name] = marker[hint]


apply_markers()


#: Flags renamed on 2026-12-25, when how a shaping run's update uses F (δ, A_Φ's form, a
#: second critic, how often the DCN is fitted) moved from ShapingConfig to TrainConfig
#: (:data:`dcnjax.rl.config.SHAPED_UPDATE`): a command line recorded before still runs, with a
#: note naming the new flag.
RENAMED_FLAGS: dict[str, str] = {
    f"--shaping.{old}": f"--{old}"
    for old in ("delta", "shaped-advantage", "shaped-critic", "no-shaped-critic", "dcn-every")
}


def renamed_flags(argv: Sequence[str]) -> list[str]:
    """``argv`` with each flag of :data:`RENAMED_FLAGS` (``--shaping.delta 0.5``,
    ``--shaping.shaped_critic``, ``--shaping.dcn-every=2``) under its new name, and a note on
    stderr for each."""
    out = []
    for arg in argv:
        flag, eq, value = arg.partition("=")
        new = RENAMED_FLAGS.get(flag.replace("_", "-")) if flag.startswith("--shaping.") else None
        if new is not None:
            print(f"note: {flag} is now {new}", file=sys.stderr)
            arg = new + eq + value
        out.append(arg)
    return out


def fail(message: str) -> SystemExit:
    """The exception a command line raises on bad input: ``error: message``, exit status 1."""
    return SystemExit(f"error: {message}")


def parse(args_type: type[Args], argv: Sequence[str] | None = None, *, description: str | None = None) -> Args:
    """Parse ``argv`` (default ``sys.argv[1:]``) into ``args_type``, its ``config`` defaulting to
    the ``--preset``'s (the field's own default preset if none is given)."""
    argv = renamed_flags(sys.argv[1:] if argv is None else argv)
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--preset")
    name = pre.parse_known_args(argv)[0].preset or args_type.__dataclass_fields__["preset"].default
    if name not in PRESETS:
        raise fail(f"unknown preset {name!r}; valid presets: {', '.join(PRESETS)}")
    default = dataclasses.replace(args_type(), preset=name, config=PRESETS[name])
    with validation.deferred():  # tyro would report a nested config's refusal as its own error
        args = tyro.cli(args_type, default=default, args=argv, description=description)
    try:
        validation.validate_tree(args)
    except ValueError as e:  # a flag's value failed the config's validation
        raise fail(str(e)) from None
    return args
