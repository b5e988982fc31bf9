"""Three-mode recordings (beac-record --probe) and beac-fold-modes, which writes their binary labelling."""

import json

import gymnasium as gym
import numpy as np
import pytest
from conftest import PROBE_REPO_ID, REPO_ID, tree_digest
from lerobot.datasets.io_utils import load_info

from gym_invisible_push import ENV_ID
from lerobot_beac.dataset import RECORDING_INFO_PATH, load_episodes, recording_settings
from lerobot_beac.demonstrator import ScriptedDemonstrator, run_episode
from lerobot_beac.exploration import ExplorationPolicy, ProbeExplorationConfig
from lerobot_beac.fold_modes import fold_modes
from lerobot_beac.processor_beac import EpisodeTable
from lerobot_beac.recording import RecordingConfig, RecordingError, RecordingInfo, record_demonstrations
from lerobot_beac.replay import replay_dataset
from lerobot_beac.scripts import fold_modes as fold_cli
from lerobot_beac.scripts.record import build_parser, recording_config

PROBE_SPEC = {"type": "probe", **ProbeExplorationConfig().to_dict()}


def test_record_with_the_probe_option(probe_dataset):
    root, summary = probe_dataset
    assert summary.episodes == 3 and summary.successes == summary.attempts == 3
    info = RecordingInfo.load(root)
    settings = recording_settings(load_info(root).features)
    for kept in (info.settings(), settings):  # the sidecar and the seed feature's info say the same
        assert kept["mode_names"] == ["sweep", "task", "probe"] and kept["extra_exploration"] == [PROBE_SPEC]
    env = gym.make(ENV_ID)
    demonstrator = ScriptedDemonstrator(env, probe=ExplorationPolicy(ProbeExplorationConfig()))
    for episode, meta in zip(load_episodes(root, PROBE_REPO_ID), info.episodes, strict=True):
        labels = []
        run_episode(
            env, demonstrator, seed=meta["seed"], on_step=lambda o, a, m, labels=labels: labels.append(m)
        )
        np.testing.assert_array_equal(episode["mode"], np.array(labels, dtype=np.float32))
        touch, push = meta["probe_step"], meta["switch_step"]
        assert np.all(episode["mode"][:touch] == 0) and np.all(episode["mode"][touch:push] == 2)
        assert np.all(episode["mode"][push:] == 1) and touch > 0
    env.close()
    # The parser: --probe alone is the default probe, with JSON its overrides; without it, two modes.
    base = ["--repo-id=x", "--root=y"]
    assert recording_config(build_parser().parse_args(base)).probe is None
    assert recording_config(build_parser().parse_args([*base, "--probe"])).probe == {}
    assert recording_config(build_parser().parse_args([*base, '--probe={"reach": 0.05}'])).probe == {
        "reach": 0.05
    }


def test_binary_recordings_keep_their_settings_as_before(recorded_dataset):
    root, _ = recorded_dataset
    sidecar = json.loads((root / RECORDING_INFO_PATH).read_text())
    assert not {"mode_names", "extra_exploration", "folded"} & set(sidecar)
    settings = recording_settings(load_info(root).features)
    assert set(settings) == {"format", "env_id", "env_kwargs", "exploration", "demonstrator"}


def test_a_resume_must_keep_the_modes(probe_dataset, recorded_dataset, tmp_path):
    for root, repo_id, probe in [(probe_dataset[0], PROBE_REPO_ID, None), (recorded_dataset[0], REPO_ID, {})]:
        before = tree_digest(root)
        cfg = RecordingConfig(repo_id=repo_id, root=root, num_episodes=10, resume=True, probe=probe)
        with pytest.raises(RecordingError, match="mode_names: dataset has"):
            record_demonstrations(cfg, progress=False)
        assert tree_digest(root) == before
    with pytest.raises(RecordingError, match="Bad probe: Unknown probe parameters"):
        RecordingConfig(repo_id="x", root=tmp_path / "x", num_episodes=1, probe={"depth": 1})


@pytest.mark.parametrize("into, value", [("task", 1.0), ("sweep", 0.0)])
def test_fold_the_probe_into_a_binary_labelling(probe_dataset, tmp_path, into, value):
    src, _ = probe_dataset
    root = tmp_path / "binary"
    summary = fold_modes(src, root, {"probe": into}, PROBE_REPO_ID, "local/binary")
    source, folded = load_episodes(src, PROBE_REPO_ID), load_episodes(root, "local/binary")
    assert summary.episodes == 3 and summary.mode_names == ["exploration", "task"]
    assert summary.relabelled_frames == sum(int((ep["mode"] == 2).sum()) for ep in source) > 0
    for a, b in zip(source, folded, strict=True):  # the same demonstrations, relabelled
        np.testing.assert_array_equal(a["state"], b["state"])
        np.testing.assert_array_equal(a["action"], b["action"])
        np.testing.assert_array_equal(b["mode"], np.where(a["mode"] == 2, value, a["mode"]))
    # Binary settings (no mode names) that say where they came from, in the sidecar and the frames' feature.
    info, settings = RecordingInfo.load(root), recording_settings(load_info(root).features)
    for kept in (info.settings(), settings):
        assert "mode_names" not in kept and "extra_exploration" not in kept
        assert kept["folded"]["fold"] == {"probe": into} and kept["folded"]["mode_names"] == [
            "sweep",
            "task",
            "probe",
        ]
    for entry, episode in zip(info.episodes, folded, strict=True):
        assert episode["mode"][entry["switch_step"]] == 1 and not np.any(
            episode["mode"][: entry["switch_step"]] == 1
        )
        assert "probe_step" not in entry
    EpisodeTable.from_dataset("local/binary", str(root), "observation.mode", 1, 10)  # a valid binary dataset
    assert len(replay_dataset(root, "local/binary")) == 3  # replays from the source's seeds
    with pytest.raises(RecordingError, match="folded from another dataset"):
        record_demonstrations(
            RecordingConfig(repo_id="local/binary", root=root, num_episodes=4, resume=True), progress=False
        )


def test_fold_refusals(probe_dataset, recorded_dataset, tmp_path):
    src, _ = probe_dataset
    for fold, reason in [
        ({"sweep": "task"}, "only the modes from 2 on can be folded"),
        ({"probe": "push"}, "Unknown mode 'push'"),
        ({}, "Nothing to fold"),
    ]:
        with pytest.raises(RecordingError, match=reason):
            fold_modes(src, tmp_path / "out", fold, PROBE_REPO_ID)
    with pytest.raises(RecordingError, match="has two modes"):
        fold_modes(recorded_dataset[0], tmp_path / "out", {"probe": "task"}, REPO_ID)
    with pytest.raises(RecordingError, match="already exists"):
        fold_modes(src, src, {"probe": "task"}, PROBE_REPO_ID)
    args = [f"--src-root={src}", f"--src-repo-id={PROBE_REPO_ID}", f"--root={tmp_path / 'cli'}"]
    assert fold_cli.main([*args, "--fold=probe=sweep"]) == 0
    assert fold_cli.main([*args, "--fold=probe=sweep"]) == 2  # it exists now
    with pytest.raises(SystemExit):
        fold_cli.main([*args, "--fold=probe"])
