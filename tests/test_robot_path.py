"""beac-teleop on a LeRobot robot, with a fake `Robot` (no hardware here) and a scripted leader arm.

`FakeArm` is a real subclass of LeRobot's `Robot`, its config a registered `RobotConfig` choice
(``--robot.type=beac_fake_arm``): a tool point that moves towards the commanded position at most
``max_step`` per step, and a wrist force sensor that reads a spring force once the tool presses
into a wall at x = ``wall_x``. `ScriptedLeader` gives the follower's action names (as
so101_leader does for so101_follower) and no buttons: the control keys come from LeRobot's key
listener, replaced here by one that plays the script's key presses.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass

import numpy as np
import pytest
import torch
from fakes import PlaybackTeleoperator
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.policies.factory import make_policy, make_pre_post_processors
from lerobot.robots.config import RobotConfig
from lerobot.robots.robot import Robot
from lerobot.teleoperators.config import TeleoperatorConfig
from lerobot.utils.constants import ACTION, OBS_STATE
from test_teleop import ScriptedTeleop

from lerobot_beac.configuration_beac import BEACConfig
from lerobot_beac.dataset import RECORDING_INFO_PATH, VIDEO_BACKEND, load_episodes, recording_settings
from lerobot_beac.exploration_design import (
    check_table_path,
    design_exploration,
    load_exploration_table,
    save_exploration_table,
)
from lerobot_beac.processor_beac import check_exploration_matches
from lerobot_beac.recording import RecordingConfig, RecordingError
from lerobot_beac.robot_world import RobotWorld
from lerobot_beac.scripts import teleop as teleop_cli
from lerobot_beac.teleop import TeleopConfig, TeleopControls, TeleopError, record_teleop

AXES = ("x.pos", "y.pos", "z.pos")
FORCE_KEYS = ["wrist.fx", "wrist.fy", "wrist.fz"]


@RobotConfig.register_subclass("beac_fake_arm")
@dataclass
class FakeArmConfig(RobotConfig):
    max_step: float = 0.05  # m per step, as a robot's max_relative_target
    wall_x: float = 0.3  # m
    stiffness: float = 400.0  # N/m
    with_force_sensor: bool = True


class FakeArm(Robot):
    """A tool point with a wrist force sensor and a camera (which BEAC does not record)."""

    config_class = FakeArmConfig
    name = "beac_fake_arm"

    def __init__(self, config: FakeArmConfig):
        super().__init__(config)
        self.config, self.connected = config, False
        self.position = np.zeros(3)
        self.sent: list[dict] = []

    @property
    def observation_features(self) -> dict:
        force = dict.fromkeys(FORCE_KEYS, float) if self.config.with_force_sensor else {}
        return {**dict.fromkeys(AXES, float), **force, "front": (8, 8, 3)}

    @property
    def action_features(self) -> dict:
        return dict.fromkeys(AXES, float)

    @property
    def is_connected(self) -> bool:
        return self.connected

    @property
    def is_calibrated(self) -> bool:
        return True

    def connect(self, calibrate: bool = True) -> None:
        self.connected = True

    def calibrate(self) -> None:
        pass

    def configure(self) -> None:
        pass

    def get_observation(self) -> dict:
        assert self.connected, "get_observation on a robot that is not connected"
        press = max(0.0, self.position[0] - self.config.wall_x)
        observation = dict(zip(AXES, self.position.tolist(), strict=True))
        if self.config.with_force_sensor:
            observation.update(zip(FORCE_KEYS, [-self.config.stiffness * press, 0.0, 0.0], strict=True))
        return {**observation, "front": np.zeros((8, 8, 3), dtype=np.uint8)}

    def send_action(self, action: dict) -> dict:
        assert self.connected, "send_action on a robot that is not connected"
        target = np.array([action[name] for name in AXES])
        move = target - self.position
        self.position = self.position + np.clip(move, -self.config.max_step, self.config.max_step)
        self.sent.append(dict(action))
        return dict(zip(AXES, self.position.tolist(), strict=True))

    def disconnect(self) -> None:
        self.connected = False


@TeleoperatorConfig.register_subclass("beac_fake_leader")
@dataclass
class ScriptedLeaderConfig(TeleoperatorConfig):
    pass


class ScriptedLeader(PlaybackTeleoperator):
    """A leader arm playing a script of (position, keys pressed at that step), once; no buttons.

    ``ScriptedLeader.script`` is the script of the leaders the CLI makes from their config."""

    config_class = ScriptedLeaderConfig
    name = "beac_fake_leader"
    script: list = []
    action_features = dict.fromkeys(AXES, float)

    def __init__(self, config: ScriptedLeaderConfig | None = None, steps=None):
        super().__init__(config or ScriptedLeaderConfig(), ScriptedLeader.script if steps is None else steps)

    def get_action(self):
        assert self.i < len(self.steps), "the session read past the end of the leader's script"
        position, keys = self.steps[self.i]
        self.i += 1
        for key in keys:
            _KeyListener.dispatch(key)
        return dict(zip(AXES, map(float, position), strict=True))


class _KeyListener:
    """Stands in for LeRobot's `create_key_listener`: the leader's script presses the keys."""

    dispatch = None

    def __init__(self, dispatch, controls_help=""):
        _KeyListener.dispatch = dispatch

    def stop(self):
        pass


@pytest.fixture(autouse=True)
def scripted_keys(monkeypatch):
    monkeypatch.setattr("lerobot.utils.keyboard_input.create_key_listener", _KeyListener)


@pytest.fixture
def cli_log(caplog, monkeypatch):
    """The CLI's log (LeRobot's init_logging would take the root logger's handlers from caplog)."""
    monkeypatch.setattr(teleop_cli, "init_logging", lambda: None)
    caplog.set_level(logging.INFO)
    return caplog


