"""Record scripted demonstrations of `InvisiblePush-v0` into a LeRobotDataset (v3).

Episodes are written with LeRobot's own API (`LeRobotDataset.create` / `resume`,
`add_frame`, `save_episode`, `finalize`). Attempt k uses the env seed ``seed + k``; only
successful demonstrations are saved, and the demonstrator's success rate over all attempts is
reported. An interrupted run (Ctrl-C, SIGTERM) finalizes the episodes saved so far; running
again with ``resume=True`` continues with the next seed until the dataset holds
``num_episodes`` episodes.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import threading
import time
from dataclasses import MISSING, asdict, dataclass, field, fields
from pathlib import Path

import datasets
import gymnasium as gym
import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.utils.constants import ACTION, OBS_STATE
from tqdm import tqdm

from gym_invisible_push import ENV_ID, TASK_DESCRIPTION
from lerobot_beac.dataset import (
    FPS,
    MODE_KEY,
    RECORDING_INFO_PATH,
    ROBOT_TYPE,
    VIDEO_BACKEND,
    invisible_push_features,
)
from lerobot_beac.demonstrator import DemonstratorConfig, ScriptedDemonstrator, run_episode
from lerobot_beac.exploration import ExplorationPolicy, SweepExplorationConfig

logger = logging.getLogger(__name__)

RECORDING_FORMAT = 1


class RecordingError(RuntimeError):
    """A recording request that cannot be carried out; the message says why and what to do."""


class RecordingInterrupted(Exception):
    """Recording stopped by the user; the episodes saved so far are finalized and kept."""

    def __init__(self, summary: RecordingSummary):
        super().__init__(str(summary))
        self.summary = summary


@dataclass
class RecordingConfig:
    """What to record and where.

    Attributes:
        repo_id: dataset id, e.g. ``"<hf_user>/invisible_push_demos"``.
        root: local dataset folder; must not exist unless ``resume``.
        num_episodes: number of (successful) demonstrations the dataset should hold.
        seed: env seed of the first attempt; attempt k uses ``seed + k``.
        resume: append to the dataset at ``root`` until it holds ``num_episodes`` episodes.
        push_to_hub: upload the dataset with `LeRobotDataset.push_to_hub` when done.
        private: create the Hub repository as private.
        ft_noise_std: wrist force/torque noise of the env (N, N m).
    """

    repo_id: str
    root: Path
    num_episodes: int
    seed: int = 0
    resume: bool = False
    push_to_hub: bool = False
    private: bool = False
    ft_noise_std: float = 0.0

    def __post_init__(self):
        self.root = Path(self.root)
        if self.num_episodes < 1:
            raise RecordingError(f"num_episodes must be at least 1, got {self.num_episodes}.")
        if self.ft_noise_std < 0:
            raise RecordingError(f"ft_noise_std must be >= 0, got {self.ft_noise_std}.")


@dataclass
class RecordingInfo:
    """Contents of the dataset's `meta/beac_recording.json` sidecar."""

    seed: int
    env_id: str = ENV_ID
    env_kwargs: dict = field(default_factory=dict)
    exploration: dict = field(default_factory=lambda: SweepExplorationConfig().to_dict())
    demonstrator: dict = field(default_factory=lambda: asdict(DemonstratorConfig()))
    attempts: int = 0
    episodes: list[dict] = field(default_factory=list)  # {"episode_index", "seed", "frames", "switch_step"}
    failed_seeds: list[int] = field(default_factory=list)
    format: int = RECORDING_FORMAT

    @classmethod
    def load(cls, root: Path) -> RecordingInfo:
        """Read the sidecar of the dataset at ``root``.

        Raises:
            RecordingError: the file is missing, or damaged (cut short by an editor crash or a
                full disk, not JSON, fields missing, unknown or of the wrong type). Checked here,
                before anything is opened for writing, so that a damaged file costs one clear
                message rather than a traceback from deep inside a resume or a replay.
        """
        path = Path(root) / RECORDING_INFO_PATH
        if not path.exists():
            raise RecordingError(
                f"{path} is missing: the dataset at {root} was not recorded by beac-record, so it "
                "cannot be resumed or replayed. Record into a new --root instead."
            )
        try:
            text = path.read_text()
        except (OSError, UnicodeDecodeError) as err:
            raise _damaged(path, f"unreadable: {err}") from None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as err:
            raise _damaged(path, f"not valid JSON: {err}") from None
        problem = _sidecar_problem(data)
        if problem:
            raise _damaged(path, problem)
        return cls(**data)

    def save(self, root: Path) -> None:
        path = Path(root) / RECORDING_INFO_PATH
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(asdict(self), indent=2))
        os.replace(tmp, path)  # atomic: an interruption never leaves a half-written file


