import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time

import gymnasium as gym
import numpy as np
import pytest
from conftest import tree_digest
from lerobot.datasets.io_utils import load_info
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.utils.constants import ACTION, OBS_STATE

from gym_invisible_push import ENV_ID, TASK_DESCRIPTION, WIDE_REGION
from lerobot_beac import recording
from lerobot_beac.dataset import (
    MODE_KEY,
    RECORDING_INFO_PATH,
    VIDEO_BACKEND,
    load_episodes,
    recording_settings,
)
from lerobot_beac.demonstrator import ScriptedDemonstrator, run_episode
from lerobot_beac.exploration import ExplorationPolicy, SweepExplorationConfig
from lerobot_beac.recording import (
    RecordingConfig,
    RecordingError,
    RecordingInfo,
    RecordingInterrupted,
    record_demonstrations,
)
from lerobot_beac.replay import replay_dataset
from lerobot_beac.scripts import observability as observability_cli
from lerobot_beac.scripts import record as record_cli
from lerobot_beac.scripts.record import build_parser

REPO_ID = "local/invisible_push_test"  # as in conftest's recorded_dataset


def test_dataset_round_trip(recorded_dataset):
    root, summary = recorded_dataset
    assert summary.episodes == summary.new_episodes == 6 and summary.successes == summary.attempts == 6
    dataset = LeRobotDataset(REPO_ID, root=root, video_backend=VIDEO_BACKEND)
    assert dataset.num_episodes == 6 and dataset.fps == 25
    for key, shape in [(OBS_STATE, (12,)), (ACTION, (3,)), (MODE_KEY, (1,))]:
        assert dataset.features[key]["dtype"] == "float32" and tuple(dataset.features[key]["shape"]) == shape
    item = dataset[0]
    assert item[OBS_STATE].shape == (12,) and item["task"] == TASK_DESCRIPTION

    info = RecordingInfo.load(root)
    assert [e["seed"] for e in info.episodes] == list(range(6))
    lengths = [int(ep["length"]) for ep in dataset.meta.episodes]
    assert lengths == [e["frames"] for e in info.episodes]

    # Every frame is what the demonstrator did for that seed: same observations, actions, labels.
    env = gym.make(ENV_ID)
    demonstrator = ScriptedDemonstrator(env)
    for episode, meta in zip(load_episodes(root, REPO_ID), info.episodes, strict=True):
        frames = []

        def keep(obs, action, mode, frames=frames):
            frames.append((obs["agent_pos"], action, mode))

        run_episode(env, demonstrator, seed=meta["seed"], on_step=keep)
        np.testing.assert_array_equal(episode["state"], np.array([f[0] for f in frames]))
        np.testing.assert_array_equal(episode["action"], np.array([f[1] for f in frames]))
        np.testing.assert_array_equal(episode["mode"], np.array([f[2] for f in frames], dtype=np.float32))
        assert set(np.unique(episode["mode"])) == {0.0, 1.0}
        assert episode["mode"][meta["switch_step"]] == 1.0 and episode["mode"][meta["switch_step"] - 1] == 0.0
    env.close()


def test_mode_label_is_windowed_like_observations(recorded_dataset):
    """`observation.mode` gets a history window from delta_timestamps, aligned with the state."""
    root, _ = recorded_dataset
    deltas = [-3 / 25, -2 / 25, -1 / 25, 0.0]
    dataset = LeRobotDataset(
        REPO_ID,
        root=root,
        video_backend=VIDEO_BACKEND,
        delta_timestamps={OBS_STATE: deltas, MODE_KEY: deltas, ACTION: deltas},
    )
    episodes = load_episodes(root, REPO_ID)
    start = int(dataset.meta.episodes[1]["dataset_from_index"])
    for t in [0, 2, 10]:
        item = dataset[start + t]
        assert item[MODE_KEY].shape == (4,)  # LeRobot squeezes (1,) features: (T, 1) arrives as (T,)
        idx = np.clip(np.arange(t - 3, t + 1), 0, None)  # padded with the first frame
        np.testing.assert_array_equal(item[MODE_KEY].numpy(), episodes[1]["mode"][idx])
        np.testing.assert_array_equal(item[OBS_STATE].numpy(), episodes[1]["state"][idx])