HOME, WALL = (0.0, 0.0, 0.1), (0.4, 0.0, 0.1)
TABLE = [[0.05, 0.0, 0.1], [0.1, 0.0, 0.1], [0.15, 0.0, 0.1], [0.1, 0.05, 0.1]]


def _arm(tmp_path, **kwargs) -> FakeArm:
    return FakeArm(FakeArmConfig(calibration_dir=tmp_path / "calibration", **kwargs))


def _world(tmp_path, teleop=None, **kwargs) -> RobotWorld:
    teleop = teleop or ScriptedLeader()
    return RobotWorld(_arm(tmp_path), teleop.action_features, **{"force_keys": FORCE_KEYS, **kwargs})


def _episode(explore=5, push=6, end="s"):
    """A reset (the leader at home, then space), ``explore`` steps of the table, space, a push
    into the wall, and the end key."""
    reset = [(HOME, set()), (HOME, {"space"})]
    return (
        reset
        + [(HOME, set())] * explore
        + [(WALL, {"space"})]
        + [(WALL, set())] * (push - 1)
        + [(WALL, {end})]
    )


def _cfg(tmp_path, table=TABLE, **kwargs) -> TeleopConfig:
    rec = {"repo_id": "local/arm", "root": tmp_path / "arm", "num_episodes": 1, "exploration_table": table}
    return TeleopConfig(
        recording=RecordingConfig(**{**rec, **kwargs.pop("rec", {})}),
        realtime=False,
        operator="tester",
        **kwargs,
    )


def test_a_robot_session_records_the_robots_features_labels_and_table(tmp_path):
    cfg = _cfg(tmp_path, force_limit=100.0)
    steps = _episode(5, 9)
    summary = record_teleop(cfg, TeleopControls(ScriptedLeader(steps=steps)), world=_world(tmp_path, fps=30))
    root = cfg.recording.root
    dataset = LeRobotDataset("local/arm", root=root, video_backend=VIDEO_BACKEND)
    assert dataset.meta.robot_type == "beac_fake_arm" and dataset.fps == 30
    assert dataset.features[OBS_STATE]["names"] == [*AXES, *FORCE_KEYS]
    assert dataset.features[ACTION]["names"] == list(AXES)
    assert not [key for key in dataset.features if "image" in key]  # the camera is not recorded
    (episode,) = load_episodes(root, "local/arm")
    np.testing.assert_array_equal(episode["mode"], [0] * 5 + [1] * 9)
    np.testing.assert_allclose(episode["action"][:5], np.array(TABLE)[[0, 1, 2, 3, 0]])
    np.testing.assert_allclose(episode["action"][5:], np.tile(WALL, (9, 1)))
    # the kinematics: each frame's state is where the previous action took the tool
    np.testing.assert_allclose(episode["state"][1:4, 0], [0.05, 0.1, 0.15], atol=1e-6)
    assert episode["state"][-1, 0] > 0.3 and episode["state"][-1, 3] < 0  # pressing into the wall
    settings = recording_settings(dataset.features)
    assert settings["exploration"] == {"table": TABLE}
    assert settings["env_id"] == "lerobot_robot/beac_fake_arm" and settings["env_kwargs"] == {}
    info = json.loads((root / RECORDING_INFO_PATH).read_text())
    assert info["exploration"] == {"table": TABLE} and info["episodes"][0]["success"] is True
    assert info["episodes"][0]["switch_step"] == 5 and info["episodes"][0]["max_force"] > 0
    assert "1 episodes, 1 successes, 0 emergency stops, 1 saved" in str(summary)


