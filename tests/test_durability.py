"""A recording killed hard (SIGKILL, power loss, OOM) loses at most the episode in progress.

Each test runs beac-record (its `main`) in a subprocess and kills it at a chosen point: in the
middle of an episode, or inside LeRobot's `save_episode` (the adversarial points, where a file is
half-written), or with LeRobot's own buffering (the datasets older versions left). Then the
dataset must open, or `--resume` must repair it, say in one line what it dropped, and complete it
so that it equals an uninterrupted recording (seeds, lengths, labels, states).
"""

import json
import logging
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from conftest import REPO_ID
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_beac.dataset import RECORDING_INFO_PATH, VIDEO_BACKEND, episode_seeds, load_episodes
from lerobot_beac.recording import RecordingInfo
from lerobot_beac.scripts import record as record_cli

# Runs beac-record's main with `PATCH` applied first; PATCH may kill the process where it likes.
_RUNNER = """
import os, sys, time
from lerobot_beac import recording
from lerobot_beac.scripts import record
{patch}
sys.exit(record.main(sys.argv[1:]))
"""

# Blocks the attempt with seed 3 after 10 frames, and says so on stdout (the test then kills).
MID_EPISODE = """
run = recording.run_episode
def run_episode(env, demonstrator, seed=None, on_step=None):
    count = [0]
    def step(obs, action, mode):
        on_step(obs, action, mode)
        count[0] += 1
        if seed == 3 and count[0] == 10:
            print("mid-episode", flush=True)
            time.sleep(600)
    return run(env, demonstrator, seed=seed, on_step=step)
recording.run_episode = run_episode
"""

# Dies inside LeRobot's save_episode of the third episode (index 2): before its metadata is
# saved (its data file half-written), or right after LeRobot rewrote info.json and stats.json.
INSIDE_SAVE = """
from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata
save = LeRobotDatasetMetadata.save_episode
def save_episode(self, episode_index, *args, **kwargs):
    if episode_index == 2 and {before}:
        os._exit(9)
    save(self, episode_index, *args, **kwargs)
    if episode_index == 2:
        os._exit(9)
LeRobotDatasetMetadata.save_episode = save_episode
"""


def _args(root, num_episodes, *extra):
    return [
        "--repo-id",
        REPO_ID,
        "--root",
        str(root),
        "--num-episodes",
        str(num_episodes),
        "--no-progress",
        *extra,
    ]


def _record(root, num_episodes, *extra, patch="", **kwargs):
    return subprocess.Popen(
        [sys.executable, "-c", _RUNNER.format(patch=patch), *_args(root, num_episodes, *extra)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kwargs,
    )


def _run(root, num_episodes, *extra, patch=""):
    proc = _record(root, num_episodes, *extra, patch=patch)
    out, err = proc.communicate(timeout=120)
    return proc.returncode, err


def _main(caplog, root, num_episodes, *extra):
    """beac-record in this process (faster than a subprocess): its exit code and log lines."""
    caplog.clear()
    with caplog.at_level(logging.INFO), pytest.MonkeyPatch.context() as patch:
        patch.setattr(record_cli, "init_logging", lambda: None)  # it would replace caplog's handler
        code = record_cli.main(_args(root, num_episodes, *extra))
    return code, [(r.levelname, r.getMessage()) for r in caplog.records]


def _open(root):
    return LeRobotDataset(REPO_ID, root=root, video_backend=VIDEO_BACKEND)


def _assert_equals_uninterrupted(root, reference, n):
    """The first ``n`` episodes of the session's uninterrupted 6-episode recording (seeds 0-5)."""
    dataset = _open(root)
    assert dataset.num_episodes == n
    assert episode_seeds(dataset) == list(range(n))
    info = RecordingInfo.load(root)
    assert [e["seed"] for e in info.episodes] == list(range(n)) and info.attempts == n
    assert [e["episode_index"] for e in info.episodes] == list(range(n))
    expected = RecordingInfo.load(reference).episodes[:n]
    assert [(e["frames"], e["switch_step"]) for e in info.episodes] == [
        (e["frames"], e["switch_step"]) for e in expected
    ]
    assert [int(ep["length"]) for ep in dataset.meta.episodes] == [e["frames"] for e in expected]
    for a, b in zip(load_episodes(root, REPO_ID), load_episodes(reference, REPO_ID)[:n], strict=True):
        for key in ("state", "action", "mode", "index"):
            np.testing.assert_array_equal(a[key], b[key])
    return dataset


def test_sigkill_mid_episode_keeps_every_saved_episode_and_resumes(recorded_dataset, tmp_path, caplog):
    reference, _ = recorded_dataset
    root = tmp_path / "killed"
    proc = _record(root, 5, patch=MID_EPISODE)
    deadline = time.time() + 120
    line = ""
    while "mid-episode" not in line and time.time() < deadline and proc.poll() is None:
        line = proc.stdout.readline()
    assert "mid-episode" in line, proc.stderr.read()
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)

    # Every episode saved before the kill is there, readable as it is, and described.
    dataset = _open(root)
    assert dataset.num_episodes == 3 and episode_seeds(dataset) == [0, 1, 2]
    assert len(dataset[len(dataset) - 1]) > 0
    assert [e["seed"] for e in RecordingInfo.load(root).episodes] == [0, 1, 2]

    code, log = _main(caplog, root, 5, "--resume")
    assert code == 0, log
    assert any(message.startswith("Recorded 2 episodes") for _, message in log), log
    assert not [message for level, message in log if level in ("WARNING", "ERROR")], log
    _assert_equals_uninterrupted(root, reference, 5)
    assert not list(tmp_path.glob("killed.damaged-*")), "nothing needed a repair"


