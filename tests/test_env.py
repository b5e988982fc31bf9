import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import gym_invisible_push
from gym_invisible_push import ENV_ID, MAX_EPISODE_STEPS, InvisiblePushEnv

LAYOUT = gym_invisible_push.DEFAULT_LAYOUT


def test_spaces_and_dtypes(env):
    obs_space, act_space = env.observation_space, env.action_space
    assert set(obs_space.spaces) == {"agent_pos"}
    assert obs_space["agent_pos"].shape == (12,) and obs_space["agent_pos"].dtype == np.float32
    assert act_space.shape == (3,) and act_space.dtype == np.float32
    np.testing.assert_allclose(act_space.high, 0.03)
    obs, info = env.reset(seed=0)
    assert obs["agent_pos"].dtype == np.float32 and obs_space.contains(obs)
    assert set(info) == {"is_success", "object_goal_distance", "object_pos"}
    obs, reward, terminated, truncated, info = env.step(np.zeros(3, dtype=np.float32))
    assert obs_space.contains(obs) and isinstance(reward, float)


def test_gymnasium_env_checker():
    env = InvisiblePushEnv(render_mode="rgb_array", width=64, height=64)
    check_env(env)
    env.close()


def test_reset_pose_and_tared_sensor(env):
    obs, _ = env.reset(seed=3)
    state = obs["agent_pos"]
    np.testing.assert_allclose(state[:3], LAYOUT.home_pos, atol=1e-3)
    np.testing.assert_allclose(state[3:], 0.0, atol=1e-3)  # at rest; force/torque tared


def test_object_position_is_sampled_around_nominal_and_not_observed(env):
    positions = []
    for seed in range(30):
        obs, info = env.reset(seed=seed)
        positions.append(info["object_pos"][:2])
    positions = np.array(positions)
    assert np.all(np.abs(positions - LAYOUT.object_nominal_xy) <= LAYOUT.object_range + 1e-9)
    assert positions.std(0).min() > 0.03  # really random


def test_observation_ignores_the_object_until_contact(env):
    """Before contact, moving the object changes nothing the policy sees."""
    actions = [np.array([0.02, 0.0, 0.0])] * 5 + [np.array([0.0, 0.02, 0.01])] * 5
    runs = []
    for object_xy in [(1.25, 0.80), (1.30, 0.66)]:  # both out of reach of these actions
        obs, _ = env.reset(seed=0, options={"object_xy": object_xy})
        states = [obs["agent_pos"]]
        for a in actions:
            obs, *_ = env.step(a)
            states.append(obs["agent_pos"])
        runs.append(np.array(states))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_contact_shows_clearly_on_the_wrist_sensor(env):
    obs, _ = env.reset(options={"object_xy": (1.15, LAYOUT.home_xy[1])})  # in the first lane
    forces = []
    for _ in range(10):
        obs, *_ = env.step(np.array([0.02, 0.0, 0.0]))
        forces.append(np.linalg.norm(obs["agent_pos"][6:9]))
    forces = np.array(forces)
    assert forces[0] < 2.0  # accelerating the 0.1 kg tool from rest
    assert forces[1:3].max() < 0.5  # moving in free space
    assert forces[-4:].min() > 5.0  # pushing the 2 kg cylinder


def test_determinism_for_a_seed(env):
    rng = np.random.default_rng(0)
    actions = rng.uniform(-0.03, 0.03, size=(40, 3))

    def rollout(seed):
        obs, info = env.reset(seed=seed)
        out = [obs["agent_pos"]]
        for a in actions:
            obs, *_ = env.step(a)
            out.append(obs["agent_pos"])
        return np.array(out), info["object_pos"]

    a, obj_a = rollout(7)
    b, obj_b = rollout(7)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(obj_a, obj_b)
    _, obj_c = rollout(8)
    assert not np.allclose(obj_a, obj_c)


def test_sensor_noise_is_seeded():
    env = gym.make(ENV_ID, ft_noise_std=0.5)
    a = env.reset(seed=1)[0]["agent_pos"]
    b = env.reset(seed=1)[0]["agent_pos"]
    c = env.reset(seed=2)[0]["agent_pos"]
    np.testing.assert_array_equal(a, b)
    assert 0.05 < np.abs(a[6:]).mean() < 2.0 and not np.array_equal(a[6:], c[6:])
    np.testing.assert_array_equal(a[:6], c[:6])  # noise only on the force/torque channels
    env.close()


def test_success_terminates_the_episode(env):
    obs, info = env.reset(options={"object_xy": (LAYOUT.goal_xy[0] - 0.05, LAYOUT.goal_xy[1])})
    assert info["is_success"]
    obs, reward, terminated, truncated, info = env.step(np.zeros(3))
    assert terminated and not truncated and reward == 1.0 and info["is_success"]
    assert info["object_goal_distance"] < LAYOUT.success_threshold


def test_truncation_at_the_step_limit(env):
    env.reset(seed=0)
    for step in range(1, MAX_EPISODE_STEPS + 1):
        _, reward, terminated, truncated, info = env.step(np.zeros(3))
        assert not terminated and reward == 0.0 and not info["is_success"]
        assert truncated == (step == MAX_EPISODE_STEPS)


