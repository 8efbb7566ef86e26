"""dcnjax.gymnasium: the delayed reward (against the Brax wrapper), the shaping wrappers' reward,
F's telescoping and its terminal/truncated ends, the vector autoreset modes, env_checker,
make_vec, one compile per window shape, and what the fits' diagnostics say."""

import warnings

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import dcnjax
from dcnjax import running_statistics
from dcnjax.envs import mujoco as dcn_envs
from dcnjax.gymnasium import DCNShaping, DelayedReward, GraphShaper, VectorDCNShaping, refit
from tests.conftest import ScriptedBraxEnv

GAMMA = 0.9


class Walk(gym.Env):
    """A point x drifting by its action, observed with a noise feature; reward x. Terminates
    when x > ``goal``, truncates after ``horizon`` steps (small, fast, and its return-to-go
    grows with x, so a potential that has learned something orders states by x)."""

    metadata = {"render_modes": []}

    def __init__(self, horizon: int = 30, goal: float = 1.5):
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.horizon, self.goal = horizon, goal

    def _obs(self):
        return np.array([self.x, self.np_random.normal()], np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.t = float(self.np_random.uniform(-1, 1)), 0
        return self._obs(), {}

    def step(self, action):
        self.x += 0.2 * float(np.clip(action, -1, 1)[0]) + 0.05 * float(self.np_random.normal())
        self.t += 1
        terminated = self.x > self.goal
        return self._obs(), float(self.x), bool(terminated), self.t >= self.horizon and not terminated, {}


class Scripted(gym.Env):
    """Rewards, terminations and truncations read off scripts, one entry per step."""

    metadata = {"render_modes": []}
    observation_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def __init__(self, rewards, ends):
        self.rewards, self.ends, self.t = rewards, ends, 0  # ends[t]: "", "terminated" or "truncated"

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(1, np.float32), {}

    def step(self, action):
        r, end = self.rewards[self.t], self.ends[self.t]
        self.t += 1
        return np.full(1, self.t, np.float32), r, end == "terminated", end == "truncated", {}


def scripts(seed=0, steps=200):
    rng = np.random.default_rng(seed)
    rewards = rng.normal(size=steps).round(2).tolist()
    ends = rng.choice(["", "terminated", "truncated"], size=steps, p=[0.9, 0.05, 0.05]).tolist()
    return rewards, ends[:-1] + ["truncated"]  # the last episode ends too


@pytest.mark.parametrize("delay", [1, 3, 20])
def test_delayed_reward_pays_as_the_brax_wrapper(delay):
    rewards, ends = scripts()
    env = DelayedReward(Scripted(rewards, ends), delay)
    env.reset(seed=0)
    paid, true = [], []
    for end in ends:
        _, r, terminated, truncated, info = env.step(0)
        paid.append(r)
        true.append(info["true_reward"])
        if terminated or truncated:
            env.reset()
    brax_env = dcn_envs.DelayedRewardWrapper(ScriptedBraxEnv(rewards, [end != "" for end in ends]), delay)
    state, brax_paid = brax_env.reset(jax.random.PRNGKey(0)), []
    for _ in ends:  # Brax's counters restart at each payout, and a payout ends every episode
        state = brax_env.step(state, jnp.zeros(1))
        brax_paid.append(float(state.reward))
    np.testing.assert_allclose(paid, brax_paid, atol=1e-5)
    np.testing.assert_allclose(true, rewards)
    # What an episode is paid is what it earned; between payouts nothing is.
    assert sum(paid) == pytest.approx(sum(rewards))
    if delay > 1:
        assert np.mean(np.asarray(paid) == 0) > 0.5


def test_delayed_reward_restarts_its_counters_at_reset():
    env = DelayedReward(Scripted([1.0] * 10, [""] * 10), delay=4)
    env.reset()
    assert [env.step(0)[1] for _ in range(3)] == [0.0, 0.0, 0.0]
    env.reset()  # the 3 accumulated are dropped with the episode
    assert [env.step(0)[1] for _ in range(4)] == [0.0, 0.0, 0.0, 4.0]


def fitted_walk(fit_every=64, fits=3, potential_scale="returns", device="cpu", **config):
    env = DCNShaping(Walk(), dcnjax.ShapingConfig(graph_nodes=16, label_min_visits=2, **config), gamma=GAMMA,
                     fit_every=fit_every, potential_scale=potential_scale, device=device)
    env.reset(seed=0)
    env.action_space.seed(0)
    for _ in range(fit_every * fits):
        *_, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
    return env


def test_the_shaped_reward_is_the_env_reward_plus_F():
    env, plain = fitted_walk(), Walk()
    obs, _ = env.reset(seed=3)
    plain_obs, _ = plain.reset(seed=3)
    for _ in range(20):
        action = np.array([0.5], np.float32)
        obs, reward, terminated, _, info = env.step(action)
        plain_obs, plain_reward, *_ = plain.step(action)
        np.testing.assert_array_equal(obs, plain_obs)  # observations untouched
        assert info["env_reward"] == plain_reward
        assert reward == pytest.approx(plain_reward + info["shaping_reward"])
        if terminated:
            break
    assert any(env.shaper.history), "no fit ran"


def test_F_telescopes_over_an_episode_and_is_zero_before_the_first_fit():
    fresh = DCNShaping(Walk(), gamma=GAMMA, fit_every=10_000)
    fresh.reset(seed=1)
    assert fresh.step(np.ones(1, np.float32))[4]["shaping_reward"] == 0.0
    env = fitted_walk(fit_every=200, fits=1)  # the next fit is 200 steps away: Φ stays fixed below
    obs, _ = env.reset(seed=5)
    s0, discounted, t = obs, 0.0, 0
    while True:
        obs, _, terminated, truncated, info = env.step(np.array([1.0], np.float32))
        discounted += GAMMA**t * info["shaping_reward"]
        t += 1
        if terminated or truncated:
            break
    phi = lambda s: float(env.shaper.potential(s))
    assert phi(s0) != 0.0
    end = 0.0 if terminated else GAMMA**t * phi(obs)
    assert discounted == pytest.approx(end - phi(s0), abs=1e-5)


@pytest.mark.parametrize("end", ["terminated", "truncated"])
def test_a_termination_ends_with_zero_potential_a_truncation_keeps_it(end):
    shaper = fitted_walk().shaper
    rng = np.random.default_rng(0)
    for s, s_next in rng.normal(size=(4, 2, 1, 2)).astype(np.float32):
        F = shaper.step(s, s_next, [0.0], [end == "terminated"], [end == "truncated"])
        phi_s, phi_next = shaper.potential(s), shaper.potential(s_next)
        assert phi_next != 0.0  # so the two cases differ
        expected = -phi_s if end == "terminated" else GAMMA * phi_next - phi_s
        np.testing.assert_allclose(F, expected, atol=1e-6)


def test_the_potential_is_in_return_units_or_a_fixed_scale():
    by_returns, unit = fitted_walk(), fitted_walk(potential_scale=1.0)
    spread = by_returns.shaper.history[-1]["potential_scale"]
    assert spread > 1.0  # x spans about [-1, 1.5]: returns-to-go spread over several units
    assert unit.shaper.history[-1]["potential_scale"] == 1.0
    np.testing.assert_allclose(np.asarray(by_returns.shaper.state.node_phi),
                               spread * np.asarray(unit.shaper.state.node_phi), rtol=1e-4, atol=1e-6)
    assert 0.0 <= float(unit.shaper.state.node_phi.min()) and float(unit.shaper.state.node_phi.max()) <= 1.0


def test_the_fits_learn_a_potential_that_orders_states_by_return():
    """The diagnostic that says the labels and the DCN carry information, with the negative
    control of a potential shuffled across nodes."""
    learned = fitted_walk(fits=4).shaper.history[-1]
    shuffled = fitted_walk(fits=4, potential_control="shuffled").shaper.history[-1]
    assert learned["potential_return_spearman"] > 0.7
    assert shuffled["potential_return_spearman"] < 0.5
    assert learned["shaping_to_reward_std"] > 0.05 and learned["labelled_node_fraction"] > 0.1


def test_env_checker_passes_on_hopper_and_the_spec_remakes_the_wrappers():
    env = DCNShaping(DelayedReward(gym.make("Hopper-v5"), delay=20), fit_every=64)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "the environment is wrapped": expected of a wrapper
        check_env(env, skip_render_check=True)
    names = [w.name for w in env.spec.additional_wrappers]
    assert names[-2:] == ["DelayedReward", "DCNShaping"]
    remade = env.spec.make()
    assert isinstance(remade, DCNShaping) and remade.shaper.fit_every == 64 and remade.env.delay == 20


def test_next_step_autoreset_steps_shape_nothing_and_stay_out_of_the_graph():
    envs = VectorDCNShaping(gym.vector.SyncVectorEnv([lambda: Walk(horizon=7) for _ in range(3)]),
                            dcnjax.ShapingConfig(graph_nodes=16), fit_every=20, gamma=GAMMA)
    envs.reset(seed=0)
    resets, ended = 0, np.zeros(3, bool)
    for _ in range(40):
        _, reward, terminated, truncated, info = envs.step(np.ones((3, 1), np.float32) * 0.1)
        resets += int(ended.sum())
        np.testing.assert_array_equal(info["shaping_reward"][ended], 0.0)  # reset steps
        np.testing.assert_array_equal(reward[ended], 0.0)
        ended = terminated | truncated
    assert resets > 5
    assert envs.shaper.history[-1]["transitions"] == 40 * 3 - resets


def test_same_step_autoreset_shapes_with_the_final_observation():
    envs = VectorDCNShaping(
        gym.vector.SyncVectorEnv([lambda: Walk(horizon=5) for _ in range(2)], autoreset_mode=gym.vector.AutoresetMode.SAME_STEP),
        dcnjax.ShapingConfig(graph_nodes=16, label_min_visits=1), fit_every=10, gamma=GAMMA)
    obs, _ = envs.reset(seed=0)
    checked = 0
    for _ in range(40):
        previous, fits = obs, envs.shaper.fits
        obs, _, terminated, truncated, info = envs.step(np.zeros((2, 1), np.float32))
        if not fits or envs.shaper.fits != fits:  # F of this step was read with the Φ of now
            continue
        for i in np.flatnonzero(truncated):
            final, phi = info["final_obs"][i], envs.shaper.potential
            assert phi(final) != phi(obs[i])  # the reset observation would shape otherwise
            assert info["shaping_reward"][i] == pytest.approx(float(GAMMA * phi(final) - phi(previous[i])), abs=1e-5)
            checked += 1
    assert checked >= 2
    assert envs.shaper.history[-1]["transitions"] == 40 * 2  # every step is a transition


def test_make_vec_with_the_delay_and_one_compile_per_window_shape():
    before = refit._cache_size()
    envs = VectorDCNShaping(
        gym.make_vec("Pendulum-v1", num_envs=2, vectorization_mode="sync", wrappers=[lambda e: DelayedReward(e, 5)]),
        dcnjax.ShapingConfig(graph_nodes=16, label_min_visits=2), fit_every=16)
    envs.reset(seed=0)
    envs.action_space.seed(0)
    for _ in range(16 * 3):
        envs.step(envs.action_space.sample())
    assert len(envs.shaper.history) == 3
    assert refit._cache_size() == before + 1  # three fits, one program
    twin = GraphShaper(3, 2, dcnjax.ShapingConfig(graph_nodes=16, label_min_visits=2), fit_every=16)
    twin.fit()
    assert refit._cache_size() == before + 1  # and another shaper of the same shapes shares it
    assert all(np.isfinite(envs.shaper.history[-1][k]) for k in ("dcn_loss", "potential_std", "potential_return_spearman"))


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError, match="vector \\(Box\\) observations"):
        DCNShaping(_ImageEnv())
    with pytest.raises(ValueError, match="graph_mode must be 'abstract'"):
        DCNShaping(Walk(), dcnjax.ShapingConfig(graph_mode="trajectory"))
    with pytest.raises(ValueError, match="potential_scale"):
        DCNShaping(Walk(), potential_scale=-1.0)
    with pytest.raises(ValueError, match="fit_every"):
        DCNShaping(Walk(), fit_every=0)
    with pytest.raises(ValueError, match="delay"):
        DelayedReward(Walk(), delay=0)
    with pytest.raises(gym.error.ResetNeeded):
        DCNShaping(Walk()).step(np.zeros(1, np.float32))
    with pytest.raises(ValueError, match="device 'tpu' is not available to JAX here"):
        DCNShaping(Walk(), device="tpu")


