"""beac-record datasets edited with LeRobot's own dataset tools (`lerobot-edit-dataset`).

The tools rewrite meta/ and carry only LeRobot's files, so `meta/beac_recording.json` does not
survive them; the per-frame env seed and the recording settings kept with its feature do.
delete_episodes goes through the real command line, on a recording of five episodes; split and
merge through the functions the command line calls.
"""

import json
import logging
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import tree_digest
from lerobot.datasets.dataset_tools import delete_episodes, merge_datasets, split_dataset
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.utils.constants import OBS_STATE
from lerobot.utils.feature_utils import dataset_to_policy_features

from lerobot_beac import recording
from lerobot_beac.dataset import (
    RECORDING_INFO_PATH,
    SEED_KEY,
    VIDEO_BACKEND,
    episode_seeds,
    invisible_push_features,
)
from lerobot_beac.recording import RecordingConfig, RecordingError, RecordingInfo, record_demonstrations
from lerobot_beac.replay import replay_dataset

REPO_ID = "local/beac_tools_test"
EDIT_DATASET = Path(sys.executable).with_name("lerobot-edit-dataset")


def _edit(*args):
    """Run lerobot-edit-dataset; its output only matters when it fails."""
    done = subprocess.run(
        [str(EDIT_DATASET), *args], capture_output=True, text=True, env={**os.environ, "HF_HUB_OFFLINE": "1"}
    )
    assert done.returncode == 0, done.stderr[-3000:]


def _seeds(episodes):
    return [int(ep["seed"]) for ep in episodes]


def _frame_seeds(root):
    return episode_seeds(LeRobotDataset(REPO_ID, root=root, video_backend=VIDEO_BACKEND))