def test_actions_are_clipped_to_the_bound(env):
    obs, _ = env.reset(seed=0)
    obs2, *_ = env.step(np.array([0.0, 0.0, 1.0]))  # a 1 m request moves at most max_step
    for _ in range(5):
        obs2, *_ = env.step(np.zeros(3))
    assert obs2["agent_pos"][2] - obs["agent_pos"][2] == pytest.approx(0.03, abs=2e-3)


def test_headless_rgb_render():
    env = gym.make(ENV_ID, render_mode="rgb_array", width=96, height=80)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (80, 96, 3) and frame.dtype == np.uint8 and frame.std() > 10
    env.close()


@pytest.mark.parametrize(
    "kwargs, message",
    [({"max_step": 0.0}, "max_step"), ({"ft_noise_std": -1.0}, "ft_noise_std")],
)
def test_bad_constructor_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        InvisiblePushEnv(**kwargs)


def test_bad_reset_and_step_arguments(env):
    with pytest.raises(ValueError, match="object_xy"):
        env.reset(options={"object_xy": (1.0, 2.0, 3.0)})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(4))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_is_refused_and_leaves_the_state_untouched(bad):
    """MuJoCo would accept a NaN target, warn, reset its state and go on with meaningless data."""
    first, then = np.array([0.01, -0.02, 0.005]), np.array([-0.02, 0.01, 0.0])
    reference = gym.make(ENV_ID)
    reference.reset(seed=0)
    reference.step(first)
    expected = reference.step(then)
    reference.close()

    env = gym.make(ENV_ID)
    env.reset(seed=0)
    env.step(first)
    data = env.unwrapped.data
    before = [data.time, data.qpos.copy(), data.qvel.copy(), data.mocap_pos.copy(), data.mocap_quat.copy()]
    with pytest.raises(ValueError, match=r"not finite.*\[0\.0, (nan|inf|-inf), 0\.0\]"):
        env.step([0.0, bad, 0.0])
    after = [data.time, data.qpos, data.qvel, data.mocap_pos, data.mocap_quat]
    for b, a in zip(before, after, strict=True):
        np.testing.assert_array_equal(a, b)
    obs, reward, terminated, truncated, info = env.step(then)
    np.testing.assert_array_equal(obs["agent_pos"], expected[0]["agent_pos"])
    assert (reward, terminated, truncated) == expected[1:4]
    np.testing.assert_array_equal(info["object_pos"], expected[4]["object_pos"])
    env.close()


# ------------------------------------------------------------------ layout overrides (task variants)
WIDE = gym_invisible_push.WIDE_REGION


def test_layout_as_a_dict_of_json_overrides():
    """A dict of TaskLayout fields in JSON values (lists for pairs), as gym.make, LeRobot's
    --env.layout and a recording's env_kwargs pass it."""
    env = gym.make(ENV_ID, layout=WIDE["layout"], max_episode_steps=WIDE["max_episode_steps"])
    layout = env.unwrapped.layout
    assert isinstance(layout, gym_invisible_push.TaskLayout)
    assert layout.object_range == 0.15 and layout.home_xy == (0.975, 0.75 - 2 * 0.2 / 3)
    assert isinstance(layout.home_xy, tuple) and layout.goal_xy == LAYOUT.goal_xy  # the rest is the default's
    assert env.spec.max_episode_steps == 400
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(obs["agent_pos"][:3], layout.home_pos, atol=1e-3)
    positions = np.array([env.reset(seed=seed)[1]["object_pos"][:2] for seed in range(40)])
    offsets = np.abs(positions - LAYOUT.object_nominal_xy)
    assert offsets.max() <= 0.15 + 1e-9 and offsets.max() > LAYOUT.object_range  # the wider region
    env.close()


def test_layout_overrides_round_trip_and_defaults():
    resolve = gym_invisible_push.resolve_layout
    assert resolve(None) is LAYOUT and resolve(LAYOUT) is LAYOUT and resolve({}) == LAYOUT
    wide = resolve(WIDE["layout"])
    assert wide.overrides() == WIDE["layout"] and resolve(wide.overrides()) == wide
    assert LAYOUT.overrides() == {}
    assert resolve({"object_range": 0.1}) == LAYOUT  # an override at the default value changes nothing
    assert resolve({"goal_xy": (1.1, 1.0), "object_mass": 3}).goal_xy == (1.1, 1.0)


@pytest.mark.parametrize(
    "overrides, message",
    [
        (
            {"object_rnage": 0.15},
            r"Unknown TaskLayout fields \['object_rnage'\]; the allowed fields are \[.*'object_range'.*'home_xy'\]",
        ),
        ({"home_xy": [0.975]}, r"TaskLayout.home_xy must be a pair of finite numbers"),
        ({"home_xy": "0.9, 0.6"}, r"TaskLayout.home_xy must be a pair"),
        ({"object_range": "0.15"}, r"TaskLayout.object_range must be a finite number"),
        ({"object_range": float("nan")}, r"TaskLayout.object_range must be a finite number"),
        ({"object_range": True}, r"TaskLayout.object_range must be a finite number"),
        ([["object_range", 0.15]], r"must be a dict of TaskLayout fields"),
    ],
)
def test_bad_layout_overrides(overrides, message):
    with pytest.raises(ValueError, match=message):
        InvisiblePushEnv(layout=overrides)
