"""beac-teleop as a person uses it: the real window under Xvfb, real key events (xdotool) read by
LeRobot's keyboard_ee teleoperator (pynput), the real CLI; then the dataset and its labels.

Needs Xvfb, xdotool and Mesa's GL libraries (`.ci/run` installs them); skipped without them.
``BEAC_TELEOP_SCREENSHOT=<path>`` also keeps the window's screenshot there (docs/figures/teleop.png).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from lerobot_beac.dataset import RECORDING_INFO_PATH, load_episodes
from lerobot_beac.exploration import ExplorationPolicy

pytestmark = pytest.mark.skipif(
    not (shutil.which("Xvfb") and shutil.which("xdotool")),
    reason="needs Xvfb and xdotool (.ci/run installs them)",
)
STEP = 0.015  # beac-teleop's default --step


@pytest.fixture
def display():
    read, write = os.pipe()
    server = subprocess.Popen(
        ["Xvfb", "-displayfd", str(write), "-screen", "0", "1024x768x24", "-nolisten", "tcp"],
        pass_fds=(write,),
    )
    os.close(write)
    with os.fdopen(read) as f:
        number = f.readline().strip()
    yield f":{number}"
    server.terminate()
    server.wait(timeout=10)


class Session:
    """A beac-teleop process, and a person at its keyboard."""

    def __init__(self, display: str, log: Path, *args: str):
        self.env = {**os.environ, "DISPLAY": display}
        self.log = log
        self.process = subprocess.Popen(
            [sys.executable, "-m", "lerobot_beac.scripts.teleop", *args],
            env=self.env,
            stdout=subprocess.DEVNULL,
            stderr=log.open("w"),
        )

    def wait_for(self, text: str, timeout: float = 120.0) -> None:
        deadline = time.monotonic() + timeout
        while text not in self.log.read_text():
            assert self.process.poll() is None, f"beac-teleop exited early:\n{self.log.read_text()}"
            assert time.monotonic() < deadline, f"no {text!r} in beac-teleop's log:\n{self.log.read_text()}"
            time.sleep(0.1)

    def xdotool(self, *args: str) -> str:
        return subprocess.run(
            ["xdotool", *args], env=self.env, check=True, capture_output=True, text=True
        ).stdout

    def hold(self, key: str, seconds: float) -> None:
        self.xdotool("keydown", key)
        time.sleep(seconds)
        self.xdotool("keyup", key)

    def screenshot(self, path: Path) -> np.ndarray:
        """The window's pixels (python-xlib, which pynput brings), saved as a PNG."""
        from PIL import Image
        from Xlib import X
        from Xlib import display as xdisplay

        window_id = int(self.xdotool("search", "--name", "MuJoCo").split()[0])
        connection = xdisplay.Display(self.env["DISPLAY"])
        window = connection.create_resource_object("window", window_id)
        geometry = window.get_geometry()
        raw = window.get_image(0, 0, geometry.width, geometry.height, X.ZPixmap, 0xFFFFFFFF)
        image = Image.frombytes("RGB", (geometry.width, geometry.height), raw.data, "raw", "BGRX")
        connection.close()
        image.save(path)
        return np.asarray(image)

    def finish(self, timeout: float = 60.0) -> str:
        rc = self.process.wait(timeout=timeout)
        log = self.log.read_text()
        assert rc == 0, log
        return log


def test_a_person_explores_takes_over_pushes_and_ends_then_demonstrates_without_switch(display, tmp_path):
    root = tmp_path / "human"
    common = [
        "--repo-id=local/human",
        f"--root={root}",
        "--num-episodes=1",
        "--keep-failures",
        "--operator=xdotool",
    ]

    # with switch: the exploration policy acts (with seed 0 it meets the object in its first
    # sweep), the person presses space, pushes on towards the viewer (down arrow), ends (s)
    session = Session(display, tmp_path / "switch.log", *common)
    session.wait_for("Episode 1 (seed 0)")
    time.sleep(0.5)
    exploring = session.screenshot(tmp_path / "exploring.png")  # pushing the object along its sweep
    time.sleep(0.5)  # about 25 frames of exploration in all
    session.xdotool("key", "space")
    time.sleep(0.3)
    session.xdotool("keydown", "Down")
    time.sleep(0.8)
    pixels = session.screenshot(tmp_path / "teleop.png")  # while pushing
    time.sleep(0.4)
    session.xdotool("keyup", "Down")
    session.xdotool("key", "s")
    log = session.finish()
    assert "with switch: 1 episodes" in log and "1 saved" in log

    # w/o switch, into the same dataset: the person drives from the first frame (right), ends
    session = Session(display, tmp_path / "no_switch.log", *common, "--resume", "--no-switch")
    session.wait_for("Episode 1 (seed 1)")
    session.hold("Right", 1.0)
    session.xdotool("key", "s")
    log = session.finish()
    assert "w/o switch: 1 episodes" in log

    switch, no_switch = load_episodes(root, "local/human")
    info = json.loads((root / RECORDING_INFO_PATH).read_text())
    first, second = info["episodes"]
    # episode 1: exploration frames (the table's actions), then the person's, one switch
    # how many frames a key held for a while gives depends on the loop rate the machine reached
    k = first["switch_step"]
    assert 5 <= k <= 60, k
    np.testing.assert_array_equal(switch["mode"], [0] * k + [1] * (len(switch["mode"]) - k))
    np.testing.assert_allclose(switch["action"][:k], ExplorationPolicy().action_table[:k])
    pushed = np.all(np.isclose(switch["action"][k:], [STEP, 0, 0], atol=1e-6), axis=1)  # down: +X
    assert pushed.sum() >= max(5, 0.5 * 1.2 * first["loop_hz"]), switch["action"][k:]  # Down held 1.2 s
    # episode 2: all the person's, moving right (+Y) while the key was held
    assert np.all(no_switch["mode"] == 1) and second["switch_step"] == 0 and second["with_switch"] is False
    moved = np.all(np.isclose(no_switch["action"], [0, STEP, 0], atol=1e-6), axis=1)
    assert moved.sum() >= max(5, 0.5 * 1.0 * second["loop_hz"]), no_switch["action"]  # Right held 1 s
    assert [a["teleop"] for a in info["teleop_attempts"]] == ["keyboard_ee", "keyboard_ee"]
    assert {e["operator"] for e in info["episodes"]} == {"xdotool"}
    # 25 Hz asked; measured 23-25 Hz here with a training study on both cores and this test at nice 19
    assert first["loop_hz"] > 10 and second["loop_hz"] > 10, (first["loop_hz"], second["loop_hz"])
    print(f"loop rate: {first['loop_hz']} Hz with switch, {second['loop_hz']} Hz w/o switch")

    # the window was drawn: the scene, in many colours, with the overlay; and it changed
    for image in (exploring, pixels):
        assert image.shape[0] >= 300 and image.shape[1] >= 300
        assert len(np.unique(image.reshape(-1, 3), axis=0)) > 500
    assert exploring.shape != pixels.shape or np.abs(exploring.astype(int) - pixels).mean() > 1
    if os.environ.get("BEAC_TELEOP_SCREENSHOT"):
        shutil.copy(tmp_path / "exploring.png", os.environ["BEAC_TELEOP_SCREENSHOT"])
