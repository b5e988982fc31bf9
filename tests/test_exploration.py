import gymnasium as gym
import numpy as np
import pytest
import torch

from gym_invisible_push import DEFAULT_LAYOUT, ENV_ID, WIDE_REGION, resolve_layout
from lerobot_beac.exploration import (
    ExplorationPolicy,
    ProbeExplorationConfig,
    SweepExplorationConfig,
    exploration_config,
    exploration_spec,
)


def test_action_table_shape_bounds_and_closed_cycle():
    policy = ExplorationPolicy()
    table = policy.action_table
    assert table.shape == (policy.cycle_length, 3) and table.dtype == np.float32
    assert np.linalg.norm(table, axis=1).max() <= policy.config.step_size + 1e-6
    np.testing.assert_allclose(table.sum(0), 0.0, atol=1e-5)  # the pattern returns to its start
    assert len(policy.segment_names) == policy.cycle_length
    assert set(policy.segment_names) == {"forward", "lift", "backward", "lower"}


def test_pattern_is_forward_and_backward_sweeps_over_lanes():
    cfg = SweepExplorationConfig()
    policy = ExplorationPolicy(cfg)
    path = np.cumsum(policy.action_table, axis=0)
    names = np.array(policy.segment_names)
    forward = path[names == "forward"]
    assert np.all(np.abs(forward[:, 2]) < 1e-6)  # forward sweeps at the start height
    assert np.all(path[names == "backward"][:, 2] == pytest.approx(cfg.lift_height))  # backward ones lifted
    lanes = np.unique(np.round(forward[:, 1], 4))
    np.testing.assert_allclose(lanes, np.arange(cfg.num_lanes) * cfg.lane_spacing, atol=1e-4)
    assert forward[:, 0].max() == pytest.approx(cfg.sweep_length, abs=1e-5)


def test_action_is_periodic_and_vectorised():
    policy = ExplorationPolicy()
    L = policy.cycle_length
    np.testing.assert_array_equal(policy.action(3), policy.action(3 + 2 * L))
    batch = policy.action(np.array([0, 5, L + 5]))
    assert batch.shape == (3, 3)
    np.testing.assert_array_equal(batch[1], batch[2])


def test_phase_advances_only_in_mode_zero():
    assert ExplorationPolicy.advance(4, 0) == 5
    assert ExplorationPolicy.advance(4, 1) == 4
    np.testing.assert_array_equal(ExplorationPolicy.advance(np.array([1, 2]), np.array([0, 1])), [2, 2])
    phases = ExplorationPolicy.advance(torch.tensor([1, 2]), torch.tensor([1, 0]))
    assert phases.tolist() == [1, 3]


def test_config_round_trip_and_validation():
    cfg = SweepExplorationConfig(num_lanes=4, lane_spacing=0.05)
    assert SweepExplorationConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="step_size"):
        SweepExplorationConfig(step_size=0.0)
    with pytest.raises(ValueError, match="num_lanes"):
        SweepExplorationConfig(num_lanes=0)
    with pytest.raises(ValueError, match="Unknown exploration parameters"):
        SweepExplorationConfig.from_dict({"sweep_lenght": 0.3})


@pytest.mark.parametrize("corner", [(-1, -1), (-1, 1), (1, -1), (1, 1), (0, 0)])
def test_one_cycle_touches_the_object_anywhere_in_its_region(env, corner):
    """The default sweeps cover the whole region the env samples the object from."""
    r = DEFAULT_LAYOUT.object_range
    xy = np.asarray(DEFAULT_LAYOUT.object_nominal_xy) + r * np.asarray(corner)
    env.reset(options={"object_xy": xy})
    policy = ExplorationPolicy()
    for phase in range(policy.cycle_length):
        obs, *_ = env.step(policy.action(phase))
        if np.linalg.norm(obs["agent_pos"][6:9]) > 5.0:
            assert policy.segment_names[phase] == "forward"
            return
    pytest.fail(f"no contact with an object at {xy} in one exploration cycle")


