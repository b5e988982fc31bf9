"""The LeRobotDataset layout of BEAC demonstrations.

Each frame t holds the observation o_t, the action a_t taken after it, and the mode label c_t
(0: the exploration policy chose a_t, 1: the demonstrator's task-oriented action).

More than two modes (M > 2, issue 9): c_t = 0 stays the first exploration policy (the sweep)
and c_t = 1 the task-oriented action, in every dataset; the further exploration policies take
the values 2, ..., M - 1 (the probe of `lerobot_beac.exploration` is 2). So "1 = the
demonstrator's own action" holds whatever M is, a binary dataset is the special case M = 2
with the same values, and everything that asks "was the task policy in control?" (L_action's
mask, the switch step, the offline metrics) reads ``c_t == 1`` alike. The recording settings
name the values (``mode_names``, e.g. ``["sweep", "task", "probe"]``) and the exploration
policy of each value >= 2 (``extra_exploration``); binary recordings have neither key, so their
settings are those of recordings made before M > 2 existed.

The mode label is stored as ``observation.mode``, float32, shape (1,). It is *not* an
observation, and BEAC never feeds it to the network as one; the name is chosen for how
LeRobot treats keys:

* lerobot-train's processor pipeline (`batch_to_transition`) keeps ``observation.*`` keys and
  silently drops unknown ones such as a plain ``mode`` column, so only an ``observation.*``
  label reaches ``policy.forward``;
* `resolve_delta_timestamps` gives history windows only to ``observation.*`` and ``action``,
  so the label is windowed together with o_t and a_t;
* float32 rather than int64: LeRobot's streaming loader fails on windowed int64 (1,) features,
  and the value is used directly as the target of the binary cross-entropy L_mode.

BC baselines, which ignore the label, train on the same datasets.

How each episode was made travels with the frames as well. Every frame carries the env seed
of its episode as ``beac.env_seed`` (int64, shape (1,)), and that feature's entry in
``meta/info.json`` carries the recording settings under ``info.beac_recording`` (env id and
kwargs, exploration and demonstrator parameters; `recording_features`). This is where LeRobot's
dataset tools carry things: ``delete_episodes``, ``split`` and ``merge`` copy every data column
and the ``features`` dict verbatim, but rebuild the rest of meta/ and drop any other file there,
such as beac-record's sidecar ``meta/beac_recording.json``. With the seeds and the settings an
episode can still be replayed exactly, and a dataset resumed, after such an edit
(`lerobot_beac.recording.read_recording`). The name is deliberately not ``observation.*`` or
``action``: LeRobot makes no policy feature of it (`dataset_to_policy_features`), gives it no
history window, and lerobot-train's processors drop it before ``policy.forward``; its entry in
``stats.json`` is computed and never used. One consequence: ``merge`` requires equal features,
so it refuses to merge recordings made with different settings (their episodes could not be
described by one set of settings anyway).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.utils.constants import ACTION, OBS_STATE

from gym_invisible_push import ACTION_DIM, ACTION_NAMES, ENV_ID, OBS_DIM, STATE_NAMES, TASK_DESCRIPTION

MODE_KEY = "observation.mode"
# Values of the mode label c_t: the first exploration policy, the task-oriented action; the
# further exploration policies of an M-mode dataset take FIRST_EXTRA_MODE, ..., M - 1.
EXPLORATION, TASK, FIRST_EXTRA_MODE = 0, 1, 2
BINARY_MODE_NAMES = ("exploration", "task")
FPS = 25  # the env's control rate: 20 physics substeps of 2 ms
ROBOT_TYPE = "fetch_mocap"
# These datasets hold no video. Naming the decoder keeps LeRobot from probing torchcodec, which
# logs a long FFmpeg traceback on machines without FFmpeg's shared libraries.
VIDEO_BACKEND = "pyav"

# A sidecar file in the dataset's meta/ folder: how the demonstrations were made (env settings,
# exploration parameters, the seed of each episode, attempts and failed seeds), for
# reproducibility, `--resume`, and the replay of episodes with the oracle state (see
# `lerobot_beac.replay`). LeRobot's dataset tools do not carry it; the two below survive them.
RECORDING_INFO_PATH = "meta/beac_recording.json"
# The per-frame env seed of the frame's episode, and where its feature keeps the settings.
SEED_KEY = "beac.env_seed"
SETTINGS_KEY = "beac_recording"


def check_training_features(
    dataset: LeRobotDataset, state_key: str = OBS_STATE, mode_key: str | None = MODE_KEY
) -> None:
    """Raise a ValueError naming the feature a dataset lacks (observation, action, or the mode
    label unless ``mode_key`` is None), with the features it has and how to add the label."""
    for key, what in [(state_key, "observation"), (ACTION, "action"), (mode_key, "mode label")]:
        if key is not None and key not in dataset.features:
            raise ValueError(
                f"The dataset at {dataset.root} has no {what} feature '{key}' (it has {sorted(dataset.features)}). "
                + (
                    "Record it with beac-record, or add the label as a float32 (1,) feature (0: exploration "
                    "policy, 1: task-oriented action)."
                    if key == mode_key
                    else ""
                )
            )


def load_episodes(
    root,
    repo_id: str = "local/invisible_push",
    state_key: str = OBS_STATE,
    mode_key: str | None = MODE_KEY,
) -> list[dict[str, np.ndarray]]:
    """Read a LeRobotDataset into per-episode numpy arrays: ``state`` (T, D), ``action`` (T, A),
    ``mode`` (T,) (absent when ``mode_key`` is None), and ``index`` (T,), the global frame index.

    Raises:
        ValueError: the dataset lacks one of the features, with the features it has.
    """
    dataset = LeRobotDataset(repo_id, root=root, video_backend=VIDEO_BACKEND)
    check_training_features(dataset, state_key, mode_key)
    columns = dataset.hf_dataset.with_format("numpy")[:]  # one columnar read of the whole table
    state, action = np.stack(columns[state_key]), np.stack(columns[ACTION])
    index = np.asarray(columns["index"])
    mode = np.asarray(columns[mode_key], dtype=np.float32).reshape(-1) if mode_key is not None else None
    episodes = []
    for ep in dataset.meta.episodes:
        a, b = int(ep["dataset_from_index"]), int(ep["dataset_to_index"])
        episode = {"state": state[a:b], "action": action[a:b], "index": index[a:b]}
        if mode is not None:
            episode["mode"] = mode[a:b]
        episodes.append(episode)
    return episodes


MODE_FEATURE = {"dtype": "float32", "shape": (1,), "names": ["mode"]}


def invisible_push_features() -> dict[str, dict]:
    return {
        OBS_STATE: {"dtype": "float32", "shape": (OBS_DIM,), "names": list(STATE_NAMES)},
        ACTION: {"dtype": "float32", "shape": (ACTION_DIM,), "names": list(ACTION_NAMES)},
        MODE_KEY: dict(MODE_FEATURE),
    }


@dataclass(frozen=True)
class DatasetSpec:
    """What the frames of a recording hold and what made them: the invisible-push sim by default.

    A LeRobot robot gives its own (`lerobot_beac.robot_world.RobotWorld.spec`): its state and
    action vectors as LeRobot's `hw_to_dataset_features` makes them, its control rate, its name as
    the dataset's ``robot_type``, and an ``env_id`` that says no sim can replay it.

    Attributes:
        features: ``observation.state``, ``action`` and the mode label (LeRobot feature dicts).
        fps: the control rate, the dataset's fps.
        robot_type: the dataset's ``robot_type``.
        env_id: what made the episodes, kept in the recording's settings (a resume must match it).
        task: the task description of every frame.
    """

    features: dict[str, dict] = field(default_factory=invisible_push_features)
    fps: int = FPS
    robot_type: str = ROBOT_TYPE
    env_id: str = ENV_ID
    task: str = TASK_DESCRIPTION

    def mismatches(self, features: dict[str, dict], fps: int) -> list[str]:
        """How a dataset's ``features`` and ``fps`` differ from these (empty if they agree)."""
        problems = [f"fps {fps}, not {self.fps}"] if fps != self.fps else []
        for key, feature in self.features.items():
            stored = features.get(key)
            if stored is None:
                problems.append(f"no '{key}'")
            elif tuple(stored["shape"]) != tuple(feature["shape"]) or list(stored.get("names") or []) != list(
                feature["names"]
            ):
                problems.append(f"'{key}' of shape {tuple(stored['shape'])} names {stored.get('names')}")
        return problems