def test_lerobot_trains_beac_on_the_robots_dataset_with_its_table_only(tmp_path):
    cfg = _cfg(tmp_path, rec={"num_episodes": 2})
    steps = _episode(4, 5) + _episode(3, 6)
    record_teleop(cfg, TeleopControls(ScriptedLeader(steps=steps)), world=_world(tmp_path))
    dataset = LeRobotDataset("local/arm", root=cfg.recording.root, video_backend=VIDEO_BACKEND)

    def pipeline(**kwargs):
        policy_cfg = BEACConfig(device="cpu", push_to_hub=False, k=2, **kwargs)
        policy = make_policy(policy_cfg, ds_meta=dataset.meta)
        return policy, make_pre_post_processors(policy_cfg, dataset_stats=dataset.meta.stats)[0]

    for other in ({}, {"exploration_table": [row[::-1] for row in TABLE]}):
        with pytest.raises(ValueError, match="recorded with an exploration table of 4 actions of 3 values"):
            pipeline(**other)
    policy, preprocessor = pipeline(exploration_table=TABLE)
    assert policy.config.obs_dim == 6 and policy.config.action_dim == 3
    batch = preprocessor(torch.utils.data.default_collate([dataset[i] for i in range(len(dataset))]))
    optimizer = torch.optim.Adam(policy.parameters(), lr=1e-2)
    losses = []
    for _ in range(15):
        loss, parts = policy.forward(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert np.isfinite(losses).all() and losses[-1] < losses[0]
    assert {"loss_action", "loss_mode", "loss_future", "loss_past"} <= set(parts)


def _tree(path):
    return {p: p.read_bytes() for p in path.rglob("*") if p.is_file()} if path.exists() else None


def test_bad_robot_and_option_combinations_fail_clearly_and_write_nothing(tmp_path):
    keyboard = ScriptedTeleop([((0, 0, 0), set())])  # delta_x/y/z, which this arm does not take
    with pytest.raises(TeleopError, match=r"x\.pos.*would have no value.*so101_leader"):
        RobotWorld(_arm(tmp_path), keyboard.action_features)
    with pytest.raises(TeleopError, match=r"force keys \['wrist.torque'\] are not scalar observations"):
        _world(tmp_path, force_keys=["wrist.torque"])
    cases = [
        (_cfg(tmp_path, force_limit=30.0), {"force_keys": ()}, "needs a wrist force reading"),
        (_cfg(tmp_path, table=None), {}, "exploration policy is an explicit action table"),
        (_cfg(tmp_path, table=[[0.1, 0.2]] * 3), {}, r"shape \(n, 3\), got \(3, 2\)"),
    ]
    for cfg, world_kwargs, message in cases:
        world = _world(tmp_path, **world_kwargs)
        with pytest.raises(TeleopError, match=message):
            record_teleop(cfg, TeleopControls(ScriptedLeader(steps=_episode())), world=world)
        assert not cfg.recording.root.exists() and not world.robot.sent
    # a resume on a robot whose observations are not the dataset's
    cfg = _cfg(tmp_path)
    record_teleop(cfg, TeleopControls(ScriptedLeader(steps=_episode())), world=_world(tmp_path))
    before = _tree(cfg.recording.root)
    other = RobotWorld(_arm(tmp_path, with_force_sensor=False), ScriptedLeader.action_features)
    resume = _cfg(tmp_path, rec={"resume": True, "num_episodes": 1})
    with pytest.raises(
        RecordingError, match=r"not those this recording makes \('observation.state' of shape \(6,\)"
    ):
        record_teleop(resume, TeleopControls(ScriptedLeader(steps=_episode())), world=other)
    assert _tree(cfg.recording.root) == before


@pytest.mark.parametrize(
    "args, message",
    [
        (
            ["--robot.type=beac_fake_arm", "--show-object"],
            "--show-object: the sim's options, not for a robot",
        ),
        (["--robot-force-keys=a,b,c"], "--robot-force-keys: only for a LeRobot robot"),
        (["--design-exploration=t.json"], "designs a robot's exploration table: give --robot.type"),
        (["--robot.type=beac_fake_arm", "--design-exploration=t.json", "--resume"], "--resume: not with"),
        (["--robot.type=beac_fake_arm"], "--repo-id and --root required"),
        (
            ["--robot.type=beac_fake_arm", "--teleop.type=beac_fake_leader", "--repo-id=local/arm"],
            "--root required",
        ),
    ],
)
def test_the_cli_refuses_options_that_do_not_go_together(tmp_path, cli_log, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    assert teleop_cli.main(args) == 2
    assert message in cli_log.text and not list(tmp_path.iterdir())


def test_design_the_table_by_demonstrating_it_then_record_and_train_with_it(tmp_path, cli_log, monkeypatch):
    path = tmp_path / "tables" / "arm.json"
    devices = [
        "--robot.type=beac_fake_arm",
        f"--robot.calibration_dir={tmp_path / 'calibration'}",
        "--teleop.type=beac_fake_leader",
        "--robot-force-keys=" + ",".join(FORCE_KEYS),
    ]
    # a pass discarded (r) and redone; the second one, ended with s, is the table
    first = [(HOME, {"space"}), ((0.1, 0, 0.1), set()), ((0.2, 0, 0.1), {"r"})]
    moves = [(0.05, 0.0, 0.1), (0.1, 0.0, 0.12), (0.1, 0.05, 0.12), (0.05, 0.05, 0.1)]
    second = [(HOME, set()), (HOME, {"space"})] + [(m, set()) for m in moves] + [(HOME, {"s"})]
    monkeypatch.setattr(ScriptedLeader, "script", first + second)
    assert teleop_cli.main([*devices, f"--design-exploration={path}"]) == 0
    assert load_exploration_table(path) == [list(m) for m in moves]
    assert path.read_text().count("\n") == len(moves) + 2  # one action a line
    assert f'--policy.exploration_table="$(cat {path})"' in cli_log.text
    with pytest.raises(TeleopError, match="exists: choose another --design-exploration path"):
        check_table_path(path)
    # recording with it, through the CLI: the table drives the exploration and is kept
    monkeypatch.setattr(ScriptedLeader, "script", _episode(4, 3))
    root = tmp_path / "arm"
    record = [
        *devices,
        f"--exploration-table={path}",
        "--repo-id=local/arm",
        f"--root={root}",
        "--num-episodes=1",
    ]
    assert teleop_cli.main([*record, "--force-limit=100"]) == 0
    (episode,) = load_episodes(root, "local/arm")
    np.testing.assert_allclose(episode["action"][:4], moves, atol=1e-7)
    dataset = LeRobotDataset("local/arm", root=root, video_backend=VIDEO_BACKEND)
    assert recording_settings(dataset.features)["exploration"] == {"table": load_exploration_table(path)}
    # the table trains: lerobot-train's --policy.exploration_table is parsed from the file's text
    import draccus

    @dataclass
    class Args:
        exploration_table: list[list[float]] | None = None

    parsed = draccus.parse(Args, args=[f"--exploration_table={path.read_text()}"]).exploration_table
    check_exploration_matches(BEACConfig(exploration_table=parsed), dataset.features)  # no mismatch


def test_table_files_are_checked(tmp_path):
    bad = tmp_path / "bad.json"
    for text, message in [
        ("[[0.1, 0.2], [0.3]]", "one size"),
        ("{}", "not an exploration table"),
        ("[", "not an exploration table .Expecting value"),
    ]:
        bad.write_text(text)
        with pytest.raises(TeleopError, match=message):
            load_exploration_table(bad)
    with pytest.raises(TeleopError, match="No exploration table at .*design one with"):
        load_exploration_table(tmp_path / "missing.json")
    save_exploration_table(tmp_path / "t.json", np.float32([[0.1, -0.2]]))
    assert json.loads((tmp_path / "t.json").read_text()) == [[0.1, -0.2]]  # float32s, written short


def test_design_quit_writes_no_table(tmp_path):
    cfg = TeleopConfig(realtime=False)
    leader = ScriptedLeader(steps=[(HOME, {"space"}), (HOME, {"q"})])
    assert design_exploration(cfg, TeleopControls(leader), _world(tmp_path)) is None
    assert not leader.is_connected
