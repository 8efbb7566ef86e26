"""GAE and the δ-mix against plain numpy re-derivations."""

import numpy as np
import pytest

from dcnjax.rl.advantages import gae, mix_advantages, standardize

GAMMA, LAM = 0.9, 0.8


def gae_loop(rewards, values, next_values, terminated, done, gamma, lam):
    """The textbook recursion, one environment at a time, in plain Python."""
    T, E = rewards.shape
    adv = np.zeros((T, E))
    for e in range(E):
        acc = 0.0
        for t in reversed(range(T)):
            bootstrap = 0.0 if terminated[t, e] else gamma * next_values[t, e]
            delta = rewards[t, e] + bootstrap - values[t, e]
            acc = delta + (0.0 if done[t, e] else gamma * lam * acc)
            adv[t, e] = acc
    return adv


def episode_batch(seed=0, T=12, E=5):
    rng = np.random.default_rng(seed)
    rewards = rng.normal(size=(T, E)).astype(np.float32)
    values = rng.normal(size=(T, E)).astype(np.float32)
    next_values = rng.normal(size=(T, E)).astype(np.float32)
    terminated = np.zeros((T, E), bool)
    truncated = np.zeros((T, E), bool)
    terminated[3, 0] = terminated[7, 1] = True  # true terminations mid-window
    truncated[5, 2] = truncated[T - 1, 3] = True  # time limits, one at the window's end
    return rewards, values, next_values, terminated, terminated | truncated