def test_existing_dataset_is_never_overwritten(recorded_dataset):
    root, _ = recorded_dataset
    before = tree_digest(root)
    with pytest.raises(RecordingError, match="already exists.*--resume"):
        record_demonstrations(RecordingConfig(repo_id=REPO_ID, root=root, num_episodes=8), progress=False)
    assert tree_digest(root) == before


def test_resume_refuses_other_settings(recorded_dataset):
    root, _ = recorded_dataset
    before = tree_digest(root)
    with pytest.raises(RecordingError, match="seed: dataset has 0, this run has 5"):
        record_demonstrations(
            RecordingConfig(repo_id=REPO_ID, root=root, num_episodes=8, seed=5, resume=True), progress=False
        )
    assert tree_digest(root) == before


def test_resume_without_a_dataset(tmp_path):
    with pytest.raises(RecordingError, match="Nothing to resume"):
        record_demonstrations(
            RecordingConfig(repo_id=REPO_ID, root=tmp_path / "x", num_episodes=2, resume=True)
        )


def test_resume_of_a_dataset_not_made_by_beac_record(tmp_path):
    root = tmp_path / "foreign"
    ds = LeRobotDataset.create(
        REPO_ID, fps=25, features={"x": {"dtype": "float32", "shape": (1,), "names": None}}, root=root
    )
    ds.finalize()
    with pytest.raises(RecordingError, match="not recorded by beac-record"):
        record_demonstrations(RecordingConfig(repo_id=REPO_ID, root=root, num_episodes=2, resume=True))


