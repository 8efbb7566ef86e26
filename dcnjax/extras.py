"""What each optional part of dcnjax needs installed, and the one-line error when it is not.

``pip install dcnjax`` installs the method and the wrappers' code with JAX, Flax, Optax and
NumPy; each environment family, the trainer and the studies come as an extra of
``pyproject.toml`` (:data:`EXTRAS`). A module of such a part calls :func:`require` before it
imports the packages of its extra, so that using the part without them stops with one line::

    ImportError: dcnjax.envs.mujoco (the MJX envs) needs dcnjax[mjx] (brax is not installed): pip install 'dcnjax[mjx]'
"""

from __future__ import annotations

import importlib.util

#: Each extra of ``pyproject.toml``: what it is for.
EXTRAS: dict[str, str] = {
    "mjx": "Brax and MuJoCo's MJX: the MJX envs and the trainer (dcnjax.rl), which is built on Brax's PPO networks",
    "mujoco": "EnvPool and Gymnasium's MuJoCo v5 tasks (dcnjax.envs.native_mujoco), with the trainer",
    "atari": "ale-py's Atari games (dcnjax.envs.atari), with the trainer",
    "minatar": "MinAtar's five games in the program (dcnjax.envs.minatar: pgx's JAX port), with the trainer",
    "gymnasium": "Gymnasium, for the wrappers (dcnjax.gymnasium)",
    "sb3": "Stable-Baselines3, for its VecEnv wrapper (dcnjax.gymnasium.sb3)",
    "studies": "the studies (dcnjax.studies, experiments/): command lines, checkpoints, figures, statistics",
}


def installed(module: str) -> bool:
    """Whether ``module`` (a dotted name) can be imported, without importing it (a dotted name's
    parent packages are imported)."""
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):  # a parent that is missing, or a module blocked in sys.modules
        return False


def message(extra: str, part: str, missing: str, hint: str = "") -> str:
    """The one line that says ``part`` needs ``extra``, and how to install it."""
    if extra not in EXTRAS:
        raise ValueError(f"unknown extra {extra!r}; extras: {', '.join(EXTRAS)}")
    return (f"{part} needs dcnjax[{extra}] ({missing} is not installed): pip install 'dcnjax[{extra}]'"
            + (f"; {hint}" if hint else ""))


def missing(extra: str, part: str, *modules: str, hint: str = "") -> str:
    """:func:`message` for the first of ``modules`` that is not importable, or ``""`` if all are."""
    for module in modules:
        if not installed(module):
            return message(extra, part, module.split(".")[0], hint)
    return ""


def require(extra: str, part: str, *modules: str, hint: str = "") -> None:
    """Raise ``ImportError`` (one line naming ``extra``) unless every one of ``modules``
    is importable. ``part`` names what needs them, ``"dcnjax.envs.mujoco (the MJX envs)"``;
    ``hint``, if given, ends the line."""
    if text := missing(extra, part, *modules, hint=hint):
        raise ImportError(text)
