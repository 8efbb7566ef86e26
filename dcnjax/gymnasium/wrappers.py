"""φ_DCN shaping for any Gymnasium environment, and our delayed reward (docs/gymnasium.md).

    import gymnasium as gym
    from dcnjax.gymnasium import DCNShaping, DelayedReward, SB3VecDCNShaping, VectorDCNShaping

    env = DCNShaping(DelayedReward(gym.make("Hopper-v5"), delay=20))            # a gym.Env
    envs = VectorDCNShaping(gym.make_vec("Hopper-v5", num_envs=8, wrappers=[lambda e: DelayedReward(e, 20)]))
    venv = SB3VecDCNShaping(make_vec_env("Hopper-v5", n_envs=8, wrapper_class=DelayedReward))  # an SB3 VecEnv

Train any agent (Stable-Baselines3, CleanRL, your own PyTorch) on the wrapped env as on the
env itself: the reward it sees is r + F, F = γΦ(s') − Φ(s) (eqs. 7–8), Φ = 0 at a true
termination and kept at a time-limit truncation; ``info["env_reward"]`` is r and
``info["shaping_reward"]`` is F.

The potential comes from the wrapped env's own experience (:class:`GraphShaper`): every
``fit_every`` steps (per env) the window of transitions is added to the transition graph
(states normalised by running statistics of their own, frozen after
``config.graph_freeze_iteration`` fits with ``graph_statistics="frozen"``, the default; labels from each transition's discounted return-to-go
of r, bootstrapped at the window's end and at truncations by the graph's own mean return at the
successor's node), then PageRank, the operator and ``config.dcn_steps`` Adam steps of the DCN
run in one jitted program on the ``device`` (the CPU by default), and Φ at every node is read
off the new network and copied to the host, where each step reads it (:class:`HostPotential`).
Before the first fit Φ = 0, so F = 0. A state keeps the Φ it was reached with, so an episode's
F telescopes across a refit; a transition with a NaN or inf shapes nothing and stays out of the
graph.

Φ is the DCN's class-1 probability in [0, 1]; an agent that sums r + F would barely notice
it next to returns of hundreds. With ``potential_scale="returns"`` (the default) Φ is
multiplied by the spread of the labelled nodes' mean returns-to-go, so it lives in the units
of the return it ranks; a number sets the scale by hand (1: the library's Φ, as
:func:`dcnjax.shape`). ``config.scale`` multiplies F as in the trainer. The graph's states
are the observations (``graph_features="observation"``); what our trainer does with F besides
adding it (its advantage mix δ, a second critic) is the trainer's and not the wrapper's: an
agent here only sees a reward.

Vector envs: the three autoreset modes of Gymnasium 1.x are handled. With ``NEXT_STEP`` (the
default) the step after an episode's end only resets that env: it is no transition, shapes
nothing (F = 0) and is left out of the graph; with ``SAME_STEP`` the true successor of a
finished episode is ``info["final_obs"]``; with ``DISABLED`` a ``reset(options={"reset_mask":
...})`` restarts the masked envs' states.

:class:`DelayedReward` pays the accumulated reward every ``delay`` steps and at the episode's
end (termination or truncation), exactly as :class:`dcnjax.envs.mujoco.DelayedRewardWrapper` does on
Brax, with the undelayed reward in ``info["true_reward"]``.
"""

from __future__ import annotations

import dataclasses
import functools
import warnings
from typing import Literal

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.vector import AutoresetMode

from dcnjax import graph as graph_lib, running_statistics, shaper as shaper_lib, validation
from dcnjax.returns import gae
from dcnjax.shaping import ShapingConfig

#: What F is multiplied by besides ``config.scale``: "returns" (the spread of the labelled nodes'
#: mean returns-to-go, refreshed at each fit) or a fixed number.
PotentialScale = float | Literal["returns"]


