"""EnvPool's MuJoCo v5 tasks are Gymnasium's own (``gymnasium.make(task)``, native MuJoCo), step
by step: for each transition of an EnvPool env driven by random actions, the full MuJoCo state is
rebuilt from the observation (and ``info["x_position"]``, which v5 leaves out of it), loaded into
Gymnasium's env, stepped with the same action, and Gymnasium's observation, reward and
termination are compared with EnvPool's. Hopper and Walker2d fall within tens of steps under
random actions, so their health rules (termination) are exercised many times; EnvPool's
auto-reset step (the step after an end: the reset observation, reward 0, the action ignored) is
never compared: an ended env is reset explicitly.

Hopper-v5 and Walker2d-v5 clip the observed velocities to ±10, and a clipped observation is not
a state. Such a step is compared from Gymnasium's own state after the previous step (continued,
not rebuilt) when that step was compared and its observation agreed to float rounding; otherwise
it is skipped and counted. Under random actions Walker2d's observation is clipped on about 80 % of
the steps, so rebuilding alone would compare too few of them; continuing from the previous step
compares them, and skips are rare.

Negative controls: the same comparison against Gymnasium's env with one reward weight changed
finds reward mismatches (and no others), and with one health rule changed finds termination
mismatches (and no observation mismatches). The task parameters EnvPool reports (frame skip,
reward weights, health ranges, reset noise, time limit) are Gymnasium's.
"""

import gymnasium
import numpy as np
import pytest

from dcnjax.envs.native_mujoco import envpool_module

TASKS = ("Hopper-v5", "Walker2d-v5", "HalfCheetah-v5")
#: Transitions a task (at SEED, Hopper falls 9 times, Walker2d 12).
STEPS = 300
SEED = 0
#: The bound Hopper-v5 and Walker2d-v5 clip observed velocities to (``np.clip(qvel, -10, 10)`` in
#: their ``_get_obs``; EnvPool's ``velocity_min``/``velocity_max``); HalfCheetah-v5 clips none.
VELOCITY_CLIP = {"Hopper-v5": 10.0, "Walker2d-v5": 10.0, "HalfCheetah-v5": None}

# Tolerances, measured over 60 EnvPool seeds × 400 steps a task (72,000 transitions, EnvPool 1.2.5
# with its bundled MuJoCo vs Gymnasium 1.4.0 on mujoco 4.2.0). The observations agree to float
# rounding on almost every step (median 2e-16 to 2e-14, 99.9th percentile ≤ 6e-13, also for
# Walker2d's continued steps); on 0.02 % of steps, at contact events where the solver is sensitive
# to the last bits of the state, they differ by more: at most 1.4e-7 (Hopper), 8.5e-7 (Walker2d),
# 1.1e-5 (HalfCheetah, a joint velocity of −0.19). EnvPool's reward is float32, Gymnasium's
# float64: Gymnasium's reward rounded to float32 is EnvPool's or one float32 ulp from it
# (relative 6e-8). The two engines run side by side from one state drift apart chaotically
# (HalfCheetah's observations: 2e-9 apart after 48 steps, up to 20 later), which is why each step
# is rebuilt from EnvPool's state; the continued steps of Walker2d are short runs, each from a
# step that agreed to rounding.
#: An observation matches where |Δ| ≤ OBS_TOL·max(1, |obs|) elementwise (9× the worst seen).
OBS_TOL = 1e-4
#: Agreement to float rounding; at most ROUNDING_SHARE of compared steps may exceed it (0.02 % seen
#: over all seeds, 2 of Hopper's 300 steps at SEED), while a systematic difference would exceed it on
#: almost every step. A clipped step is continued only from a step that agreed to it.
ROUNDING = 1e-9
ROUNDING_SHARE = 0.05
#: A reward matches where |r_envpool − float32(r_gymnasium)| ≤ REWARD_TOL·max(1, |r|) (~30 ulps).
REWARD_TOL = 2e-6
#: At most this share of a task's transitions may be skipped (clipped and not continuable).
MAX_SKIPPED_SHARE = 0.2


def compare(task, make_gymnasium, steps=STEPS, seed=SEED) -> dict:
    """Steps a one-env EnvPool ``task`` ``steps`` times with random actions and checks each
    transition against the Gymnasium env ``make_gymnasium()`` (rebuilt from EnvPool's state, or
    continued where the observation is clipped, see the module's docstring); returns the counts
    of compared (``rebuilt`` + ``carried``), ``skipped`` and mismatched transitions and the
    largest errors seen."""
    env = envpool_module().make_gymnasium(task, num_envs=1, seed=seed, max_episode_steps=1000)
    genv = make_gymnasium().unwrapped
    genv.reset(seed=seed)
    nq = genv.model.nq
    clip = VELOCITY_CLIP[task]
    low, high = env.action_space.low, env.action_space.high
    rng = np.random.default_rng(seed)
    out = dict(compared=0, rebuilt=0, carried=0, skipped=0, obs_mismatches=0, reward_mismatches=0,
               termination_mismatches=0, beyond_rounding=0, terminations=0, truncations=0,
               max_obs_err=0.0, max_reward_err=0.0)
    obs, info = env.reset()
    continuable = False  # Gymnasium's state is EnvPool's (the last step agreed to rounding)
    for _ in range(steps):
        action = rng.uniform(low, high)
        next_obs, reward, terminated, truncated, next_info = env.step(action[None])
        state = obs[0]
        if clip is None or np.abs(state[nq - 1:]).max() < clip - 1e-9:
            # x does not enter the dynamics nor the rewards (the forward reward takes x's
            # difference): EnvPool's reset x_position (0) serves as well as the true one.
            genv.set_state(np.concatenate([[info["x_position"][0]], state[:nq - 1]]), state[nq - 1:])
            how = "rebuilt"
        else:  # a clipped observation: continue Gymnasium's state if it is EnvPool's
            how = "carried" if continuable else "skipped"
        out[how] += 1
        continuable = False
        if how != "skipped":
            g_obs, g_reward, g_terminated, _, _ = genv.step(action)
            out["compared"] += 1
            err = np.abs(g_obs - next_obs[0])
            obs_err = float((err / np.maximum(1.0, np.abs(next_obs[0]))).max())
            reward_err = abs(float(np.float32(g_reward)) - float(reward[0])) / max(1.0, abs(float(reward[0])))
            out["max_obs_err"] = max(out["max_obs_err"], obs_err)
            out["max_reward_err"] = max(out["max_reward_err"], reward_err)
            out["obs_mismatches"] += int(obs_err > OBS_TOL)
            out["beyond_rounding"] += int(err.max() > ROUNDING)
            out["reward_mismatches"] += int(reward_err > REWARD_TOL)
            out["termination_mismatches"] += int(bool(g_terminated) != bool(terminated[0]))
            continuable = bool(err.max() <= ROUNDING)
        obs, info = next_obs, next_info
        if terminated[0] or truncated[0]:  # reset now: EnvPool's auto-reset step is no transition
            out["terminations"] += int(terminated[0])
            out["truncations"] += int(truncated[0])
            obs, info = env.reset()
            continuable = False
    env.close()
    genv.close()
    return out


