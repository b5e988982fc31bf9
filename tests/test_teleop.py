"""beac-teleop's recorder core, driven by a scripted LeRobot teleoperator (no display, no sleeping)."""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import pytest
from fakes import PlaybackTeleoperator
from lerobot.teleoperators.config import TeleoperatorConfig
from lerobot.teleoperators.utils import TeleopEvents

from lerobot_beac.dataset import RECORDING_INFO_PATH, load_episodes
from lerobot_beac.exploration import ExplorationPolicy
from lerobot_beac.recording import RecordingConfig, RecordingError, record_demonstrations
from lerobot_beac.teleop import TeleopConfig, TeleopControls, record_teleop


@TeleoperatorConfig.register_subclass("beac_scripted_test")
@dataclass
class ScriptedTeleopConfig(TeleoperatorConfig):
    pass


class ScriptedTeleop(PlaybackTeleoperator):
    """Plays back a list of steps: each (delta, events), events a set of TeleopEvents."""

    config_class = ScriptedTeleopConfig
    name = "beac_scripted_test"
    action_features = {"delta_x": float, "delta_y": float, "delta_z": float}

    def __init__(self, steps):
        super().__init__(ScriptedTeleopConfig(), steps)

    def _current(self):
        return self.steps[min(self.i, len(self.steps) - 1)]

    def get_action(self):
        delta = self._current()[0]
        return dict(zip(("delta_x", "delta_y", "delta_z"), map(float, delta), strict=True))

    def get_teleop_events(self):
        events = self._current()[1]
        self.i += 1
        return {event: event in events for event in TeleopEvents}


STILL, RIGHT = (0, 0, 0), (-1, 0, 0)  # keyboard_ee: right arrow is delta_x = -1; on screen: +Y
TAKE_OVER, END = {TeleopEvents.IS_INTERVENTION}, {TeleopEvents.SUCCESS}


def _cfg(tmp_path, **kwargs) -> TeleopConfig:
    rec = {"repo_id": "local/human", "root": tmp_path / "human", "num_episodes": 1, **kwargs.pop("rec", {})}
    return TeleopConfig(recording=RecordingConfig(**rec), realtime=False, operator="tester", **kwargs)


def _session(explore=5, push=10, events_at_end=END):
    return (
        [(STILL, set())] * explore
        + [(RIGHT, TAKE_OVER)]
        + [(RIGHT, set())] * (push - 1)
        + [(STILL, events_at_end)]
    )


def test_switch_session_records_labels_actions_and_metadata(tmp_path):
    cfg = _cfg(tmp_path, keep_failures=True, step=0.01)
    summary = record_teleop(cfg, TeleopControls(ScriptedTeleop(_session())))
    (episode,) = load_episodes(cfg.recording.root, "local/human")
    np.testing.assert_array_equal(episode["mode"], [0] * 5 + [1] * 10)
    table = ExplorationPolicy().action_table
    np.testing.assert_allclose(episode["action"][:5], table[:5])
    np.testing.assert_allclose(episode["action"][5:], np.tile([0, 0.01, 0], (10, 1)), atol=1e-7)
    info = json.loads((cfg.recording.root / RECORDING_INFO_PATH).read_text())
    (entry,) = info["episodes"]
    assert entry["seed"] == 0 and entry["switch_step"] == 5 and entry["demonstrator"] == "human"
    assert entry["operator"] == "tester" and entry["with_switch"] and entry["success"] is False
    (attempt,) = info["teleop_attempts"]
    assert (
        attempt["outcome"] == "saved"
        and attempt["frames"] == 15
        and attempt["teleop"] == "beac_scripted_test"
    )
    assert "1 episodes, 0 successes, 0 emergency stops, 1 saved" in str(summary)


def test_no_switch_labels_every_frame_1_and_ignores_exploration(tmp_path):
    cfg = _cfg(tmp_path, keep_failures=True, with_switch=False)
    steps = [(RIGHT, set())] * 4 + [(STILL, END)]
    record_teleop(cfg, TeleopControls(ScriptedTeleop(steps)))
    (episode,) = load_episodes(cfg.recording.root, "local/human")
    np.testing.assert_array_equal(episode["mode"], [1] * 4)
    np.testing.assert_allclose(episode["action"], np.tile([0, 0.015, 0], (4, 1)), atol=1e-7)
    info = json.loads((cfg.recording.root / RECORDING_INFO_PATH).read_text())
    assert info["episodes"][0]["switch_step"] == 0 and info["episodes"][0]["with_switch"] is False


def test_failures_are_dropped_unless_kept_and_discard_redoes_the_seed(tmp_path):
    # seed 0 ends without success (not kept: a failed seed), seed 1 is discarded and redone, then quit
    quit_ = [(STILL, {TeleopEvents.TERMINATE_EPISODE})]
    steps = _session(3, 2) + _session(2, 2, {TeleopEvents.RERECORD_EPISODE}) + quit_
    cfg = _cfg(tmp_path)
    summary = record_teleop(cfg, TeleopControls(ScriptedTeleop(steps)))
    assert [(a.seed, a.outcome) for a in summary.attempts] == [(0, "failed"), (1, "discarded"), (1, "quit")]
    info = json.loads((cfg.recording.root / RECORDING_INFO_PATH).read_text())
    assert info["failed_seeds"] == [0] and info["episodes"] == [] and info["attempts"] == 1
    assert [a["outcome"] for a in info["teleop_attempts"]] == ["failed"]