def _window_returns(config: ShapingConfig, gamma: float, state: shaper_lib.ShapingState, s, s_next, window):
    """Each transition's λ-return of the env's reward (λ = ``config.label_lambda``), whose
    values are the graph's shrunk mean returns at the nodes of s and s' (0 on an empty graph):
    the labels' return-to-go, bootstrapped at truncations and at the window's end."""
    node_value = graph_lib.shrunk_means(state.graph, "return", config.label_prior)
    v = node_value[graph_lib.assign_nodes(state.graph, s)]
    v_next = node_value[graph_lib.assign_nodes(state.graph, s_next)]
    return gae(window["reward"], v, v_next, window["terminated"], window["done"], gamma, config.label_lambda)[1]


def _return_spread(config: ShapingConfig, graph: graph_lib.TransitionGraph) -> jax.Array:
    """max − min of the labelled nodes' shrunk mean returns-to-go (0 with fewer than two)."""
    values = graph_lib.shrunk_means(graph, "return", config.label_prior)
    labelled = graph_lib.labelled_nodes(graph, "return", config.label_min_visits)
    high = jnp.max(jnp.where(labelled, values, -jnp.inf))
    low = jnp.min(jnp.where(labelled, values, jnp.inf))
    return jnp.where(jnp.sum(labelled) > 1, high - low, 0.0)


@functools.partial(jax.jit, static_argnames=("config", "gamma", "potential_scale"))
def refit(state: shaper_lib.ShapingState, window: dict[str, jax.Array], fits: jax.Array, *, config: ShapingConfig,
          gamma: float, potential_scale: PotentialScale):
    """One fit on a window of transitions, time-major ``(T, E, ...)`` arrays ``obs``,
    ``next_obs`` (true successors), ``reward``, ``terminated``, ``done`` and ``weight`` (0: a
    reset step, left out): the graph's statistics (frozen after ``graph_freeze_iteration`` fits),
    the labels' returns (:func:`_window_returns`), the graph update (Algorithm 1, line 4), the
    operator (PageRank warm-started), ``dcn_steps`` Adam steps (line 7) and Φ at every node, scaled
    by ``potential_scale``. Returns the new state (the old one if the fit is not healthy:
    ``skipped`` 1) and the fit's diagnostics."""
    weight = window["weight"]
    updated = running_statistics.update(state.graph_statistics, window["obs"], weights=weight,
                                        std_min_value=shaper_lib.FEATURE_STD_MIN)
    statistics = shaper_lib.graph_statistics(config, state, updated, fits + 1)  # fits 1 … N follow
    normalize = functools.partial(running_statistics.normalize, mean_std=statistics, max_abs_value=shaper_lib.FEATURE_CLIP)
    s, s_next = normalize(window["obs"]), normalize(window["next_obs"])
    returns = _window_returns(config, gamma, state, s, s_next, window)
    scale = functools.partial(_return_spread, config) if potential_scale == "returns" else (lambda graph: potential_scale)
    shaper = shaper_lib.make_shaper(config, gamma=gamma, potential_scale=scale)
    batch = shaper_lib.Transitions(s, s_next, window["reward"], window["done"], window["terminated"], returns, weight)
    step = shaper.update(state.replace(graph_statistics=statistics), batch, fits)
    # The trainer's health rule (dcnjax.rl.health): a window with a NaN/inf, or a fit that makes one
    # or leaves PageRank unconverged, is discarded whole, and the agent keeps the last Φ.
    ok = validation.all_finite(window) & jnp.all(jnp.stack(list(step.ok.values())))
    metrics = dict(step.stats)
    metrics.update(
        potential_scale=jnp.asarray(scale(step.state.graph), jnp.float32),
        shaping_to_reward_std=_masked_std_ratio(step.F.reshape(-1), window["reward"].reshape(-1),
                                                (weight > 0).reshape(-1)),
        transitions=step.state.graph.num_transitions,
        skipped=(~ok).astype(jnp.float32),
    )
    return jax.tree.map(lambda new, old: jnp.where(ok, new, old), step.state, state), metrics


def _masked_std_ratio(x: jax.Array, y: jax.Array, mask: jax.Array) -> jax.Array:
    """std(x) / std(y) over the entries where ``mask`` is set (NaN if y is constant there):
    ``shaping_to_reward_std`` of the window's transitions."""
    w = mask.astype(x.dtype)
    n = jnp.maximum(jnp.sum(w), 1.0)
    std = lambda z: jnp.sqrt(jnp.sum(w * (z - jnp.sum(w * z) / n) ** 2) / n)
    sx, sy = std(x), std(y)
    return jnp.where(sy > 0, sx / jnp.where(sy > 0, sy, 1.0), jnp.nan)


