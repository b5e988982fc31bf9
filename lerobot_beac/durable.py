"""Durable recording into a LeRobotDataset (v3): a hard kill loses at most the episode in progress.

LeRobot 0.6 writes a dataset's frames (``data/chunk-*/file-*.parquet``) and its episode index
(``meta/episodes/chunk-*/file-*.parquet``, buffered ten episodes at a time) through ParquetWriters
that it closes only in `finalize()`, and a parquet file is readable only once its writer has
closed it (the footer). A recorder killed with SIGKILL, by the OOM killer or a power loss leaves
files that pyarrow cannot read, and `LeRobotDataset(...)` and `LeRobotDataset.resume` fail on them
(upstream lerobot#3522). This module has the one job of keeping such a dataset usable:

* `make_durable` (once, after `LeRobotDataset.create` or `resume`) and `commit_episode` (after
  every `save_episode`): each saved episode goes into files of its own, which are closed, so
  complete, and synced to disk before the next episode starts. A kill between two saves leaves a
  dataset LeRobot opens as it is. `finalize` ends the recording.
* `inspect` and `repair`, for what a kill *inside* `save_episode` (a few milliseconds per episode)
  or a recorder without durability left: the dataset is cut back to the longest prefix of
  episodes whose metadata and frames are complete and agree, and every file taken out or
  rewritten is moved first to a backup folder beside the dataset (``<root>.damaged-<time>``), so
  that a repair never destroys data silently.

The price of durability is two files per episode instead of two per ~100 MB, and the time to
close and sync them (``benchmarks/record_speed.py`` measures it). LeRobot reads such a dataset as
it reads the files a resumed recording starts; its readers and dataset tools handle any number.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
from lerobot.datasets.compute_stats import aggregate_stats
from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata
from lerobot.datasets.io_utils import write_stats
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.datasets.utils import DEFAULT_EPISODES_PATH, INFO_PATH, STATS_PATH, DatasetInfo

# A copy of meta/info.json as of the last committed episode: LeRobot rewrites info.json in
# place in every save_episode, so a kill at that instant leaves it cut short. Removed by `finalize`.
COMMITTED_INFO_PATH = "meta/info.committed.json"
_TASKS_PATH = "meta/tasks.parquet"


class _OneEpisodePerFile(LeRobotDatasetMetadata):
    """LeRobot's metadata, with every data and episodes file full after one episode.

    LeRobot appends an episode to the file of the previous one unless that file has reached
    ``data_files_size_in_mb``, and it reopens a closed file by overwriting it. With a limit of
    zero its own rotation starts new files for every episode, so closing the writers after each
    episode loses nothing. Only the limit seen by the writers changes: info.json keeps its value.
    """

    @property
    def data_files_size_in_mb(self) -> int:
        return 0


def make_durable(dataset: LeRobotDataset) -> None:
    """Make every episode that ``dataset`` (just created or resumed) saves durable once committed."""
    meta, writer = dataset.meta, dataset.writer
    missing = [
        name
        for owner, name in [(meta, "_close_writer"), (writer, "close_writer"), (meta, "_pq_writer")]
        if not hasattr(owner, name)
    ]
    if writer is None or missing or type(meta) not in (LeRobotDatasetMetadata, _OneEpisodePerFile):
        raise RuntimeError(
            f"Durable recording does not know this LeRobot's dataset writer (missing {missing}); it was "
            "written for lerobot 0.6.x, the version pyproject.toml pins. Install that version."
        )
    meta.__class__ = _OneEpisodePerFile
    _save_committed_info(dataset.root)


def commit_episode(dataset: LeRobotDataset) -> None:
    """After `save_episode`: close the episode's files (their footers) and sync them to disk."""
    dataset.writer.close_writer()
    dataset.meta._close_writer()  # writes the buffered episodes metadata first
    root = Path(dataset.root)
    latest = dataset.meta.latest_episode
    files = [
        root
        / dataset.meta.data_path.format(
            chunk_index=int(np.ravel(latest["data/chunk_index"])[0]),
            file_index=int(np.ravel(latest["data/file_index"])[0]),
        ),
        root
        / DEFAULT_EPISODES_PATH.format(
            chunk_index=int(np.ravel(latest["meta/episodes/chunk_index"])[0]),
            file_index=int(np.ravel(latest["meta/episodes/file_index"])[0]),
        ),
        root / STATS_PATH,
        root / _TASKS_PATH,
    ]
    for path in files:
        _fsync(path)
    _save_committed_info(root)


def finalize(dataset: LeRobotDataset) -> None:
    """`dataset.finalize()`, then drop the copy of info.json that only a crashed recording needs."""
    dataset.finalize()
    (Path(dataset.root) / COMMITTED_INFO_PATH).unlink(missing_ok=True)


