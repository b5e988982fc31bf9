"""Pre- and post-processors of the BEAC policy, and its whole-episode training windows.

BEAC's belief at step t depends on the whole history since the episode's start, and its
losses are taken at every step of an episode. LeRobot's windowed loader (``delta_timestamps``)
formats every frame of every window through `datasets`, ~55 samples/s at 160-frame windows on
two cores. Instead, lerobot-train loads single frames (its fast path) and the first
preprocessor step, `BEACEpisodeWindowStep`, replaces each sampled frame by its whole episode,
read from LeRobot's own memory-mapped Arrow files (`lerobot_beac.episode_table`; nothing the
size of the dataset is copied). LeRobot's sampler still decides what is trained on and in which
order (shuffling, epochs, resuming, `--dataset.episodes`), and LeRobot's normaliser then
normalises the episodes.

With ``--policy.window_loader=lerobot`` (``train_window`` windows only) LeRobot's loader builds
the windows itself from ``delta_timestamps``, slower per sample but able to stream
(``--dataset.streaming=true``); the step then sees windows already and passes them through.

At inference (lerobot-eval, `select_action`) batches carry no dataset ``index``, and the step
passes them through unchanged.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from typing import Any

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
from lerobot_beac.dataset import recorded_modes, recording_settings
from lerobot_beac.episode_table import EpisodeTable
from lerobot_beac.exploration import SweepExplorationConfig, exploration_spec
from lerobot_beac.modeling_beac import EPISODE_PAD_KEY

logger = logging.getLogger(__name__)


@ProcessorStepRegistry.register(name="beac_episode_windows")
@dataclass
class BEACEpisodeWindowStep(ProcessorStep):
    """Replace each sampled training frame by its whole episode (see the module docstring), or
    by the ``burn_in`` steps before it and the ``window`` steps from it on.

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
        burn_in: steps before each window that warm the belief's state (`BEACConfig.burn_in`).
        num_modes: M, the label's values are 0, ..., M - 1 (`BEACConfig.num_modes`; 2 in
            processors saved before it existed).
    """

    repo_id: str | None = None
    root: str | None = None
    mode_key: str | None = "observation.mode"
    min_episode_length: int = 1
    k: int = 10
    window: int | None = None
    burn_in: int = 0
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
                "BEAC: %d episodes of %s memory-mapped for %s",
                len(self._table),
                self.root,
                "whole-episode training" if self.window is None else f"{self.window}-step training windows",
            )
        return self._table

    def __call__(self, transition):
        observation = transition.get(TransitionKey.OBSERVATION) or {}
        complementary = transition.get(TransitionKey.COMPLEMENTARY_DATA) or {}
        state = observation.get(OBS_STATE)
        if "index" not in complementary or state is None or state.ndim != 2:
            return transition  # inference, or windows already (LeRobot's loader, window_loader=lerobot)
        table = self._load()
        w = table.windows(complementary["index"], self.window, self.burn_in)
        sampled = torch.arange(len(w["frame"])), w["frame"]  # where each sampled frame is in its window
        if not torch.allclose(w["state"][sampled], state.detach().cpu().float(), atol=1e-5):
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
            if not torch.equal(w["mode"][sampled], label):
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
            "burn_in": self.burn_in,
            "num_modes": self.num_modes,
        }

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features  # per-frame feature shapes are unchanged; a time axis is added in training only


def check_exploration_matches(config: BEACConfig, features: dict) -> None:
    """Refuse to train a switching policy whose exploration policies differ from those the data
    was recorded with (beac-record and beac-teleop keep them with the dataset's features): at
    test time the policy would explore differently from its demonstrations, and nothing else
    would notice. Checked: the number of modes, the exploration policy of each c_t >= 2 and the
    names of the modes; then the exploration of c_t = 0, an explicit action table or the sweep's
    parameters. A table given for data recorded with the sweep is the user's choice, and not
    checked."""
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
    table = settings["exploration"].get("table")
    if table is not None:
        recorded = torch.tensor(table, dtype=torch.float32)
        given = None if config.exploration_table is None else torch.tensor(config.exploration_table)
        if given is None or not torch.equal(given.float(), recorded):
            raise ValueError(
                f"The dataset was recorded with an exploration table of {recorded.shape[0]} actions of "
                f"{recorded.shape[1]} values, and the policy's is "
                + (
                    "not given (it would run the sweep)"
                    if given is None
                    else f"another ({tuple(given.shape)})"
                )
                + ". Train with the table file it was recorded with: "
                '--policy.exploration_table="$(cat TABLE.json)".'
            )
        return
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
        burn_in=config.burn_in,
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