@jax.jit
def potentials(state: shaper_lib.ShapingState, obs: jax.Array) -> jax.Array:
    """Φ of each row of ``obs``, read at its node (states normalised as the graph's)."""
    s = running_statistics.normalize(obs, state.graph_statistics, max_abs_value=shaper_lib.FEATURE_CLIP)
    return state.node_phi[graph_lib.assign_nodes(state.graph, s)]


@dataclasses.dataclass(frozen=True)
class HostPotential:
    """:func:`potentials` in numpy, for one fit's state: the graph's normalisation
    (``(s − mean) / std`` clipped to ±``shaper_lib.FEATURE_CLIP``), its node assignment (simhash
    ``Σ_k 2^k [s · w_k > 0]`` or the nearest centroid) and Φ at every node, copied to the host
    once per fit, so that a step costs no device call."""

    mean: np.ndarray
    std: np.ndarray
    anchors: np.ndarray
    centroids: bool
    node_phi: np.ndarray

    @classmethod
    def of(cls, state: shaper_lib.ShapingState) -> "HostPotential":
        graph, statistics = state.graph, state.graph_statistics
        return cls(np.asarray(statistics.mean, np.float32), np.asarray(statistics.std, np.float32),
                   np.asarray(graph.anchors, np.float32), graph.assignment == "centroids",
                   np.asarray(state.node_phi, np.float32))

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Φ of each row of ``obs`` ``(..., obs_dim)``."""
        s = np.clip((np.asarray(obs, np.float32) - self.mean) / self.std, -shaper_lib.FEATURE_CLIP, shaper_lib.FEATURE_CLIP)
        if self.centroids:
            nodes = np.argmin(np.sum(self.anchors**2, axis=-1) - 2.0 * s @ self.anchors.T, axis=-1)
        else:
            nodes = (s @ self.anchors > 0) @ (1 << np.arange(self.anchors.shape[1]))
        return self.node_phi[nodes]


def fit_device(device: str | jax.Device | None) -> jax.Device:
    """Where the fits run: ``"cpu"`` (JAX's CPU), ``None`` (JAX's default device), a platform
    name (``"gpu"``, its first device) or ``"platform:index"`` (``"gpu:1"``), or a
    :class:`jax.Device`."""
    if isinstance(device, jax.Device):
        return device
    if device is None:
        return jax.devices()[0]
    platform, _, index = str(device).partition(":")
    try:
        return jax.devices(platform)[int(index or 0)]
    except (RuntimeError, ValueError, IndexError) as e:
        raise ValueError(f"device {device!r} is not available to JAX here: {e}") from None


def device_name(device: str | jax.Device | None) -> str | None:
    """``device`` as :func:`fit_device` reads it back, a string (a wrapper's recorded argument)."""
    return f"{device.platform}:{device.id}" if isinstance(device, jax.Device) else device


class GraphShaper:
    """The host side of the shaping: a window of ``fit_every × num_envs`` transitions, refit
    (:func:`refit`) each time it is full, and F for each step (see the module docstring).

    Args:
      obs_dim: size of the (vector) observations.
      num_envs: environments stepped together (1 for a single env).
      config: the shaping method (default: φ_DCN, the seed's Table 1).
      gamma: the agent's discount γ, which F must use to leave the optimal policy unchanged.
      fit_every: steps per env between fits (the window's length).
      potential_scale: ``"returns"`` or a number (module docstring).
      seed: PRNG seed of the graph's hyperplanes and the DCN's initial weights.
      device: where the fits run (:func:`fit_device`): ``"cpu"`` by default, beside an agent
        that holds the GPU; ``None`` for JAX's default device.

    Each step reads Φ on the host (:class:`HostPotential`), and Φ(s) is the Φ(s') of the step
    before wherever s is that step's successor: each state keeps the Φ it was reached with, so
    an episode's F telescopes even across a refit. A transition with a NaN or inf (in s, s' or
    r) shapes nothing (F = 0) and stays out of the graph, as a reset step does.

    ``history`` holds each fit's diagnostics (floats): ``potential_return_spearman``,
    ``shaping_to_reward_std`` (of the window's F under the new Φ), ``potential_std``,
    ``labelled_node_fraction``, ``dcn_loss``, ``nonfinite_rows`` (transitions left out for a NaN
    or inf), ``skipped`` (1: the fit was discarded, with a warning, and Φ kept), …
    """

    def __init__(self, obs_dim: int, num_envs: int, config: ShapingConfig | None = None, *, gamma: float = 0.99,
                 fit_every: int = 2048, potential_scale: PotentialScale = "returns", seed: int = 0,
                 device: str | jax.Device | None = "cpu"):
        config = ShapingConfig() if config is None else config
        if not isinstance(config, ShapingConfig):
            raise TypeError(f"config must be a dcnjax.ShapingConfig, got {type(config).__name__}")
        if config.graph_features != "observation":
            raise ValueError(f"the Gymnasium wrappers' graph reads observations: graph_features must be 'observation', "
                             f"got {config.graph_features!r}")
        if config.graph_mode != "abstract":
            raise ValueError("the Gymnasium wrappers build abstract graphs: graph_mode must be 'abstract' "
                             "(a window's reset steps would break a trajectory graph's chains)")
        validation.check_positive_int("obs_dim", obs_dim)
        validation.check_positive_int("num_envs", num_envs)
        validation.check_positive_int("fit_every", fit_every)
        validation.check_unit_interval("gamma", gamma, closed_low=False)
        if potential_scale != "returns" and not (isinstance(potential_scale, (int, float)) and 0 <= potential_scale < float("inf")):
            raise ValueError(f"potential_scale must be 'returns' or a finite number >= 0, got {potential_scale!r}")
        self.config, self.gamma, self.fit_every = config, float(gamma), fit_every
        self.potential_scale = potential_scale if potential_scale == "returns" else float(potential_scale)
        self.device = fit_device(device)
        with jax.default_device(self.device):
            k_graph, k_dcn = jax.random.split(jax.random.key(seed))
            statistics = running_statistics.init_state(running_statistics.Array((obs_dim,), jnp.float32))
            # As arrays (Brax's statistics hold a Python float), so that every fit's state has the
            # first one's types and the fits share one program.
            state = shaper_lib.make_shaper(config, gamma=self.gamma).init(k_graph, k_dcn, statistics)
            self.state = jax.device_put(jax.tree.map(jnp.asarray, state), self.device)
        self._host = HostPotential.of(self.state)
        self._cached = (np.full((num_envs, obs_dim), np.nan, np.float32), np.zeros(num_envs, np.float32))  # s', Φ(s')
        shape = (fit_every, num_envs)
        self._window = {
            "obs": np.zeros(shape + (obs_dim,), np.float32), "next_obs": np.zeros(shape + (obs_dim,), np.float32),
            "reward": np.zeros(shape, np.float32), "terminated": np.zeros(shape, bool),
            "done": np.zeros(shape, bool), "weight": np.zeros(shape, np.float32),
        }
        self._t = self._nonfinite = 0
        self.fits = 0
        self.history: list[dict[str, float]] = []

    def potential(self, obs) -> np.ndarray:
        """Φ of observations ``(..., obs_dim)`` under the current fit (0 before the first)."""
        return self._host(obs)

    def step(self, obs, next_obs, reward, terminated, truncated, valid=None) -> np.ndarray:
        """F for one step of every env, ``(num_envs,)``; the transitions join the window (the
        fit runs when it is full, after F is computed). ``valid`` false marks a reset step: F = 0
        and no transition; so does a NaN or inf in the transition. ``next_obs`` must be the true
        successor."""
        obs, next_obs = np.asarray(obs, np.float32), np.asarray(next_obs, np.float32)
        reward, terminated = np.asarray(reward, np.float32), np.asarray(terminated, bool)
        valid = np.ones(terminated.shape, bool) if valid is None else np.asarray(valid, bool)
        finite = np.isfinite(obs).all(axis=-1) & np.isfinite(next_obs).all(axis=-1) & np.isfinite(reward)
        valid = valid & finite
        cached_obs, cached_phi = self._cached
        reached = np.all(obs == cached_obs, axis=-1)  # s is the last step's s': its Φ then
        phi = np.where(reached, cached_phi, self._host(obs))
        phi_next = self._host(next_obs)
        self._cached = (next_obs.copy(), phi_next)
        F = self.config.scale * (self.gamma * np.where(terminated, 0.0, phi_next) - phi)
        keep = finite[:, None]
        row = {"obs": np.where(keep, obs, 0.0), "next_obs": np.where(keep, next_obs, 0.0),
               "reward": np.where(finite, reward, 0.0), "terminated": terminated & valid,
               "done": terminated | np.asarray(truncated, bool) | ~valid, "weight": valid}
        for name, value in row.items():
            self._window[name][self._t] = value
        self._nonfinite += int(np.sum(~finite))
        self._t += 1
        if self._t == self.fit_every:
            self.fit()
        return np.where(valid, F, 0.0)

    def end_episodes(self, mask=None) -> None:
        """Cut the window's episodes of the envs in ``mask`` (default all) at its last row: a
        reset between steps ends them there, as a truncation, so that no label's return runs on
        into the next episode."""
        if self._t:
            self._window["done"][self._t - 1] |= True if mask is None else np.asarray(mask, bool)

    def fit(self) -> dict[str, float]:
        """Refit on the window so far (called when it is full; a partial window's episodes end
        at its last row) and start a new window."""
        if self._t < self.fit_every:  # the rest of a partial window holds the last one's rows
            self.end_episodes()
            for name, x in self._window.items():
                x[self._t:] = 0
        window = jax.device_put(self._window, self.device)
        self.state, metrics = refit(
            self.state, window, jax.device_put(jnp.asarray(self.fits, jnp.int32), self.device), config=self.config,
            gamma=self.gamma, potential_scale=self.potential_scale)
        self._host = HostPotential.of(self.state)
        self.fits += 1
        self._t = 0
        record = {"fit": self.fits, **{k: float(v) for k, v in metrics.items()}, "nonfinite_rows": float(self._nonfinite)}
        self._nonfinite = 0
        self.history.append(record)
        if record["skipped"]:
            warnings.warn(f"fit {self.fits} of the shaping was skipped (a NaN or inf in it, or PageRank unconverged); "
                          f"Φ stays as it was (shaper.history[-1] has the fit's diagnostics)", RuntimeWarning, stacklevel=2)
        return record


def vector_obs_dim(space: gymnasium.Space) -> int:
    """The size of a space's vector observations (the graph's states), or a ValueError saying how to get them."""
    if not (isinstance(space, gymnasium.spaces.Box) and len(space.shape) == 1):
        raise ValueError(f"the shaping's graph needs vector (Box) observations, got {space}; flatten them first "
                         "(gymnasium.wrappers.FlattenObservation)")
    return int(space.shape[0])


class VectorDCNShaping(gymnasium.vector.VectorWrapper):
    """Potential-based shaping of a Gymnasium vector env's reward by φ_DCN (or φ_GCN, with
    ``ShapingConfig(operator="gcn")``): ``rewards + F``, F from :class:`GraphShaper` on the envs'
    own experience. The keyword arguments are :class:`GraphShaper`'s; ``shaper`` is it.
    ``infos["env_reward"]`` and ``infos["shaping_reward"]`` hold r and F (each with its ``_``
    mask, all set)."""

    def __init__(self, env: gymnasium.vector.VectorEnv, config: ShapingConfig | None = None, **kwargs):
        super().__init__(env)
        self.autoreset_mode = AutoresetMode(env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP))
        self.shaper = GraphShaper(vector_obs_dim(env.single_observation_space), env.num_envs, config, **kwargs)
        self._obs = None
        self._resetting = np.zeros(env.num_envs, bool)

    def reset(self, *, seed=None, options=None):
        mask = (options or {}).get("reset_mask")  # read first: Gymnasium's vector envs pop it from options
        mask = None if mask is None else np.array(mask, bool)
        obs, infos = self.env.reset(seed=seed, options=options)
        self.shaper.end_episodes(mask)
        if mask is None or self._obs is None:
            self._obs, self._resetting = np.array(obs, np.float32), np.zeros(self.num_envs, bool)
        else:
            self._obs[mask], self._resetting[mask] = np.asarray(obs, np.float32)[mask], False
        return obs, infos

    def step(self, actions):
        if self._obs is None:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        obs, rewards, terminated, truncated, infos = self.env.step(actions)
        next_obs = np.array(obs, np.float32)
        if self.autoreset_mode == AutoresetMode.SAME_STEP and "final_obs" in infos:
            ended = infos["_final_obs"]
            next_obs[ended] = np.stack([infos["final_obs"][i] for i in np.flatnonzero(ended)])
        valid = ~self._resetting
        F = self.shaper.step(self._obs, next_obs, rewards, terminated, truncated, valid)
        self._obs = np.array(obs, np.float32)
        self._resetting = (terminated | truncated) if self.autoreset_mode == AutoresetMode.NEXT_STEP else self._resetting
        infos = {**infos, "env_reward": np.array(rewards), "_env_reward": np.ones(self.num_envs, bool),
                 "shaping_reward": F, "_shaping_reward": np.ones(self.num_envs, bool)}
        return obs, rewards + F, terminated, truncated, infos


