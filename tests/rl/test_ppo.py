"""PPO's loss, update and optimiser (dcnjax.rl.ppo) against plain numpy computations.

The actor-critic is a stub whose every quantity is a free parameter per sample: with one-hot
observations, ``obs @ θ`` reads sample i's own θ_i, so the loss, its gradient and an SGD step
can be written out by hand.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from dcnjax.rl import ppo
from dcnjax.rl.policy import NETWORKS, ActorCritic

B = 6
EPS = 0.2
VALUE_COEF, ENTROPY_COEF = 0.7, 0.05
# One sample in each region of the clipped surrogate min(ρA, clip(ρ, 1 ± ε) A):
RATIO = np.array([1.5, 1.5, 0.5, 0.5, 1.1, 0.95])
ADVANTAGE = np.array([2.0, -1.0, -3.0, 0.5, 1.0, -2.0])
# ρ > 1 + ε, A > 0: clipped to (1 + ε) A.   ρ > 1 + ε, A < 0: ρ A (the pessimistic side).
# ρ < 1 − ε, A < 0: clipped to (1 − ε) A.   ρ < 1 − ε, A > 0: ρ A.   Inside: ρ A.
SURROGATE = np.array([1.2 * 2.0, 1.5 * -1.0, 0.8 * -3.0, 0.5 * 0.5, 1.1 * 1.0, 0.95 * -2.0])
CLIPPED = np.array([True, False, True, False, False, False])  # no gradient through ρ there


def stub_actor() -> ActorCritic:
    """log π(a|s_i) = θ_i + Σ a_i, entropy h_i, V_i = w_i, V'_i = w'_i (one-hot s_i)."""

    def evaluate(params, normalizer, obs, raw_action, key):
        return obs @ params["policy"]["theta"] + jnp.sum(raw_action, -1), obs @ params["policy"]["entropy"]

    def values(params, normalizer, obs, shaped):
        v = obs @ params["value"]["w"]
        return (v, obs @ params["shaped_value"]["w"]) if shaped else (v, v)

    return ActorCritic(init=None, act=None, evaluate=evaluate, values=values)


def problem(seed=0):
    """The batch and the parameters at which its ratios are RATIO, as numpy arrays."""
    rng = np.random.default_rng(seed)
    old_log_prob = rng.normal(-1.0, 0.5, B)
    raw_action = rng.normal(size=(B, 2))
    data = dict(
        obs=np.eye(B), raw_action=raw_action, log_prob=old_log_prob, advantage=ADVANTAGE,
        target=rng.normal(size=B), shaped_target=rng.normal(size=B),
    )
    params = {
        "policy": {"theta": old_log_prob + np.log(RATIO) - raw_action.sum(-1), "entropy": rng.random(B)},
        "value": {"w": rng.normal(size=B)},
        "shaped_value": {"w": rng.normal(size=B)},
    }
    return data, params


def to_jax(data, params):
    batch = ppo.PPOBatch(**{k: jnp.asarray(v, jnp.float32) for k, v in data.items()})
    return batch, jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), params)


def numpy_loss_and_grad(data, params, shaped, eps=EPS):
    """The PPO objective of one batch and its gradient in each per-sample parameter, by hand."""
    n = len(data["advantage"])
    log_prob = params["policy"]["theta"] + data["raw_action"].sum(-1)
    ratio = np.exp(log_prob - data["log_prob"])
    adv = data["advantage"]
    clipped = (ratio * adv) > (np.clip(ratio, 1 - eps, 1 + eps) * adv)  # the clipped term is the min
    surrogate = np.where(clipped, np.clip(ratio, 1 - eps, 1 + eps) * adv, ratio * adv)
    policy_loss = -surrogate.mean()
    v, v_shaped = params["value"]["w"], params["shaped_value"]["w"]
    value_loss = 0.5 * np.mean((data["target"] - v) ** 2)
    if shaped:
        value_loss += 0.5 * np.mean((data["shaped_target"] - v_shaped) ** 2)
    entropy = params["policy"]["entropy"].mean()
    info = dict(policy_loss=policy_loss, value_loss=value_loss, entropy=entropy,
                approx_kl=np.mean(data["log_prob"] - log_prob))
    total = policy_loss + VALUE_COEF * value_loss - ENTROPY_COEF * entropy
    grad = {
        "policy": {"theta": np.where(clipped, 0.0, -adv * ratio / n), "entropy": np.full(n, -ENTROPY_COEF / n)},
        "value": {"w": -VALUE_COEF * (data["target"] - v) / n},
        "shaped_value": {"w": -VALUE_COEF * (data["shaped_target"] - v_shaped) / n if shaped else np.zeros(n)},
    }
    return total, info, grad


def loss_fn(shaped, eps=EPS):
    return functools.partial(ppo.loss, actor=stub_actor(), clip_eps=eps, value_coef=VALUE_COEF,
                             entropy_coef=ENTROPY_COEF, shaped_critic=shaped)


@pytest.mark.parametrize("shaped", [False, True])
def test_loss_is_the_clipped_surrogate_value_loss_and_entropy_bonus(shaped):
    data, params = problem()
    batch, jparams = to_jax(data, params)
    total, info = jax.jit(loss_fn(shaped))(jparams, None, batch, jax.random.key(0))
    # The surrogate by region, written out (not by the min/clip formula).
    assert info["policy_loss"] == pytest.approx(-SURROGATE.mean(), rel=1e-5)
    value_loss = 0.5 * np.mean((data["target"] - params["value"]["w"]) ** 2)
    if shaped:  # the second critic's loss on r + F is added
        value_loss += 0.5 * np.mean((data["shaped_target"] - params["shaped_value"]["w"]) ** 2)
    assert info["value_loss"] == pytest.approx(value_loss, rel=1e-5)
    assert info["entropy"] == pytest.approx(params["policy"]["entropy"].mean(), rel=1e-5)
    assert info["approx_kl"] == pytest.approx(-np.log(RATIO).mean(), rel=1e-4)
    expected = -SURROGATE.mean() + VALUE_COEF * value_loss - ENTROPY_COEF * params["policy"]["entropy"].mean()
    assert float(total) == pytest.approx(expected, rel=1e-5)
    assert float(total) == pytest.approx(numpy_loss_and_grad(data, params, shaped)[0], rel=1e-5)
    # The gradient through ρ vanishes exactly in the two clipped regions, and only there.
    grads = jax.grad(lambda p: loss_fn(shaped)(p, None, batch, jax.random.key(0))[0])(jparams)
    theta_grad = np.asarray(grads["policy"]["theta"])
    assert np.all(theta_grad[CLIPPED] == 0) and np.all(theta_grad[~CLIPPED] != 0)
    # The second critic's targets count only with a shaped critic.
    other = batch.replace(shaped_target=batch.shaped_target + 5.0)
    changed = float(loss_fn(shaped)(jparams, None, other, jax.random.key(0))[0]) != pytest.approx(float(total), rel=1e-6)
    assert changed == shaped
    assert np.any(np.asarray(grads["shaped_value"]["w"]) != 0) == shaped


def test_clipping_changes_the_loss():
    """Negative control: with ε so wide that nothing clips, the surrogate is the plain mean ρA."""
    data, params = problem()
    batch, jparams = to_jax(data, params)
    _, info = loss_fn(False, eps=10.0)(jparams, None, batch, jax.random.key(0))
    assert info["policy_loss"] == pytest.approx(-(RATIO * ADVANTAGE).mean(), rel=1e-5)
    assert abs((RATIO * ADVANTAGE).mean() - SURROGATE.mean()) > 0.1


def test_value_clipping_takes_the_larger_error_of_the_clipped_critic():
    """PureJaxRL's value clipping, against numpy: V_c = V_old + clip(V − V_old, ±c), the error the
    larger of (G − V)² and (G − V_c)²; negative controls: without V_old's clip, or with a clip so
    wide that nothing clips, it is the plain error."""
    data, params = problem()
    v = params["value"]["w"]
    old = v + np.random.default_rng(5).normal(0.0, 0.5, B)  # the critic has moved by up to ~1
    batch, jparams = to_jax({**data, "value": old}, params)
    clip = 0.2
    _, info = loss_fn(False)(jparams, None, batch, jax.random.key(0), value_clip=clip)
    v_c = old + np.clip(v - old, -clip, clip)
    want = 0.5 * np.mean(np.maximum((data["target"] - v) ** 2, (data["target"] - v_c) ** 2))
    assert info["value_loss"] == pytest.approx(want, rel=1e-5)
    plain = 0.5 * np.mean((data["target"] - v) ** 2)
    assert abs(want - plain) > 0.05
    _, wide = loss_fn(False)(jparams, None, batch, jax.random.key(0), value_clip=100.0)
    _, unclipped = loss_fn(False)(jparams, None, batch, jax.random.key(0))
    assert wide["value_loss"] == pytest.approx(plain, rel=1e-5) == unclipped["value_loss"]


def sgd_steps(data, params, shaped, lr, steps, scale=1.0):
    infos = []
    for _ in range(steps):
        _, info, grad = numpy_loss_and_grad(data, params, shaped)
        params = jax.tree.map(lambda p, g: p - lr * scale * g, params, grad)
        infos.append(info)
    return params, {k: np.mean([i[k] for i in infos]) for k in infos[0]}


@pytest.mark.parametrize("shaped", [False, True])
@pytest.mark.parametrize("epochs", [1, 2])
def test_update_with_one_minibatch_and_sgd_is_gradient_descent(shaped, epochs):
    """update_epochs full-batch SGD steps, each the hand-computed gradient's (the shuffle does
    not matter: the loss is a mean over the samples)."""
    data, params = problem(1)
    batch, jparams = to_jax(data, params)
    lr = 0.1
    new, _, info = jax.jit(functools.partial(
        ppo.update, optimizer=optax.sgd(lr), loss_fn=loss_fn(shaped), update_epochs=epochs, num_minibatches=1,
    ))(jparams, optax.sgd(lr).init(jparams), None, batch, jax.random.key(2))
    expected, expected_info = sgd_steps(data, params, shaped, lr, epochs)
    for a, b in zip(jax.tree.leaves(new), jax.tree.leaves(expected)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    assert set(info) == set(ppo.METRICS)
    for k in ppo.METRICS:
        assert float(info[k]) == pytest.approx(expected_info[k], rel=1e-4, abs=1e-6), k
    # Negative control: the parameters did move, by more than the tolerance.
    assert np.abs(np.asarray(new["value"]["w"]) - params["value"]["w"]).max() > 1e-2


def test_minibatches_visit_every_sample_once_per_epoch():
    """Two minibatches of B/2: each sample's own parameters take one step with the gradient of a
    mean over B/2 samples, i.e. twice the full-batch step, whichever minibatch it falls in (a
    sample drawn twice or left out would move twice as far, or not at all). ``split`` receives
    the minibatches stacked on axis 0 and places them along axis 1."""
    data, params = problem(2)
    batch, jparams = to_jax(data, params)
    lr, calls = 0.1, []

    def split(tree, axis=0):
        calls.append((axis, tree.obs.shape))
        return tree

    new, _, info = ppo.update(
        jparams, optax.sgd(lr).init(jparams), None, batch, jax.random.key(3), optimizer=optax.sgd(lr),
        loss_fn=loss_fn(True), update_epochs=1, num_minibatches=2, split=split,
    )
    expected, expected_info = sgd_steps(data, params, True, lr, 1, scale=2.0)
    for a, b in zip(jax.tree.leaves(new), jax.tree.leaves(expected)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    # Equal halves, each evaluated before its own samples moved: the means are the batch's.
    for k in ppo.METRICS:
        assert float(info[k]) == pytest.approx(expected_info[k], rel=1e-4, abs=1e-6), k
    assert calls and all(c == (1, (2, B // 2, B)) for c in calls)


def numpy_adam(grads, lr, b1=0.9, b2=0.999, eps=1e-8):
    """optax.adam's updates for a sequence of gradients of one array (bias-corrected moments)."""
    m = v = np.zeros_like(grads[0])
    out = []
    for t, g in enumerate(grads, start=1):
        m = b1 * m + (1 - b1) * g
        v = b2 * v + (1 - b2) * g * g
        out.append(-lr * (m / (1 - b1**t)) / (np.sqrt(v / (1 - b2**t)) + eps))
    return out


