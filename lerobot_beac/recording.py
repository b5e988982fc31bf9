"""Record scripted demonstrations of `InvisiblePush-v0` into a LeRobotDataset (v3).

Episodes are written with LeRobot's own API (`LeRobotDataset.create` / `resume`,
`add_frame`, `save_episode`, `finalize`). Attempt k uses the env seed ``seed + k``; only
successful demonstrations are saved, and the demonstrator's success rate over all attempts is
reported. An interrupted run (Ctrl-C, SIGTERM) finalizes the episodes saved so far; running
again with ``resume=True`` continues with the next seed until the dataset holds
``num_episodes`` episodes.

Recording is durable (`lerobot_beac.durable`): every saved episode is on disk in complete files,
and the sidecar is rewritten (atomically) after every attempt, so a hard kill (SIGKILL, power
loss, OOM) loses at most the episode in progress. A kill inside the few milliseconds of saving an
episode, or one of a recorder without durability, leaves files LeRobot cannot read; ``resume``
repairs such a dataset first (`durable.repair`: back to its complete episodes, a backup of every
file it changes) and brings the sidecar in line with it, so that the seeds continue where the
kept episodes end. Without ``resume`` such a dataset is reported in one line that names the fix.

Where the recording is described, and why twice:

* ``meta/beac_recording.json`` (`RecordingInfo`), the full record: the first seed, every
  attempt, the failed seeds, the seed, length and switch step of every episode. beac-record
  writes it; LeRobot's dataset tools (``lerobot-edit-dataset`` delete_episodes, split, merge,
  ...) rebuild meta/ without it.
* the dataset itself, which those tools do carry: every frame's env seed (``beac.env_seed``) and
  the settings kept with that feature in ``meta/info.json`` (see `lerobot_beac.dataset`).

`read_recording` is the one reader (resume, replay, beac-observability). With a sidecar, the
sidecar is used, after checking that it describes the dataset's episodes (same number, and the
same seeds as the frames carry). Without one, a dataset whose frames carry seeds is *derived*:
its `RecordingInfo` is rebuilt from the frames (settings, each episode's seed and length) and
a warning says what happened. A derived dataset replays exactly. It resumes with the same
settings check, from the seed after the largest one it holds (or ``--seed``, if that is
larger), so no seed already in it is used again; the seeds of episodes deleted from it or held
by other splits are not known, which the warning says. Its sidecar is not recreated: the
original's attempt counts and failed seeds are unknown, and a dataset described by its frames
alone stays consistent through further edits. Datasets recorded before the seed column work
as before while they have their sidecar; without it they cannot be replayed, and say so.
"""

from __future__ import annotations

import json
import logging
import signal
import threading
import time
from dataclasses import MISSING, asdict, dataclass, field, fields
from pathlib import Path

import datasets
import gymnasium as gym
import numpy as np
from lerobot.datasets.io_utils import load_info
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.datasets.utils import INFO_PATH, DatasetInfo
from lerobot.utils.constants import ACTION, OBS_STATE
from tqdm import tqdm