def test_the_fits_run_on_the_device_asked_for():
    cpu = jax.devices("cpu")[0]
    for device in ("cpu", cpu, None):  # None: JAX's default device (the CPU on this machine)
        shaper = fitted_walk(fits=1, device=device).shaper
        assert {d for leaf in jax.tree.leaves(shaper.state) for d in leaf.devices()} == {cpu}
        assert shaper.history[-1]["skipped"] == 0.0


class _ImageEnv(Walk):
    def __init__(self):
        super().__init__()
        self.observation_space = gym.spaces.Box(0, 255, (8, 8, 3), np.uint8)


def test_a_nonfinite_transition_shapes_nothing_and_stays_out_of_the_graph():
    env = fitted_walk(fits=1)
    shaper = env.shaper
    phi_before = np.asarray(shaper.state.node_phi).copy()
    transitions_before = float(shaper.state.graph.num_transitions)
    bad = np.array([[np.nan, 0.0]], np.float32)
    F = [shaper.step(bad if t in (5, 9) else np.zeros((1, 2), np.float32), np.ones((1, 2), np.float32),
                     [np.inf if t == 7 else 1.0], [False], [False])[0] for t in range(shaper.fit_every)]
    assert [F[t] for t in (5, 7, 9)] == [0.0, 0.0, 0.0] and F[4] != 0.0  # F = 0 there (not node 0's outlier)
    fit = shaper.history[-1]
    assert fit["skipped"] == 0.0 and fit["nonfinite_rows"] == 3.0  # the window is kept, the rows left out
    assert float(shaper.state.graph.num_transitions) == transitions_before + shaper.fit_every - 3
    assert not np.array_equal(np.asarray(shaper.state.node_phi), phi_before)  # it fitted
    assert np.isfinite(np.asarray(shaper.state.node_phi)).all()