# A sidecar damaged by an editor crash or a full disk, or hand-edited into the wrong shape.
DAMAGES = {
    "cut short": lambda text: text[: len(text) // 3],
    "empty": lambda text: "",
    "not an object": lambda text: "[]",
    "unknown field": lambda text: json.dumps({**json.loads(text), "sede": 0}),
    "missing field": lambda text: json.dumps({k: v for k, v in json.loads(text).items() if k != "seed"}),
    "wrong type": lambda text: json.dumps({**json.loads(text), "episodes": 6}),
    "episode without a seed": lambda text: json.dumps(
        {**json.loads(text), "episodes": [{"episode_index": 0}] * 6}
    ),
}


def _damaged_copy(recorded_dataset, tmp_path, damage):
    root = tmp_path / "damaged"
    shutil.copytree(recorded_dataset[0], root)
    sidecar = root / RECORDING_INFO_PATH
    sidecar.write_text(DAMAGES[damage](sidecar.read_text()))
    return root, sidecar


@pytest.mark.parametrize("damage", sorted(DAMAGES))
def test_a_damaged_sidecar_is_named_and_nothing_is_written(recorded_dataset, tmp_path, damage):
    root, sidecar = _damaged_copy(recorded_dataset, tmp_path, damage)
    before = tree_digest(root)
    for attempt in (
        lambda: record_demonstrations(
            RecordingConfig(repo_id=REPO_ID, root=root, num_episodes=8, resume=True), progress=False
        ),
        lambda: replay_dataset(root, REPO_ID),
    ):
        with pytest.raises(RecordingError) as err:
            attempt()
        message = str(err.value)
        assert str(sidecar) in message and "damaged" in message and "\n" not in message
        assert "episodes are intact" in message
    assert tree_digest(root) == before


def test_cli_a_damaged_sidecar_is_one_line_and_exit_2(recorded_dataset, tmp_path):
    root, sidecar = _damaged_copy(recorded_dataset, tmp_path, "cut short")
    before = tree_digest(root)
    done = _cli("--repo-id", REPO_ID, "--root", str(root), "--num-episodes", "8", "--resume", "--no-progress")
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr
    errors = [line for line in done.stderr.splitlines() if line.startswith("ERROR")]
    assert len(errors) == 1 and str(sidecar) in errors[0] and "damaged" in errors[0]
    args = ["--root", str(root), "--repo-id", REPO_ID, "--out-dir", str(tmp_path / "obs")]
    assert observability_cli.main(args) == 2
    assert tree_digest(root) == before


def test_bad_config():
    with pytest.raises(RecordingError, match="num_episodes"):
        RecordingConfig(repo_id=REPO_ID, root="x", num_episodes=0)


def test_interrupted_recording_keeps_episodes_and_resumes(tmp_path, monkeypatch):
    root = tmp_path / "demos"
    calls = {"n": 0}

    def interrupt_on_third(env, demonstrator, seed=None, on_step=None):
        calls["n"] += 1
        if calls["n"] < 3:
            return run_episode(env, demonstrator, seed=seed, on_step=on_step)
        frames = []

        def on_step_then_interrupt(obs, action, mode):
            on_step(obs, action, mode)  # buffered in the dataset's episode buffer
            frames.append(mode)
            if len(frames) == 5:
                raise KeyboardInterrupt  # mid-episode, as Ctrl-C would

        return run_episode(env, demonstrator, seed=seed, on_step=on_step_then_interrupt)

    monkeypatch.setattr(recording, "run_episode", interrupt_on_third)
    with pytest.raises(RecordingInterrupted) as stop:
        record_demonstrations(RecordingConfig(repo_id=REPO_ID, root=root, num_episodes=4), progress=False)
    assert stop.value.summary.interrupted and stop.value.summary.episodes == 2
    assert "Interrupted after 2 episodes" in str(stop.value.summary)
    assert LeRobotDataset(REPO_ID, root=root, video_backend=VIDEO_BACKEND).num_episodes == 2

    monkeypatch.setattr(recording, "run_episode", run_episode)
    summary = record_demonstrations(
        RecordingConfig(repo_id=REPO_ID, root=root, num_episodes=4, resume=True), progress=False
    )
    assert summary.new_episodes == 2 and summary.episodes == 4
    # The resumed dataset equals one recorded in a single run.
    reference = tmp_path / "reference"
    record_demonstrations(RecordingConfig(repo_id=REPO_ID, root=reference, num_episodes=4), progress=False)
    for a, b in zip(load_episodes(root, REPO_ID), load_episodes(reference, REPO_ID), strict=True):
        for key in ("state", "action", "mode"):
            np.testing.assert_array_equal(a[key], b[key])
    assert [e["seed"] for e in RecordingInfo.load(root).episodes] == [0, 1, 2, 3]

    # Resuming a complete dataset records nothing.
    summary = record_demonstrations(
        RecordingConfig(repo_id=REPO_ID, root=root, num_episodes=4, resume=True), progress=False
    )
    assert summary.new_episodes == 0 and summary.episodes == 4
    assert str(summary).startswith("Nothing to record: the dataset at") and "already holds 4 episodes" in str(
        summary
    )


def test_failed_demonstrations_are_dropped(tmp_path, monkeypatch):
    def fail_seed_one(env, demonstrator, seed=None, on_step=None):
        result = run_episode(env, demonstrator, seed=seed, on_step=on_step)
        return {**result, "success": result["success"] and seed != 1}

    monkeypatch.setattr(recording, "run_episode", fail_seed_one)
    root = tmp_path / "demos"
    summary = record_demonstrations(
        RecordingConfig(repo_id=REPO_ID, root=root, num_episodes=2), progress=False
    )
    assert (summary.attempts, summary.successes, summary.episodes) == (3, 2, 2)
    info = RecordingInfo.load(root)
    assert [e["seed"] for e in info.episodes] == [0, 2] and info.failed_seeds == [1]
    assert "66.7% (2/3 attempts)" in str(summary)


def test_push_to_hub_uses_lerobot(tmp_path, monkeypatch):
    pushed = []
    monkeypatch.setattr(LeRobotDataset, "push_to_hub", lambda self, **kw: pushed.append((self.repo_id, kw)))
    record_demonstrations(
        RecordingConfig(repo_id=REPO_ID, root=tmp_path / "d", num_episodes=1, push_to_hub=True, private=True),
        progress=False,
    )
    assert len(pushed) == 1 and pushed[0][0] == REPO_ID and pushed[0][1]["private"] is True


def _cli(*args, **kwargs):
    return subprocess.run(
        [sys.executable, "-m", "lerobot_beac.scripts.record", *args], capture_output=True, text=True, **kwargs
    )


def test_cli_records_and_refuses_to_overwrite(tmp_path):
    root = tmp_path / "cli"
    done = _cli("--repo-id", REPO_ID, "--root", str(root), "--num-episodes", "2", "--no-progress")
    assert done.returncode == 0, done.stderr
    assert re.search(
        r"Recorded 2 episodes \(\d+ frames\) in [\d.]+ s; demonstrator success 100.0%", done.stderr
    )
    again = _cli("--repo-id", REPO_ID, "--root", str(root), "--num-episodes", "2")
    assert again.returncode == 2
    assert "already exists" in again.stderr and "Traceback" not in again.stderr


def test_cli_sigterm_keeps_saved_episodes(tmp_path):
    root = tmp_path / "sig"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "lerobot_beac.scripts.record",
            "--repo-id",
            REPO_ID,
            "--root",
            str(root),
            "--num-episodes",
            "1000",
        ],
        stderr=subprocess.PIPE,
        text=True,
    )
    seen = {"episodes": 0}

    def watch():
        buffer = ""
        while (char := proc.stderr.read(1)) != "":
            buffer = (buffer + char)[-200:]
            match = re.findall(r"(\d+)/1000", buffer)
            if match:
                seen["episodes"] = int(match[-1])

    reader = threading.Thread(target=watch, daemon=True)
    reader.start()
    deadline = time.time() + 120
    while seen["episodes"] < 3 and time.time() < deadline and proc.poll() is None:
        time.sleep(0.1)
    assert seen["episodes"] >= 3, "recording did not start"
    os.kill(proc.pid, signal.SIGTERM)
    assert proc.wait(timeout=60) == 130
    reader.join(timeout=5)
    kept = LeRobotDataset(REPO_ID, root=root, video_backend=VIDEO_BACKEND).num_episodes
    assert kept >= 3 and len(RecordingInfo.load(root).episodes) == kept