def test_wide_region_variant_pattern():
    """`WIDE_REGION`: 5 lanes covering Y in [0.60, 0.90], forward sweeps from clear of the
    nearest object to past the farthest, one cycle 268 steps."""
    layout = resolve_layout(WIDE_REGION["layout"])
    policy = ExplorationPolicy(SweepExplorationConfig.from_dict(WIDE_REGION["exploration"]))
    assert policy.cycle_length == 268
    path = layout.home_pos + np.cumsum(policy.action_table, axis=0)
    forward = path[np.array(policy.segment_names) == "forward"]
    lanes = np.unique(np.round(forward[:, 1], 4))
    low, high = (
        np.asarray(layout.object_nominal_xy) - layout.object_range,
        np.asarray(layout.object_nominal_xy) + layout.object_range,
    )
    # Every Y of the region is nearer a lane than the contact distance.
    ys = np.linspace(low[1], high[1], 301)
    assert np.abs(ys[:, None] - lanes[None]).min(1).max() < layout.contact_distance - 0.02
    assert layout.home_xy[0] < low[0] - layout.contact_distance  # the sweep starts clear of every object
    assert forward[:, 0].max() > high[0] + 0.06  # and ends past the farthest


@pytest.mark.parametrize("corner", [(-1, -1), (1, 1), (1, -1), (-1, 1)])
def test_wide_region_cycle_touches_the_object_anywhere_in_its_region(corner):
    env = gym.make(ENV_ID, **{k: WIDE_REGION[k] for k in ("layout", "max_episode_steps")})
    layout = env.unwrapped.layout
    xy = np.asarray(layout.object_nominal_xy) + (layout.object_range - 1e-3) * np.asarray(corner)
    env.reset(options={"object_xy": xy})
    policy = ExplorationPolicy(SweepExplorationConfig.from_dict(WIDE_REGION["exploration"]))
    try:
        for phase in range(policy.cycle_length):
            obs, *_ = env.step(policy.action(phase))
            if np.linalg.norm(obs["agent_pos"][6:9]) > 5.0:
                assert policy.segment_names[phase] == "forward"
                return
        pytest.fail(f"no contact with an object at {xy} in one exploration cycle")
    finally:
        env.close()


def test_probe_pattern_taps_both_sides_and_returns_to_its_start():
    cfg = ProbeExplorationConfig()
    policy = ExplorationPolicy(cfg)
    table = policy.action_table
    assert np.linalg.norm(table, axis=1).max() <= cfg.step_size + 1e-6
    np.testing.assert_allclose(table.sum(0), 0.0, atol=1e-6)  # back at the touch point after one cycle
    path = np.cumsum(table, axis=0)
    tap_ends = [
        path[i]
        for i in range(len(table) - 1)
        if policy.segment_names[i] == "tap" != policy.segment_names[i + 1]
    ]
    np.testing.assert_allclose(
        np.array(tap_ends)[:, :2],
        [[cfg.reach - cfg.backoff, cfg.offset], [cfg.reach - cfg.backoff, -cfg.offset]],
        atol=1e-6,
    )
    assert np.all(path[:, 2] == 0.0)  # in the plane of the sweep's forward pass


def test_exploration_specs_and_own_mode_phases():
    assert exploration_spec({"type": "probe"}) == {"type": "probe", **ProbeExplorationConfig().to_dict()}
    assert exploration_spec({"type": "sweep", "num_lanes": 4})["num_lanes"] == 4
    with pytest.raises(ValueError, match="with a 'type' among"):
        exploration_config({"kind": "probe"})
    with pytest.raises(ValueError, match="Unknown probe parameters"):
        exploration_config({"type": "probe", "depth": 0.1})
    with pytest.raises(ValueError, match="backoff must be positive"):
        ProbeExplorationConfig(backoff=0.0)
    assert (
        ExplorationPolicy.advance(4, 2, own_mode=2) == 5 and ExplorationPolicy.advance(4, 0, own_mode=2) == 4
    )
    table = ExplorationPolicy.for_spec(4, {"type": "probe"})
    assert table.shape == (ExplorationPolicy(ProbeExplorationConfig()).cycle_length, 4) and np.all(
        table[:, 3] == 0
    )
