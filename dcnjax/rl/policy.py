"""The actor-critic: policy and value networks and the action distribution, behind one interface.

:class:`ActorCritic` is what the trainer (:mod:`dcnjax.rl.trainer`) asks of a policy: fresh
parameters, an action sampled with its log-probability, the log-probability and entropy of a
stored action, and the critics' values. :func:`mlp_actor_critic` builds Brax's PPO networks
(MLPs, a tanh-normal distribution, observations normalised by Brax's running statistics);
:func:`cnn_actor_critic` the Nature-CNN actor-critic of PPO on Atari (a shared convolutional
trunk, a :class:`CategoricalDistribution` over discrete actions, pixels scaled to [0, 1]);
:func:`minatar_actor_critic` pgx's MinAtar PPO network, on the same frame (:func:`trunk_actor_critic`).

Parameters are a dict ``{"policy", "value", "shaped_value"}``; ``shaped_value`` is the second
critic that ``ShapingConfig.shaped_critic`` trains on r + F (always built, so every method's
state has one structure).
"""

from __future__ import annotations

import functools
import math
from typing import Any, Callable, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from brax.training import distribution as brax_distribution
from brax.training import networks as brax_networks
from brax.training import types as brax_types
from brax.training.acme import running_statistics
from brax.training.agents.ppo import networks as ppo_networks

#: The hidden activations :func:`mlp_actor_critic` offers: Brax's default (swish) and the
#: tanh of the PPO references (Schulman et al. 2017; the φ_GCN reference's MuJoCo networks).
ACTIVATIONS: dict[str, Callable[[jax.Array], jax.Array]] = {"swish": jax.nn.swish, "tanh": jax.nn.tanh}

#: The networks of an actor-critic, the keys of its parameter dict.
NETWORKS: tuple[str, ...] = ("policy", "value", "shaped_value")


class Action(NamedTuple):
    """A sampled action: what the env is stepped with, what the log-probability is of, and it."""

    action: jax.Array
    raw_action: jax.Array
    log_prob: jax.Array


class ActorCritic(NamedTuple):
    """A policy and its critics as pure functions (``normalizer``: observation statistics).

    Attributes:
      init: ``(k_policy, k_value, k_shaped_value) -> params``.
      act: ``(params, normalizer, obs, key) -> Action``.
      evaluate: ``(params, normalizer, obs, raw_action, key) -> (log_prob, entropy)`` of stored
        actions under the current policy (``key``: for a sampled entropy estimate).
      values: ``(params, normalizer, obs, shaped) -> (V, V_shaped)``; ``V_shaped`` is the second
        critic's value when ``shaped`` (static) is true, else ``V`` again.
      deterministic: ``(params, normalizer, obs) -> action``, the action evaluation plays (the
        distribution's mode); optional, only :mod:`dcnjax.rl.evaluation` needs it.
      features: ``(params, normalizer, obs) -> embedding``, the policy's learned features of a
        state (optional; the graph's ``graph_features="embedding"`` reads them).
    """

    init: Callable[[jax.Array, jax.Array, jax.Array], Any]
    act: Callable[..., Action]
    evaluate: Callable[..., tuple[jax.Array, jax.Array]]
    values: Callable[..., tuple[jax.Array, jax.Array]]
    deterministic: Callable[..., jax.Array] | None = None
    features: Callable[..., jax.Array] | None = None