def test_a_skipped_fit_warns_and_keeps_the_last_potential():
    # A PageRank that may not converge in one power step: every fit is unconverged, so skipped.
    pagerank = dcnjax.PageRankOptions(max_iters=1, check_every=1, tol=1e-12)
    with pytest.warns(RuntimeWarning, match="fit 1 of the shaping was skipped"):
        env = fitted_walk(fits=1, pagerank=pagerank)
    assert env.shaper.history[-1]["skipped"] == 1.0
    np.testing.assert_array_equal(np.asarray(env.shaper.state.node_phi), 0.0)  # still the initial Φ
    assert env.shaper.potential(np.zeros(2, np.float32)) == 0.0


def numpy_returns(reward, terminated, done, gamma):
    """Discounted returns-to-go over a window, cut at every episode end, bootstrapped with 0
    (the value of an empty graph's nodes): the reference for the labels' returns."""
    out, acc = np.zeros_like(reward), np.zeros(reward.shape[1])
    for t in reversed(range(len(reward))):
        acc = reward[t] + gamma * (1 - done[t]) * acc
        out[t] = acc
    return out


def test_the_labels_returns_are_the_windows_discounted_returns_cut_at_episode_ends():
    from dcnjax.gymnasium.wrappers import _window_returns

    shaper = GraphShaper(2, 2, dcnjax.ShapingConfig(graph_nodes=16), gamma=GAMMA, fit_every=6)
    rng = np.random.default_rng(0)
    reward = rng.normal(size=(6, 2)).astype(np.float32)
    terminated = np.zeros((6, 2), bool)
    terminated[2, 0] = True  # env 0 terminates at step 2 ...
    done = terminated.copy()
    done[3, 0] = True  # ... its step 3 is the reset step; env 1 truncates at step 4
    done[4, 1] = True
    obs = rng.normal(size=(6, 2, 2)).astype(np.float32)
    window = {"reward": jnp.asarray(reward), "terminated": jnp.asarray(terminated), "done": jnp.asarray(done)}
    returns = _window_returns(shaper.config, GAMMA, shaper.state, jnp.asarray(obs), jnp.asarray(obs), window)
    np.testing.assert_allclose(returns, numpy_returns(reward, terminated, done, GAMMA), rtol=1e-5, atol=1e-6)