@pytest.mark.parametrize("before", [True, False], ids=["before_its_metadata", "after_info_json"])
def test_kill_inside_save_episode_is_repaired_on_resume(recorded_dataset, tmp_path, caplog, before):
    reference, _ = recorded_dataset
    root = tmp_path / "killed"
    code, err = _run(root, 4, patch=INSIDE_SAVE.format(before=before))
    assert code == 9, err

    # Without --resume: one line that names the problem and the fix, and nothing is written.
    files = sorted((p, p.stat().st_size) for p in root.rglob("*"))
    code, log = _main(caplog, root, 4)
    errors = [message for level, message in log if level == "ERROR"]
    assert code == 2 and len(errors) == 1 and "\n" not in errors[0], log
    assert "killed" in errors[0] and "--resume" in errors[0], errors
    assert sorted((p, p.stat().st_size) for p in root.rglob("*")) == files

    code, log = _main(caplog, root, 4, "--resume")
    assert code == 0, log
    repaired = [message for _, message in log if message.startswith("Repaired")]
    assert len(repaired) == 1 and "kept its 2 complete episodes" in repaired[0], log
    backups = list(tmp_path.glob("killed.damaged-*"))
    assert len(backups) == 1 and str(backups[0]) in repaired[0]
    assert list(backups[0].rglob("*.parquet")), "the files taken out of the dataset are kept"
    _assert_equals_uninterrupted(root, reference, 4)


def test_dataset_left_by_lerobots_buffering_is_repaired(recorded_dataset, tmp_path, caplog):
    """What beac-record before durable recording left: session 1 finalized 2 episodes, session 2
    (LeRobot's writers open until finalize) was killed after saving 2 more."""
    reference, _ = recorded_dataset
    root = tmp_path / "killed"
    assert _main(caplog, root, 2)[0] == 0
    # LeRobot's own writer behaviour: no per-episode durability, killed after its 4th episode.
    buffering = """
try:
    from lerobot_beac import durable
    durable.commit_episode = lambda dataset: None
    durable.make_durable = lambda dataset: None
except ImportError:  # before durable recording
    pass
""" + INSIDE_SAVE.format(before=False).replace("episode_index == 2", "episode_index == 3")
    code, err = _run(root, 6, "--resume", patch=textwrap.dedent(buffering))
    assert code == 9, err
    with pytest.raises(Exception):  # noqa: B017  (pyarrow's error, wrapped by datasets)
        _open(root)
    assert json.loads((root / "meta/info.json").read_text())["total_episodes"] == 4
    assert (root / RECORDING_INFO_PATH).exists()

    code, log = _main(caplog, root, 5, "--resume")
    assert code == 0, log
    repaired = [message for _, message in log if message.startswith("Repaired")]
    assert len(repaired) == 1 and "kept its 2 complete episodes" in repaired[0], log
    assert "dropped the 2 episode(s)" in repaired[0], repaired
    _assert_equals_uninterrupted(root, reference, 5)


def test_kill_between_saving_an_episode_and_the_sidecar(recorded_dataset, tmp_path, caplog):
    """The episode is durable, the sidecar does not list it yet: resume adds it from its frames."""
    reference, _ = recorded_dataset
    root = tmp_path / "killed"
    after_commit = """
from lerobot_beac import durable
commit = durable.commit_episode
def commit_episode(dataset):
    commit(dataset)
    if dataset.meta.total_episodes == 3:
        os._exit(9)
durable.commit_episode = commit_episode
"""
    code, err = _run(root, 4, patch=after_commit)
    assert code == 9, err
    assert _open(root).num_episodes == 3 and len(RecordingInfo.load(root).episodes) == 2

    code, log = _main(caplog, root, 4, "--resume")
    assert code == 0, log
    assert any("added the 1 episode(s) saved just before the kill" in message for _, message in log), log
    _assert_equals_uninterrupted(root, reference, 4)
