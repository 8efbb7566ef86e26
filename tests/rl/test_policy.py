"""The actor-critics of dcnjax.rl.policy against numpy forward passes: the MLP one (shapes, the
tanh-normal log-probability, the two critics, the observation normaliser), the categorical
distribution against scipy, and the Nature-CNN one (Atari) with its shared trunk."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.training.acme import running_statistics, specs
from scipy import special, stats

from dcnjax.rl import policy
from dcnjax.rl.policy import (
    CONV_IMPLEMENTATIONS, NETWORKS, Action, CategoricalDistribution, cnn_actor_critic, minatar_actor_critic,
    mlp_actor_critic, strided_conv, windows_conv,
)

OBS, ACT, BATCH = 3, 2, 5


def build(normalize_observations=True):
    actor = mlp_actor_critic(OBS, ACT, policy_hidden=(8, 8), value_hidden=(6,),
                             normalize_observations=normalize_observations)
    params = actor.init(*jax.random.split(jax.random.key(0), 3))
    return actor, params


def normalizer(seed=None):
    """Brax's running statistics: of no data (identity), or of a shifted, scaled sample."""
    state = running_statistics.init_state(specs.Array((OBS,), jnp.float32))
    if seed is None:
        return state
    data = np.random.default_rng(seed).normal(3.0, 2.0, size=(64, OBS)).astype(np.float32)
    return running_statistics.update(state, jnp.asarray(data))


def observations(seed=1):
    return jnp.asarray(np.random.default_rng(seed).normal(size=(BATCH, OBS)), jnp.float32)


def numpy_mlp(net, x):
    """Brax's MLP: swish hidden layers, a linear last layer."""
    layers = net["params"]
    x = np.asarray(x, np.float64)
    for i in range(len(layers)):
        layer = layers[f"hidden_{i}"]
        x = x @ np.asarray(layer["kernel"], np.float64) + np.asarray(layer["bias"], np.float64)
        if i < len(layers) - 1:
            x = x / (1.0 + np.exp(-x))  # swish
    return x


def numpy_inputs(obs, stats):
    return (np.asarray(obs, np.float64) - np.asarray(stats.mean)) / np.asarray(stats.std)


def numpy_log_prob(params, obs, stats, raw):
    """log density of the pre-tanh action under N(loc, softplus(s) + 0.001), minus tanh's
    log-Jacobian: the density of the squashed action a = tanh(raw)."""
    out = numpy_mlp(params["policy"], numpy_inputs(obs, stats))
    loc, s = out[:, :ACT], out[:, ACT:]
    scale = np.log1p(np.exp(s)) + 0.001
    raw = np.asarray(raw, np.float64)
    gauss = -0.5 * ((raw - loc) / scale) ** 2 - 0.5 * np.log(2 * np.pi) - np.log(scale)
    return (gauss - np.log(1.0 - np.tanh(raw) ** 2)).sum(-1), scale


def test_shapes_and_parameter_structure():
    actor, params = build()
    assert set(params) == set(NETWORKS) == {"policy", "value", "shaped_value"}
    stats, obs = normalizer(), observations()
    act = actor.act(params, stats, obs, jax.random.key(1))
    assert isinstance(act, Action)
    assert act.action.shape == act.raw_action.shape == (BATCH, ACT) and act.log_prob.shape == (BATCH,)
    log_prob, entropy = actor.evaluate(params, stats, obs, act.raw_action, jax.random.key(2))
    assert log_prob.shape == entropy.shape == (BATCH,)
    for shaped in (False, True):
        v, v_shaped = actor.values(params, stats, obs, shaped)
        assert v.shape == v_shaped.shape == (BATCH,)
    # The two critics are separate networks of the same architecture.
    assert jax.tree.structure(params["value"]) == jax.tree.structure(params["shaped_value"])
    assert not np.allclose(params["value"]["params"]["hidden_0"]["kernel"],
                           params["shaped_value"]["params"]["hidden_0"]["kernel"])


