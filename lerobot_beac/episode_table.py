"""A LeRobotDataset's episodes as training windows, read from LeRobot's memory-mapped Arrow data.

`LeRobotDataset` keeps its frames in Arrow files that it memory-maps (``hf_dataset``; LeRobot's
`load_nested_dataset`). `EpisodeTable` reads the columns BEAC trains on straight from those
maps, as zero-copy numpy views, one per Arrow record batch, and copies only the rows of the
windows it is asked for. Its own memory is O(episodes); the frames stay in the operating
system's page cache, shared by every process that reads the same files, so a dataset of
hundreds of robot-length episodes costs no more resident memory than a small one
(`benchmarks/long_episodes.py` measures it).

A window of the frame at global index i, at offset t of its episode (length T_e), covers the
steps ``t - burn_in .. t + L - 1`` (``L`` = ``length``), or the whole episode ``0 .. T_e - 1``
when ``length`` is None. Steps outside the episode are padding: zeros, marked in ``is_pad``.
That is the layout LeRobot's own windowed loader gives for ``delta_indices =
range(-burn_in, L)`` (it repeats the edge frame where this gives zeros; both are masked), so the
model reads either.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pyarrow as pa
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_beac.dataset import VIDEO_BACKEND, check_training_features

logger = logging.getLogger(__name__)


class ArrowColumn:
    """One fixed-width column of an Arrow table as numpy views, one per record batch.

    A chunk whose values are contiguous and null-free (LeRobot's float columns) is a zero-copy
    view of the memory map; any other chunk is copied once, on load.
    """

    def __init__(self, column: pa.ChunkedArray, width: int):
        self.width = width
        self.chunks = [self._view(chunk, width) for chunk in column.chunks]
        # starts[c]: the row of chunk c's first value; starts[-1]: the number of rows.
        self.starts = np.cumsum([0] + [len(chunk) for chunk in self.chunks])

    @staticmethod
    def _view(chunk: pa.Array, width: int) -> np.ndarray:
        if pa.types.is_fixed_size_list(chunk.type) or pa.types.is_list(chunk.type):
            chunk = chunk.flatten()  # honours the chunk's offset; zero-copy for fixed-size lists
        try:
            values = chunk.to_numpy(zero_copy_only=True)
        except pa.ArrowInvalid:
            values = chunk.to_numpy(zero_copy_only=False)
        return values.reshape(-1, width)

    def __len__(self) -> int:
        return int(self.starts[-1])

    def read(self, start: int, stop: int) -> np.ndarray:
        """Rows [start, stop) as one (stop - start, width) array: a read-only view where they lie
        in one chunk, a copy otherwise."""
        first = int(np.searchsorted(self.starts, start, side="right")) - 1
        parts, row = [], start
        for c in range(first, len(self.chunks)):
            if row >= stop:
                break
            lo, hi = row - self.starts[c], min(stop, self.starts[c + 1]) - self.starts[c]
            parts.append(self.chunks[c][lo:hi])
            row = int(self.starts[c]) + hi
        return parts[0] if len(parts) == 1 else np.concatenate(parts)

    def unique(self) -> np.ndarray:
        """The distinct values of the column, chunk by chunk (nothing the size of the column is held)."""
        return np.unique(np.concatenate([np.unique(chunk) for chunk in self.chunks]))


class EpisodeTable:
    """Every episode of a dataset, addressed by LeRobot's global frame index.

    Attributes:
        length: (E,) episode lengths (a tensor).
        first_index: (E,) the global index of each episode's first frame.
        columns: "state" (D wide), "action" (A wide) and, with a label, "mode" (1 wide), each an
            `ArrowColumn` over the dataset's rows.
    """

    def __init__(
        self,
        columns: dict[str, ArrowColumn],
        first_row: np.ndarray,
        first_index: np.ndarray,
        length: np.ndarray,
    ):
        self.columns = columns
        self.first_row = first_row.astype(np.int64)
        self.first_index = first_index.astype(np.int64)
        self._length = length.astype(np.int64)
        self.length = torch.from_numpy(self._length)  # the same memory, as a tensor

    @classmethod
    def from_dataset(
        cls,
        repo_id: str | None,
        root: str,
        mode_key: str | None,
        min_length: int,
        k: int,
        num_modes: int | None = 2,
    ) -> EpisodeTable:
        """Open and check a local dataset: the label ``mode_key`` (None: not needed) must be 0/1,
        or in 0, ..., ``num_modes`` - 1 (`check_mode_labels`; None: any values, for metrics that
        only read ``c_t == 1``), and some episode must have at least ``min_length`` frames (the
        k-step decoders need t+k or t-k); shorter ones are kept, with a warning, and only the
        masks see the difference."""
        if not any(Path(root, "data").glob("*/*.parquet")):
            raise FileNotFoundError(
                f"BEAC reads its training windows from the dataset's files on disk, and {root} has none "
                "(a dataset streamed with --dataset.streaming=true?). Download it: drop --dataset.streaming "
                "(LeRobot's streaming loader cannot give BEAC's per-step mode label a time window: it stacks "
                "(1,) features as Python floats). A local dataset streams with --num_workers >= 1."
            )
        dataset = LeRobotDataset(repo_id or "local/dataset", root=root, video_backend=VIDEO_BACKEND)
        check_training_features(dataset, OBS_STATE, mode_key)
        arrow = dataset.hf_dataset.data  # the memory-mapped table; rows in global index order
        columns = {
            "state": ArrowColumn(arrow.column(OBS_STATE), dataset.features[OBS_STATE]["shape"][0]),
            "action": ArrowColumn(arrow.column(ACTION), dataset.features[ACTION]["shape"][0]),
        }
        if mode_key is not None:
            columns["mode"] = ArrowColumn(arrow.column(mode_key), 1)
        episodes = dataset.meta.episodes
        if len(episodes) == 0:
            raise ValueError(f"The dataset at {root} has no episodes.")
        first_index = np.asarray(episodes["dataset_from_index"], dtype=np.int64)
        length = np.asarray(episodes["dataset_to_index"], dtype=np.int64) - first_index
        # LeRobot writes the frames in index order, consecutive from the first one: row r holds
        # index base + r. Checked chunk by chunk, since the windows rely on it.
        index = ArrowColumn(arrow.column("index"), 1)
        base = int(index.chunks[0][0, 0]) if len(index) else 0
        for chunk, start in zip(index.chunks, index.starts, strict=False):
            if not np.array_equal(chunk[:, 0], np.arange(start, start + len(chunk)) + base):
                raise ValueError(
                    f"The frames of {root} are not stored in the order of their index, as LeRobot writes "
                    "them; rebuild the dataset with LeRobot's tools."
                )
        first_row = first_index - base
        if (first_row < 0).any() or (first_row + length).max() > len(index):
            raise ValueError(
                f"The episodes of {root} point past its frames; its meta/episodes do not match its data."
            )
        if mode_key is not None and num_modes is not None:
            check_mode_labels(columns["mode"].unique(), num_modes, mode_key, root)
        short = np.flatnonzero(length < min_length).tolist()
        if len(short) == len(length):
            raise ValueError(
                f"Every episode of {root} has fewer than {min_length} frames (the longest has {length.max()}), "
                f"too short for the k = {k} step future/past regularisers: they would have nothing to learn "
                "from. Lower --policy.k, or turn them off (--policy.beta=0 --policy.gamma=0)."
            )
        if short:
            # Their o_{t+k} / o_{t-k} lie outside the episode, so the masks leave them out of
            # L_future and L_past; they still train L_action and L_mode.
            logger.warning(
                "BEAC: %d of %d episodes of %s have fewer than %d frames (episodes %s%s); they train the "
                "action and mode heads but have no k = %d step targets for the future/past decoders.",
                len(short),
                len(length),
                root,
                min_length,
                short[:10],
                "..." if len(short) > 10 else "",
                k,
            )
        table = cls(columns, first_row, first_index, length)
        table._dataset = dataset  # keeps the memory maps the views point into alive
        return table

    def __len__(self) -> int:
        return len(self._length)

    def locate(self, index: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
        """(episode, offset in it) of each global frame index."""
        index = np.asarray(index.long().cpu()).reshape(-1)
        episode = np.searchsorted(self.first_index, index, side="right") - 1
        offset = index - self.first_index[episode.clip(min=0)]
        if (episode < 0).any() or (offset >= self._length[episode.clip(min=0)]).any():
            raise IndexError(
                "A sampled frame index is not in the loaded dataset: was the dataset re-recorded?"
            )
        return episode, offset

    def windows(
        self, index: torch.Tensor, length: int | None = None, burn_in: int = 0
    ) -> dict[str, torch.Tensor]:
        """Training windows for the sampled global frame indices (B,).

        ``length`` None: each frame's whole episode, padded to the longest of them (``burn_in``
        must be 0). ``length`` L: the ``burn_in`` steps before the sampled frame and the L steps
        from it on (robomimic's BC-RNN ``seq_length``, R2D2's burn-in), so that windows start
        anywhere in an episode. See the module docstring for the layout.

        Returns (W = burn_in + L, or the longest episode): "state" (B, W, D), "action" (B, W, A),
        "mode" (B, W) (with a label), "is_pad" (B, W), "episode" and "offset" (B,), and "frame"
        (B,), the position of the sampled frame in its window.
        """
        episode, offset = self.locate(index)
        if length is None:
            if burn_in:
                raise ValueError("burn_in needs windows of a given length; whole episodes start at step 0.")
            start, width = np.zeros_like(offset), int(self._length[episode].max())
        else:
            start, width = offset - burn_in, burn_in + length
        B = len(episode)
        out = {name: np.zeros((B, width, col.width), dtype=np.float32) for name, col in self.columns.items()}
        is_pad = np.ones((B, width), dtype=bool)
        for b, (e, s) in enumerate(zip(episode, start, strict=True)):
            lo, hi = max(int(s), 0), min(int(s) + width, int(self._length[e]))  # steps inside the episode
            rows = slice(int(self.first_row[e]) + lo, int(self.first_row[e]) + hi)
            for name, col in self.columns.items():
                out[name][b, lo - s : hi - s] = col.read(rows.start, rows.stop)
            is_pad[b, lo - s : hi - s] = False
        result = {name: torch.from_numpy(values) for name, values in out.items()}
        if "mode" in result:
            result["mode"] = result["mode"][..., 0]
        result.update(
            is_pad=torch.from_numpy(is_pad),
            episode=torch.from_numpy(episode),
            offset=torch.from_numpy(offset),
            frame=torch.from_numpy(offset - start),
        )
        return result

    def episodes(self, episodes: list[int] | range | None = None) -> dict[str, torch.Tensor]:
        """Whole episodes (all of them by default), padded to the longest: as `windows`."""
        chosen = np.arange(len(self)) if episodes is None else np.asarray(list(episodes), dtype=np.int64)
        return self.windows(torch.from_numpy(self.first_index[chosen]))


def check_mode_labels(labels: np.ndarray, num_modes: int, mode_key: str, root) -> None:
    """The mode labels c_t must be integers in [0, M): 0/1 for the paper's two modes.

    Raises:
        ValueError: naming the values found and what to train with instead.
    """
    values = np.unique(labels)
    if np.isin(values, np.arange(num_modes)).all():
        return
    if num_modes == 2:
        meaning = "0 (exploration policy) or 1 (task-oriented action)"
    else:
        meaning = f"an integer in [0, {num_modes}) (0 the sweep, 1 the task-oriented action, 2.. the extra exploration policies)"
    found = values[:10].tolist()
    fix = (
        f"The dataset has more modes than the policy's {num_modes}: train with one --policy.extra_exploration "
        "entry per mode value from 2 on (beac-record --probe keeps them with the dataset; training checks "
        "them against its settings), or fold the extra modes into the binary labelling (beac-fold-modes)."
        if values.min() >= 0 and np.all(values == np.round(values))
        else "Labels must be whole numbers from 0: relabel the dataset."
    )
    raise ValueError(
        f"The mode label '{mode_key}' of {root} must be {meaning}; found the values {found}. {fix}"
    )