def write_atomically(path: Path, text: str) -> None:
    """Replace ``path`` by ``text``: on disk either the old or the new contents, never a mix."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync(path.parent)


def _save_committed_info(root: Path) -> None:
    write_atomically(root / COMMITTED_INFO_PATH, (root / INFO_PATH).read_text())
    _fsync(root / INFO_PATH)


def _fsync(path: Path) -> None:
    if not path.exists():
        return
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


# ----------------------------------------------------------------------------------- repair
@dataclass
class Damage:
    """What a killed recording left at ``root``, and what `repair` does about it.

    Attributes:
        episodes: the complete episodes kept (the longest verified prefix), and their frames.
        listed: the episodes meta/info.json counts (it is rewritten before their files close).
        problems: what is wrong, in words.
        drop: files moved out of the dataset (unreadable, or holding only dropped episodes).
        trim: files that also hold dropped episodes: kept, rewritten without them.
        info: the dataset's info.json contents (from the committed copy if info.json is damaged).
    """

    root: Path
    episodes: int
    frames: int
    listed: int
    problems: list[str] = field(default_factory=list)
    drop: list[Path] = field(default_factory=list)
    trim: list[Path] = field(default_factory=list)
    info: dict = field(default_factory=dict)
    backup: Path | None = None

    def describe(self) -> str:
        lost = max(self.listed - self.episodes, 0)
        return (
            f"{self.root} was left incomplete by a recording that was killed before it finished "
            f"({'; '.join(self.problems)}): its {self.episodes} complete episodes ({self.frames} frames) "
            "can be kept, "
            + (
                f"the {lost} more that meta/info.json lists cannot"
                if lost
                else "the episode being saved cannot"
            )
        )

    def __str__(self) -> str:
        lost = max(self.listed - self.episodes, 0)
        dropped = (
            f"dropped the {lost} episode(s) meta/info.json listed beyond them (not completely saved)"
            if lost
            else "dropped only the episode that was being saved"
        )
        return (
            f"Repaired {self.root}, left incomplete by a killed recording ({'; '.join(self.problems)}): kept "
            f"its {self.episodes} complete episodes ({self.frames} frames), {dropped}; every file taken out "
            f"or rewritten is in {self.backup}"
        )


def inspect(root: Path) -> Damage | None:
    """The damage a killed recording left in the dataset at ``root``, or None if it has none.

    Reads only. Checks that meta/info.json parses, that every parquet file of data/ and
    meta/episodes/ is complete, and walks the episodes in order while their metadata rows
    follow each other and their frames are all in the data file the row names.
    """
    root = Path(root)
    problems: list[str] = []
    try:
        info = json.loads((root / INFO_PATH).read_text())
    except (OSError, json.JSONDecodeError) as err:
        committed = root / COMMITTED_INFO_PATH
        if not committed.exists():
            raise ValueError(
                f"{root / INFO_PATH} is damaged ({err}) and there is no copy of it ({COMMITTED_INFO_PATH}) "
                "to restore it from: this is not damage a killed durable recording leaves."
            ) from None
        info = json.loads(committed.read_text())
        problems.append(f"{INFO_PATH} cut short")

    meta_files = sorted((root / "meta/episodes").glob("*/*.parquet"))
    data_files = sorted((root / "data").glob("*/*.parquet"))
    tables, unreadable = {}, []
    for path in meta_files + data_files:
        try:
            columns = None if path in meta_files else ["index", "episode_index"]
            tables[path] = pq.read_table(path, columns=columns)
        except Exception:  # noqa: BLE001  (pyarrow raises ArrowInvalid, OSError, ...: all mean unreadable)
            unreadable.append(path)
    if unreadable:
        problems.append(
            f"{len(unreadable)} parquet file(s) without their footer ({', '.join(_rel(root, p) for p in unreadable)})"
        )

    kept, frames, kept_rows = 0, 0, {}
    for path in meta_files:
        if path not in tables:
            break
        rows = tables[path].to_pylist()
        chunk_file = _chunk_file(path)
        complete = True
        for row in rows:
            data_path = root / info["data_path"].format(
                chunk_index=row["data/chunk_index"], file_index=row["data/file_index"]
            )
            if not (
                row["episode_index"] == kept
                and row["dataset_from_index"] == frames
                and row["dataset_to_index"] == frames + row["length"]
                and (row["meta/episodes/chunk_index"], row["meta/episodes/file_index"]) == chunk_file
                and _frames_in(tables.get(data_path), kept) == (frames, frames + row["length"])
            ):
                complete = False
                break
            kept_rows.setdefault(path, []).append(row)
            kept, frames = kept + 1, frames + row["length"]
        if not complete:
            break
    kept = min(kept, info["total_episodes"])
    frames = sum(r["length"] for rows in kept_rows.values() for r in rows if r["episode_index"] < kept)
    if info["total_episodes"] != kept or info["total_frames"] != frames:
        problems.append(
            f"meta/info.json lists {info['total_episodes']} episodes, {kept} are complete"
            if info["total_episodes"] != kept
            else f"meta/info.json lists {info['total_frames']} frames, the episodes hold {frames}"
        )

    drop, trim = [], []
    for path, table in tables.items():
        column = table.column("episode_index").to_numpy()
        if len(column) == 0 or column.min() >= kept:
            drop.append(path)
        elif column.max() >= kept:
            trim.append(path)
    drop += unreadable
    if drop or trim:
        extra = sorted(_rel(root, p) for p in drop + trim if p not in unreadable)
        if extra:
            problems.append(f"file(s) holding episodes past the complete ones ({', '.join(extra)})")
    if not problems:
        return None
    return Damage(root, kept, frames, info["total_episodes"], problems, sorted(drop), sorted(trim), info)


def repair(root: Path) -> Damage | None:
    """Cut the dataset at ``root`` back to its complete episodes (`inspect`); None if it was intact.

    Every file removed or rewritten (parquet files, info.json, stats.json) is first moved or
    copied to ``<root>.damaged-<time>`` with its path inside the dataset. stats.json is rebuilt
    from the kept episodes' own statistics (meta/episodes), as LeRobot aggregates them.
    """
    root = Path(root)
    damage = inspect(root)
    if damage is None:
        return None
    backup = root.with_name(f"{root.name}.damaged-{time.strftime('%Y%m%d-%H%M%S')}")
    while backup.exists():
        backup = backup.with_name(backup.name + "+")
    damage.backup = backup
    for path in damage.drop:
        _backup(root, path, backup, move=True)
    for path in damage.trim:
        _backup(root, path, backup, move=False)
        table = pq.read_table(path)
        table = table.filter(np.asarray(table.column("episode_index").to_numpy() < damage.episodes))
        tmp = path.with_name(path.name + ".tmp")
        pq.write_table(table, tmp, compression="snappy")
        os.replace(tmp, path)

    info = dict(damage.info)
    info.update(
        total_episodes=damage.episodes,
        total_frames=damage.frames,
        splits={"train": f"0:{damage.episodes}"} if damage.episodes else {},
    )
    if damage.episodes == 0:
        info["total_tasks"] = 0
        if (root / _TASKS_PATH).exists():
            _backup(root, root / _TASKS_PATH, backup, move=True)
    for name in (INFO_PATH, STATS_PATH):
        if (root / name).exists():
            _backup(root, root / name, backup, move=False)
    write_atomically(root / INFO_PATH, json.dumps(DatasetInfo.from_dict(info).to_dict(), indent=4))
    stats = _kept_stats(root, damage)
    if stats is not None:
        write_stats(stats, root)
    _save_committed_info(root)
    return damage


def _kept_stats(root: Path, damage: Damage) -> dict | None:
    """The dataset statistics of the kept episodes, aggregated from each episode's own."""
    per_episode = []
    for path in sorted((root / "meta/episodes").glob("*/*.parquet")):
        for row in pq.read_table(path).to_pylist():
            stats: dict = {}
            for key, value in row.items():
                parts = key.split("/")
                if parts[0] != "stats" or len(parts) != 3 or value is None:
                    continue
                feature, stat = parts[1], parts[2]
                array = np.asarray(value, dtype=np.float64)
                if (
                    damage.info["features"].get(feature, {}).get("dtype") in ("image", "video")
                    and stat != "count"
                ):
                    array = array.reshape(-1, 1, 1)
                stats.setdefault(feature, {})[stat] = array
            per_episode.append(stats)
    return aggregate_stats(per_episode) if per_episode else None


def _frames_in(table, episode_index: int) -> tuple[int, int] | None:
    """The [first, last + 1) global frame indices of an episode in a data table, if contiguous."""
    if table is None:
        return None
    episodes = table.column("episode_index").to_numpy()
    index = table.column("index").to_numpy()[episodes == episode_index]
    if len(index) == 0 or not np.array_equal(index, np.arange(index[0], index[0] + len(index))):
        return None
    return int(index[0]), int(index[-1]) + 1


def _chunk_file(path: Path) -> tuple[int, int]:
    return int(path.parent.name.split("-")[1]), int(path.stem.split("-")[1])


def _backup(root: Path, path: Path, backup: Path, move: bool) -> None:
    target = backup / path.relative_to(root)
    target.parent.mkdir(parents=True, exist_ok=True)
    if move:
        shutil.move(path, target)
    else:
        shutil.copy2(path, target)


def _rel(root: Path, path: Path) -> str:
    return str(path.relative_to(root))