def clip(g, max_norm):
    norm = np.sqrt(np.sum(g * g))
    return g if norm < max_norm else g * max_norm / norm


def test_optimizer_clips_each_network_on_its_own():
    """A huge value gradient does not shrink the policy's step: each network's gradient is
    clipped to max_grad_norm by itself, then Adam (numpy reference over three steps)."""
    lr, max_norm = 0.01, 0.5
    policy = [np.array([0.1, -0.2, 0.05]), np.array([2.0, 1.0, -2.0]), np.array([0.01, 0.02, -0.03])]
    value = [1e6 * np.array([1.0, -1.0]), 1e-3 * np.array([1.0, 2.0]), 1e4 * np.array([-3.0, 1.0])]
    shaped = [np.array([3.0, 4.0]), np.array([0.01, 0.0]), np.array([0.0, -0.2])]
    params = {"policy": jnp.zeros(3), "value": jnp.zeros(2), "shaped_value": jnp.zeros(2)}
    assert tuple(params) == NETWORKS

    def run(opt, grads):
        state, out = opt.init(params), []
        for g in grads:
            updates, state = opt.update(jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), g), state, params)
            out.append(jax.tree.map(np.asarray, updates))
        return out

    grads = [{"policy": p, "value": v, "shaped_value": s} for p, v, s in zip(policy, value, shaped)]
    updates = run(ppo.optimizer(lr, max_norm), grads)
    for name, series in (("policy", policy), ("value", value), ("shaped_value", shaped)):
        expected = numpy_adam([clip(g, max_norm) for g in series], lr)
        for u, e in zip(updates, expected):
            np.testing.assert_allclose(u[name], e, rtol=1e-4, atol=1e-7)
    # The policy's steps are the same with no value gradient at all.
    quiet = run(ppo.optimizer(lr, max_norm), [{**g, "value": np.zeros(2), "shaped_value": np.zeros(2)} for g in grads])
    for u, q in zip(updates, quiet):
        np.testing.assert_allclose(u["policy"], q["policy"], rtol=1e-6)
    # Negative control: one global clip over all networks lets the value gradient set the
    # policy's step, and this test can tell.
    shared = run(optax.chain(optax.clip_by_global_norm(max_norm), optax.adam(lr)), grads)
    assert not np.allclose(shared[0]["policy"], updates[0]["policy"], rtol=0.1)