from gym_invisible_push import ENV_ID, MAX_EPISODE_STEPS, TASK_DESCRIPTION
from gym_invisible_push.layout import resolve_layout
from lerobot_beac import durable
from lerobot_beac.dataset import (
    MODE_KEY,
    RECORDING_INFO_PATH,
    ROBOT_TYPE,
    SEED_KEY,
    VIDEO_BACKEND,
    DatasetSpec,
    episode_seeds,
    invisible_push_features,
    recording_features,
    recording_settings,
)
from lerobot_beac.demonstrator import (
    PROBE,
    PROBE_MODE_NAMES,
    TASK,
    DemonstratorConfig,
    ScriptedDemonstrator,
    run_episode,
)
from lerobot_beac.exploration import (
    ExplorationPolicy,
    SweepExplorationConfig,
    exploration_config,
    exploration_spec,
)
from lerobot_beac.fast_save import skip_embedding_without_images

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
        layout: overrides of the env's task geometry (`gym_invisible_push.TaskLayout` fields, JSON
            values), e.g. ``{"object_range": 0.15, "home_xy": [0.975, 0.6166666666666667]}``;
            None: the default.
        exploration: overrides of the sweep's parameters (`SweepExplorationConfig` fields), e.g.
            ``{"num_lanes": 5, "sweep_length": 0.44}``; None: the default pattern.
        exploration_table: instead of the sweep, an explicit exploration policy: a list of
            actions cycled in order (a robot's, designed with ``beac-teleop --design-exploration``);
            kept in the settings as ``{"table": [...]}``, which training checks against
            ``--policy.exploration_table``.
        max_episode_steps: the env's step limit (truncation); None: the registered 200.
        probe: record the three-mode demonstrator (issue 9): sweep (c_t = 0) until the first touch,
            the local probing pattern (c_t = 2) once, then the push (c_t = 1); a dict of
            `ProbeExplorationConfig` overrides (``{}``: the default probe). None: the paper's two modes.
        durable: make every saved episode durable (`lerobot_beac.durable`); False leaves LeRobot's
            own buffering, under which a hard kill makes the whole dataset unreadable (kept for
            ``benchmarks/record_speed.py``, which measures what durability costs).
        spec: what the frames hold and what made them (`DatasetSpec`): the sim's by default, a
            LeRobot robot's for beac-teleop on a robot; a resume must have the same.

    The task options (``layout``, ``exploration`` or ``exploration_table``, ``max_episode_steps``,
    ``probe``) are kept in the recording's settings (`env_kwargs`, `exploration`, and with
    ``probe`` the ``mode_names`` and ``extra_exploration``), so that a resume must use them and a
    replay rebuilds the same env. Values at their defaults add nothing: a default recording's
    settings are those of datasets recorded before these options existed.
    """

    repo_id: str
    root: Path
    num_episodes: int
    seed: int = 0
    resume: bool = False
    push_to_hub: bool = False
    private: bool = False
    ft_noise_std: float = 0.0
    layout: dict | None = None
    exploration: dict | None = None
    max_episode_steps: int | None = None
    probe: dict | None = None
    durable: bool = True
    exploration_table: list[list[float]] | None = None
    spec: DatasetSpec = field(default_factory=DatasetSpec)

    def __post_init__(self):
        self.root = Path(self.root)
        if self.num_episodes < 1:
            raise RecordingError(f"num_episodes must be at least 1, got {self.num_episodes}.")
        if self.ft_noise_std < 0:
            raise RecordingError(f"ft_noise_std must be >= 0, got {self.ft_noise_std}.")
        if self.max_episode_steps is not None and not (
            _is_a(self.max_episode_steps, int) and self.max_episode_steps >= 1
        ):
            raise RecordingError(
                f"max_episode_steps must be an integer >= 1, got {self.max_episode_steps!r}."
            )
        for name, check in [
            ("layout", self.env_kwargs),
            ("exploration", self.exploration_settings),
            ("probe", self.mode_settings),
        ]:
            try:
                check()
            except (ValueError, TypeError) as err:
                raise RecordingError(f"Bad {name}: {err}") from None

    def env_kwargs(self) -> dict:
        """The env's keyword arguments as the recording's settings keep them (JSON values).

        ``layout`` holds only the fields that differ from the default layout (tuples as lists),
        ``max_episode_steps`` is there only when it is not the registered limit.
        """
        kwargs = {"ft_noise_std": self.ft_noise_std}
        layout = resolve_layout(self.layout).overrides() if self.layout is not None else {}
        if layout:
            kwargs["layout"] = layout
        if self.max_episode_steps is not None and self.max_episode_steps != MAX_EPISODE_STEPS:
            kwargs["max_episode_steps"] = self.max_episode_steps
        return kwargs

    def exploration_settings(self) -> dict:
        """The sweep's parameters, all of them, as the recording's settings keep them; or the
        explicit table, as ``{"table": [[...], ...]}``."""
        if self.exploration_table is not None:
            if self.exploration is not None:
                raise ValueError("give the sweep's parameters or an explicit table, not both")
            return {"table": exploration_table_settings(self.exploration_table)}
        if self.exploration is not None and not isinstance(self.exploration, dict):
            raise ValueError(f"expected a dict of SweepExplorationConfig fields, got {self.exploration!r}")
        return SweepExplorationConfig.from_dict(self.exploration or {}).to_dict()

    def mode_settings(self) -> dict:
        """The mode names and the exploration policies of c_t >= 2 as the settings keep them:
        nothing for the paper's two modes."""
        if self.probe is None:
            return {}
        if not isinstance(self.probe, dict):
            raise ValueError(f"expected a dict of ProbeExplorationConfig fields, got {self.probe!r}")
        return {
            "mode_names": list(PROBE_MODE_NAMES),
            "extra_exploration": [exploration_spec({"type": "probe", **self.probe})],
        }