def _resume(root, num_episodes, **kwargs):
    return record_demonstrations(
        RecordingConfig(repo_id=REPO_ID, root=root, num_episodes=num_episodes, resume=True, **kwargs),
        progress=False,
    )


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Five demonstrations, seeds 0-4, and their replay (keyed by seed) as the reference."""
    root = tmp_path_factory.mktemp("tools") / "demos"
    record_demonstrations(RecordingConfig(repo_id=REPO_ID, root=root, num_episodes=5), progress=False)
    return root, {int(ep["seed"]): ep for ep in replay_dataset(root, REPO_ID)}


@pytest.fixture(scope="module")
def deleted(recorded, tmp_path_factory):
    """`lerobot-edit-dataset ... delete_episodes [0, 1, 2]` of the recording: seeds 3 and 4 remain."""
    root = tmp_path_factory.mktemp("tools") / "deleted"
    _edit(
        f"--repo_id={REPO_ID}",
        f"--root={recorded[0]}",
        f"--new_repo_id={REPO_ID}_deleted",
        f"--new_root={root}",
        "--operation.type=delete_episodes",
        "--operation.episode_indices=[0, 1, 2]",
    )
    return root


def _assert_replays_exactly(episodes, reference):
    """Every episode is the reference episode of the same seed, frame for frame, hidden object included."""
    for ep in episodes:
        ref = reference[int(ep["seed"])]
        for key in ("state", "action", "mode", "object_xy"):
            np.testing.assert_array_equal(ep[key], ref[key])


def test_recordings_keep_seeds_and_settings_where_lerobot_copies_them(recorded):
    root, _ = recorded
    dataset = LeRobotDataset(REPO_ID, root=root, video_backend=VIDEO_BACKEND)
    info = RecordingInfo.load(root)
    feature = dataset.features[SEED_KEY]
    assert feature["dtype"] == "int64" and tuple(feature["shape"]) == (1,)
    assert feature["info"]["beac_recording"] == json.loads(json.dumps(info.settings()))
    seeds = np.asarray(dataset.hf_dataset.with_format("numpy")[:][SEED_KEY]).reshape(-1)
    episodes = dataset.meta.episodes
    for meta, ep in zip(info.episodes, episodes, strict=True):
        assert set(seeds[ep["dataset_from_index"] : ep["dataset_to_index"]]) == {meta["seed"]}
    # Not an input of any policy: LeRobot makes policy features of observation.* and action only.
    assert SEED_KEY not in dataset_to_policy_features(dataset.meta.features)


def test_delete_episodes_keeps_the_exact_replay(recorded, deleted, caplog):
    assert not (deleted / RECORDING_INFO_PATH).exists()  # what LeRobot's tools do
    with caplog.at_level(logging.WARNING, logger=recording.__name__):
        episodes = replay_dataset(deleted, REPO_ID)
    assert _seeds(episodes) == [3, 4]
    _assert_replays_exactly(episodes, recorded[1])
    assert "derived from a beac-record dataset by a dataset tool" in caplog.text


def test_resume_of_a_derived_dataset_continues_after_its_largest_seed(recorded, deleted, tmp_path):
    root = tmp_path / "resumed"
    shutil.copytree(deleted, root)
    summary = _resume(root, 4)
    assert (summary.new_episodes, summary.episodes) == (2, 4)
    assert LeRobotDataset(REPO_ID, root=root, video_backend=VIDEO_BACKEND).num_episodes == 4
    episodes = replay_dataset(root, REPO_ID)  # every episode, old and new, replays from its frames' seed
    assert _seeds(episodes) == [3, 4, 5, 6]
    _assert_replays_exactly(episodes[:2], recorded[1])
    assert not (root / RECORDING_INFO_PATH).exists()  # it stays a dataset described by its frames

    # --seed is a lower bound for the next seed; it never goes back to a seed the dataset holds.
    _resume(root, 5, seed=100)
    assert _frame_seeds(root) == [3, 4, 5, 6, 100]
    _resume(root, 6, seed=0)
    assert _frame_seeds(root) == [3, 4, 5, 6, 100, 101]


def test_resume_of_a_derived_dataset_refuses_other_settings(deleted):
    before = tree_digest(deleted)
    with pytest.raises(RecordingError, match="env_kwargs: dataset has"):
        _resume(deleted, 4, ft_noise_std=0.1)
    assert tree_digest(deleted) == before


def test_split_and_merge_keep_the_exact_replay(recorded, tmp_path):
    """`split` and `merge` through the functions lerobot-edit-dataset calls (a subprocess costs
    several seconds of imports; delete_episodes above goes through the command line)."""
    root, reference = recorded
    source = LeRobotDataset(REPO_ID, root=root, video_backend=VIDEO_BACKEND)
    parts = split_dataset(source, {"a": [0, 1], "b": [2, 3, 4]}, output_dir=tmp_path / "split")
    assert _seeds(replay_dataset(parts["a"].root, REPO_ID)) == [0, 1]
    merged = tmp_path / "merged"
    merge_datasets([parts["b"], parts["a"]], output_repo_id=f"{REPO_ID}_merged", output_dir=merged)
    episodes = replay_dataset(merged, REPO_ID)
    assert _seeds(episodes) == [2, 3, 4, 0, 1]
    _assert_replays_exactly(episodes, reference)
    _resume(merged, 6)
    assert _frame_seeds(merged) == [2, 3, 4, 0, 1, 5]


def test_a_sidecar_that_does_not_describe_the_frames_is_refused(recorded, deleted, tmp_path):
    root = tmp_path / "copied_sidecar"
    shutil.copytree(deleted, root)
    shutil.copy(recorded[0] / RECORDING_INFO_PATH, root / RECORDING_INFO_PATH)  # the source's, 5 episodes
    before = tree_digest(root)
    for attempt in (lambda: replay_dataset(root, REPO_ID), lambda: _resume(root, 6)):
        with pytest.raises(RecordingError, match="does not describe the episodes"):
            attempt()
    assert tree_digest(root) == before


def test_a_damaged_sidecar_beside_seeded_frames_says_it_can_be_removed(recorded, tmp_path):
    root = tmp_path / "damaged"
    shutil.copytree(recorded[0], root)
    (root / RECORDING_INFO_PATH).write_text("{\n")
    with pytest.raises(RecordingError, match="damaged.*Or delete it"):
        replay_dataset(root, REPO_ID)
    (root / RECORDING_INFO_PATH).unlink()
    assert _seeds(replay_dataset(root, REPO_ID)) == [0, 1, 2, 3, 4]


def test_recordings_from_before_the_seed_column(tmp_path, monkeypatch):
    """Without the per-frame seeds everything works as before, until a tool drops the sidecar."""
    monkeypatch.setattr(
        recording, "recording_features", lambda settings, spec=None: invisible_push_features()
    )
    root = tmp_path / "old"
    record_demonstrations(RecordingConfig(repo_id=REPO_ID, root=root, num_episodes=2), progress=False)
    _resume(root, 3)
    assert SEED_KEY not in LeRobotDataset(REPO_ID, root=root, video_backend=VIDEO_BACKEND).features
    assert _seeds(replay_dataset(root, REPO_ID)) == [0, 1, 2]

    dataset = LeRobotDataset(REPO_ID, root=root, video_backend=VIDEO_BACKEND)
    derived = tmp_path / "old_deleted"
    delete_episodes(dataset, [0], output_dir=derived, repo_id=REPO_ID)
    for attempt in (lambda: replay_dataset(derived, REPO_ID), lambda: _resume(derived, 3)):
        with pytest.raises(RecordingError, match="neither .* nor per-frame env seeds .* cannot be replayed"):
            attempt()


def test_policy_features_ignore_the_seed(recorded):
    from lerobot.policies.factory import make_policy

    from lerobot_beac.configuration_beac import BEACConfig

    meta = LeRobotDataset(REPO_ID, root=recorded[0], video_backend=VIDEO_BACKEND).meta
    policy = make_policy(BEACConfig(device="cpu", push_to_hub=False), ds_meta=meta)
    assert list(policy.config.input_features) == [OBS_STATE]