def test_a_partial_fit_and_a_reset_end_the_windows_episodes():
    def added_returns(tamper: bool, reset_between: bool) -> float:
        """Σ of the returns a partial window of 3 steps (reward 1) adds to the graph."""
        shaper = GraphShaper(2, 1, dcnjax.ShapingConfig(graph_nodes=16), gamma=GAMMA, fit_every=8)
        step = lambda: shaper.step(np.zeros((1, 2), np.float32), np.ones((1, 2), np.float32), [1.0], [False], [False])
        for _ in range(8):
            step()  # a full window, fitted; its rows stay behind in the buffer
        before = float(shaper.state.graph.return_sum.sum())
        for t in range(3):
            if reset_between and t == 2:
                shaper.end_episodes()  # what the wrappers' reset() calls
            step()
        if tamper:  # what the last window left in the rows the partial one does not fill
            shaper._window["reward"][3:], shaper._window["obs"][3:] = 100.0, np.nan
        graph = shaper.state.graph  # V: the graph's value of the successors' node before the fit
        shaper.fit()
        assert shaper.history[-1]["skipped"] == 0.0
        successor = running_statistics.normalize(jnp.ones((1, 2)), shaper.state.graph_statistics, max_abs_value=10.0)
        value = float(dcnjax.graph.shrunk_means(graph, "return", 10.0)[dcnjax.assign_nodes(graph, successor)][0])
        return float(shaper.state.graph.return_sum.sum()) - before, value

    (tampered, _), (plain, V), (cut, _) = (added_returns(True, False), added_returns(False, False),
                                           added_returns(False, True))
    assert tampered == pytest.approx(plain, rel=1e-6)
    # Rows 0, 1, 2 return 1 + γ + γ² + γ³V, 1 + γ + γ²V, 1 + γV (V bootstraps the window's end);
    # a reset before row 2 makes row 1's 1 + γV, so row 0's 1 + γ + γ²V.
    assert V != 0 and plain - cut == pytest.approx(GAMMA + GAMMA**2 - V * GAMMA * (1 - GAMMA**2), rel=1e-4)