@pytest.mark.parametrize("stats_seed", [None, 3])
def test_act_log_prob_is_evaluates_and_the_tanh_normal_density(stats_seed):
    actor, params = build()
    stats, obs = normalizer(stats_seed), observations()
    act = jax.jit(actor.act)(params, stats, obs, jax.random.key(4))
    log_prob, entropy = jax.jit(actor.evaluate)(params, stats, obs, act.raw_action, jax.random.key(5))
    np.testing.assert_allclose(act.log_prob, log_prob, rtol=1e-5, atol=1e-5)
    expected, scale = numpy_log_prob(params, obs, stats, act.raw_action)
    np.testing.assert_allclose(log_prob, expected, rtol=1e-4, atol=1e-4)
    # The env gets the squashed action; the log-probability is of the raw one.
    np.testing.assert_allclose(act.action, np.tanh(np.asarray(act.raw_action)), atol=1e-6)
    assert np.all(np.abs(np.asarray(act.action)) < 1)
    # Negative control: another raw action has another log-probability.
    other, _ = actor.evaluate(params, stats, obs, act.raw_action + 0.5, jax.random.key(5))
    assert np.all(np.abs(np.asarray(other) - np.asarray(log_prob)) > 1e-3)
    # Sampling: the same key gives the same action (eager or jitted), another key another.
    np.testing.assert_allclose(actor.act(params, stats, obs, jax.random.key(4)).raw_action, act.raw_action, atol=1e-6)
    assert not np.allclose(actor.act(params, stats, obs, jax.random.key(6)).raw_action, act.raw_action)
    # The entropy is a one-sample estimate: the Gaussian's entropy plus tanh's log-Jacobian
    # (negative) at a sample, so below the Gaussian's, and it depends on the key.
    gaussian = (0.5 + 0.5 * np.log(2 * np.pi) + np.log(scale)).sum(-1)
    assert np.all(np.asarray(entropy) < gaussian + 1e-5)
    _, entropy2 = actor.evaluate(params, stats, obs, act.raw_action, jax.random.key(7))
    assert not np.allclose(entropy, entropy2)


def test_values_return_one_critic_twice_unless_shaped():
    actor, params = build()
    stats, obs = normalizer(3), observations()
    v, again = actor.values(params, stats, obs, False)
    np.testing.assert_array_equal(v, again)
    inputs = numpy_inputs(obs, stats)
    np.testing.assert_allclose(v, numpy_mlp(params["value"], inputs)[:, 0], rtol=1e-4, atol=1e-5)
    v2, v_shaped = actor.values(params, stats, obs, True)
    np.testing.assert_array_equal(v2, v)  # the first critic is the same either way
    np.testing.assert_allclose(v_shaped, numpy_mlp(params["shaped_value"], inputs)[:, 0], rtol=1e-4, atol=1e-5)
    assert np.abs(np.asarray(v_shaped) - np.asarray(v)).max() > 1e-3  # a different critic
    # Training the shaped critic leaves V alone.
    moved = {**params, "shaped_value": jax.tree.map(lambda x: x + 0.1, params["shaped_value"])}
    np.testing.assert_array_equal(actor.values(moved, stats, obs, True)[0], v)
    assert not np.allclose(actor.values(moved, stats, obs, True)[1], v_shaped)


def test_observation_normaliser_is_read_only_when_asked():
    obs = observations()
    fresh, fitted = normalizer(), normalizer(3)
    actor, params = build(normalize_observations=True)
    raw = jnp.zeros((BATCH, ACT))
    assert not np.allclose(actor.values(params, fresh, obs, False)[0], actor.values(params, fitted, obs, False)[0])
    assert not np.allclose(actor.evaluate(params, fresh, obs, raw, jax.random.key(0))[0],
                           actor.evaluate(params, fitted, obs, raw, jax.random.key(0))[0])
    actor, params = build(normalize_observations=False)
    np.testing.assert_array_equal(actor.values(params, fresh, obs, True)[1], actor.values(params, fitted, obs, True)[1])
    np.testing.assert_array_equal(actor.evaluate(params, fresh, obs, raw, jax.random.key(0))[0],
                                  actor.evaluate(params, fitted, obs, raw, jax.random.key(0))[0])
    # Unnormalised, the networks read the observations as they are.
    expected, _ = numpy_log_prob(params, obs, fresh, raw)
    np.testing.assert_allclose(actor.evaluate(params, fitted, obs, raw, jax.random.key(0))[0], expected, rtol=1e-4, atol=1e-4)