@pytest.mark.parametrize("task", TASKS)
def test_envpools_task_steps_as_gymnasiums_own(task):
    result = compare(task, lambda: gymnasium.make(task))
    assert result["compared"] + result["skipped"] == STEPS
    assert result["skipped"] <= MAX_SKIPPED_SHARE * STEPS, result
    assert result["obs_mismatches"] == 0, result
    assert result["reward_mismatches"] == 0, result
    assert result["termination_mismatches"] == 0, result
    assert result["beyond_rounding"] <= ROUNDING_SHARE * result["compared"], result
    if task == "HalfCheetah-v5":  # never unhealthy; the 1,000-step limit is not reached here
        assert result["terminations"] == 0 and result["truncations"] == 0
    else:  # random actions topple them: the health rules are exercised
        assert result["terminations"] >= 5, result


#: One reward weight changed: reward mismatches, the same observations and terminations.
REWARD_CONTROLS = [
    ("Hopper-v5", dict(ctrl_cost_weight=2e-3)),
    ("Walker2d-v5", dict(ctrl_cost_weight=2e-3)),
    ("HalfCheetah-v5", dict(forward_reward_weight=1.1)),
]
#: One health rule changed: termination mismatches, the same observations (HalfCheetah has none).
#: The angle rule, as random actions topple them forwards or backwards long before they sink
#: (their z stays above 1.18 and 0.94 here): a tighter z bound (0.8 for Hopper) would never bite.
TERMINATION_CONTROLS = [
    ("Hopper-v5", dict(healthy_angle_range=(-0.15, 0.15))),
    ("Walker2d-v5", dict(healthy_angle_range=(-0.8, 0.8))),
]


@pytest.mark.parametrize("task, kwargs", REWARD_CONTROLS)
def test_negative_control_another_reward_weight_is_caught(task, kwargs):
    result = compare(task, lambda: gymnasium.make(task, **kwargs))
    assert result["reward_mismatches"] > 0.5 * result["compared"], result
    assert result["obs_mismatches"] == 0 and result["termination_mismatches"] == 0, result


@pytest.mark.parametrize("task, kwargs", TERMINATION_CONTROLS)
def test_negative_control_another_health_rule_is_caught(task, kwargs):
    result = compare(task, lambda: gymnasium.make(task, **kwargs))
    assert result["termination_mismatches"] > 0, result
    assert result["obs_mismatches"] == 0, result


@pytest.mark.parametrize("task", TASKS)
def test_envpools_task_parameters_are_gymnasiums(task):
    config = envpool_module().make_spec(task).config
    genv = gymnasium.make(task)
    genv.close()
    g = genv.unwrapped
    assert config.max_episode_steps == genv.spec.max_episode_steps == 1000
    assert config.frame_skip == g.frame_skip
    assert config.xml_file == g.fullpath.rsplit("/", 1)[-1]
    assert config.exclude_current_positions_from_observation == g._exclude_current_positions_from_observation
    assert config.forward_reward_weight == g._forward_reward_weight
    assert config.ctrl_cost_weight == g._ctrl_cost_weight
    assert config.reset_noise_scale == g._reset_noise_scale
    if task == "HalfCheetah-v5":
        return
    assert config.healthy_reward == g._healthy_reward
    assert config.terminate_when_unhealthy == g._terminate_when_unhealthy
    assert (config.healthy_angle_min, config.healthy_angle_max) == g._healthy_angle_range
    assert (config.velocity_min, config.velocity_max) == (-VELOCITY_CLIP[task], VELOCITY_CLIP[task])
    if task == "Hopper-v5":  # EnvPool has no upper z bound for Hopper: Gymnasium's is infinite
        assert (config.healthy_z_min, float("inf")) == g._healthy_z_range
        assert (config.healthy_state_min, config.healthy_state_max) == g._healthy_state_range
        assert (config.frame_skip, config.healthy_z_min, config.healthy_angle_max, config.ctrl_cost_weight,
                config.reset_noise_scale) == (4, 0.7, 0.2, 1e-3, 5e-3)
    else:
        assert (config.healthy_z_min, config.healthy_z_max) == g._healthy_z_range