def test_disabled_autoreset_restarts_the_masked_envs():
    envs = VectorDCNShaping(
        gym.vector.SyncVectorEnv([lambda: Walk(horizon=6) for _ in range(2)], autoreset_mode=gym.vector.AutoresetMode.DISABLED),
        dcnjax.ShapingConfig(graph_nodes=16), fit_every=10, gamma=GAMMA)
    obs, _ = envs.reset(seed=0)
    for _ in range(30):
        obs, _, terminated, truncated, _ = envs.step(np.zeros((2, 1), np.float32))
        ended = terminated | truncated
        if ended.any():
            restarted, _ = envs.reset(options={"reset_mask": ended})
            np.testing.assert_array_equal(envs._obs[ended], restarted[ended])  # the new episodes' states
            np.testing.assert_array_equal(envs._obs[~ended], obs[~ended])
    assert envs.shaper.history[-1]["transitions"] == 30 * 2  # every step is a transition


def test_a_partial_reset_ends_only_the_masked_envs_episodes():
    """Gymnasium's SyncVectorEnv pops ``reset_mask`` from the caller's options: the wrapper must
    read it first, or every env's episode would end in the window."""
    envs = VectorDCNShaping(
        gym.vector.SyncVectorEnv([lambda: Walk(horizon=50) for _ in range(3)], autoreset_mode=gym.vector.AutoresetMode.DISABLED),
        dcnjax.ShapingConfig(graph_nodes=16), fit_every=10, gamma=GAMMA)
    obs, _ = envs.reset(seed=0)
    for _ in range(3):
        obs, *_ = envs.step(np.zeros((3, 1), np.float32))
    mask = np.array([True, False, False])
    restarted, _ = envs.reset(options={"reset_mask": mask})
    window = envs.shaper._window
    np.testing.assert_array_equal(window["done"][envs.shaper._t - 1], mask)
    np.testing.assert_array_equal(envs._obs[1:], obs[1:])  # the others' episodes go on
    np.testing.assert_array_equal(envs._obs[0], restarted[0])