class DCNShaping(gymnasium.Wrapper, gymnasium.utils.RecordConstructorArgs):
    """:class:`VectorDCNShaping` for a single env (its own graph): ``reward + F``, with
    ``info["env_reward"]`` and ``info["shaping_reward"]``. The keyword arguments are
    :class:`GraphShaper`'s; ``shaper`` is it."""

    def __init__(self, env: gymnasium.Env, config: ShapingConfig | None = None, **kwargs):
        if "device" in kwargs:  # recorded as a string: env.spec copies its arguments
            kwargs["device"] = device_name(kwargs["device"])
        gymnasium.utils.RecordConstructorArgs.__init__(self, config=config, **kwargs)  # env.spec can remake it
        gymnasium.Wrapper.__init__(self, env)
        self.shaper = GraphShaper(vector_obs_dim(env.observation_space), 1, config, **kwargs)
        self._obs = None

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.shaper.end_episodes()
        self._obs = np.asarray(obs, np.float32)[None]
        return obs, info

    def step(self, action):
        if self._obs is None:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        obs, reward, terminated, truncated, info = self.env.step(action)
        next_obs = np.asarray(obs, np.float32)[None]
        F = float(self.shaper.step(self._obs, next_obs, [reward], [terminated], [truncated])[0])
        self._obs = next_obs
        return obs, float(reward) + F, terminated, truncated, {**info, "env_reward": float(reward), "shaping_reward": F}


