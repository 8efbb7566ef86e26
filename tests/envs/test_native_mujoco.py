"""Gymnasium's MuJoCo v5 tasks on EnvPool (dcnjax.envs.native_mujoco), on the host: the delayed
reward is the MJX path's, an ended env is reset at once (EnvPool's auto-reset step never comes),
truncation is kept apart from termination with the true successor at both, pools are seeded
from their seed and only from it, actions are rescaled to the task's bounds, and a machine
without EnvPool gets a one-line error naming the MJX envs. That EnvPool's tasks are
Gymnasium's own, step by step: tests/envs/test_native_fidelity.py."""

import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dcnjax.envs import host as host_envs, mujoco as mjx_envs, native_mujoco
from dcnjax.envs.native_mujoco import DelayedRewards, NativeMujocoVector
from tests.conftest import ScriptedBraxEnv


@pytest.mark.parametrize("delay", [1, 5, 20])
def test_the_delayed_reward_is_the_mjx_wrappers_bit_for_bit(delay):
    rng = np.random.default_rng(delay)
    steps = 200
    rewards = rng.normal(size=(steps, 3)).astype(np.float32) * 3
    dones = rng.random((steps, 3)) < 0.04
    host = DelayedRewards(3, delay)
    paid_host = np.stack([host(rewards[t], dones[t]) for t in range(steps)])
    paid_mjx = []
    for e in range(3):
        wrapped = mjx_envs.DelayedRewardWrapper(ScriptedBraxEnv(rewards[:, e], dones[:, e]), delay)
        step = jax.jit(wrapped.step)
        state, paid = wrapped.reset(jax.random.PRNGKey(0)), []
        for _ in range(steps):
            state = step(state, jnp.zeros(1))
            paid.append(float(state.reward))
            np.testing.assert_array_equal(state.info["true_reward"], rewards[len(paid) - 1, e])
        paid_mjx.append(paid)
    np.testing.assert_array_equal(paid_host, np.asarray(paid_mjx, np.float32).T)
    # What is paid, with what is still held, is what was earned.
    np.testing.assert_allclose(paid_host.sum(0) + host.accumulated, rewards.sum(0), rtol=1e-4)
    if delay > 1:  # negative control: another delay pays another stream
        other = DelayedRewards(3, delay + 1)
        assert not np.array_equal(paid_host, np.stack([other(rewards[t], dones[t]) for t in range(steps)]))


def run(vector, steps, seed=0):
    rng = np.random.default_rng(seed)
    trace = []
    for _ in range(steps):
        out = vector.step(rng.uniform(-1, 1, (vector.num_envs, vector.action_size)))
        trace.append((out, vector.info["elapsed_step"].copy()))
    return trace


def test_an_ended_env_is_reset_at_once_so_envpools_auto_reset_step_never_comes():
    """EnvPool's auto-reset step (the step after an episode's end: elapsed step 0, reward 0,
    the action ignored) never reaches what the trainer sees: every step is a real transition
    (elapsed ≥ 1), and after an end the next step is the new episode's first. Negative control:
    EnvPool stepped plainly does take such steps."""
    vector = NativeMujocoVector("Hopper-v5", 4, seed=3)
    vector.reset()
    trace = run(vector, 300)
    elapsed = np.stack([e for _, e in trace])
    ended = np.stack([s.episode_over for s, _ in trace])
    assert ended.sum() >= 8  # random actions topple the hopper within tens of steps
    assert (elapsed >= 1).all()
    np.testing.assert_array_equal(elapsed[1:][ended[:-1]], 1)  # the step after an end is an episode's first
    # Each episode's first observation is a reset state: the hopper upright near its start pose.
    firsts = np.concatenate([s.obs[s.episode_over] for s, _ in trace])
    assert np.abs(firsts[:, 0] - 1.25).max() < 0.02 and np.abs(firsts[:, 1:]).max() < 0.05
    vector.close()
    plain = native_mujoco.envpool_module().make_gymnasium("Hopper-v5", num_envs=4, seed=3)
    plain.reset()
    rng, auto_reset_steps = np.random.default_rng(0), 0
    for _ in range(300):
        _, reward, _, _, info = plain.step(rng.uniform(-1, 1, (4, 3)))
        auto_reset_steps += int(((info["elapsed_step"] == 0) & (reward == 0)).sum())
    assert auto_reset_steps >= 8


def test_a_time_limit_is_a_truncation_and_the_successor_is_the_true_last_state():
    """HalfCheetah never terminates: at the time limit it is truncated, not terminated, and its
    successor is the episode's last state, not the next episode's first. Hopper's falls are
    terminations whose successors break v5's health rule (z < 0.7 or |angle| > 0.2)."""
    cheetah = NativeMujocoVector("HalfCheetah-v5", 2, episode_length=25, seed=1)
    cheetah.reset()
    trace = run(cheetah, 60)
    truncated = np.stack([s.truncated for s, _ in trace])
    assert not np.stack([s.terminated for s, _ in trace]).any()
    np.testing.assert_array_equal(np.flatnonzero(truncated[:, 0]), [24, 49])
    for s, _ in trace:
        if s.truncated.any():
            assert not np.allclose(s.next_obs[s.truncated], s.obs[s.truncated])  # the last state, then a reset one
    cheetah.close()
    hopper = NativeMujocoVector("Hopper-v5", 4, seed=2)
    hopper.reset()
    ends = [s.next_obs[s.terminated] for s, _ in run(hopper, 300) if s.terminated.any()]
    assert len(ends) >= 4
    last = np.concatenate(ends)
    unhealthy = (last[:, 0] < 0.7) | (np.abs(last[:, 1]) > 0.2) | (np.abs(last[:, 1:]) > 100).any(1)
    assert unhealthy.all()
    hopper.close()


