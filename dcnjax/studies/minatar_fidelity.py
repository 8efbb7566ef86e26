"""How faithful a JAX MinAtar is to MinAtar itself: episode returns and lengths, side by side.

Two RNGs never give the same episode, so the comparison is of distributions: for each game and
policy, ``episodes`` episodes of our env (:mod:`dcnjax.envs.minatar`, pgx's port, stepped in one
jitted program) and as many of the ``minatar`` package's numpy original, their returns and
lengths compared by a two-sample Kolmogorov–Smirnov test (``scipy.stats.ks_2samp``) and by their
means. Two policies, the same function of the observation on both sides (:data:`POLICIES`):

- ``random``: uniform over the game's minimal action set. Its episodes are short and alike, so
  it tells little apart;
- ``scripted``: a fixed rule per game that plays the game (:func:`scripted`): Breakout's paddle
  follows the ball, Freeway's chicken always crosses, Space Invaders' cannon dodges shots, aims
  and fires,
  Asterix's player dodges enemies and takes gold, Seaquest's submarine fires and surfaces for air.
  Its episodes are longer and reach the games' later rules (ramping, refills, respawns).

Negative controls (:data:`CONTROLS`): MinAtar's code with one thing changed, which the same test
must tell from the original: sticky actions off, and one rule of each game changed (a spawn
rate, a shot interval, the chicken's speed).
"""

from __future__ import annotations

import contextlib
import importlib
from typing import Any, Iterator

import numpy as np

#: The negative controls: name -> (game or None for every game, MinAtar module constant, value).
#: ``sticky_off`` plays with sticky actions off; the others change one rule of one game.
CONTROLS: dict[str, tuple[str | None, str | None, Any]] = {
    "sticky_off": (None, None, None),
    "asterix_spawn_rate": ("asterix", "init_spawn_speed", 7),  # MinAtar: 10 frames between spawns
    "seaquest_spawn_rate": ("seaquest", "init_spawn_speed", 14),  # 20
    "space_invaders_shot_interval": ("space_invaders", "enemy_shot_interval", 7),  # 10
    "freeway_chicken_speed": ("freeway", "player_speed", 2),  # 3
}


def _column(mask, xp):
    """The column of the first set cell of each (N, 10, 10) ``mask`` (0 where none)."""
    return xp.argmax(mask.any(axis=1), axis=-1)


def _row(mask, xp):
    """The row of the first set cell of each (N, 10, 10) ``mask`` (0 where none)."""
    return xp.argmax(mask.any(axis=2), axis=-1)


def scripted(game: str, obs, xp=np):
    """The scripted policy's minimal-action index for each of the (N, 10, 10, C) observations,
    written once for numpy and ``jax.numpy`` (``xp``)."""
    obs = obs > 0
    if game == "breakout":  # paddle (channel 0, row 9) under the ball (channel 1)
        ball, paddle = _column(obs[..., 1], xp), xp.argmax(obs[:, 9, :, 0], axis=-1)
        return xp.where(ball < paddle, 1, xp.where(ball > paddle, 2, 0))
    if game == "freeway":  # always up
        return xp.ones(obs.shape[0], dtype=xp.int32)
    if game == "space_invaders":  # the cannon (row 9) steps aside from a falling shot, else aims and fires
        cannon = xp.argmax(obs[:, 9, :, 0], axis=-1)
        shots = obs[:, 5:9, :, 5].any(axis=1)  # (N, 10): columns with an enemy shot close above
        shot_here = xp.take_along_axis(shots, cannon[:, None], axis=1)[:, 0]
        shot_left = xp.take_along_axis(shots, xp.clip(cannon - 1, 0, 9)[:, None], axis=1)[:, 0]
        dodge = xp.where((cannon > 0) & ~shot_left, 1, 2)
        columns = obs[..., 1].any(axis=1)  # (N, 10): columns holding an alien
        distance = xp.where(columns, xp.abs(xp.arange(10)[None, :] - cannon[:, None]), 99)
        target = xp.argmin(distance, axis=-1)
        aim = xp.where(target < cannon, 1, xp.where(target > cannon, 2, 3))
        return xp.where(shot_here, dodge, aim)
    if game == "asterix":  # leave a row an enemy is about to reach; else walk towards gold in the row
        row, col = _row(obs[..., 0], xp), _column(obs[..., 0], xp)
        rows = xp.arange(10)[None, :]
        near = obs[..., 1] & (xp.abs(xp.arange(10)[None, None, :] - col[:, None, None]) <= 2)
        danger = near.any(axis=2)  # (N, 10): rows with an enemy within two columns
        here = xp.take_along_axis(danger, row[:, None], axis=1)[:, 0]
        up_ok = ~xp.take_along_axis(danger, xp.clip(row - 1, 1, 8)[:, None], axis=1)[:, 0] & (row > 1)
        gold_row = obs[..., 3] & (rows[..., None] == row[:, None, None])
        gold = xp.where(gold_row.any(axis=(1, 2)), _column(gold_row, xp), col)
        walk = xp.where(gold < col, 1, xp.where(gold > col, 3, 0))
        return xp.where(here, xp.where(up_ok, 2, 4), walk)
    if game == "seaquest":  # surface when the oxygen gauge is low; else hold row 5 and fire
        oxygen = obs[:, 9, :, 7].sum(axis=-1)
        row = _row(obs[..., 0] | obs[..., 1], xp)
        return xp.where(oxygen < 3, 2, xp.where(row < 5, 4, 5))
    raise ValueError(f"unknown MinAtar game {game!r}")