def mlp_actor_critic(
    obs_size: int,
    action_size: int,
    *,
    policy_hidden: tuple[int, ...],
    value_hidden: tuple[int, ...],
    normalize_observations: bool = True,
    observation_clip: float = float("inf"),
    activation: str = "swish",
) -> ActorCritic:
    """Brax's PPO networks for continuous actions: MLP policy → tanh-normal, MLP critics, with
    hidden activation ``activation`` (:data:`ACTIVATIONS`); normalised observations clipped to
    ±``observation_clip`` (inf: not clipped)."""
    if activation not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {', '.join(ACTIVATIONS)}, got {activation!r}")
    hidden_activation = ACTIVATIONS[activation]
    if not normalize_observations:
        normalize = brax_types.identity_observation_preprocessor
    elif np.isinf(observation_clip):
        normalize = running_statistics.normalize
    else:
        normalize = functools.partial(running_statistics.normalize, max_abs_value=float(observation_clip))
    nets = ppo_networks.make_ppo_networks(
        obs_size,
        action_size,
        preprocess_observations_fn=normalize,
        policy_hidden_layer_sizes=policy_hidden,
        value_hidden_layer_sizes=value_hidden,
        activation=hidden_activation,
    )
    shaped_value = brax_networks.make_value_network(
        obs_size, preprocess_observations_fn=normalize, hidden_layer_sizes=value_hidden, activation=hidden_activation,
    )
    dist = nets.parametric_action_distribution

    def init(k_policy, k_value, k_shaped_value):
        return {
            "policy": nets.policy_network.init(k_policy),
            "value": nets.value_network.init(k_value),
            "shaped_value": shaped_value.init(k_shaped_value),
        }

    def act(params, normalizer, obs, key) -> Action:
        logits = nets.policy_network.apply(normalizer, params["policy"], obs)
        raw = dist.sample_no_postprocessing(logits, key)
        return Action(action=dist.postprocess(raw), raw_action=raw, log_prob=dist.log_prob(logits, raw))

    def evaluate(params, normalizer, obs, raw_action, key):
        logits = nets.policy_network.apply(normalizer, params["policy"], obs)
        return dist.log_prob(logits, raw_action), dist.entropy(logits, key)

    def values(params, normalizer, obs, shaped: bool):
        v = nets.value_network.apply(normalizer, params["value"], obs)
        if not shaped:
            return v, v
        return v, shaped_value.apply(normalizer, params["shaped_value"], obs)

    def deterministic(params, normalizer, obs):
        return dist.mode(nets.policy_network.apply(normalizer, params["policy"], obs))

    return ActorCritic(init=init, act=act, evaluate=evaluate, values=values, deterministic=deterministic)


def normc(gain: float = 1.0):
    """The PPO references' "normc" initialiser (OpenAI baselines; the φ_GCN reference's
    MuJoCo networks): a standard normal matrix whose every column (one output unit's weights)
    is scaled to norm ``gain``."""
    def init(key, shape, dtype=jnp.float32):
        w = jax.random.normal(key, shape, dtype)
        return w * gain / jnp.sqrt(jnp.sum(w * w, axis=0, keepdims=True))
    return init


class _MLP(nn.Module):
    """Hidden layers of ``hidden`` widths with ``activation``, normc-initialised, zero biases;
    returns the last hidden layer's activations."""

    hidden: tuple[int, ...]
    activation: Callable[[jax.Array], jax.Array]

    @nn.compact
    def __call__(self, x):
        for width in self.hidden:
            x = self.activation(nn.Dense(width, kernel_init=normc(1.0))(x))
        return x


class _GaussianPolicy(nn.Module):
    """An MLP to the mean of a Gaussian and a state-independent log-std (one parameter per
    action dimension, starting at 0), the PPO references' MuJoCo policy."""

    hidden: tuple[int, ...]
    action_size: int
    activation: Callable[[jax.Array], jax.Array]

    def setup(self):
        self.body = _MLP(self.hidden, self.activation)
        self.mean = nn.Dense(self.action_size, kernel_init=normc(1.0))
        self.log_std = self.param("log_std", nn.initializers.zeros, (self.action_size,))

    def __call__(self, x):
        h = self.body(x)
        return self.mean(h), jnp.broadcast_to(self.log_std, h.shape[:-1] + (self.action_size,)), h


class _Critic(nn.Module):
    """An MLP to one value."""

    hidden: tuple[int, ...]
    activation: Callable[[jax.Array], jax.Array]

    @nn.compact
    def __call__(self, x):
        return nn.Dense(1, kernel_init=normc(1.0))(_MLP(self.hidden, self.activation)(x))[..., 0]


_LOG_2PI = float(np.log(2.0 * np.pi))