class DelayedReward(gymnasium.Wrapper, gymnasium.utils.RecordConstructorArgs):
    """The reward accumulated and paid every ``delay`` steps and at the episode's end (a
    termination or a truncation), the counters restarting after every payout and at every
    reset; ``info["true_reward"]`` is the step's undelayed reward (seed §5.3; the semantics of
    :class:`dcnjax.envs.mujoco.DelayedRewardWrapper`). Wrap it outside the time limit
    (``gym.make``'s), so that truncations flush the reward. ``delay=1`` changes nothing."""

    def __init__(self, env: gymnasium.Env, delay: int = 20):
        validation.check_positive_int("delay", delay)
        gymnasium.utils.RecordConstructorArgs.__init__(self, delay=delay)
        gymnasium.Wrapper.__init__(self, env)
        self.delay = delay
        self._accumulated, self._steps = 0.0, 0

    def reset(self, *, seed=None, options=None):
        self._accumulated, self._steps = 0.0, 0
        return self.env.reset(seed=seed, options=options)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._accumulated += float(reward)
        self._steps += 1
        paid = 0.0
        if self._steps >= self.delay or terminated or truncated:
            paid, self._accumulated, self._steps = self._accumulated, 0.0, 0
        return obs, paid, terminated, truncated, {**info, "true_reward": float(reward)}