def exploration_table_settings(table) -> list[list[float]]:
    """An action table as the recording's settings (and a table file) keep it: a non-empty list of
    actions of one size, each value the shortest decimal of its float32 (as the policy holds it).

    Raises:
        ValueError: not such a list, or a value that is not a finite number.
    """
    try:
        actions = np.asarray(table, dtype=np.float32)
    except (TypeError, ValueError):
        raise ValueError(
            f"an exploration table is a list of actions of one size, got {table!r:.200}"
        ) from None
    if actions.ndim != 2 or len(actions) == 0 or actions.shape[1] == 0:
        raise ValueError(
            f"an exploration table is a non-empty list of actions of one size, got shape {actions.shape}"
        )
    if not np.isfinite(actions).all():
        raise ValueError("the exploration table holds a value that is not a finite number")
    return [[float(str(value)) for value in action] for action in actions]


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
    # Every attempt made by a person with beac-teleop (`lerobot_beac.teleop`), saved or not: its
    # seed, outcome, frames, duration, switch step, peak force, operator and start time. Their
    # saved episodes are also in `episodes`, with the same per-episode entries added.
    teleop_attempts: list[dict] = field(default_factory=list)
    # More than two modes (absent, None, for the paper's two): what each value of c_t means, and
    # the exploration policy of each c_t >= 2 (`lerobot_beac.dataset`).
    mode_names: list[str] | None = None
    extra_exploration: list[dict] | None = None
    # A dataset made by `lerobot_beac.fold_modes` from another: the source's modes and the fold.
    folded: dict | None = None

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

    @classmethod
    def from_frames(cls, settings: dict, seeds: list[int], lengths: list[int]) -> RecordingInfo:
        """The info of a derived dataset (no sidecar), rebuilt from what its frames carry.

        ``seed`` is the seed after the largest one in the dataset and ``attempts`` 0, so that a
        resume goes on with seeds the dataset does not hold; failed seeds and switch steps are
        not known. Never saved (see the module docstring).
        """
        return cls(
            seed=max(seeds) + 1,
            env_id=settings["env_id"],
            env_kwargs=settings["env_kwargs"],
            exploration=settings["exploration"],
            demonstrator=settings["demonstrator"],
            **{name: settings[name] for name in _OPTIONAL_SETTINGS if name in settings},
            episodes=[
                {"episode_index": i, "seed": seed, "frames": length}
                for i, (seed, length) in enumerate(zip(seeds, lengths, strict=True))
            ],
            format=settings["format"],
        )

    def settings(self) -> dict:
        """What made every episode what it is, kept with the seed feature (`recording_features`);
        the optional fields only where set, so that binary recordings' are as they always were."""
        optional = {
            name: getattr(self, name) for name in _OPTIONAL_SETTINGS if getattr(self, name) is not None
        }
        return {**{name: getattr(self, name) for name in _SETTINGS_FIELDS}, **optional}

    def save(self, root: Path) -> None:
        data = {k: v for k, v in asdict(self).items() if not (k in _OPTIONAL_SETTINGS and v is None)}
        # atomic and synced: an interruption never leaves a half-written file
        durable.write_atomically(Path(root) / RECORDING_INFO_PATH, json.dumps(data, indent=2))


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
    "teleop_attempts": list,
    "mode_names": list,
    "extra_exploration": list,
    "folded": dict,
}
# The part of it that made every episode what it is; kept with the seed feature as well.
_SETTINGS_FIELDS = ("format", "env_id", "env_kwargs", "exploration", "demonstrator")
# ... and the part of it that only recordings with more than two modes (or folded ones) have.
_OPTIONAL_SETTINGS = ("mode_names", "extra_exploration", "folded")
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


def _settings_problem(settings) -> str | None:
    """What is wrong with the settings kept with the seed feature, or None if they can be used."""
    if not isinstance(settings, dict):
        return f"not an object but {type(settings).__name__}"
    for name in _SETTINGS_FIELDS:
        if not _is_a(settings.get(name), _SIDECAR_TYPES[name]):
            return f"'{name}' missing or not a {_SIDECAR_TYPES[name].__name__}"
    for name in _OPTIONAL_SETTINGS:
        if name in settings and not _is_a(settings[name], _SIDECAR_TYPES[name]):
            return f"'{name}' not a {_SIDECAR_TYPES[name].__name__}"
    return None