# ------------------------------------------------------------------ a task variant (WIDE_REGION)
WIDE = {k: WIDE_REGION[k] for k in ("layout", "exploration", "max_episode_steps")}


def _wide(root, num_episodes, resume=False, **overrides):
    return record_demonstrations(
        RecordingConfig(
            repo_id=REPO_ID, root=root, num_episodes=num_episodes, resume=resume, **{**WIDE, **overrides}
        ),
        progress=False,
    )


@pytest.fixture(scope="module")
def wide_dataset(tmp_path_factory):
    """Two demonstrations of the wide-region variant, seeds 0 and 1 (seed 1 takes 231 steps,
    more than the default limit of 200)."""
    root = tmp_path_factory.mktemp("wide") / "demos"
    return root, _wide(root, 2)


def test_defaults_add_nothing_to_the_settings(recorded_dataset):
    """A default recording's settings are those of datasets recorded before these options."""
    assert RecordingInfo.load(recorded_dataset[0]).env_kwargs == {"ft_noise_std": 0.0}
    for kwargs in [
        {},
        {"layout": {}, "exploration": {}},
        {"layout": {"object_range": 0.1}, "max_episode_steps": 200},
    ]:
        cfg = RecordingConfig(repo_id=REPO_ID, root="x", num_episodes=1, **kwargs)
        assert cfg.env_kwargs() == {"ft_noise_std": 0.0}
        assert cfg.exploration_settings() == SweepExplorationConfig().to_dict()


def test_a_variant_is_recorded_with_its_settings(wide_dataset):
    root, summary = wide_dataset
    assert summary.episodes == 2 and summary.successes == summary.attempts == 2
    info = RecordingInfo.load(root)
    assert info.env_kwargs == {"ft_noise_std": 0.0, "layout": WIDE["layout"], "max_episode_steps": 400}
    assert info.exploration == {**SweepExplorationConfig().to_dict(), **WIDE["exploration"]}
    assert recording_settings(load_info(root).features) == info.settings()  # kept with the seed feature too
    assert [e["frames"] for e in info.episodes][1] > 200  # the variant's step limit was used
    # Every frame is what the demonstrator did in the variant: its env, its exploration pattern.
    env = gym.make(ENV_ID, **info.env_kwargs)
    demonstrator = ScriptedDemonstrator(env, ExplorationPolicy(SweepExplorationConfig(**info.exploration)))
    for episode, meta in zip(load_episodes(root, REPO_ID), info.episodes, strict=True):
        frames = []
        run_episode(
            env,
            demonstrator,
            seed=meta["seed"],
            on_step=lambda o, a, m, frames=frames: frames.append((o["agent_pos"], a)),
        )
        np.testing.assert_array_equal(episode["state"], np.array([f[0] for f in frames]))
        np.testing.assert_array_equal(episode["action"], np.array([f[1] for f in frames]))
    env.close()