def test_cleanrls_optimiser_one_global_clip_and_adams_epsilon():
    """grad_clip="global": all networks' gradients scaled by one norm, then Adam with ε 1e-5
    (numpy reference over three steps): the value gradient now sets the policy's step."""
    lr, max_norm, eps = 0.01, 0.5, 1e-5
    rng = np.random.default_rng(3)
    grads = [{"policy": rng.normal(size=3) * s, "value": rng.normal(size=2) * 10 * s, "shaped_value": rng.normal(size=2)}
             for s in (1.0, 1e-3, 30.0)]
    params = {"policy": jnp.zeros(3), "value": jnp.zeros(2), "shaped_value": jnp.zeros(2)}
    opt = ppo.optimizer(lr, max_norm, eps=eps, grad_clip="global")
    state, updates = opt.init(params), []
    for g in grads:
        u, state = opt.update(jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), g), state, params)
        updates.append(jax.tree.map(np.asarray, u))

    def global_clip(g):
        norm = np.sqrt(sum(np.sum(x * x) for x in g.values()))
        return {k: x * min(1.0, max_norm / norm) for k, x in g.items()}

    clipped = [global_clip(g) for g in grads]
    for name in NETWORKS:
        expected = numpy_adam([c[name] for c in clipped], lr, eps=eps)
        for u, e in zip(updates, expected):
            np.testing.assert_allclose(u[name], e, rtol=1e-4, atol=1e-8)
    # Negative controls: per network, or with optax's ε, the steps are not these.
    per_network = ppo.optimizer(lr, max_norm, eps=eps)
    state = per_network.init(params)
    for g in grads:
        other, state = per_network.update(jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), g), state, params)
    assert not np.allclose(np.asarray(other["policy"]), updates[-1]["policy"], rtol=1e-3)
    tiny = {k: np.full_like(v, 1e-6) for k, v in grads[0].items()}  # ε matters where gradients are tiny
    steps = {e: ppo.optimizer(lr, eps=e, grad_clip="global").update(
        jax.tree.map(jnp.asarray, tiny), ppo.optimizer(lr, eps=e, grad_clip="global").init(params), params)[0]
        for e in (1e-8, 1e-5)}
    assert float(steps[1e-8]["policy"][0]) == pytest.approx(-lr * 1e-6 / (1e-6 + 1e-8), rel=1e-4)
    assert float(steps[1e-5]["policy"][0]) == pytest.approx(-lr * 1e-6 / (1e-6 + 1e-5), rel=1e-4)
    with pytest.raises(ValueError, match="grad_clip must be one of per_network, global"):
        ppo.optimizer(lr, grad_clip="layer")