def read_recording(root: Path, repo_id: str) -> tuple[RecordingInfo, bool]:
    """How the episodes of the dataset at ``root`` were recorded, and whether that was rebuilt
    from the dataset's frames because it has no sidecar (a derived dataset; module docstring).

    Reads only, and local files only (``meta/info.json`` first, the frames only where they carry
    seeds), so that every refusal comes before anything is opened for writing.

    Raises:
        RecordingError: no dataset there; its sidecar is damaged or describes other episodes;
            or nothing says how its episodes were made (with what can be done instead).
    """
    root = Path(root)
    if not (root / INFO_PATH).is_file():
        raise RecordingError(f"No LeRobotDataset at {root} (it has no {INFO_PATH}).")
    damage = _inspect(root)
    if damage is not None:
        raise RecordingError(
            f"{damage.describe()}. Run beac-record with the arguments it was recorded with and --resume "
            "to repair it (the files it takes out are kept in a folder beside it) and go on recording."
        )
    dataset_info = load_info(root)
    has_seeds = SEED_KEY in dataset_info.features
    if (root / RECORDING_INFO_PATH).exists():
        info = _load_sidecar(root, has_seeds)
        seeds = _frame_seeds(root, repo_id)[0] if has_seeds else None
        _check_sidecar_describes(info, root, dataset_info.total_episodes, seeds)
        return info, False
    settings = recording_settings(dataset_info.features)
    if settings is None:
        raise RecordingError(_nothing_says_how(root, dataset_info))
    problem = _settings_problem(settings)
    if problem:
        raise RecordingError(
            f"The recording settings kept with '{SEED_KEY}' in {root / INFO_PATH} are damaged "
            f"({problem}); restore that file from the dataset it was derived from."
        )
    seeds, lengths = _frame_seeds(root, repo_id)
    logger.warning("%s", _derived_note(root, seeds))
    return RecordingInfo.from_frames(settings, seeds, lengths), True


def _frame_seeds(root: Path, repo_id: str) -> tuple[list[int], list[int]]:
    """The env seed and the length of every episode of a dataset whose frames carry seeds."""
    dataset = LeRobotDataset(repo_id, root=root, video_backend=VIDEO_BACKEND)
    try:
        seeds = episode_seeds(dataset)
    except ValueError as err:
        raise RecordingError(str(err)) from None
    return seeds, [int(ep["length"]) for ep in dataset.meta.episodes]


def _load_sidecar(root: Path, has_seeds: bool) -> RecordingInfo:
    """`RecordingInfo.load`, saying that a damaged sidecar may be deleted where the frames carry seeds."""
    try:
        return RecordingInfo.load(root)
    except RecordingError as err:
        if not has_seeds:
            raise
        raise RecordingError(
            f"{err} Or delete it: the frames also carry each episode's seed ('{SEED_KEY}'), and "
            "without the file the dataset is read as derived from a beac-record dataset (replayable; "
            "resumable after its largest seed)."
        ) from None


def _check_sidecar_describes(info: RecordingInfo, root: Path, total_episodes: int, seeds) -> None:
    """A sidecar must list the dataset's episodes, with the seeds its frames carry (if they do)."""
    listed = [e["seed"] for e in info.episodes]
    if seeds is not None and seeds != listed:
        raise RecordingError(
            f"{root / RECORDING_INFO_PATH} does not describe the episodes of {root}: it lists the seeds "
            f"{_short(listed)} but the frames carry {_short(seeds)}. It belongs to another version of the "
            "dataset (copied in after a dataset tool edited it?); delete it, and the dataset is read "
            "from the seeds in its frames."
        )
    if len(listed) != total_episodes:
        raise RecordingError(
            f"Cannot use {root}: its metadata lists {total_episodes} episodes but {RECORDING_INFO_PATH} "
            f"lists {len(listed)} (was a recording killed between saving an episode and that file?). "
            "beac-record --resume, with the arguments it was recorded with, brings the file up to date."
        )


def _short(seeds: list[int], n: int = 8) -> str:
    return str(seeds) if len(seeds) <= n else f"[{', '.join(map(str, seeds[:n]))}, ... ({len(seeds)} in all)]"