def test_deterministic_action_is_the_tanh_of_the_mean_and_tanh_networks_use_tanh():
    actor, params = build()
    stats, obs = normalizer(2), observations()
    loc = numpy_mlp(params["policy"], numpy_inputs(obs, stats))[:, :ACT]
    np.testing.assert_allclose(actor.deterministic(params, stats, obs), np.tanh(loc), rtol=1e-5, atol=1e-6)
    # tanh hidden layers: the same parameters give the numpy forward pass with tanh, and not swish's.
    tanh_actor = mlp_actor_critic(OBS, ACT, policy_hidden=(8, 8), value_hidden=(6,), activation="tanh")
    layers = params["policy"]["params"]
    x = numpy_inputs(obs, stats)
    for i in range(len(layers)):
        x = x @ np.asarray(layers[f"hidden_{i}"]["kernel"], np.float64) + np.asarray(layers[f"hidden_{i}"]["bias"])
        x = np.tanh(x) if i < len(layers) - 1 else x
    got = tanh_actor.deterministic(params, stats, obs)
    np.testing.assert_allclose(got, np.tanh(x[:, :ACT]), rtol=1e-5, atol=1e-6)
    assert not np.allclose(got, np.tanh(loc), atol=1e-3)
    with pytest.raises(ValueError, match="activation"):
        mlp_actor_critic(OBS, ACT, policy_hidden=(8,), value_hidden=(6,), activation="relu")


# ---- the categorical policy and the Nature-CNN actor-critic (Atari) ---------------------------

def test_categorical_log_prob_entropy_and_sampling_match_scipy():
    logits = np.random.default_rng(0).normal(size=(6, 5)).astype(np.float32) * 2
    dist = CategoricalDistribution(5)
    actions = np.array([0, 4, 2, 2, 1, 3])
    want = special.log_softmax(logits.astype(np.float64), axis=-1)[np.arange(6), actions]
    np.testing.assert_allclose(dist.log_prob(jnp.asarray(logits), jnp.asarray(actions)), want, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(dist.entropy(jnp.asarray(logits), None),
                               stats.entropy(special.softmax(logits.astype(np.float64), axis=-1), axis=-1), rtol=1e-5)
    np.testing.assert_array_equal(dist.mode(jnp.asarray(logits)), logits.argmax(-1))
    # Uniform logits: entropy log 5, every action log(1/5) (negative control: not the skewed row's).
    flat = jnp.zeros((1, 5))
    np.testing.assert_allclose(dist.entropy(flat, None), [np.log(5)], rtol=1e-6)
    np.testing.assert_allclose(dist.log_prob(flat, jnp.array([3])), [-np.log(5)], rtol=1e-6)
    # Samples follow the softmax: 40,000 draws of row 0 within 4 standard errors of each probability.
    draws = np.asarray(dist.sample_no_postprocessing(jnp.broadcast_to(jnp.asarray(logits[0]), (40_000, 5)), jax.random.key(1)))
    p = special.softmax(logits[0].astype(np.float64))
    freq = np.bincount(draws, minlength=5) / draws.size
    assert np.all(np.abs(freq - p) < 4 * np.sqrt(p * (1 - p) / draws.size) + 1e-9), (freq, p)


def numpy_conv(x, w, b, stride):
    """A VALID strided convolution, channels last, from windows and an einsum (the reference)."""
    k = w.shape[0]
    windows = np.lib.stride_tricks.sliding_window_view(x, (k, k), axis=(1, 2))[:, ::stride, ::stride]  # (B, H', W', C, k, k)
    return np.einsum("bhwcij,ijco->bhwo", windows, w) + b


def numpy_nature(trunk, frames):
    x = np.moveaxis(frames.astype(np.float64) / 255.0, 1, -1)
    p = trunk["params"]
    for i, stride in enumerate((4, 2, 1)):
        conv = p[f"Conv_{i}"]
        x = np.maximum(numpy_conv(x, np.asarray(conv["kernel"], np.float64), np.asarray(conv["bias"]), stride), 0)
    x = x.reshape(x.shape[0], -1)
    return np.maximum(x @ np.asarray(p["Dense_0"]["kernel"], np.float64) + np.asarray(p["Dense_0"]["bias"]), 0)


@pytest.mark.parametrize("size, stride, side", [(8, 4, 84), (4, 2, 20), (3, 1, 9), (4, 2, 21)])
def test_strided_conv_is_the_convolution_and_has_its_gradients(size, stride, side):
    """The matmul convolution against numpy's windows and XLA's convolution, values and
    gradients (side 21: a trailing row and column no window reaches)."""
    rng = np.random.default_rng(size + side)
    x = rng.normal(size=(2, side, side, 5)).astype(np.float32)
    w = rng.normal(size=(size, size, 5, 7)).astype(np.float32)
    got = strided_conv(jnp.asarray(x), jnp.asarray(w), stride)
    np.testing.assert_allclose(got, numpy_conv(x.astype(np.float64), w.astype(np.float64), 0.0, stride), rtol=1e-4, atol=1e-4)
    xla = lambda x, w: jax.lax.conv_general_dilated(x, w, (stride, stride), "VALID", dimension_numbers=("NHWC", "HWIO", "NHWC"))
    loss = lambda conv: lambda x, w: jnp.sum(jnp.sin(conv(x, w)))
    for a, b in zip(jax.grad(loss(lambda x, w: strided_conv(x, w, stride)), (0, 1))(x, w), jax.grad(loss(xla), (0, 1))(x, w)):
        np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-3)
    if stride > 1:
        with pytest.raises(ValueError, match="multiple of the stride"):
            strided_conv(jnp.asarray(x), jnp.asarray(w[:-1, :-1]), stride)