#: The policies compared: ``random`` (uniform over the minimal actions, from each side's own RNG)
#: and ``scripted`` (:func:`scripted`).
POLICIES: tuple[str, ...] = ("random", "scripted")


def play_ours(game: str, policy: str, episodes: int, seed: int, *, max_steps: int,
              sticky_action_prob: float = 0.1) -> dict[str, np.ndarray]:
    """``episodes`` episodes of our env (one env each, all vmapped in one jitted loop), to their
    end or ``max_steps``: each one's return and length."""
    import jax
    import jax.numpy as jnp

    from dcnjax.envs import minatar

    env = minatar.EvaluationEnv(minatar.MinAtarEnv(game, sticky_action_prob=sticky_action_prob), episodes)
    n_actions = env.env.num_actions

    def act(obs, key):
        if policy == "scripted":
            return scripted(game, obs, jnp).astype(jnp.int32)
        return jax.random.randint(key, (episodes,), 0, n_actions)

    def running(carry):
        _, _, _, active, t, _ = carry
        return (t < max_steps) & jnp.any(active)

    def step(carry):
        state, returns, lengths, active, t, key = carry
        key, k = jax.random.split(key)
        state = env.step(state, act(state.obs, k))
        returns = returns + jnp.where(active, state.info["true_reward"], 0.0)
        lengths = lengths + active
        return state, returns, lengths, active & (state.done == 0), t + 1, key

    @jax.jit
    def run(key):
        k_env, k_act = jax.random.split(key)
        zeros = jnp.zeros(episodes)
        carry = (env.reset(k_env), zeros, jnp.zeros(episodes, jnp.int32), jnp.ones(episodes, bool), 0, k_act)
        _, returns, lengths, _, _, _ = jax.lax.while_loop(running, step, carry)
        return returns, lengths

    returns, lengths = run(jax.random.PRNGKey(seed))
    return {"return": np.asarray(returns), "length": np.asarray(lengths)}


@contextlib.contextmanager
def rule_changed(game: str | None, name: str | None, value: Any) -> Iterator[None]:
    """MinAtar's module constant ``name`` of ``game`` set to ``value`` for the block (none: as it is)."""
    if game is None:
        yield
        return
    module = importlib.import_module(f"minatar.environments.{game}")
    old = getattr(module, name)
    setattr(module, name, value)
    try:
        yield
    finally:
        setattr(module, name, old)


def play_minatar(game: str, policy: str, episodes: int, seed: int, *, max_steps: int,
                 sticky_action_prob: float = 0.1, carry_last_action: bool = True) -> dict[str, np.ndarray]:
    """``episodes`` episodes of MinAtar's own numpy game (``minatar.Environment``, MinAtar's
    defaults: difficulty ramping on), played as MinAtar is used: one ``Environment`` per slot of
    a batch of slots, reset after each of its episodes (its last action carries over, as
    MinAtar's does; ``carry_last_action=False``: the no-op at each start, as pgx's), until
    ``episodes`` have ended or reached ``max_steps``."""
    from minatar import Environment

    slots = min(episodes, 256)
    rng = np.random.RandomState(seed)
    envs = [Environment(game, sticky_action_prob=sticky_action_prob) for _ in range(slots)]
    for i, env in enumerate(envs):
        env.seed(seed * 100_003 + i)
        env.reset()
    minimal = envs[0].minimal_action_set()
    returns, lengths = [], []
    running_return, running_length = np.zeros(slots), np.zeros(slots, int)
    started = slots
    active = np.ones(slots, bool)
    while active.any():
        obs = np.stack([env.state() for env in envs]).astype(np.float32)
        actions = scripted(game, obs) if policy == "scripted" else rng.randint(len(minimal), size=slots)
        for i in np.nonzero(active)[0]:
            reward, terminal = envs[i].act(minimal[int(actions[i])])
            running_return[i] += reward
            running_length[i] += 1
            if terminal or running_length[i] >= max_steps:
                returns.append(running_return[i]), lengths.append(running_length[i])
                running_return[i], running_length[i] = 0.0, 0
                if started < episodes:
                    envs[i].reset()
                    if not carry_last_action:
                        envs[i].last_action = 0
                    started += 1
                else:
                    active[i] = False
    return {"return": np.asarray(returns[:episodes]), "length": np.asarray(lengths[:episodes])}


def compare(ours: dict[str, np.ndarray], theirs: dict[str, np.ndarray]) -> dict[str, float]:
    """Each quantity's KS statistic and P value, and both sides' means."""
    from scipy import stats

    out = {}
    for name in ("return", "length"):
        test = stats.ks_2samp(ours[name], theirs[name])
        out.update({f"{name}_ks": float(test.statistic), f"{name}_p": float(test.pvalue),
                    f"{name}_ours": float(np.mean(ours[name])), f"{name}_theirs": float(np.mean(theirs[name]))})
    return out


def play_control(control: str, game: str, policy: str, episodes: int, seed: int, *, max_steps: int) -> dict | None:
    """MinAtar's episodes with the negative control ``control`` applied (None where it does not
    apply to ``game``)."""
    target, name, value = CONTROLS[control]
    if target is not None and target != game:
        return None
    sticky = 0.0 if control == "sticky_off" else 0.1
    with rule_changed(target, name, value):
        return play_minatar(game, policy, episodes, seed, max_steps=max_steps, sticky_action_prob=sticky)