def test_gae_matches_the_textbook_loop_with_terminations_and_truncations():
    r, v, v_next, term, done = episode_batch()
    adv, ret = gae(r, v, v_next, term, done, GAMMA, LAM)
    expected = gae_loop(r, v, v_next, term, done, GAMMA, LAM)
    np.testing.assert_allclose(adv, expected, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(ret, expected + v, rtol=1e-5, atol=1e-5)


def test_termination_does_not_bootstrap_but_truncation_does():
    r, v, v_next, term, done = episode_batch(1)
    adv, _ = gae(r, v, v_next, term, done, GAMMA, LAM)
    adv = np.asarray(adv)
    # At a termination the advantage is r − V(s) (nothing after it counts)...
    np.testing.assert_allclose(adv[3, 0], r[3, 0] - v[3, 0], rtol=1e-6)
    # ...at a truncation it bootstraps from V of the true final observation, and the
    # recursion is cut: the next episode's advantages do not leak back.
    np.testing.assert_allclose(adv[5, 2], r[5, 2] + GAMMA * v_next[5, 2] - v[5, 2], rtol=1e-6)
    # Negative control: marking the truncation as a termination changes exactly that bootstrap.
    term2 = term.copy()
    term2[5, 2] = True
    adv2, _ = gae(r, v, v_next, term2, done, GAMMA, LAM)
    np.testing.assert_allclose(np.asarray(adv2)[5, 2], r[5, 2] - v[5, 2], rtol=1e-6)
    assert not np.allclose(np.asarray(adv2)[:6, 2], adv[:6, 2])


def test_lambda_one_gives_discounted_returns_and_lambda_zero_the_td_error():
    rng = np.random.default_rng(2)
    T = 9
    r = rng.normal(size=(T, 1)).astype(np.float32)
    v = rng.normal(size=(T, 1)).astype(np.float32)
    v_next = np.concatenate([v[1:], rng.normal(size=(1, 1)).astype(np.float32)])  # mid-episode window
    none = np.zeros((T, 1), bool)
    _, ret = gae(r, v, v_next, none, none, GAMMA, 1.0)
    # λ = 1: the Monte-Carlo return within the window, bootstrapped from V(s_T) at its end.
    mc = [sum(GAMMA**k * r[t + k, 0] for k in range(T - t)) + GAMMA ** (T - t) * v_next[-1, 0] for t in range(T)]
    np.testing.assert_allclose(np.asarray(ret)[:, 0], mc, rtol=1e-5, atol=1e-5)
    adv0, _ = gae(r, v, v_next, none, none, GAMMA, 0.0)
    np.testing.assert_allclose(adv0, r + GAMMA * v_next - v, rtol=1e-6, atol=1e-6)


def test_mix_advantages_standardises_each_part_before_weighting():
    rng = np.random.default_rng(3)
    a = rng.normal(3.0, 5.0, size=(16, 4)).astype(np.float32)
    b = rng.normal(-1.0, 0.1, size=(16, 4)).astype(np.float32)
    z = lambda x: (x - x.mean()) / x.std()
    for delta in (0.0, 0.3, 0.9, 1.0):
        np.testing.assert_allclose(mix_advantages(a, b, delta), delta * z(a) + (1 - delta) * z(b), rtol=1e-4, atol=1e-5)
    # The scale of either input does not matter: only its standardised shape does.
    np.testing.assert_allclose(mix_advantages(100 * a, b, 0.5), mix_advantages(a, b, 0.5), rtol=1e-4, atol=1e-5)
    s = np.asarray(standardize(a))
    assert abs(s.mean()) < 1e-5 and s.std() == pytest.approx(1.0, abs=1e-4)


def test_segments_bootstrap_at_their_ends_like_separate_unrolls():
    """Two consecutive unrolls of each env side by side (rollout.as_segments) give GAE of each
    unroll on its own, bootstrapped from V(s') at its end (Brax's PPO batch); not GAE over the
    whole 2T-step window (the negative control)."""
    from dcnjax.rl.rollout import as_segments

    rewards, values, next_values, terminated, done = episode_batch(seed=4, T=12, E=5)
    seg = lambda x: np.asarray(as_segments(x, 2))
    adv, _ = gae(seg(rewards), seg(values), seg(next_values), seg(terminated), seg(done), GAMMA, LAM)
    assert adv.shape == (6, 10)
    for e in range(5):
        for k in range(2):  # column e·2 + k: env e's k-th unroll (env-major)
            window = slice(6 * k, 6 * k + 6)
            want = gae_loop(*(x[window, e:e + 1] for x in (rewards, values, next_values, terminated, done)), GAMMA, LAM)
            np.testing.assert_allclose(adv[:, 2 * e + k], want[:, 0], rtol=1e-5, atol=1e-6)
    whole = gae_loop(rewards, values, next_values, terminated, done, GAMMA, LAM)
    assert not np.allclose(adv[:, 0], whole[:6, 0], atol=1e-3)
    assert as_segments(rewards, 1) is rewards


# ---- the reference recipe's A_comb ---------------------------------------------------------------
from dcnjax.rl.advantages import monte_carlo_advantage  # noqa: E402


def discounted_return_minus_phi(rewards, phi, next_values, terminated, done, gamma):
    """A_comb written out: for each step, the discounted sum of rewards to the segment's cut,
    plus γ^n V(s') there unless it is a termination, minus Φ(s_t) (every Φ after the first cancels)."""
    T, E = rewards.shape
    out = np.zeros((T, E))
    for e in range(E):
        for t in range(T):
            total, k = 0.0, t
            while True:
                total += gamma ** (k - t) * rewards[k, e]
                if terminated[k, e]:
                    break
                if done[k, e] or k == T - 1:
                    total += gamma ** (k - t + 1) * next_values[k, e]
                    break
                k += 1
            out[t, e] = total - phi[t, e]
    return out


def test_monte_carlo_advantage_telescopes_to_the_return_minus_phi():
    rng = np.random.default_rng(4)
    T, E = 9, 3
    r, phi, phi_next, v_next = (rng.normal(size=(T, E)) for _ in range(4))
    terminated = np.zeros((T, E), bool)
    truncated = np.zeros((T, E), bool)
    terminated[3, 0] = terminated[8, 1] = True
    truncated[5, 2] = True
    done = terminated | truncated
    # inside a segment Φ(s') is the next row's Φ(s): the telescoping needs it
    phi_next[:-1] = np.where(done[:-1], phi_next[:-1], phi[1:])
    got = monte_carlo_advantage(r, phi, phi_next, v_next, terminated, done, GAMMA)
    np.testing.assert_allclose(got, discounted_return_minus_phi(r, phi, v_next, terminated, done, GAMMA), atol=1e-5)
    # negative control: bootstrapped from Φ instead of V at the cuts, it is another sum
    wrong = discounted_return_minus_phi(r, phi, phi_next, terminated, done, GAMMA)
    assert not np.allclose(np.asarray(got), wrong, atol=1e-3)


def test_a_constant_phi_leaves_the_normalised_monte_carlo_return():
    rng = np.random.default_rng(5)
    T, E = 12, 4
    r, v_next = rng.normal(size=(T, E)), rng.normal(size=(T, E))
    terminated = rng.random((T, E)) < 0.1
    done = terminated | (rng.random((T, E)) < 0.05)
    zero = np.zeros((T, E))
    mc = monte_carlo_advantage(r, zero, zero, v_next, terminated, done, GAMMA)
    for c in (0.3, 0.9):
        const = np.full((T, E), c)
        shifted = monte_carlo_advantage(r, const, const, v_next, terminated, done, GAMMA)
        np.testing.assert_allclose(shifted, np.asarray(mc) - c, atol=1e-5)
        np.testing.assert_allclose(standardize(shifted), standardize(mc), atol=1e-4)
    # a varying Φ is no shift (negative control)
    varied = rng.random((T, E))
    assert not np.allclose(standardize(monte_carlo_advantage(r, varied, varied, v_next, terminated, done, GAMMA)),
                           standardize(mc), atol=1e-2)