@pytest.mark.parametrize("size, side, channels", [(2, 11, 4), (3, 9, 10), (1, 5, 3)])
def test_windows_conv_is_the_stride_1_convolution_and_has_its_gradients(size, side, channels):
    """The one-matmul convolution against numpy's windows and XLA's convolution, values and
    gradients; a kernel with its window axes swapped is another function (a negative control)."""
    rng = np.random.default_rng(size * side)
    x = rng.normal(size=(3, side, side, channels)).astype(np.float32)
    w = rng.normal(size=(size, size, channels, 6)).astype(np.float32)
    got = windows_conv(jnp.asarray(x), jnp.asarray(w))
    np.testing.assert_allclose(got, numpy_conv(x.astype(np.float64), w.astype(np.float64), 0.0, 1), rtol=1e-4, atol=1e-4)
    xla = lambda x, w: jax.lax.conv_general_dilated(x, w, (1, 1), "VALID", dimension_numbers=("NHWC", "HWIO", "NHWC"))
    loss = lambda conv: lambda x, w: jnp.sum(jnp.sin(conv(x, w)))
    for a, b in zip(jax.grad(loss(windows_conv), (0, 1))(x, w), jax.grad(loss(xla), (0, 1))(x, w)):
        np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-3)
    if size > 1:
        assert not np.allclose(windows_conv(jnp.asarray(x), jnp.asarray(w.swapaxes(0, 1))), got, atol=1e-2)


@pytest.mark.parametrize("conv", CONV_IMPLEMENTATIONS)
def test_cnn_actor_critic_matches_a_numpy_forward_pass_and_shares_its_trunk(conv):
    actor = cnn_actor_critic((4, 84, 84), 6, conv=conv)
    params = actor.init(*jax.random.split(jax.random.key(0), 3))
    assert set(params) == set(NETWORKS) and set(params["policy"]) == {"trunk", "actor"}
    frames = np.random.default_rng(2).integers(0, 256, size=(3, 4, 84, 84), dtype=np.uint8)
    h = numpy_nature(params["policy"]["trunk"], frames)
    head = lambda p, x: x @ np.asarray(p["params"]["Dense_0"]["kernel"], np.float64) + np.asarray(p["params"]["Dense_0"]["bias"])
    logits = head(params["policy"]["actor"], h)
    v, v_shaped = actor.values(params, None, jnp.asarray(frames), True)
    np.testing.assert_allclose(v, head(params["value"], h)[:, 0], rtol=1e-3, atol=1e-4)
    np.testing.assert_allclose(v_shaped, head(params["shaped_value"], h)[:, 0], rtol=1e-3, atol=1e-4)
    assert not np.allclose(v, v_shaped)  # two critics
    act = actor.act(params, None, jnp.asarray(frames), jax.random.key(3))
    assert act.action.shape == (3,) and act.action.dtype == jnp.int32 and np.all((0 <= act.action) & (act.action < 6))
    want = special.log_softmax(logits, axis=-1)
    np.testing.assert_allclose(act.log_prob, want[np.arange(3), np.asarray(act.action)], rtol=1e-3, atol=1e-4)
    log_prob, entropy = actor.evaluate(params, None, jnp.asarray(frames), act.raw_action, jax.random.key(4))
    np.testing.assert_allclose(log_prob, act.log_prob, rtol=1e-6)
    assert np.all(entropy > 0) and np.all(entropy <= np.log(6) + 1e-5)
    np.testing.assert_array_equal(actor.deterministic(params, None, jnp.asarray(frames)), logits.argmax(-1))
    # The value loss reaches the shared trunk (in params["policy"]), not the actor head.
    grads = jax.grad(lambda p: actor.values(p, None, jnp.asarray(frames), False)[0].sum())(params)
    size = lambda tree: sum(float(jnp.abs(g).sum()) for g in jax.tree.leaves(tree))
    assert size(grads["policy"]["trunk"]) > 0 and size(grads["policy"]["actor"]) == 0