def gaussian_actor_critic(
    obs_size: int,
    action_size: int,
    *,
    policy_hidden: tuple[int, ...],
    value_hidden: tuple[int, ...],
    normalize_observations: bool = True,
    observation_clip: float = float("inf"),
    activation: str = "tanh",
) -> ActorCritic:
    """The PPO references' MuJoCo actor-critic (Schulman et al. 2017; the φ_GCN reference's
    ``MLPBase`` + ``DiagGaussian``): separate policy and critic MLPs, normc-initialised, and a
    Gaussian policy N(μ(s), diag σ²) whose log σ is a free parameter per action dimension,
    independent of the state, starting at 0.

    The raw sample is what the log-probability is of; the env gets it clipped to [−1, 1] (the
    reference sends the raw sample, and MuJoCo clamps the controls of these tasks to the same
    range: only a control cost on the unclipped action would differ). Observations are
    normalised by the running statistics and clipped to ±``observation_clip`` (the reference's
    ``VecNormalize``: ±5). ``features`` gives the policy's last hidden activations, the
    reference's node features (``graph_features="embedding"``). log π(a|s) = Σ_i [−½((a_i −
    μ_i)/σ_i)² − log σ_i − ½ log 2π]; H = Σ_i (½ + ½ log 2π + log σ_i), exact."""
    if activation not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {', '.join(ACTIVATIONS)}, got {activation!r}")
    act_fn = ACTIVATIONS[activation]
    policy = _GaussianPolicy(tuple(policy_hidden), action_size, act_fn)
    critic = _Critic(tuple(value_hidden), act_fn)
    clip = None if np.isinf(observation_clip) else float(observation_clip)
    dummy = jnp.zeros((1, obs_size), jnp.float32)

    def prepare(normalizer, obs):
        if not normalize_observations:
            return obs
        return running_statistics.normalize(obs, normalizer, max_abs_value=clip)

    def init(k_policy, k_value, k_shaped_value):
        return {"policy": policy.init(k_policy, dummy), "value": critic.init(k_value, dummy),
                "shaped_value": critic.init(k_shaped_value, dummy)}

    def distribution(params, normalizer, obs):
        mean, log_std, _ = policy.apply(params["policy"], prepare(normalizer, obs))
        return mean, log_std

    def log_prob(mean, log_std, a):
        z = (a - mean) * jnp.exp(-log_std)
        return jnp.sum(-0.5 * z * z - log_std - 0.5 * _LOG_2PI, axis=-1)

    def act(params, normalizer, obs, key) -> Action:
        mean, log_std = distribution(params, normalizer, obs)
        raw = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape, mean.dtype)
        return Action(action=jnp.clip(raw, -1.0, 1.0), raw_action=raw, log_prob=log_prob(mean, log_std, raw))

    def evaluate(params, normalizer, obs, raw_action, key):
        mean, log_std = distribution(params, normalizer, obs)
        return log_prob(mean, log_std, raw_action), jnp.sum(0.5 + 0.5 * _LOG_2PI + log_std, axis=-1)

    def values(params, normalizer, obs, shaped: bool):
        x = prepare(normalizer, obs)
        v = critic.apply(params["value"], x)
        return v, (critic.apply(params["shaped_value"], x) if shaped else v)

    def deterministic(params, normalizer, obs):
        return jnp.clip(distribution(params, normalizer, obs)[0], -1.0, 1.0)

    def features(params, normalizer, obs):
        return policy.apply(params["policy"], prepare(normalizer, obs))[2]

    return ActorCritic(init=init, act=act, evaluate=evaluate, values=values, deterministic=deterministic,
                       features=features)


class _Categorical:
    """A categorical distribution over the last axis of ``logits`` (Brax's distribution API)."""

    def __init__(self, logits):
        self.log_p = jax.nn.log_softmax(logits, axis=-1)

    def sample(self, seed):
        return jax.random.categorical(seed, self.log_p, axis=-1)

    def mode(self):
        return jnp.argmax(self.log_p, axis=-1)

    def log_prob(self, x):
        return jnp.take_along_axis(self.log_p, x[..., None].astype(jnp.int32), axis=-1)[..., 0]

    def entropy(self):
        return -jnp.sum(jnp.exp(self.log_p) * self.log_p, axis=-1)


