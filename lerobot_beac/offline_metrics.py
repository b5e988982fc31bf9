"""Offline metrics of a checkpoint on held-out demonstrations, as in the paper's tables.

Teacher-forced: the belief reads the recorded observations and actions. Reported:

* mode prediction accuracy (%): c_t predicted (pi_lambda >= mode_threshold) against the label,
  over all frames; only for the methods with mode switching;
* action prediction loss: mean squared error of pi_theta(b_t) in env units (the
  postprocessor's un-normalised actions), on the task-oriented frames (c_t = 1) for the
  switching methods, on all frames for the BC methods, which imitate every action.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from lerobot.policies.factory import make_pre_post_processors
from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_beac.modeling_beac import EPISODE_PAD_KEY, BEACPolicy
from lerobot_beac.processor_beac import EpisodeTable


@dataclass
class OfflineMetrics:
    episodes: int
    frames: int
    mode_accuracy: float | None  # percent
    action_mse: float  # env units squared, mean over action components
    action_frames: int  # frames the action loss is taken over

    def __str__(self) -> str:
        mode = (
            f"mode prediction accuracy {self.mode_accuracy:.2f}%"
            if self.mode_accuracy is not None
            else "no mode head"
        )
        return (
            f"{self.episodes} episodes, {self.frames} frames: {mode}; action prediction loss "
            f"{self.action_mse:.3e} (MSE, env units, over {self.action_frames} frames)"
        )

    def to_dict(self) -> dict:
        return asdict(self)


def offline_metrics(
    policy_path: str | Path, root: str | Path, repo_id: str = "local/heldout", batch_episodes: int = 64
) -> OfflineMetrics:
    policy = BEACPolicy.from_pretrained(policy_path).eval()
    cfg = policy.config
    preprocessor, postprocessor = make_pre_post_processors(cfg, pretrained_path=str(policy_path))
    mode_key = cfg.mode_key if cfg.use_mode_switching else None
    table = EpisodeTable.from_dataset(repo_id, str(root), mode_key, min_length=1, k=cfg.k)
    correct = counted = 0
    squared_error, action_frames = 0.0, 0
    for start in range(0, len(table.length), batch_episodes):
        rows = slice(start, start + batch_episodes)
        T = int(table.length[rows].max())
        raw_action = table.action[rows, :T]
        mode = table.mode[rows, :T]
        valid = torch.arange(T)[None] < table.length[rows][:, None]
        batch = preprocessor(
            {
                OBS_STATE: table.state[rows, :T],
                ACTION: raw_action,
                cfg.mode_key: mode,
                EPISODE_PAD_KEY: ~valid,
            }
        )
        mode_prob, action_pred = policy.model.teacher_forced(batch[OBS_STATE], batch[ACTION])
        action_env = postprocessor(action_pred)  # un-normalised, env units
        selected = valid & (mode > 0.5) if cfg.use_mode_switching else valid
        squared_error += (action_env - raw_action).pow(2).mean(-1)[selected].sum().item()
        action_frames += int(selected.sum())
        if mode_prob is not None:
            correct += ((mode_prob >= cfg.mode_threshold).float() == mode)[valid].sum().item()
            counted += int(valid.sum())
    return OfflineMetrics(
        episodes=len(table.length),
        frames=int(table.length.sum()),
        mode_accuracy=100.0 * correct / counted if counted else None,
        action_mse=squared_error / max(action_frames, 1),
        action_frames=action_frames,
    )