def test_the_minatar_trunks_two_convolutions_are_one_function_with_one_initialisation():
    """The matmuls (a CPU's default) and XLA's same-padded convolution: the same parameters from
    one key, the same features and gradients; an unknown implementation is refused."""
    obs = jnp.asarray((np.random.default_rng(5).random((6, 10, 10, 7)) < 0.3).astype(np.float32))
    actors = {conv: minatar_actor_critic((10, 10, 7), 4, conv=conv) for conv in CONV_IMPLEMENTATIONS}
    params = {conv: a.init(*jax.random.split(jax.random.key(1), 3)) for conv, a in actors.items()}
    for a, b in zip(jax.tree.leaves(params["xla"]), jax.tree.leaves(params["matmul"]), strict=True):
        np.testing.assert_array_equal(a, b)
    p = params["xla"]
    loss = lambda conv: lambda p: jnp.sum(jnp.sin(actors[conv].values(p, None, obs, True)[0]))
    np.testing.assert_allclose(actors["matmul"].values(p, None, obs, True)[0], actors["xla"].values(p, None, obs, True)[0],
                               rtol=1e-5, atol=1e-5)
    for a, b in zip(jax.tree.leaves(jax.grad(loss("matmul"))(p)), jax.tree.leaves(jax.grad(loss("xla"))(p)), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)
    # a negative control: the matmuls with the padding before, not after, are another function
    shifted = lambda x: jnp.pad(x, ((0, 0), (1, 0), (1, 0), (0, 0)))
    kernel = p["policy"]["trunk"]["params"]["Conv_0"]["kernel"]
    xla = jax.lax.conv_general_dilated(obs, kernel, (1, 1), "SAME", dimension_numbers=("NHWC", "HWIO", "NHWC"))
    assert not np.allclose(strided_conv(shifted(obs), kernel, 1), xla, atol=1e-3)
    with pytest.raises(ValueError, match="conv must be one of"):
        minatar_actor_critic((10, 10, 7), 4, conv="fft")


def test_minatars_trunk_convolves_by_the_matmul_on_every_backend(monkeypatch):
    """MinAtar's default convolution is the matmul on a GPU too (where the Atari trunk's is XLA's):
    under vmap XLA's convolution becomes a grouped one, 0.27× the matmul's env steps/s for 5 seeds
    on an H200 (benchmarks/RESULTS.md). The program text shows it: no convolution op; with
    ``conv="xla"``, the negative control, one."""
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    assert policy.default_conv() == "xla"  # the Atari trunk's choice on a GPU is unchanged
    obs = jnp.zeros((8, 10, 10, 4), jnp.float32)
    text = lambda actor: jax.jit(lambda p, o: actor.values(p, None, o, False)[0]).lower(
        actor.init(*jax.random.split(jax.random.key(0), 3)), obs).as_text()
    assert "convolution" not in text(minatar_actor_critic((10, 10, 4), 3))
    assert "convolution" in text(minatar_actor_critic((10, 10, 4), 3, conv="xla"))