def test_minibatch_advantages_are_standardised_within_the_minibatch():
    """advantage_normalization="minibatch": the surrogate weighs (A − mean) / (std + 1e-8) of the
    minibatch's own A (numpy reference), where the default takes A as the trainer standardised it."""
    data, params = problem()
    shifted = {**data, "advantage": 3.0 * data["advantage"] + 7.0}  # not standardised
    batch, jparams = to_jax(shifted, params)
    loss = functools.partial(loss_fn(False, eps=10.0).func, **{**loss_fn(False, eps=10.0).keywords,
                                                                 "minibatch_advantages": True})
    _, info = loss(jparams, None, batch, jax.random.key(0))
    a = shifted["advantage"]
    standardised = (a - a.mean()) / (a.std() + 1e-8)
    assert info["policy_loss"] == pytest.approx(-(RATIO * standardised).mean(), rel=1e-4)
    _, plain = loss_fn(False, eps=10.0)(jparams, None, batch, jax.random.key(0))
    assert plain["policy_loss"] == pytest.approx(-(RATIO * a).mean(), rel=1e-5)  # the control: A as given


def test_linear_learning_rate_decays_to_zero_and_inf_max_grad_norm_does_not_clip():
    lr = ppo.learning_rate(0.1, "linear", 10)
    assert [float(lr(t)) for t in (0, 5, 10, 20)] == pytest.approx([0.1, 0.05, 0.0, 0.0])
    assert ppo.learning_rate(0.1, "constant", 10) == 0.1
    params = {"policy": jnp.zeros(3), "value": jnp.zeros(2), "shaped_value": jnp.zeros(2)}
    grads = {"policy": jnp.array([1e3, -2e3, 5e2]), "value": jnp.array([1e6, 1.0]), "shaped_value": jnp.ones(2)}
    unclipped = ppo.optimizer(0.01, float("inf"))
    updates, _ = unclipped.update(grads, unclipped.init(params), params)
    plain = optax.adam(0.01)
    for name in NETWORKS:  # Adam alone, whatever the gradient's norm
        want, _ = plain.update(grads[name], plain.init(params[name]), params[name])
        np.testing.assert_allclose(updates[name], want, rtol=1e-6)
    clipped, _ = ppo.optimizer(0.01, 1.0).update(grads, ppo.optimizer(0.01, 1.0).init(params), params)
    assert not np.allclose(clipped["value"], updates["value"])  # the control: a finite clip changes the step