class CategoricalDistribution(brax_distribution.ParametricDistribution):
    """Discrete actions under Brax's :class:`~brax.training.distribution.ParametricDistribution`
    API (Brax 0.14 has none): the parameters are ``num_actions`` logits, an action is an integer
    index, no postprocessing; log π(a) = log softmax(logits)[a], H = −Σ_a π(a) log π(a) (exact,
    so ``entropy``'s seed is unused)."""

    def __init__(self, num_actions: int):
        super().__init__(param_size=num_actions, postprocessor=brax_distribution.IdentityPostprocessor(),
                         event_ndims=0, reparametrizable=False)

    def create_dist(self, parameters):
        return _Categorical(parameters)

    def log_prob(self, parameters, actions):
        return self.create_dist(parameters).log_prob(actions)

    def entropy(self, parameters, seed):
        return self.create_dist(parameters).entropy()


def strided_conv(x: jax.Array, kernel: jax.Array, stride: int) -> jax.Array:
    """A VALID convolution, ``x`` ``(..., H, W, C)`` channels last, ``kernel`` ``(k, k, C, D)``
    with ``k`` a multiple of ``stride``, computed as space-to-depth and shifted matmuls: the same
    function as :func:`jax.lax.conv_general_dilated` (tested against it). XLA:CPU differentiates
    convolutions about ten times more slowly inside a loop or a cond than at the top level of a
    program — the trainer's PPO epochs are both — and matmuls it does not."""
    k, s = kernel.shape[0], stride
    if k % s:
        raise ValueError(f"kernel size {k} must be a multiple of the stride {s}")
    h, w, c = x.shape[-3:]
    lead = x.shape[:-3]
    x = x[..., : h // s * s, : w // s * s, :].reshape(lead + (h // s, s, w // s, s, c))
    x = jnp.swapaxes(x, -4, -3).reshape(lead + (h // s, w // s, s * s * c))  # (p, q, c) per cell
    kb = k // s
    blocks = kernel.reshape(kb, s, kb, s, c, -1).transpose(0, 2, 1, 3, 4, 5).reshape(kb, kb, s * s * c, -1)
    out_h, out_w = h // s - kb + 1, w // s - kb + 1
    return sum(
        jnp.einsum("...hwc,cd->...hwd", x[..., i:i + out_h, j:j + out_w, :], blocks[i, j])
        for i in range(kb) for j in range(kb)
    )


def windows_conv(x: jax.Array, kernel: jax.Array) -> jax.Array:
    """A stride-1 VALID convolution, ``x`` ``(..., H, W, C)`` channels last, ``kernel``
    ``(k, k, C, D)``, as one matmul: the k² shifted windows of ``x`` stacked on the channel axis
    (im2col), ``(..., H − k + 1, W − k + 1, k²C)``, times the kernel flattened to ``(k²C, D)``
    (tested against XLA's convolution). One contraction over k²C, where :func:`strided_conv` at
    stride 1 makes k² contractions over C: for MinAtar's 2×2 kernel on 4–10 channels, a matmul
    over 16–40 inputs, not four over 4–10."""
    k, (h, w) = kernel.shape[0], x.shape[-3:-1]
    windows = [x[..., i:i + h - k + 1, j:j + w - k + 1, :] for i in range(k) for j in range(k)]
    return jnp.concatenate(windows, axis=-1) @ kernel.reshape(-1, kernel.shape[-1])


class _Conv(nn.Module):
    """A VALID, strided convolution with a bias: ``lax.conv_general_dilated`` (``"xla"``),
    :func:`strided_conv` (``"matmul"``) or, at stride 1, :func:`windows_conv` (``"windows"``),
    the same parameters either way."""

    features: int
    size: int
    stride: int
    kernel_init: Callable
    implementation: str

    @nn.compact
    def __call__(self, x):
        kernel = self.param("kernel", self.kernel_init, (self.size, self.size, x.shape[-1], self.features))
        bias = self.param("bias", nn.initializers.zeros, (self.features,))
        if self.implementation == "matmul":
            return strided_conv(x, kernel, self.stride) + bias
        if self.implementation == "windows":
            return windows_conv(x, kernel) + bias
        lead = x.shape[:-3]
        y = jax.lax.conv_general_dilated(
            x.reshape((-1,) + x.shape[-3:]), kernel, (self.stride, self.stride), "VALID",
            dimension_numbers=("NHWC", "HWIO", "NHWC"),
        )
        return y.reshape(lead + y.shape[1:]) + bias


#: How :class:`NatureTrunk` and :class:`MinAtarTrunk` convolve: XLA's convolution, or matmuls
#: (:func:`strided_conv`'s; MinAtar's :func:`windows_conv`).
CONV_IMPLEMENTATIONS: tuple[str, ...] = ("xla", "matmul")


def default_conv() -> str:
    """:class:`NatureTrunk`'s convolution: ``"matmul"`` on a CPU (see :func:`strided_conv`),
    ``"xla"`` (cuDNN) on a GPU."""
    return "matmul" if jax.default_backend() == "cpu" else "xla"


def minatar_default_conv() -> str:
    """:class:`MinAtarTrunk`'s convolution: ``"matmul"`` (:func:`windows_conv`) on every backend.
    PPO at pgx's MinAtar settings (benchmarks/RESULTS.md, ``minatar_throughput.py``): on a 2-core
    CPU 3.2× XLA's convolution's env steps/s for one seed, 11× for 4 vmapped seeds; on an H200
    1.19× for one seed and 3.7× for 5 vmapped seeds, where XLA's becomes a grouped convolution."""
    return "matmul"


class NatureTrunk(nn.Module):
    """The convolutional trunk of DQN's and PPO's Atari networks (Mnih et al. 2015): 32 8×8 /4,
    64 4×4 /2, 64 3×3 /1, dense 512, ReLUs; orthogonal initialisation with gain √2, zero biases
    (the PPO implementations' choice). Input ``(..., stack, 84, 84)`` uint8 frames, as ale-py's
    ``AtariVectorEnv`` stacks them, scaled to [0, 1]. ``conv``: :data:`CONV_IMPLEMENTATIONS`."""

    conv: str = "xla"

    @nn.compact
    def __call__(self, frames):
        init = nn.initializers.orthogonal(np.sqrt(2))
        x = jnp.moveaxis(jnp.asarray(frames, jnp.float32) / 255.0, -3, -1)  # channels last
        for i, (features, size, stride) in enumerate(((32, 8, 4), (64, 4, 2), (64, 3, 1))):
            x = nn.relu(_Conv(features, size, stride, init, self.conv, name=f"Conv_{i}")(x))
        x = x.reshape(x.shape[:-3] + (-1,))
        return nn.relu(nn.Dense(512, kernel_init=init)(x))


class _Head(nn.Module):
    """A linear head on the trunk's features, orthogonally initialised with ``gain``."""

    outputs: int
    gain: float

    @nn.compact
    def __call__(self, features):
        return nn.Dense(self.outputs, kernel_init=nn.initializers.orthogonal(self.gain))(features)


def cnn_actor_critic(frame_shape: tuple[int, ...], num_actions: int, conv: str | None = None) -> ActorCritic:
    """PPO's Atari actor-critic (CleanRL's ``ppo_atari``): a :class:`NatureTrunk` shared by a
    policy head (``num_actions`` logits, gain 0.01) and the critics' heads (gain 1). The trunk
    lives in ``params["policy"]``; the value loss trains it too, through the critic reading it.
    ``normalizer`` is ignored (pixels are scaled by 1/255). ``frame_shape``: one observation's,
    e.g. ``(4, 84, 84)``. ``conv``: the trunk's convolution (default :func:`default_conv`)."""
    return trunk_actor_critic(NatureTrunk(_checked_conv(conv)), _Head(num_actions, 0.01), _Head(1, 1.0),
                              jnp.zeros((1, *frame_shape), jnp.uint8), num_actions)


class MinAtarTrunk(nn.Module):
    """The convolutional trunk of pgx's MinAtar PPO (``examples/minatar-ppo``, PureJaxRL's): 32
    2×2 convolutions (same padding) and a ReLU, the anchor's average pool, dense 64 and a ReLU;
    Haiku's default initialisation (every kernel a truncated normal of std 1/√fan-in, cut at
    ±2 std, its std not corrected; zero biases). Input ``(..., 10, 10, channels)``.

    The pool is what the anchor's ``hk.avg_pool(x, window_shape=(2, 2), strides=(2, 2))`` computes
    on its ``(N, 10, 10, 32)`` activations: Haiku pads a window shorter than the input's rank with
    leading ones, so the window is ``(1, 1, 2, 2)`` and it averages pairs of adjacent columns and
    of adjacent channels, giving ``(N, 10, 5, 16)``, not the 2×2 spatial pool ``(N, 5, 5, 32)``
    its call reads as; both are 800 features (docs/choices.md).

    ``conv``: :data:`CONV_IMPLEMENTATIONS` (``"matmul"``: :func:`windows_conv`, the default; the
    parameters, and so the initialisation, are the same either way)."""

    conv: str = "matmul"

    @nn.compact
    def __call__(self, obs):
        lead, x = obs.shape[:-3], jnp.asarray(obs, jnp.float32).reshape((-1,) + obs.shape[-3:])
        init = _haiku_init(2 * 2 * x.shape[-1])  # hk.Conv2D's: fan-in of a 2×2 kernel
        if self.conv == "matmul":  # same padding of a 2×2 kernel: one row and column after, as XLA's
            x = _Conv(32, 2, 1, init, "windows", name="Conv_0")(jnp.pad(x, ((0, 0), (0, 1), (0, 1), (0, 0))))
        else:
            x = nn.Conv(32, (2, 2), padding="SAME", kernel_init=init, name="Conv_0")(x)
        x = _haiku_avg_pool(nn.relu(x))
        x = x.reshape(x.shape[0], -1)
        return nn.relu(_haiku_dense(64, x.shape[-1])(x)).reshape(lead + (64,))


def _haiku_avg_pool(x: jax.Array) -> jax.Array:
    """Haiku's ``avg_pool(x, window_shape=(2, 2), strides=(2, 2), padding="VALID")`` on NHWC ``x``:
    the window and strides become ``(1, 1, 2, 2)`` (leading ones for the batch dimensions Haiku
    assumes), so each output is the mean of a 2×2 block of (width, channel):
    ``(N, H, W, C) → (N, H, W/2, C/2)``. W and C must be even."""
    n, h, w, c = x.shape
    return x.reshape(n, h, w // 2, 2, c // 2, 2).mean(axis=(3, 5))


def _haiku_init(fan_in: int) -> Callable:
    """Haiku's default kernel initialisation (``hk.Linear``, ``hk.Conv2D``): a truncated normal of
    std 1/√fan-in, cut at ±2 std, its std not corrected."""
    return nn.initializers.truncated_normal(1.0 / np.sqrt(fan_in))


def _haiku_dense(features: int, fan_in: int) -> nn.Dense:
    """A dense layer initialised as Haiku's ``hk.Linear`` (:func:`_haiku_init`), zero bias."""
    return nn.Dense(features, kernel_init=_haiku_init(fan_in))


class _MinAtarHead(nn.Module):
    """A head of pgx's MinAtar PPO on the trunk's features: dense 64, tanh, dense 64, tanh, dense
    ``outputs`` (Haiku's initialisation)."""

    outputs: int

    @nn.compact
    def __call__(self, features):
        x = jnp.tanh(_haiku_dense(64, features.shape[-1])(features))
        x = jnp.tanh(_haiku_dense(64, 64)(x))
        return _haiku_dense(self.outputs, 64)(x)


def minatar_actor_critic(obs_shape: tuple[int, ...], num_actions: int, conv: str | None = None) -> ActorCritic:
    """pgx's MinAtar PPO network (the anchor of ``--preset minatar``): a :class:`MinAtarTrunk`
    shared by the policy's head (``num_actions`` logits) and the critics'. ``obs_shape``: one
    observation's, ``(10, 10, channels)``. ``conv``: the trunk's convolution (default
    :func:`minatar_default_conv`, the matmul)."""
    trunk = MinAtarTrunk(_checked_conv(conv or minatar_default_conv()))
    return trunk_actor_critic(trunk, _MinAtarHead(num_actions), _MinAtarHead(1), jnp.zeros((1, *obs_shape), jnp.float32),
                              num_actions)


def _checked_conv(conv: str | None) -> str:
    """``conv``, or :func:`default_conv` for None; ``ValueError`` if it names no implementation."""
    conv = conv or default_conv()
    if conv not in CONV_IMPLEMENTATIONS:
        raise ValueError(f"conv must be one of {', '.join(CONV_IMPLEMENTATIONS)}, got {conv!r}")
    return conv


#: The most observations a :func:`trunk_actor_critic` values in one go (whole steps of a rollout,
#: at least one): at MinAtar's 32 convolution channels a cell, 0.2 GiB of activations.
VALUE_BLOCK = 16_384


def trunk_actor_critic(trunk: nn.Module, actor: nn.Module, critic: nn.Module, sample: jax.Array,
                       num_actions: int) -> ActorCritic:
    """An actor-critic over discrete actions whose policy head and critics read one ``trunk``'s
    features. The trunk lives in ``params["policy"]``; the value loss trains it too, through the
    critic reading it. ``normalizer`` is ignored. ``sample``: one observation, batched, for the
    shapes."""
    dist = CategoricalDistribution(num_actions)

    # Under vmap over seeds, orthogonal initialisation batches its QR decompositions, which
    # XLA:CPU runs so slowly that it seems to hang (minutes for 3 seeds): one seed at a time.
    @jax.custom_batching.sequential_vmap
    def init(k_policy, k_value, k_shaped_value):
        k_trunk, k_actor = jax.random.split(k_policy)
        trunk_params = trunk.init(k_trunk, sample)
        features = trunk.apply(trunk_params, sample)
        return {
            "policy": {"trunk": trunk_params, "actor": actor.init(k_actor, features)},
            "value": critic.init(k_value, features),
            "shaped_value": critic.init(k_shaped_value, features),
        }

    def features(params, normalizer, obs):
        return trunk.apply(params["policy"]["trunk"], obs)

    def logits(params, obs):
        return actor.apply(params["policy"]["actor"], features(params, None, obs))

    def act(params, normalizer, obs, key) -> Action:
        out = logits(params, obs)
        a = dist.sample_no_postprocessing(out, key)
        return Action(action=a, raw_action=a, log_prob=dist.log_prob(out, a))

    def evaluate(params, normalizer, obs, raw_action, key):
        out = logits(params, obs)
        return dist.log_prob(out, raw_action), dist.entropy(out, key)

    def batch_values(params, obs, shaped: bool):
        h = features(params, None, obs)
        v = critic.apply(params["value"], h)[..., 0]
        return v, (critic.apply(params["shaped_value"], h)[..., 0] if shaped else v)

    def values(params, normalizer, obs, shaped: bool):
        # A batch of batches (a rollout's (T, N, ...)) of more than VALUE_BLOCK observations is
        # valued VALUE_BLOCK at a time, whole steps: the trunk's activations are many times its
        # uint8 observations (32 float channels a cell), about 16 GiB for one run's batch of 4096
        # envs × 128 steps of MinAtar at once. A smaller batch is valued at once, one batch.
        lead = obs.shape[:obs.ndim - (sample.ndim - 1)]
        if len(lead) >= 2 and math.prod(lead) > VALUE_BLOCK:
            steps = max(1, VALUE_BLOCK // math.prod(lead[1:]))
            return jax.lax.map(lambda o: batch_values(params, o, shaped), obs, batch_size=steps)
        return batch_values(params, obs, shaped)

    def deterministic(params, normalizer, obs):
        return dist.mode(logits(params, obs))

    return ActorCritic(init=init, act=act, evaluate=evaluate, values=values, deterministic=deterministic,
                       features=features)
