"""Fold modes of a BEAC dataset into others: e.g. the binary labelling of three-mode demonstrations.

A dataset recorded with more than two modes (beac-record ``--probe``: the sweep c_t = 0, the
task-oriented push c_t = 1, the local probe c_t = 2) holds the same trajectories that a binary
demonstrator could have labelled in two ways, and `fold_modes` writes either as a new dataset,
the frames unchanged and only the label rewritten:

* ``{"probe": "task"}``: the probe's steps become task-oriented (c_t = 1). Every step labelled 0
  is then still the sweep's, so a binary BEAC, whose mode 0 runs the sweep and nothing else,
  imitates the probe with its task head. The labelling a binary demonstrator would give.
* ``{"probe": "sweep"}``: the probe's steps count as exploration (c_t = 0), which the binary
  policy does not imitate and, in mode 0, replaces by the sweep at test time.

The modes 0 and 1 (the sweep and the task-oriented action) are those of every dataset and are
never folded; only the modes from 2 on are, into any mode that is kept. The kept modes keep
their order and are numbered from 2 again. The new dataset is written with LeRobot's own API
(`LeRobotDataset.create`, ``add_frame``, ``save_episode``, ``finalize``), so its statistics and
episode metadata are LeRobot's; its recording settings (the sidecar and the seed feature's info)
name the modes it now has and keep the source's under ``folded``, and its episodes keep their
env seeds, so that it replays exactly like the source. It cannot be resumed: resume the source
and fold again.
"""

from __future__ import annotations

import copy
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_beac.dataset import (
    BINARY_MODE_NAMES,
    FIRST_EXTRA_MODE,
    MODE_KEY,
    SEED_KEY,
    TASK,
    VIDEO_BACKEND,
    recorded_modes,
    recording_features,
)
from lerobot_beac.fast_save import skip_embedding_without_images
from lerobot_beac.recording import RecordingError, quiet_dataset_progress, read_recording

logger = logging.getLogger(__name__)


@dataclass
class FoldSummary:
    root: Path
    episodes: int
    frames: int
    mode_names: list[str]
    relabelled_frames: int  # frames whose label changed

    def __str__(self) -> str:
        return (
            f"Folded {self.episodes} episodes ({self.frames} frames, {self.relabelled_frames} relabelled) into "
            f"{self.root}; its modes: {', '.join(f'{i} = {name}' for i, name in enumerate(self.mode_names))}"
        )


def fold_mapping(mode_names: list[str], fold: dict[str, str]) -> tuple[np.ndarray, list[int]]:
    """The new value of each old label value, (M,), and the old values of the kept modes, in order.

    Raises:
        RecordingError: a fold that names an unknown mode, folds the sweep or the task mode, or
            folds into a mode that is itself folded.
    """
    if not fold:
        raise RecordingError("Nothing to fold: give at least one MODE=INTO, e.g. probe=task.")
    index = {name: value for value, name in enumerate(mode_names)}
    for source, target in fold.items():
        for name in (source, target):
            if name not in index:
                raise RecordingError(f"Unknown mode {name!r}: the dataset's modes are {mode_names}.")
        if index[source] < FIRST_EXTRA_MODE:
            raise RecordingError(
                f"Cannot fold {source!r}: the modes {mode_names[:FIRST_EXTRA_MODE]} (c_t = 0, 1) are those of "
                "every BEAC dataset; only the modes from 2 on can be folded into them."
            )
        if target in fold:
            raise RecordingError(f"Cannot fold {source!r} into {target!r}, which is folded itself.")
    kept = [value for value, name in enumerate(mode_names) if name not in fold]
    new_value = {old: new for new, old in enumerate(kept)}
    mapping = np.array(
        [new_value[value if name not in fold else index[fold[name]]] for value, name in enumerate(mode_names)]
    )
    return mapping, kept


