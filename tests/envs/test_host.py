"""The host-stepped env pool (dcnjax.envs.host): a slot this process never made is refused, and
the device rebuilds, from the two frames an env the host ships, the stacks AtariVector makes."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dcnjax.envs import atari, host as host_envs

SETTINGS = atari.AtariSettings(num_threads=1)


def test_a_slot_this_process_never_made_is_refused():
    pool = host_envs.HostEnvPool(lambda seed: None)
    with pytest.raises(RuntimeError, match="restart its episodes"):
        pool.step(np.int32(3), np.zeros((2,), np.int32))


def test_the_device_builds_the_hosts_stacks_from_two_frames_an_env():
    """The host ships the newest frame and the true successor's newest frame of each env
    (HostFrames: 2 frames an env, not the 8 of two stacks); NewestFrames.unpack rebuilds on the device,
    bit for bit, the stacks AtariVector makes, through lost lives and game overs."""
    direct = atari.AtariVector("breakout", 3, SETTINGS, seed=5)
    pool = host_envs.HostEnvPool(lambda seed: atari.AtariVector("breakout", 3, SETTINGS, seed=5), host_envs.NewestFrames)
    first = direct.reset()
    stacks, slots = pool.reset(np.zeros((1, 2), np.uint32))
    np.testing.assert_array_equal(stacks[0], first)
    obs, advance = jnp.asarray(stacks[0]), jax.jit(host_envs.NewestFrames.unpack)
    rng, games = np.random.default_rng(0), 0
    for _ in range(900):
        actions = rng.integers(0, direct.num_actions, size=3)
        want = direct.step(actions)
        frames = pool.step(slots, actions[None])
        assert frames.frame.shape == (1, 3, 84, 84) and frames.final_frame.shape == (1, 3, 84, 84)
        got = advance(obs, jax.tree.map(lambda x: jnp.asarray(x[0]), frames))
        np.testing.assert_array_equal(np.asarray(got.obs), want.obs)
        np.testing.assert_array_equal(np.asarray(got.next_obs), want.next_obs)
        games += int(want.episode_over.sum())
        obs = got.obs
    assert games >= 3  # the game-over path (the ended game's last frame, a new first stack) ran
    direct.close(), pool.close()