def _derived_note(root: Path, seeds: list[int]) -> str:
    """One line on what a dataset without its sidecar is, and what is and is not known of it."""
    repeated = sorted({s for s in seeds if seeds.count(s) > 1})
    return (
        f"{root} has no {RECORDING_INFO_PATH} but its frames carry each episode's env seed "
        f"('{SEED_KEY}'): it was derived from a beac-record dataset by a dataset tool (LeRobot's "
        "lerobot-edit-dataset keeps only its own files in meta/), or the file was removed. Its "
        f"{len(seeds)} episodes replay from their seeds ({min(seeds)} to {max(seeds)}) with the recording "
        "settings kept with that feature in meta/info.json; the source's attempts and failed seeds "
        "are not known."
        + (
            f" Seeds {_short(repeated)} appear in more than one episode (merged overlapping datasets?)."
            if repeated
            else ""
        )
    )


def _nothing_says_how(root: Path, dataset_info: DatasetInfo) -> str:
    """Why a dataset without a sidecar or seeds cannot be replayed or resumed."""
    if dataset_info.robot_type == ROBOT_TYPE and set(invisible_push_features()) <= set(dataset_info.features):
        return (
            f"{root} has beac-record's layout but neither {RECORDING_INFO_PATH} nor per-frame env seeds "
            f"with their settings ('{SEED_KEY}'): it was probably derived by a dataset tool (such as lerobot-edit-dataset, "
            "which drops that file) from a dataset recorded before beac-record kept the seeds in the "
            "frames. Its episodes still train, but cannot be replayed or resumed: re-record the source "
            "with this beac-record and edit it again, or record more episodes into a new --root."
        )
    return (
        f"{root / RECORDING_INFO_PATH} is missing: the dataset at {root} was not recorded by beac-record, "
        "so it cannot be resumed or replayed. Record into a new --root instead."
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


def _open_dataset(
    cfg: RecordingConfig, env_kwargs: dict, ignore: frozenset[str] = frozenset()
) -> tuple[LeRobotDataset, RecordingInfo, bool]:
    """The dataset to record into, its recording info, and whether it is derived (no sidecar).

    ``ignore`` names recording settings that may differ from the dataset's (`_check_same_settings`).
    """
    exists = cfg.root.exists() and any(cfg.root.iterdir())
    if exists and not cfg.resume:
        damage = _inspect(cfg.root) if (cfg.root / INFO_PATH).is_file() else None
        if damage is not None:
            raise RecordingError(
                f"{damage.describe()}. Run the same command with --resume to repair it (the files it takes "
                "out are kept in a folder beside it) and go on recording, or choose another --root. "
                "Nothing was written."
            )
        raise RecordingError(
            f"A dataset already exists at {cfg.root}. Pass --resume to add episodes to it, "
            "or choose another --root. Nothing was written."
        )
    if not exists:
        if cfg.resume:
            raise RecordingError(f"Nothing to resume: no dataset at {cfg.root}. Drop --resume to create one.")
        return (*_create_dataset(cfg, env_kwargs), False)

    damage = _inspect(cfg.root)
    if damage is not None:
        _check_settings_before_repair(cfg, damage, env_kwargs, ignore)
        logger.warning("%s", durable.repair(cfg.root))
    _catch_up_sidecar(cfg.root, cfg.repo_id, repaired=damage is not None)
    info, derived = read_recording(cfg.root, cfg.repo_id)
    _check_same_settings(cfg, info, env_kwargs, derived, ignore)
    stored = load_info(cfg.root)
    differences = cfg.spec.mismatches(stored.features, stored.fps)
    if differences:
        raise RecordingError(
            f"Cannot resume {cfg.root}: its frames are not those this recording makes "
            f"({'; '.join(differences)}). Resume with the same robot and settings, or record into a new --root."
        )
    if derived:
        info.seed = max(info.seed, cfg.seed)
        logger.warning(
            "Resuming the derived dataset at %s from seed %d: past its largest seed and not below --seed. "
            "Seeds of episodes deleted from it, or held by other splits of its source, are not known "
            "here: pass a --seed beyond them to keep such datasets apart.",
            cfg.root,
            info.seed,
        )
    dataset = LeRobotDataset.resume(repo_id=cfg.repo_id, root=cfg.root, video_backend=VIDEO_BACKEND)
    return dataset, info, derived


def _inspect(root: Path) -> durable.Damage | None:
    """`durable.inspect`, with damage it cannot repair as a `RecordingError`."""
    try:
        return durable.inspect(root)
    except ValueError as err:
        raise RecordingError(f"Cannot use {root}: {err}") from None


def _check_settings_before_repair(
    cfg: RecordingConfig, damage: durable.Damage, env_kwargs: dict, ignore: frozenset[str]
) -> None:
    """Refuse a resume with other settings before `durable.repair` changes anything."""
    if (cfg.root / RECORDING_INFO_PATH).exists():
        _check_same_settings(cfg, RecordingInfo.load(cfg.root), env_kwargs, derived=False, ignore=ignore)
        return
    settings = recording_settings(damage.info["features"])
    if settings is None or _settings_problem(settings):
        raise RecordingError(_nothing_says_how(cfg.root, DatasetInfo.from_dict(damage.info)))
    names = [*_SETTINGS_FIELDS, *(name for name in _OPTIONAL_SETTINGS if name in settings)]
    info = RecordingInfo(seed=cfg.seed, **{name: settings[name] for name in names})
    _check_same_settings(cfg, info, env_kwargs, derived=True, ignore=ignore)


def _catch_up_sidecar(root: Path, repo_id: str, repaired: bool) -> None:
    """Bring the sidecar in line with the episodes the dataset holds, after a kill.

    It is rewritten after every attempt, once the episode is durable; a kill in between leaves
    one episode it does not list yet (added here, from the seed and labels its frames carry, or
    from the attempt count in datasets without seeds). A ``repaired`` dataset may also have lost
    episodes it lists: they are removed, and the next attempt goes back to the first dropped seed,
    so that the seeds continue as in an uninterrupted recording. A sidecar whose episodes are
    not the dataset's first ones is left alone, for `read_recording` to refuse.
    """
    if not (root / RECORDING_INFO_PATH).exists():
        return  # a derived dataset: described by its frames alone
    info = RecordingInfo.load(root)
    total = load_info(root).total_episodes
    listed = len(info.episodes)
    if total == listed or (total < listed and not repaired):
        return
    dataset = LeRobotDataset(repo_id, root=root, video_backend=VIDEO_BACKEND) if total else None
    seeds = episode_seeds(dataset) if dataset is not None else None
    if seeds is not None and seeds[: min(total, listed)] != [e["seed"] for e in info.episodes[:total]]:
        return
    if total < listed:
        first_lost = info.episodes[total]["seed"]
        info.episodes = info.episodes[:total]
        info.attempts = first_lost - info.seed
        info.failed_seeds = [seed for seed in info.failed_seeds if seed < first_lost]
        logger.warning(
            "%s listed %d episodes that are no longer in the dataset; the recording goes on from seed %d.",
            root / RECORDING_INFO_PATH,
            listed - total,
            first_lost,
        )
    else:
        next_seed = info.seed + info.attempts
        new = seeds[listed:] if seeds is not None else ([next_seed] if total == listed + 1 else None)
        if new is None or new != sorted(set(new)) or new[0] < next_seed:
            raise RecordingError(
                f"Cannot resume {root}: it holds {total} episodes, {RECORDING_INFO_PATH} lists {listed}, and "
                f"the seeds of the others ({new}) are not the attempts after seed {next_seed - 1}. Record "
                "into a new --root."
            )
        modes = dataset.hf_dataset.select_columns([MODE_KEY]).with_format("numpy")[:][MODE_KEY].reshape(-1)
        for index, seed in zip(range(listed, total), new, strict=True):
            episode = dataset.meta.episodes[index]
            labels = modes[int(episode["dataset_from_index"]) : int(episode["dataset_to_index"])]
            switch, probe = np.flatnonzero(labels == TASK), np.flatnonzero(labels == PROBE)
            info.failed_seeds += list(range(info.seed + info.attempts, seed))
            info.attempts = seed - info.seed + 1
            info.episodes.append(
                {
                    "episode_index": index,
                    "seed": seed,
                    "frames": int(episode["length"]),
                    "switch_step": int(switch[0]) if len(switch) else None,
                    **({"probe_step": int(probe[0]) if len(probe) else None} if info.mode_names else {}),
                }
            )
        logger.info(
            "%s: added the %d episode(s) saved just before the kill.", RECORDING_INFO_PATH, total - listed
        )
    info.save(root)


def _create_dataset(cfg: RecordingConfig, env_kwargs: dict) -> tuple[LeRobotDataset, RecordingInfo]:
    if cfg.root.exists():
        cfg.root.rmdir()  # an empty folder: LeRobotDataset.create wants to make it itself
    spec = cfg.spec
    info = RecordingInfo(
        seed=cfg.seed,
        env_id=spec.env_id,
        env_kwargs=env_kwargs,
        exploration=cfg.exploration_settings(),
        **cfg.mode_settings(),
    )
    dataset = LeRobotDataset.create(
        repo_id=cfg.repo_id,
        fps=spec.fps,
        features=recording_features(info.settings(), spec),
        root=cfg.root,
        robot_type=spec.robot_type,
        use_videos=False,
        video_backend=VIDEO_BACKEND,
    )
    info.save(cfg.root)
    return dataset, info


def _check_same_settings(
    cfg: RecordingConfig,
    info: RecordingInfo,
    env_kwargs: dict,
    derived: bool,
    ignore: frozenset[str] = frozenset(),
) -> None:
    """A resume must make its episodes as the dataset's were made. A derived dataset has no first
    seed to compare (its next seed follows from the seeds it holds). Settings named in ``ignore``
    are not compared (beac-teleop: the seed and the scripted demonstrator's gains)."""
    if info.folded is not None:
        raise RecordingError(
            f"Cannot resume {cfg.root}: its mode labels were folded from another dataset "
            f"({info.folded}), so new episodes recorded into it would be labelled otherwise. Resume the "
            "source dataset, and fold it again (beac-fold-modes)."
        )
    modes = cfg.mode_settings()
    pairs = [
        ("seed", info.seed, cfg.seed),
        ("env_id", info.env_id, cfg.spec.env_id),
        ("env_kwargs", info.env_kwargs, env_kwargs),
        ("exploration", info.exploration, cfg.exploration_settings()),
        ("demonstrator", info.demonstrator, asdict(DemonstratorConfig())),
        ("mode_names", info.mode_names, modes.get("mode_names")),
        ("extra_exploration", info.extra_exploration, modes.get("extra_exploration")),
    ]
    mismatches = {
        name: (stored, asked)
        for name, stored, asked in pairs
        if stored != asked and not (derived and name == "seed") and name not in ignore
    }
    if mismatches:
        details = "; ".join(f"{k}: dataset has {v[0]}, this run has {v[1]}" for k, v in mismatches.items())
        raise RecordingError(
            f"Cannot resume {cfg.root}: it was recorded with other settings ({details}). "
            "Resume with the same settings, or record into a new --root."
        )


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


def open_recording(
    cfg: RecordingConfig, env_kwargs: dict, ignore: frozenset[str] = frozenset()
) -> tuple[LeRobotDataset, RecordingInfo, bool]:
    """Open (create, or resume and repair) the dataset at ``cfg.root`` for recording, durable if
    ``cfg.durable``: the dataset, its recording info, and whether it is derived (no sidecar).

    Shared by beac-record and beac-teleop. Raises `RecordingError` before anything is written.
    """
    dataset, info, derived = _open_dataset(cfg, env_kwargs, ignore)
    skip_embedding_without_images()  # LeRobot's per-frame image pass, on a dataset without images
    if cfg.durable:
        durable.make_durable(dataset)
    return dataset, info, derived


def episode_frame(
    state: np.ndarray, action: np.ndarray, mode: int, episode_columns: dict, task: str = TASK_DESCRIPTION
) -> dict:
    """One frame of a BEAC dataset: o_t, a_t, the mode label c_t, the task and the episode's
    seed column (``episode_columns``, empty in datasets recorded before it existed)."""
    return {
        OBS_STATE: state,
        ACTION: action,
        MODE_KEY: np.array([mode], dtype=np.float32),
        "task": task,
        **episode_columns,
    }


def seed_columns(dataset: LeRobotDataset, seed: int) -> dict:
    """The per-frame seed column of an episode with env seed ``seed``, where the dataset has it."""
    return {SEED_KEY: np.array([seed], dtype=np.int64)} if SEED_KEY in dataset.features else {}


def save_recorded_episode(dataset: LeRobotDataset, cfg: RecordingConfig) -> None:
    """`save_episode`, then (durable recording) close and sync the episode's files."""
    dataset.save_episode()
    if cfg.durable:
        durable.commit_episode(dataset)


def close_recording(dataset: LeRobotDataset, info: RecordingInfo, root: Path, derived: bool) -> None:
    """End a recording: drop the unfinished episode, finalize, and write the sidecar (except for
    a derived dataset, which stays described by its frames alone)."""
    if dataset.has_pending_frames():
        dataset.clear_episode_buffer()  # the interrupted episode is incomplete: drop it
    durable.finalize(dataset)
    if not derived:
        info.save(root)


def push_recording(cfg: RecordingConfig, dataset: LeRobotDataset) -> None:
    """Upload the dataset with `LeRobotDataset.push_to_hub`, if ``cfg.push_to_hub``."""
    if cfg.push_to_hub:
        logger.info("Pushing %s to the Hugging Face Hub", cfg.repo_id)
        dataset.push_to_hub(private=cfg.private, tags=["beac", "invisible-push", "lerobot"])


class quiet_dataset_progress:
    """`datasets` prints a progress bar for every saved episode: off while a recorder's own runs."""

    def __enter__(self):
        self._were_enabled = datasets.is_progress_bar_enabled()
        datasets.disable_progress_bars()
        return self

    def __exit__(self, *exc):
        if self._were_enabled:
            datasets.enable_progress_bars()


def probe_policy(info: RecordingInfo) -> ExplorationPolicy | None:
    """The probe of a three-mode recording (`RecordingConfig.probe`), or None for two modes."""
    if not info.extra_exploration:
        return None
    (spec,) = info.extra_exploration  # beac-record's demonstrator has one extra exploration policy
    return ExplorationPolicy(exploration_config(spec))


def record_demonstrations(cfg: RecordingConfig, progress: bool = True) -> RecordingSummary:
    """Record until the dataset at ``cfg.root`` holds ``cfg.num_episodes`` demonstrations.

    Raises:
        RecordingError: the dataset exists without ``resume``, or cannot be resumed.
        RecordingInterrupted: after Ctrl-C or SIGTERM (or a KeyboardInterrupt), once the
            episodes saved so far have been finalized; it carries the summary.
    """
    env_kwargs = cfg.env_kwargs()
    dataset, info, derived = open_recording(cfg, env_kwargs)
    start_episodes, start_frames = dataset.meta.total_episodes, dataset.meta.total_frames
    env = gym.make(ENV_ID, **env_kwargs)
    demonstrator = ScriptedDemonstrator(
        env, ExplorationPolicy(SweepExplorationConfig(**info.exploration)), probe=probe_policy(info)
    )

    stop = _StopRequest()
    episode_columns = {}  # the episode's env seed, in datasets that keep it in every frame

    def add_frame(obs, action, mode):
        if stop.requested:
            raise _EpisodeAborted
        dataset.add_frame(episode_frame(obs["agent_pos"], action, mode, episode_columns))

    # `datasets` prints a progress bar for every saved episode; ours covers the whole run.
    with quiet_dataset_progress():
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
                    episode_columns = seed_columns(dataset, seed)  # none in datasets recorded before it
                    try:
                        result = run_episode(env, demonstrator, seed=seed, on_step=add_frame)
                    except _EpisodeAborted:
                        break
                    info.attempts += 1
                    if result["success"]:
                        save_recorded_episode(dataset, cfg)
                        successes += 1
                        info.episodes.append(
                            {
                                "episode_index": len(info.episodes),
                                "seed": seed,
                                "frames": result["frames"],
                                "switch_step": result["switch_step"],
                                **({"probe_step": result["probe_step"]} if "probe_step" in result else {}),
                            }
                        )
                        bar.update(1)
                    else:
                        dataset.clear_episode_buffer()
                        info.failed_seeds.append(seed)
                    if cfg.durable and not derived:  # a derived dataset stays described by its frames alone
                        info.save(cfg.root)
                    bar.set_postfix(success=f"{successes / (info.attempts - attempts0):.0%}")
            interrupted = stop.requested
        except KeyboardInterrupt:
            interrupted = True
        finally:
            bar.close()
            close_recording(dataset, info, cfg.root, derived)
            env.close()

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
    push_recording(cfg, dataset)
    return summary