def test_emergency_stop_is_counted_and_not_saved(tmp_path):
    # the first exploration step's inertial force (about 1.4 N) is above this limit
    cfg = _cfg(tmp_path, force_limit=0.5, keep_failures=True)
    steps = [(STILL, set()), (STILL, {TeleopEvents.TERMINATE_EPISODE})]
    summary = record_teleop(cfg, TeleopControls(ScriptedTeleop(steps)))
    assert [a.outcome for a in summary.attempts] == ["emergency_stop", "quit"]
    assert summary.attempts[0].max_force > 0.5 and summary.attempts[0].frames == 1 and summary.episodes == 0
    assert "1 episodes, 0 successes, 1 emergency stops, 0 saved" in str(summary)
    info = json.loads((cfg.recording.root / RECORDING_INFO_PATH).read_text())
    assert [a["outcome"] for a in info["teleop_attempts"]] == ["emergency_stop"] and info["failed_seeds"] == [
        0
    ]


def test_human_episodes_join_a_scripted_dataset_with_the_same_settings_only(tmp_path):
    root = tmp_path / "mixed"
    record_demonstrations(RecordingConfig(repo_id="local/mixed", root=root, num_episodes=2), progress=False)
    before = {p: p.read_bytes() for p in root.rglob("*") if p.is_file()}
    other = _cfg(tmp_path, rec={"repo_id": "local/mixed", "root": root, "resume": True, "ft_noise_std": 0.5})
    with pytest.raises(RecordingError, match="ft_noise_std"):
        record_teleop(other, TeleopControls(ScriptedTeleop(_session())))
    assert {p: p.read_bytes() for p in root.rglob("*") if p.is_file()} == before  # nothing written
    same = _cfg(tmp_path, keep_failures=True, rec={"repo_id": "local/mixed", "root": root, "resume": True})
    record_teleop(same, TeleopControls(ScriptedTeleop(_session())))
    episodes = load_episodes(root, "local/mixed")
    assert len(episodes) == 3 and episodes[2]["mode"].tolist() == [0] * 5 + [1] * 10
    info = json.loads((root / RECORDING_INFO_PATH).read_text())
    assert [e["seed"] for e in info["episodes"]] == [0, 1, 2]  # the person continues the seeds
    assert "demonstrator" not in info["episodes"][0] and info["episodes"][2]["demonstrator"] == "human"
    # and beac-record goes on after them
    record_demonstrations(
        RecordingConfig(repo_id="local/mixed", root=root, num_episodes=4, resume=True), progress=False
    )
    assert len(load_episodes(root, "local/mixed")) == 4


_KILLED_SESSION = """
import sys
sys.path.insert(0, {tests!r})
from test_teleop import ScriptedTeleop, _cfg, _session
from lerobot_beac.teleop import TeleopControls, record_teleop
from pathlib import Path
steps = _session(3, 3) + _session(3, 3) + [((0, 0, 0), set())]  # two episodes, then a third that goes on
cfg = _cfg(Path({tmp!r}), keep_failures=True, rec={{"num_episodes": 3}})
cfg.realtime = True  # the third episode takes 8 s (200 steps at 25 Hz): killed in the middle
record_teleop(cfg, TeleopControls(ScriptedTeleop(steps)))
"""


def test_a_hard_kill_mid_episode_loses_only_that_episode(tmp_path):
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    script = _KILLED_SESSION.format(tests=str(Path(__file__).parent), tmp=str(tmp_path))
    process = subprocess.Popen([sys.executable, "-c", script], stderr=subprocess.PIPE, text=True)
    sidecar = tmp_path / "human" / RECORDING_INFO_PATH
    deadline = time.monotonic() + 120
    while not (sidecar.exists() and len(json.loads(sidecar.read_text())["episodes"]) == 2):
        assert process.poll() is None, process.stderr.read()
        assert time.monotonic() < deadline
        time.sleep(0.05)
    time.sleep(1.0)  # well into the third episode
    process.send_signal(signal.SIGKILL)
    process.wait()
    assert len(load_episodes(tmp_path / "human", "local/human")) == 2  # readable as it is
    cfg = _cfg(tmp_path, keep_failures=True, rec={"resume": True})
    record_teleop(cfg, TeleopControls(ScriptedTeleop(_session(2, 2))))
    episodes = load_episodes(tmp_path / "human", "local/human")
    info = json.loads(sidecar.read_text())
    assert len(episodes) == 3 and [e["seed"] for e in info["episodes"]] == [0, 1, 2]
    assert episodes[2]["mode"].tolist() == [0, 0, 1, 1]


def test_a_teleoperator_that_cannot_start_or_no_display_writes_nothing(tmp_path, monkeypatch):
    from lerobot_beac.teleop import SimWorld, TeleopError
    from lerobot_beac.teleop_window import TeleopWindow

    class Unplugged(ScriptedTeleop):
        def connect(self, calibrate=True):
            raise ImportError("'pygame' is required but not installed")

    cfg = _cfg(tmp_path)
    with pytest.raises(TeleopError, match="cannot start: 'pygame' is required"):
        record_teleop(cfg, TeleopControls(Unplugged(_session())))
    assert not cfg.recording.root.exists()
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    world = SimWorld({})
    with pytest.raises(TeleopError, match="No display"):
        TeleopWindow(world)
    world.close()