def fold_modes(
    src_root: str | Path,
    root: str | Path,
    fold: dict[str, str],
    src_repo_id: str = "local/invisible_push",
    repo_id: str = "local/invisible_push_folded",
) -> FoldSummary:
    """Write the dataset at ``src_root`` to ``root`` with the modes named in ``fold`` (source
    mode name -> the name of the mode it becomes) folded, e.g. ``{"probe": "task"}``.

    Raises:
        RecordingError: ``root`` exists; the source is not a beac-record dataset with more than two
            modes; or the fold is not possible (`fold_mapping`).
    """
    src_root, root = Path(src_root), Path(root)
    if root.exists() and any(root.iterdir()):
        raise RecordingError(
            f"A dataset already exists at {root}; choose another --root. Nothing was written."
        )
    info, derived = read_recording(src_root, src_repo_id)
    names, extra = recorded_modes(info.settings())
    if len(names) <= FIRST_EXTRA_MODE:
        raise RecordingError(
            f"{src_root} has two modes {names}: nothing to fold. Fold a dataset recorded with more "
            "(beac-record --probe)."
        )
    mapping, kept = fold_mapping(names, fold)
    # Two modes left: the binary labelling, whose settings name no modes (`recorded_modes`).
    new_names = [names[value] for value in kept] if len(kept) > FIRST_EXTRA_MODE else list(BINARY_MODE_NAMES)
    new_extra = [extra[value - FIRST_EXTRA_MODE] for value in kept if value >= FIRST_EXTRA_MODE]

    new_info = copy.deepcopy(info)
    new_info.mode_names = new_names if len(new_names) > FIRST_EXTRA_MODE else None
    new_info.extra_exploration = new_extra if new_extra else None
    new_info.folded = {
        "source_repo_id": src_repo_id,
        "mode_names": names,
        "extra_exploration": extra,
        "fold": dict(fold),
        **({"previously": info.folded} if info.folded else {}),
    }

    source = LeRobotDataset(src_repo_id, root=src_root, video_backend=VIDEO_BACKEND)
    expected = set(recording_features({}))
    if (
        set(source.meta.features) - {"timestamp", "frame_index", "episode_index", "index", "task_index"}
        != expected
    ):
        raise RecordingError(
            f"{src_root} has the features {sorted(source.meta.features)}; beac-fold-modes folds datasets in "
            f"beac-record's layout ({sorted(expected)})."
        )
    columns = source.hf_dataset.with_format("numpy")[:]
    state, action = np.stack(columns[OBS_STATE]), np.stack(columns[ACTION])
    labels = np.asarray(columns[MODE_KEY], dtype=np.float32).reshape(-1)
    seeds = np.asarray(columns[SEED_KEY]).reshape(-1)
    if not np.isin(labels, np.arange(len(names))).all():
        raise RecordingError(
            f"The labels of {src_root} take the values {np.unique(labels)[:10].tolist()}, but its settings "
            f"name {len(names)} modes {names}."
        )
    new_labels = mapping[labels.astype(np.int64)].astype(np.float32)

    root.parent.mkdir(parents=True, exist_ok=True)
    skip_embedding_without_images()
    dataset = LeRobotDataset.create(
        repo_id=repo_id,
        fps=source.meta.fps,
        features=recording_features(new_info.settings()),
        root=root,
        robot_type=source.meta.robot_type,
        use_videos=False,
        video_backend=VIDEO_BACKEND,
    )
    with quiet_dataset_progress():
        for i, episode in enumerate(source.meta.episodes):
            a, b = int(episode["dataset_from_index"]), int(episode["dataset_to_index"])
            (task,) = episode["tasks"]
            for t in range(a, b):
                dataset.add_frame(
                    {
                        OBS_STATE: state[t],
                        ACTION: action[t],
                        MODE_KEY: new_labels[t : t + 1],
                        SEED_KEY: seeds[t : t + 1],
                        "task": task,
                    }
                )
            dataset.save_episode()
            entry = new_info.episodes[i]
            switch = np.flatnonzero(new_labels[a:b] == TASK)
            entry["switch_step"] = int(switch[0]) if len(switch) else None
            if "probe" not in new_names:
                entry.pop("probe_step", None)
        dataset.finalize()
    if not derived:  # a derived source's episodes are described by their frames alone, and so are these
        new_info.save(root)
    return FoldSummary(
        root=root,
        episodes=dataset.meta.total_episodes,
        frames=dataset.meta.total_frames,
        mode_names=new_names,
        relabelled_frames=int((new_labels != labels).sum()),
    )