def test_a_variant_replays_exactly_with_its_env(wide_dataset, monkeypatch):
    made = []
    make = gym.make
    monkeypatch.setattr(gym, "make", lambda *args, **kwargs: made.append(kwargs) or make(*args, **kwargs))
    episodes = replay_dataset(wide_dataset[0], REPO_ID)  # raises if a replay diverges
    assert made == [{"ft_noise_std": 0.0, "layout": WIDE["layout"], "max_episode_steps": 400}]
    start = np.array([ep["object_xy"][0] for ep in episodes])
    assert np.abs(start - np.array([1.20, 0.75])).max() <= 0.15


@pytest.mark.parametrize(
    "overrides, message",
    [
        (
            {"layout": None},
            r"env_kwargs: dataset has .*'layout'.*this run has \{'ft_noise_std': 0.0, 'max_episode_steps': 400\}",
        ),
        (
            {"layout": {**WIDE_REGION["layout"], "object_range": 0.14}},
            r"env_kwargs: dataset has .*0\.15.*this run has .*0\.14",
        ),
        ({"max_episode_steps": None}, r"env_kwargs: dataset has .*'max_episode_steps': 400.*this run has"),
        (
            {"exploration": {"num_lanes": 5}},
            r"exploration: dataset has .*'sweep_length': 0\.44.*this run has .*'sweep_length': 0\.34",
        ),
        ({"exploration": None}, r"exploration: dataset has .*'num_lanes': 5"),
    ],
)
def test_resume_of_a_variant_refuses_other_settings(wide_dataset, overrides, message):
    root, _ = wide_dataset
    before = tree_digest(root)
    with pytest.raises(RecordingError, match=message):
        _wide(root, 3, resume=True, **overrides)
    assert tree_digest(root) == before


def test_resume_of_a_variant_equals_an_uninterrupted_run(wide_dataset, tmp_path):
    root = tmp_path / "resumed"
    shutil.copytree(wide_dataset[0], root)
    summary = _wide(root, 3, resume=True)
    assert summary.new_episodes == 1 and [e["seed"] for e in RecordingInfo.load(root).episodes] == [0, 1, 2]
    reference = tmp_path / "reference"
    _wide(reference, 3)
    for a, b in zip(load_episodes(root, REPO_ID), load_episodes(reference, REPO_ID), strict=True):
        for key in ("state", "action", "mode"):
            np.testing.assert_array_equal(a[key], b[key])
    assert RecordingInfo.load(root).settings() == RecordingInfo.load(reference).settings()


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (
            {"layout": {"object_rnage": 0.15}},
            r"Bad layout: Unknown TaskLayout fields \['object_rnage'\]; the allowed fields are",
        ),
        ({"layout": {"home_xy": [1.0]}}, r"Bad layout: TaskLayout.home_xy must be a pair"),
        ({"exploration": {"lanes": 5}}, r"Bad exploration: Unknown exploration parameters \['lanes'\]"),
        ({"exploration": {"num_lanes": 0}}, r"Bad exploration: .*num_lanes must be >= 1"),
        ({"exploration": [5]}, r"Bad exploration: expected a dict"),
        ({"max_episode_steps": 0}, r"max_episode_steps must be an integer >= 1"),
    ],
)
def test_bad_variant_settings(kwargs, message):
    with pytest.raises(RecordingError, match=message):
        RecordingConfig(repo_id=REPO_ID, root="x", num_episodes=1, **kwargs)


def test_cli_variant_options(tmp_path, capsys):
    layout, exploration = json.dumps(WIDE["layout"]), json.dumps(WIDE["exploration"])
    args = build_parser().parse_args(
        [
            "--repo-id",
            REPO_ID,
            "--root",
            "x",
            f"--layout={layout}",
            f"--exploration={exploration}",
            "--max-episode-steps=400",
        ]
    )
    assert (args.layout, args.exploration, args.max_episode_steps) == (
        WIDE["layout"],
        WIDE["exploration"],
        400,
    )
    defaults = build_parser().parse_args(["--repo-id", REPO_ID, "--root", "x"])
    assert (defaults.layout, defaults.exploration, defaults.max_episode_steps) == (None, None, None)
    for bad in ["--layout={object_range: 0.15}", "--layout=[0.15]"]:
        with pytest.raises(SystemExit) as stop:
            build_parser().parse_args(["--repo-id", REPO_ID, "--root", "x", bad])
        assert stop.value.code == 2
    assert "not valid JSON" in capsys.readouterr().err
    root = tmp_path / "never"
    assert record_cli.main(["--repo-id", REPO_ID, "--root", str(root), '--layout={"object_rnage": 0.1}']) == 2
    assert not root.exists()