def recording_features(settings: dict, spec: DatasetSpec | None = None) -> dict[str, dict]:
    """The features of a beac-record (or beac-teleop) dataset: those of ``spec`` (the sim's by
    default) and the env seed, whose entry also keeps the recording ``settings``
    (JSON-compatible), so that both survive LeRobot's dataset tools."""
    seed = {"dtype": "int64", "shape": (1,), "names": ["env_seed"], "info": {SETTINGS_KEY: settings}}
    return {**(spec or DatasetSpec()).features, SEED_KEY: seed}


def recorded_modes(settings: dict | None) -> tuple[list[str], list[dict]]:
    """The mode names and the exploration policies of the values >= 2 kept in recording
    ``settings``: (``BINARY_MODE_NAMES``, []) for a binary recording (or none)."""
    settings = settings or {}
    return list(settings.get("mode_names", BINARY_MODE_NAMES)), list(settings.get("extra_exploration", []))


def recording_settings(features: dict[str, dict]) -> dict | None:
    """The recording settings kept with the seed feature, or None where there is no such feature
    (a dataset not made by beac-record, or made before it kept seeds in the frames)."""
    info = features.get(SEED_KEY, {}).get("info")
    return info.get(SETTINGS_KEY) if isinstance(info, dict) else None


def episode_seeds(dataset: LeRobotDataset) -> list[int] | None:
    """The env seed of each episode, read from its frames, or None if the dataset has no seeds.

    Raises:
        ValueError: the frames of one episode carry different seeds (the column was tampered with).
    """
    if SEED_KEY not in dataset.features:
        return None
    column = dataset.hf_dataset.select_columns([SEED_KEY]).with_format("numpy")[:][SEED_KEY]
    seeds = np.asarray(column).reshape(-1)
    result = []
    for ep in dataset.meta.episodes:
        values = np.unique(seeds[int(ep["dataset_from_index"]) : int(ep["dataset_to_index"])])
        if len(values) != 1:
            raise ValueError(
                f"The frames of episode {ep['episode_index']} of {dataset.root} carry the env seeds "
                f"{values.tolist()} in '{SEED_KEY}'; an episode has one seed."
            )
        result.append(int(values[0]))
    return result