def test_a_pool_is_seeded_by_its_seed_alone():
    def trajectory(seed):
        vector = NativeMujocoVector("Walker2d-v5", 3, seed=seed)
        first = vector.reset()
        trace = run(vector, 40)
        vector.close()
        return np.concatenate([first] + [s.next_obs for s, _ in trace])

    np.testing.assert_array_equal(trajectory(7), trajectory(7))
    assert not np.allclose(trajectory(7), trajectory(8))
    # EnvPool seeds env i with seed + i; hashed pool seeds keep neighbouring seeds' envs apart.
    seeds = {native_mujoco.pool_seed(s) + i for s in range(100, 110) for i in range(16)}
    assert len(seeds) == 160


def test_one_pool_for_every_seed_steps_as_one_pool_a_seed():
    """The trainer's pool holds every seed's envs in one EnvPool pool, a block a seed
    (dcnjax.envs.host.SharedVector): its steps are those of one pool a seed, bit for bit, whether
    every seed steps at once (the in-program callback: one send and one recv of the whole pool)
    or the seeds go in halves through their views (the host loop's two halves in flight)."""
    keys = np.array([[0, 3], [0, 4], [0, 5]], np.uint32)
    make = lambda seed: NativeMujocoVector("Hopper-v5", 2, delay=5, seed=seed)
    make_shared = lambda seeds: NativeMujocoVector("Hopper-v5", 2, delay=5, seed=seeds)
    alone = host_envs.HostEnvPool(make)
    shared, halves = (host_envs.HostEnvPool(make_shared, shared=True) for _ in range(2))
    first, slots = alone.reset(keys)
    first_shared, shared_slots = shared.reset(keys)
    _, half_slots = halves.reset(keys)
    np.testing.assert_array_equal(first_shared, first)
    # every view in order is the whole pool; a part of it, or another order, goes view by view
    assert shared.whole(shared_slots) is shared.envs[0].shared
    assert shared.whole(shared_slots[:2]) is None and shared.whole(shared_slots[::-1]) is None
    assert alone.whole(slots) is None
    rng, ends = np.random.default_rng(0), 0
    for _ in range(120):
        actions = rng.uniform(-1, 1, (3, 2, 3))
        want, got = alone.step(slots, actions), shared.step(shared_slots, actions)
        halves.send(half_slots[:1], actions[:1]), halves.send(half_slots[1:], actions[1:])
        first_half, second_half = halves.recv(half_slots[:1]), halves.recv(half_slots[1:])
        for a, b, c, d in zip(got, want, first_half, second_half):
            np.testing.assert_array_equal(a, b)
            np.testing.assert_array_equal(np.concatenate([c, d]), b)
        ends += int(want.episode_over.sum())
    assert ends >= 5 and shared.steps == alone.steps == halves.steps == [120] * 3
    with pytest.raises(RuntimeError, match="received once"):
        shared.send(shared_slots, np.zeros((3, 2, 3)))
        shared.recv(shared_slots), shared.envs[0].shared.recv_all()
    with pytest.raises(RuntimeError, match="send every seed's actions"):
        shared.send(shared_slots[:1], np.zeros((1, 2, 3)))
        shared.recv(shared_slots[:1])
    alone.close(), shared.close(), halves.close()


def test_actions_in_minus_one_one_are_rescaled_to_the_tasks_bounds():
    humanoid = NativeMujocoVector("Humanoid-v5", 1, seed=0)
    humanoid.reset()
    a = np.linspace(-1.5, 1.5, 17)[None]
    humanoid.send(a)
    humanoid.recv()
    np.testing.assert_allclose(humanoid.sent, 0.4 * np.clip(a, -1, 1))
    humanoid.close()
    with pytest.raises(ValueError, match="unknown native MuJoCo task"):
        NativeMujocoVector("Hopper-v4", 1)
    with pytest.raises(RuntimeError, match="reset"):
        NativeMujocoVector("Hopper-v5", 1).send(np.zeros((1, 3)))


def test_without_envpool_the_error_is_one_line_naming_the_extra_and_the_mjx_envs(monkeypatch):
    monkeypatch.setitem(sys.modules, "envpool", None)  # `import envpool` now raises ImportError
    with pytest.raises(ImportError) as error:
        native_mujoco.envpool_module()
    message = str(error.value)
    assert "\n" not in message and "hopper" in message and "halfcheetah" in message
    assert "pip install 'dcnjax[mujoco]'" in message