# What `RecordingInfo.load` accepts, field by field (JSON types: no tuples, bool is not an int).
_SIDECAR_TYPES = {
    "seed": int,
    "env_id": str,
    "env_kwargs": dict,
    "exploration": dict,
    "demonstrator": dict,
    "attempts": int,
    "episodes": list,
    "failed_seeds": list,
    "format": int,
}


_EPISODE_KEYS = ("episode_index", "seed")  # what the readers of an entry of `episodes` rely on


def _is_a(value, kind: type) -> bool:
    return isinstance(value, kind) and not (kind is int and isinstance(value, bool))


def _sidecar_problem(data) -> str | None:
    """What is wrong with the parsed contents of a sidecar, or None if it can be used."""
    if not isinstance(data, dict):
        return f"not a JSON object but {type(data).__name__}"
    required = {
        f.name for f in fields(RecordingInfo) if f.default is MISSING and f.default_factory is MISSING
    }
    unknown, missing = sorted(set(data) - set(_SIDECAR_TYPES)), sorted(required - set(data))
    if unknown or missing:
        return "; ".join(
            f"{what} fields {names}" for what, names in [("unknown", unknown), ("missing", missing)] if names
        )
    for name, kind in _SIDECAR_TYPES.items():
        if name in data and not _is_a(data[name], kind):
            return f"field '{name}' should be a {kind.__name__}, not {type(data[name]).__name__}"
    for i, episode in enumerate(data.get("episodes", [])):
        if not (isinstance(episode, dict) and all(_is_a(episode.get(k), int) for k in _EPISODE_KEYS)):
            return f"entry {i} of 'episodes' lacks an integer 'episode_index' or 'seed'"
    if not all(_is_a(seed, int) for seed in data.get("failed_seeds", [])):
        return "'failed_seeds' holds a value that is not an integer"
    return None


def _damaged(path: Path, problem: str) -> RecordingError:
    """The one-line error for a sidecar that exists but cannot be used, with what to do."""
    return RecordingError(
        f"{path} is damaged ({problem}), so the recording's settings and episode seeds cannot be read. "
        "The dataset itself was not changed: its episodes are intact and still train as they are. "
        "To resume or replay it, restore that file from a backup, or from the dataset's copy on the "
        "Hugging Face Hub if it was pushed."
    )


@dataclass
class RecordingSummary:
    root: Path
    episodes: int
    frames: int
    new_episodes: int
    new_frames: int
    attempts: int
    successes: int
    seconds: float
    interrupted: bool = False

    @property
    def success_rate(self) -> float:
        return self.successes / self.attempts if self.attempts else float("nan")

    def __str__(self) -> str:
        if self.attempts == 0 and not self.interrupted:
            return f"Nothing to record: the dataset at {self.root} already holds {self.episodes} episodes ({self.frames} frames)"
        head = "Interrupted after" if self.interrupted else "Recorded"
        return (
            f"{head} {self.new_episodes} episodes ({self.new_frames} frames) in {self.seconds:.1f} s; "
            f"demonstrator success {100 * self.success_rate:.1f}% ({self.successes}/{self.attempts} attempts); "
            f"dataset: {self.episodes} episodes, {self.frames} frames at {self.root}"
        )


def _open_dataset(cfg: RecordingConfig, env_kwargs: dict) -> tuple[LeRobotDataset, RecordingInfo]:
    exists = cfg.root.exists() and any(cfg.root.iterdir())
    if exists and not cfg.resume:
        raise RecordingError(
            f"A dataset already exists at {cfg.root}. Pass --resume to add episodes to it, "
            "or choose another --root. Nothing was written."
        )
    if not exists:
        if cfg.resume:
            raise RecordingError(f"Nothing to resume: no dataset at {cfg.root}. Drop --resume to create one.")
        if cfg.root.exists():
            cfg.root.rmdir()  # an empty folder: LeRobotDataset.create wants to make it itself
        dataset = LeRobotDataset.create(
            repo_id=cfg.repo_id,
            fps=FPS,
            features=invisible_push_features(),
            root=cfg.root,
            robot_type=ROBOT_TYPE,
            use_videos=False,
            video_backend=VIDEO_BACKEND,
        )
        info = RecordingInfo(seed=cfg.seed, env_kwargs=env_kwargs)
        info.save(cfg.root)
        return dataset, info

    info = RecordingInfo.load(cfg.root)
    mismatches = {
        name: (stored, asked)
        for name, stored, asked in [
            ("seed", info.seed, cfg.seed),
            ("env_kwargs", info.env_kwargs, env_kwargs),
            ("exploration", info.exploration, SweepExplorationConfig().to_dict()),
            ("demonstrator", info.demonstrator, asdict(DemonstratorConfig())),
        ]
        if stored != asked
    }
    if mismatches:
        details = "; ".join(f"{k}: dataset has {v[0]}, this run has {v[1]}" for k, v in mismatches.items())
        raise RecordingError(
            f"Cannot resume {cfg.root}: it was recorded with other settings ({details}). "
            "Resume with the same settings, or record into a new --root."
        )
    dataset = LeRobotDataset.resume(repo_id=cfg.repo_id, root=cfg.root, video_backend=VIDEO_BACKEND)
    if dataset.meta.total_episodes != len(info.episodes):
        dataset.finalize()
        raise RecordingError(
            f"Cannot resume {cfg.root}: its metadata lists {dataset.meta.total_episodes} episodes but "
            f"{RECORDING_INFO_PATH} lists {len(info.episodes)} (was a recording killed without "
            "finalizing?). Record into a new --root."
        )
    missing = set(invisible_push_features()) - set(dataset.features)
    if missing:
        dataset.finalize()
        raise RecordingError(f"Cannot resume {cfg.root}: it lacks the features {sorted(missing)}.")
    return dataset, info