def test_a_large_rollout_is_valued_in_blocks_of_steps_in_a_fraction_of_the_memory(monkeypatch):
    """A (T, N) batch of more than VALUE_BLOCK observations is valued VALUE_BLOCK at a time,
    whole steps (lax.map): the same values as the N-wide batches one by one, in a fraction of
    the scratch memory of the same batch valued at once (the negative control: what the trunk
    needed before, 16 GiB a run at MinAtar's 4096 envs × 128 steps on a GPU). XLA:CPU fuses more
    than XLA:GPU, so the bound is relative: blocks of 4 steps of 32 (ideally 1/8). A batch within
    VALUE_BLOCK is valued at once: the same program as for one (T · N) batch."""
    T, N = 32, 64
    monkeypatch.setattr(policy, "VALUE_BLOCK", 4 * N + 3)  # 4 whole steps a block (a remainder: 32 = 8 · 4)
    actor = minatar_actor_critic((10, 10, 4), 3)
    params = actor.init(*jax.random.split(jax.random.key(2), 3))
    obs = jnp.asarray((np.random.default_rng(6).random((T, N, 10, 10, 4)) < 0.2).astype(np.uint8))
    v, v_shaped = actor.values(params, None, obs, True)
    assert v.shape == v_shaped.shape == (T, N)
    for t in (0, 17, T - 1):
        np.testing.assert_allclose(v[t], actor.values(params, None, obs[t], True)[0], rtol=1e-6, atol=1e-7)
    scratch = lambda f: jax.jit(f).lower(params, obs).compile().memory_analysis().temp_size_in_bytes
    blocks = scratch(lambda p, o: actor.values(p, None, o, True))
    at_once = scratch(lambda p, o: actor.values(p, None, o.reshape((T * N,) + o.shape[2:]), True))
    assert blocks < at_once / 4
    text = lambda f: jax.jit(f).lower(params, obs).as_text()
    assert "while" in text(lambda p, o: actor.values(p, None, o, True))
    monkeypatch.setattr(policy, "VALUE_BLOCK", T * N)  # within the block: at once, no loop
    assert "while" not in text(lambda p, o: actor.values(p, None, o, True))


def test_minatar_actor_critic_is_pgxs_network_with_haikus_initialisation():
    """pgx's MinAtar PPO network against a numpy forward pass (2×2 same-padded convolution, ReLU,
    the anchor's average pool, dense 64 ReLU, then tanh heads), and Haiku's default
    initialisation: every kernel of std 1/√fan-in times a two-sided 2σ truncated normal's std,
    0.880 (Haiku does not correct it), cut at 2/√fan-in, zero biases.

    The pool is ``hk.avg_pool(x, window_shape=(2, 2), strides=(2, 2), padding="VALID")`` as
    Haiku reads it: a window shorter than the input's rank gets leading ones, (1, 1, 2, 2) on
    NHWC, so it averages 2×2 blocks of (width, channel). Negative control: the 2×2 spatial pool
    the call reads as, with the same 800 features, gives another function."""
    actor = minatar_actor_critic((10, 10, 8), 3)
    params = actor.init(*jax.random.split(jax.random.key(0), 3))
    trunk = params["policy"]["trunk"]["params"]
    kernel = np.asarray(trunk["Conv_0"]["kernel"])  # 2·2·8 = 32 inputs, 1,024 weights
    assert kernel.shape == (2, 2, 8, 32) and np.std(kernel) == pytest.approx(0.880 / np.sqrt(32), rel=0.06)
    assert np.abs(kernel).max() <= 2 / np.sqrt(32) + 1e-6  # cut at 2σ of the uncorrected std
    dense = np.asarray(trunk["Dense_0"]["kernel"])  # 10·5·16 = 800 inputs
    assert dense.shape == (800, 64) and np.std(dense) == pytest.approx(0.880 / np.sqrt(800), rel=0.05)
    assert np.abs(dense).max() <= 2 / np.sqrt(800) + 1e-6
    assert all(float(np.abs(b).max()) == 0 for b in jax.tree.leaves(params) if b.ndim == 1)
    obs = (np.random.default_rng(1).random((3, 10, 10, 8)) < 0.2).astype(np.float32)
    # numpy: same padding of a 2×2 kernel pads one row and column after (XLA's and Haiku's).
    x = np.pad(obs.astype(np.float64), ((0, 0), (0, 1), (0, 1), (0, 0)))
    conv = sum(np.einsum("nhwc,cf->nhwf", x[:, i:i + 10, j:j + 10], kernel[i, j].astype(np.float64))
               for i in range(2) for j in range(2)) + np.asarray(trunk["Conv_0"]["bias"])
    relu = np.maximum(conv, 0)
    pooled = np.stack([relu[:, :, 0::2, 0::2], relu[:, :, 1::2, 0::2], relu[:, :, 0::2, 1::2],
                       relu[:, :, 1::2, 1::2]]).mean(0)  # windows (1, 1, 2, 2), strides (1, 1, 2, 2)
    assert pooled.shape == (3, 10, 5, 16)
    h = np.maximum(pooled.reshape(3, -1) @ dense + np.asarray(trunk["Dense_0"]["bias"]), 0)
    spatial = relu.reshape(3, 5, 2, 5, 2, 32).mean(axis=(2, 4)).reshape(3, -1)
    h_spatial = np.maximum(spatial @ dense + np.asarray(trunk["Dense_0"]["bias"]), 0)

    def head(p, x):
        p = p["params"]
        for name in ("Dense_0", "Dense_1"):
            x = np.tanh(x @ np.asarray(p[name]["kernel"], np.float64) + np.asarray(p[name]["bias"]))
        return x @ np.asarray(p["Dense_2"]["kernel"], np.float64) + np.asarray(p["Dense_2"]["bias"])

    v, _ = actor.values(params, None, jnp.asarray(obs), False)
    np.testing.assert_allclose(v, head(params["value"], h)[:, 0], rtol=1e-4, atol=1e-5)
    assert not np.allclose(v, head(params["value"], h_spatial)[:, 0], rtol=1e-2, atol=1e-3)
    np.testing.assert_array_equal(actor.deterministic(params, None, jnp.asarray(obs)),
                                  head(params["policy"]["actor"], h).argmax(-1))
    # A batch of batches (time × envs) is read as one.
    stacked = actor.values(params, None, jnp.asarray(obs).reshape(1, 3, 10, 10, 8), False)[0]
    np.testing.assert_allclose(stacked[0], v, rtol=1e-6)


