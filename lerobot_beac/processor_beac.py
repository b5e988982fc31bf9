"""Pre- and post-processors of the BEAC policy, and its whole-episode training windows.

BEAC's belief at step t depends on the whole history since the episode's start, and its
losses are taken at every step of an episode. LeRobot's windowed loader (``delta_timestamps``)
formats every frame of every window through `datasets`, ~55 samples/s at 160-frame windows on
two cores. Instead, lerobot-train loads single frames (its fast path) and the first
preprocessor step, `BEACEpisodeWindowStep`, replaces each sampled frame by its whole episode,
gathered from an in-memory copy of the dataset (a few MB for hundreds of episodes). LeRobot's
sampler still decides what is trained on and in which order (shuffling, epochs, resuming,
`--dataset.episodes`), and LeRobot's normaliser then normalises the episodes.

At inference (lerobot-eval, `select_action`) batches carry no dataset ``index``, and the step
passes them through unchanged.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from lerobot.configs import PipelineFeatureType, PolicyFeature
from lerobot.processor import (
    PolicyAction,
    PolicyProcessorPipeline,
    ProcessorStep,
    ProcessorStepRegistry,
    TransitionKey,
    make_default_policy_processor_steps,
    make_policy_processor_pipelines,
)
from lerobot.utils.constants import OBS_STATE

from lerobot_beac.configuration_beac import BEACConfig
from lerobot_beac.dataset import load_episodes, recorded_modes, recording_settings
from lerobot_beac.exploration import SweepExplorationConfig, exploration_spec
from lerobot_beac.modeling_beac import EPISODE_PAD_KEY

logger = logging.getLogger(__name__)


class EpisodeTable:
    """Every episode of a dataset as padded tensors, indexed by LeRobot's global frame index.

    Attributes:
        state: (E, T_max, D) observations, zero past each episode's end.
        action: (E, T_max, A) actions.
        mode: (E, T_max) mode labels c_t (zeros if the dataset has none and none is needed).
        length: (E,) episode lengths.
    """

    def __init__(self, episodes: list[dict[str, np.ndarray]]):
        lengths = [len(ep["state"]) for ep in episodes]
        t_max = max(lengths)
        E, D, A = len(episodes), episodes[0]["state"].shape[1], episodes[0]["action"].shape[1]
        self.state = torch.zeros(E, t_max, D)
        self.action = torch.zeros(E, t_max, A)
        self.mode = torch.zeros(E, t_max)
        self.length = torch.tensor(lengths)
        n_frames = max(int(ep["index"][-1]) for ep in episodes) + 1
        self._episode_of = torch.full((n_frames,), -1, dtype=torch.long)
        self._offset_of = torch.zeros(n_frames, dtype=torch.long)
        for e, ep in enumerate(episodes):
            T = len(ep["state"])
            self.state[e, :T] = torch.from_numpy(ep["state"])
            self.action[e, :T] = torch.from_numpy(ep["action"])
            if "mode" in ep:
                self.mode[e, :T] = torch.from_numpy(ep["mode"])
            index = torch.from_numpy(ep["index"]).long()
            self._episode_of[index] = e
            self._offset_of[index] = torch.arange(T)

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
        """Load and check a dataset: the label ``mode_key`` (None: not needed) must be 0/1, or
        in 0, ..., ``num_modes`` - 1 (`check_mode_labels`; None: any values, for metrics that only
        read ``c_t == 1``), and some episode must have at least
        ``min_length`` frames (the k-step decoders need t+k or t-k); shorter ones are kept, with
        a warning, and only the masks see the difference."""
        episodes = load_episodes(root, repo_id, OBS_STATE, mode_key)
        if not episodes:
            raise ValueError(f"The dataset at {root} has no episodes.")
        if mode_key is not None and num_modes is not None:
            check_mode_labels(np.concatenate([ep["mode"] for ep in episodes]), num_modes, mode_key, root)
        short = [i for i, ep in enumerate(episodes) if len(ep["state"]) < min_length]
        if len(short) == len(episodes):
            raise ValueError(
                f"Every episode of {root} has fewer than {min_length} frames (the longest has "
                f"{max(len(ep['state']) for ep in episodes)}), too short for the k = {k} step future/past "
                "regularisers: they would have nothing to learn from. Lower --policy.k, or turn them off "
                "(--policy.beta=0 --policy.gamma=0)."
            )
        if short:
            # Their o_{t+k} / o_{t-k} lie outside the episode, so the masks leave them out of
            # L_future and L_past; they still train L_action and L_mode.
            logger.warning(
                "BEAC: %d of %d episodes of %s have fewer than %d frames (episodes %s%s); they train the "
                "action and mode heads but have no k = %d step targets for the future/past decoders.",
                len(short),
                len(episodes),
                root,
                min_length,
                short[:10],
                "..." if len(short) > 10 else "",
                k,
            )
        return cls(episodes)

    def windows(self, index: torch.Tensor, length: int | None = None) -> dict[str, torch.Tensor]:
        """Training windows for the sampled global frame indices (B,).

        ``length`` None: each frame's whole episode, padded to the longest of them. ``length`` L:
        the L steps from the sampled frame on (robomimic's BC-RNN ``seq_length``), padded past
        the episode's end, so that windows start anywhere in an episode and every frame is the
        start of one. The padding mask is what the losses read, so the decoders' targets
        t + k and t - k must lie inside the window.
        """
        index = index.long().cpu()
        if index.max() >= len(self._episode_of) or (self._episode_of[index] < 0).any():
            raise IndexError(
                "A sampled frame index is not in the loaded dataset: was the dataset re-recorded?"
            )
        episode, offset = self._episode_of[index], self._offset_of[index]
        if length is None:
            start, steps = torch.zeros_like(offset), torch.arange(int(self.length[episode].max()))
        else:
            start, steps = offset, torch.arange(length)
        t = start[:, None] + steps[None]  # (B, T) time index in each episode
        is_pad = t >= self.length[episode][:, None]
        t = t.clamp(max=self.state.shape[1] - 1)  # padded frames read a valid cell, then are masked
        rows = episode[:, None]
        return {
            "state": self.state[rows, t],
            "action": self.action[rows, t],
            "mode": self.mode[rows, t] * ~is_pad,
            "is_pad": is_pad,
            "episode": episode,
            "offset": offset,
        }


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


@ProcessorStepRegistry.register(name="beac_episode_windows")
@dataclass
class BEACEpisodeWindowStep(ProcessorStep):
    """Replace each sampled training frame by its whole episode (see the module docstring), or
    by the ``window`` steps from it on.

    Outputs ``observation.state`` (B, T, D), ``action`` (B, T, A), the mode label (B, T) and
    ``observation.state_is_pad`` (B, T), True past each episode's end. Before replacing, it
    checks that the frame LeRobot loaded is the one the table holds at that index, so a stale
    or misaligned table fails loudly instead of training on the wrong labels.

    Attributes:
        repo_id, root: the training dataset (recorded in the checkpoint, for ``--resume``).
        mode_key: the mode label to carry along (None for the BC variants, which ignore it).
        min_episode_length, k: the k-step decoders need episodes this long (checked on load: shorter ones
            train the heads only, with a warning; a dataset with none this long is refused).
        window: None for whole episodes; L for L-step windows (`BEACConfig.train_window`).
        num_modes: M, the label's values are 0, ..., M - 1 (`BEACConfig.num_modes`; 2 in
            processors saved before it existed).
    """

    repo_id: str | None = None
    root: str | None = None
    mode_key: str | None = "observation.mode"
    min_episode_length: int = 1
    k: int = 10
    window: int | None = None
    num_modes: int = 2

    def __post_init__(self):
        self._table: EpisodeTable | None = None

    def _load(self) -> EpisodeTable:
        if self._table is None:
            if self.root is None:
                raise RuntimeError(
                    "BEACEpisodeWindowStep does not know the training dataset. lerobot-train provides it; "
                    "elsewhere pass dataset_meta to make_beac_pre_post_processors."
                )
            self._table = EpisodeTable.from_dataset(
                self.repo_id, self.root, self.mode_key, self.min_episode_length, self.k, self.num_modes
            )
            logger.info(
                "BEAC: %d episodes of %s in memory for whole-episode training",
                len(self._table.length),
                self.root,
            )
        return self._table

    def __call__(self, transition):
        observation = transition.get(TransitionKey.OBSERVATION) or {}
        complementary = transition.get(TransitionKey.COMPLEMENTARY_DATA) or {}
        state = observation.get(OBS_STATE)
        if "index" not in complementary or state is None or state.ndim != 2:
            return transition  # inference, or already whole episodes
        table = self._load()
        w = table.windows(complementary["index"], self.window)
        loaded = table.state[w["episode"], w["offset"]]
        if not torch.allclose(loaded, state.detach().cpu().float(), atol=1e-5):
            raise ValueError(
                "The frames LeRobot loaded do not match the in-memory episodes at the same index; "
                f"the dataset at {self.root} changed since the table was loaded."
            )
        if self.mode_key is not None:
            if self.mode_key not in observation:
                raise KeyError(
                    f"The batch has no mode label '{self.mode_key}': it did not survive LeRobot's loader."
                )
            label = torch.as_tensor(observation[self.mode_key]).reshape(-1).cpu().float()
            if not torch.equal(table.mode[w["episode"], w["offset"]], label):
                raise ValueError(
                    "The mode labels in the batch do not match the in-memory episodes at the same index."
                )
        new = dict(transition)
        new[TransitionKey.OBSERVATION] = {**observation, OBS_STATE: w["state"].to(state.dtype)}
        if self.mode_key is not None:
            new[TransitionKey.OBSERVATION][self.mode_key] = w["mode"]
        new[TransitionKey.ACTION] = w["action"].to(state.dtype)
        new[TransitionKey.COMPLEMENTARY_DATA] = {**complementary, EPISODE_PAD_KEY: w["is_pad"]}
        return new

    def get_config(self) -> dict[str, Any]:
        return {
            "repo_id": self.repo_id,
            "root": self.root,
            "mode_key": self.mode_key,
            "min_episode_length": self.min_episode_length,
            "k": self.k,
            "window": self.window,
            "num_modes": self.num_modes,
        }

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features  # per-frame feature shapes are unchanged; a time axis is added in training only


def check_exploration_matches(config: BEACConfig, features: dict) -> None:
    """Refuse to train a switching policy whose exploration policies differ from those the data
    was recorded with (beac-record keeps them with the dataset's features): at test time the
    policy would explore differently from its demonstrations, and nothing else would notice.
    Checked: the sweep of c_t = 0, the number of modes, the exploration policy of each c_t >= 2
    and the names of the modes."""
    settings = recording_settings(features)
    if settings is None or not config.use_mode_switching:
        return
    names, extra = recorded_modes(settings)
    extra = [exploration_spec(spec) for spec in extra]
    if config.extra_exploration != extra:
        raise ValueError(
            f"The dataset was recorded with {len(names)} modes {names} (the exploration policies of the modes "
            f"from 2 on: {extra}), but the policy has {config.num_modes} {config.mode_names} (extra exploration "
            f"{config.extra_exploration}). Train with --policy.extra_exploration='{json.dumps(extra)}'"
            + (f" --policy.mode_names='{json.dumps(names)}'." if len(names) > 2 else ".")
        )
    if config.mode_names != names:
        raise ValueError(
            f"The dataset names its modes {names} but the policy {config.mode_names}. Train with "
            f"--policy.mode_names='{json.dumps(names)}'."
        )
    if config.exploration_table is not None:
        return
    recorded = SweepExplorationConfig.from_dict(settings["exploration"]).to_dict()
    if SweepExplorationConfig.from_dict(config.exploration).to_dict() != recorded:
        raise ValueError(
            f"The policy's exploration {config.exploration} is not the one the dataset was recorded with "
            f"({recorded}). Train with --policy.exploration='{json.dumps(recorded)}'."
        )


def make_beac_pre_post_processors(
    config: BEACConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
    dataset_meta: Any | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """LeRobot's default steps (rename, batch, device, normalise / un-normalise, to CPU), with
    `BEACEpisodeWindowStep` first in the preprocessor.

    ``dataset_meta`` names the training dataset; lerobot-train does not pass it to policy
    processor factories, so, as LeRobot's own GR00T processor does, it falls back to the
    metadata that `make_policy` leaves on the config.
    """
    dataset_meta = dataset_meta or getattr(config, "_runtime_dataset_meta", None)
    if dataset_meta is not None:
        check_exploration_matches(config, dataset_meta.features)
    steps = make_default_policy_processor_steps(config, dataset_stats)
    windows = BEACEpisodeWindowStep(
        repo_id=getattr(dataset_meta, "repo_id", None),
        root=str(dataset_meta.root) if dataset_meta is not None else None,
        mode_key=config.mode_key if config.use_mode_switching else None,
        min_episode_length=config.min_episode_length,
        k=config.k,
        window=config.train_window,
        num_modes=config.num_modes,
    )
    return make_policy_processor_pipelines(
        input_steps=[
            windows,
            steps.rename_observations,
            steps.add_batch_dim,
            steps.to_device,
            steps.normalize,
        ],
        output_steps=[steps.unnormalize, steps.to_cpu],
    )