def test_the_host_potential_is_the_jitted_one():
    """Φ read on the host (numpy) equals :func:`dcnjax.gymnasium.potentials` (JAX) on random
    states, for both node assignments, after fits that moved the statistics and Φ."""
    from dcnjax.gymnasium import HostPotential, potentials

    rng = np.random.default_rng(1)
    for assignment in ("simhash", "centroids"):
        shaper = fitted_walk(fits=2, graph_assignment=assignment).shaper
        obs = (rng.normal(size=(2000, 2)) * [1.5, 1.0]).astype(np.float32)
        host = HostPotential.of(shaper.state)(obs)
        assert np.unique(host).size > 4  # many nodes' Φ, not one
        np.testing.assert_array_equal(host, np.asarray(potentials(shaper.state, jnp.asarray(obs))))


def test_each_state_keeps_the_potential_it_was_reached_with_so_F_telescopes_across_a_fit():
    """An episode that a refit lands in: Σ γ^t F_t = γ^T Φ(s_T) − Φ(s_0) with each Φ as it was
    when its state was reached, where re-reading Φ(s) after the fit would add γ^k(Φ_old(s_k) −
    Φ_new(s_k)) at the fit's step k."""
    env = fitted_walk(fit_every=16, fits=1)
    shaper = env.shaper
    obs, _ = env.reset(seed=5)
    first = float(shaper.potential(obs))
    total, discount, fits = 0.0, 1.0, shaper.fits
    for t in range(2 * shaper.fit_every):  # at least one fit inside the episode
        obs, _, terminated, truncated, info = env.step(np.zeros(1, np.float32))
        total += discount * info["shaping_reward"]
        discount *= GAMMA
        if terminated or truncated:
            break
    assert shaper.fits > fits and not terminated
    last = float(shaper._cached[1][0])  # Φ(s_T) as it was read when s_T was reached
    assert total == pytest.approx(discount * last - first, abs=1e-4)
    assert last != float(shaper.potential(obs)) or first != 0.0  # Φ moved across the fits


def test_sb3_vec_env_shaping_feeds_one_graph_from_every_env_with_the_true_successors():
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    from dcnjax.gymnasium import SB3VecDCNShaping

    venv = SB3VecDCNShaping(make_vec_env(lambda: Walk(horizon=7), n_envs=3, seed=0),
                            dcnjax.ShapingConfig(graph_nodes=16, label_min_visits=2), gamma=GAMMA, fit_every=8)
    obs = venv.reset()
    rng, ends = np.random.default_rng(0), {"terminated": 0, "truncated": 0}
    for t in range(40):
        phi = venv.shaper.potential(obs)
        obs, rewards, dones, infos = venv.step(rng.uniform(-1, 1, (3, 1)).astype(np.float32))
        for i, info in enumerate(infos):
            assert rewards[i] == pytest.approx(info["env_reward"] + info["shaping_reward"], abs=1e-5)
            if t % 8 not in (7, 0) or t == 0:  # away from a fit (before and after it Φ differs)
                truncated = bool(info.get("TimeLimit.truncated", False))
                successor = info["terminal_observation"] if dones[i] else obs[i]
                phi_next = 0.0 if dones[i] and not truncated else float(venv.shaper.potential(successor))
                assert info["shaping_reward"] == pytest.approx(GAMMA * phi_next - phi[i], abs=1e-5)
            if dones[i]:
                ends["truncated" if info.get("TimeLimit.truncated") else "terminated"] += 1
    assert ends["truncated"] and venv.shaper.fits == 5  # one graph: 5 windows of 8 steps × 3 envs
    assert venv.shaper.history[-1]["transitions"] == 40 * 3
    assert venv.shaper.history[-1]["potential_std"] > 0
    PPO("MlpPolicy", venv, n_steps=8, batch_size=24, n_epochs=1, gamma=GAMMA).learn(48)  # SB3 trains on it