class _StopRequest:
    """Turns SIGINT and SIGTERM into a request that the recording loop checks between frames.

    An exception raised at an arbitrary point (inside LeRobot's `save_episode`, say) could
    leave the dataset half-written; a request is honoured where nothing is being written: the
    unfinished episode is dropped and the saved ones are finalized. A second signal aborts at once.
    """

    def __init__(self):
        self.requested = False
        self._previous = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():  # signals reach the main thread only
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        logger.warning("Stopping: keeping the episodes saved so far (signal again to abort at once).")

    def __exit__(self, *exc):
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


class _EpisodeAborted(Exception):
    pass


def record_demonstrations(cfg: RecordingConfig, progress: bool = True) -> RecordingSummary:
    """Record until the dataset at ``cfg.root`` holds ``cfg.num_episodes`` demonstrations.

    Raises:
        RecordingError: the dataset exists without ``resume``, or cannot be resumed.
        RecordingInterrupted: after Ctrl-C or SIGTERM (or a KeyboardInterrupt), once the
            episodes saved so far have been finalized; it carries the summary.
    """
    env_kwargs = {"ft_noise_std": cfg.ft_noise_std}
    dataset, info = _open_dataset(cfg, env_kwargs)
    start_episodes, start_frames = dataset.meta.total_episodes, dataset.meta.total_frames
    env = gym.make(ENV_ID, **env_kwargs)
    demonstrator = ScriptedDemonstrator(env, ExplorationPolicy(SweepExplorationConfig(**info.exploration)))

    stop = _StopRequest()

    def add_frame(obs, action, mode):
        if stop.requested:
            raise _EpisodeAborted
        dataset.add_frame(
            {
                OBS_STATE: obs["agent_pos"],
                ACTION: action,
                MODE_KEY: np.array([mode], dtype=np.float32),
                "task": TASK_DESCRIPTION,
            }
        )

    # `datasets` prints a progress bar for every saved episode; ours covers the whole run.
    bars_were_enabled = datasets.is_progress_bar_enabled()
    datasets.disable_progress_bars()
    t0 = time.perf_counter()
    attempts0, successes = info.attempts, 0
    interrupted = False
    bar = tqdm(
        total=cfg.num_episodes,
        initial=min(start_episodes, cfg.num_episodes),
        desc="Recording demonstrations",
        unit="ep",
        disable=not progress,
    )
    try:
        with stop:
            while len(info.episodes) < cfg.num_episodes and not stop.requested:
                seed = info.seed + info.attempts
                try:
                    result = run_episode(env, demonstrator, seed=seed, on_step=add_frame)
                except _EpisodeAborted:
                    break
                info.attempts += 1
                if result["success"]:
                    dataset.save_episode()
                    successes += 1
                    info.episodes.append(
                        {
                            "episode_index": len(info.episodes),
                            "seed": seed,
                            "frames": result["frames"],
                            "switch_step": result["switch_step"],
                        }
                    )
                    bar.update(1)
                else:
                    dataset.clear_episode_buffer()
                    info.failed_seeds.append(seed)
                bar.set_postfix(success=f"{successes / (info.attempts - attempts0):.0%}")
        interrupted = stop.requested
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.close()
        if dataset.has_pending_frames():
            dataset.clear_episode_buffer()  # the interrupted episode is incomplete: drop it
        dataset.finalize()
        info.save(cfg.root)
        env.close()
        if bars_were_enabled:
            datasets.enable_progress_bars()

    summary = RecordingSummary(
        root=cfg.root,
        episodes=dataset.meta.total_episodes,
        frames=dataset.meta.total_frames,
        new_episodes=dataset.meta.total_episodes - start_episodes,
        new_frames=dataset.meta.total_frames - start_frames,
        attempts=info.attempts - attempts0,
        successes=successes,
        seconds=time.perf_counter() - t0,
        interrupted=interrupted,
    )
    if interrupted:
        raise RecordingInterrupted(summary)
    if cfg.push_to_hub:
        logger.info("Pushing %s to the Hugging Face Hub", cfg.repo_id)
        dataset.push_to_hub(private=cfg.private, tags=["beac", "invisible-push", "lerobot"])
    return summary