# ---- the PPO references' Gaussian actor-critic ----------------------------------------------------
from dcnjax.rl.policy import gaussian_actor_critic, normc  # noqa: E402


def test_gaussian_policy_log_prob_entropy_and_state_independent_std():
    actor = gaussian_actor_critic(OBS, ACT, policy_hidden=(8, 8), value_hidden=(6,), observation_clip=5.0)
    params = actor.init(*jax.random.split(jax.random.key(0), 3))
    log_std = np.array([0.3, -0.7], np.float32)
    params["policy"]["params"]["log_std"] = jnp.asarray(log_std)
    normalizer = running_statistics.init_state(specs.Array((OBS,), jnp.float32))
    obs = jnp.asarray(np.random.default_rng(0).normal(size=(BATCH, OBS)) * 20, jnp.float32)
    act = actor.act(params, normalizer, obs, jax.random.key(1))
    mean = actor.deterministic(params, normalizer, obs)  # the mean (clipped)
    raw = np.asarray(act.raw_action, np.float64)
    # the mean is the first output of the policy MLP on the clipped observation
    h = np.clip(np.asarray(obs), -5, 5)
    p = params["policy"]["params"]
    for layer in ("Dense_0", "Dense_1"):
        h = np.tanh(h @ np.asarray(p["body"][layer]["kernel"]) + np.asarray(p["body"][layer]["bias"]))
    mu = h @ np.asarray(p["mean"]["kernel"]) + np.asarray(p["mean"]["bias"])
    np.testing.assert_allclose(mean, np.clip(mu, -1, 1), atol=1e-5)
    expected = stats.norm.logpdf(raw, mu, np.exp(log_std)).sum(axis=1)
    np.testing.assert_allclose(act.log_prob, expected, rtol=1e-4)
    log_prob, entropy = actor.evaluate(params, normalizer, obs, act.raw_action, jax.random.key(2))
    np.testing.assert_allclose(log_prob, expected, rtol=1e-4)
    np.testing.assert_allclose(entropy, np.full(BATCH, stats.norm.entropy(0, np.exp(log_std)).sum()), rtol=1e-5)
    np.testing.assert_array_equal(act.action, np.clip(act.raw_action, -1, 1))
    # the hidden activations are the policy's features (the reference recipe's node features)
    np.testing.assert_allclose(actor.features(params, normalizer, obs), h, atol=1e-5)
    # the observation clip acts: without it the features differ for these large observations
    unclipped = gaussian_actor_critic(OBS, ACT, policy_hidden=(8, 8), value_hidden=(6,))
    assert not np.allclose(unclipped.features(params, normalizer, obs), h, atol=1e-3)


def test_normc_gives_unit_columns():
    w = normc(1.0)(jax.random.key(0), (7, 5))
    np.testing.assert_allclose(np.linalg.norm(w, axis=0), np.ones(5), rtol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(normc(0.01)(jax.random.key(1), (7, 5)), axis=0), 0.01, rtol=1e-5)
