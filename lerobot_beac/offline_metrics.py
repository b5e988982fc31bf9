"""Offline metrics of a checkpoint on held-out demonstrations, as in the paper's tables.

Teacher-forced: the belief reads the recorded observations and actions. Reported:

* mode prediction accuracy (%): c_t predicted (pi_lambda >= mode_threshold; with more than two
  modes the most probable one) against the label, over all frames; only for the methods with
  mode switching;
* action prediction loss: mean squared error of pi_theta(b_t) in env units (the
  postprocessor's un-normalised actions, mean over the action components), taken two ways,
  for every method alike: on the task-oriented frames (c_t = 1), where every method is asked
  for the demonstrator's own action, so the figures compare across methods; and on all frames.
  The paper does not say which frames its table uses. The switching methods are not trained
  to imitate the exploration frames (their L_action is masked by c_t), so their all-frame
  loss measures what they would do if the mode head handed those frames to pi_theta.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from lerobot.policies.factory import make_pre_post_processors
from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_beac.dataset import TASK
from lerobot_beac.modeling_beac import EPISODE_PAD_KEY, BEACPolicy
from lerobot_beac.processor_beac import EpisodeTable


@dataclass
class OfflineMetrics:
    episodes: int
    frames: int
    mode_accuracy: float | None  # percent
    action_mse_task: float  # env units squared, over the task-oriented frames (c_t = 1)
    action_mse_all: float  # env units squared, over all frames
    task_frames: int  # frames with c_t = 1

    def __str__(self) -> str:
        mode = (
            f"mode prediction accuracy {self.mode_accuracy:.2f}%"
            if self.mode_accuracy is not None
            else "no mode head"
        )
        return (
            f"{self.episodes} episodes, {self.frames} frames: {mode}; action prediction loss (MSE, env "
            f"units) {self.action_mse_task:.3e} on the {self.task_frames} task-oriented frames, "
            f"{self.action_mse_all:.3e} on all frames"
        )

    def to_dict(self) -> dict:
        return asdict(self)


def offline_metrics(
    policy_path: str | Path, root: str | Path, repo_id: str = "local/heldout", batch_episodes: int = 64
) -> OfflineMetrics:
    policy = BEACPolicy.from_pretrained(policy_path).eval()
    cfg = policy.config
    preprocessor, postprocessor = make_pre_post_processors(cfg, pretrained_path=str(policy_path))
    # The label selects the task-oriented frames for every method, the BC ones included (which
    # have no mode head, so any number of modes).
    num_modes = cfg.num_modes if cfg.use_mode_switching else None
    table = EpisodeTable.from_dataset(
        repo_id, str(root), cfg.mode_key, min_length=1, k=cfg.k, num_modes=num_modes
    )
    correct = counted = 0
    error_task = error_all = 0.0
    task_frames = 0
    for start in range(0, len(table), batch_episodes):
        episodes = table.episodes(range(start, min(start + batch_episodes, len(table))))
        raw_action, mode, valid = episodes["action"], episodes["mode"], ~episodes["is_pad"]
        batch = preprocessor(
            {
                OBS_STATE: episodes["state"],
                ACTION: raw_action,
                cfg.mode_key: mode,
                EPISODE_PAD_KEY: episodes["is_pad"],
            }
        )
        mode_prob, action_pred = policy.model.teacher_forced(batch[OBS_STATE], batch[ACTION])
        action_env = postprocessor(action_pred)  # un-normalised, env units
        squared_error = (action_env - raw_action).pow(2).mean(-1)  # (B, T)
        task = valid & (mode == TASK)
        error_task += squared_error[task].sum().item()
        error_all += squared_error[valid].sum().item()
        task_frames += int(task.sum())
        if mode_prob is not None:
            correct += (policy.model.choose_mode(mode_prob) == mode)[valid].sum().item()
            counted += int(valid.sum())
    frames = int(table.length.sum())
    return OfflineMetrics(
        episodes=len(table),
        frames=frames,
        mode_accuracy=100.0 * correct / counted if counted else None,
        action_mse_task=error_task / max(task_frames, 1),
        action_mse_all=error_all / frames,
        task_frames=task_frames,
    )


@dataclass
class DecoderErrors:
    """Teacher-forced errors of the k-step decoders, per observation dimension, in the
    preprocessor's normalised units (the units L_future and L_past are taken in).

    ``future_mse[d]``: mean of (o_{t+k,d} - G_eta(b_t, a_{t:t+k-1})_d)^2 over the frames where
    t + k is in the episode; ``future_r2[d]``: 1 - that / the variance of o_{t+k,d} over the same
    frames, a scale-free figure that compares across normalisations. Likewise for the past.
    None where the method has no such decoder.
    """

    future_mse: list[float] | None
    future_r2: list[float] | None
    past_mse: list[float] | None
    past_r2: list[float] | None

    def to_dict(self) -> dict:
        return asdict(self)


def decoder_errors(
    policy_path: str | Path, root: str | Path, repo_id: str = "local/heldout"
) -> DecoderErrors:
    from lerobot_beac.modeling_beac import shift

    policy = BEACPolicy.from_pretrained(policy_path).eval()
    cfg, model, k = policy.config, policy.model, policy.config.k
    preprocessor, _ = make_pre_post_processors(cfg, pretrained_path=str(policy_path))
    table = EpisodeTable.from_dataset(repo_id, str(root), None, min_length=1, k=k)
    episodes = table.episodes()
    valid = (~episodes["is_pad"]).float()
    batch = preprocessor(
        {OBS_STATE: episodes["state"], ACTION: episodes["action"], EPISODE_PAD_KEY: episodes["is_pad"]}
    )
    obs, action = batch[OBS_STATE], batch[ACTION]
    out = {}
    with torch.no_grad():
        belief = model.teacher_forced_belief(obs, action)
        for name, decoder, sign in [("future", model.future_decoder, -1), ("past", model.past_decoder, 1)]:
            if decoder is None:
                out[f"{name}_mse"] = out[f"{name}_r2"] = None
                continue
            steps = (
                [shift(action, -j) for j in range(k)]
                if sign < 0
                else [shift(action, k - j) for j in range(k)]
            )
            pred = decoder(torch.cat([belief, *steps], dim=-1))
            target, mask = shift(obs, sign * k), (valid * shift(valid, sign * k)).bool()
            error = (pred - target)[mask]  # (frames, D)
            mse = error.pow(2).mean(0)
            out[f"{name}_mse"] = mse.tolist()
            out[f"{name}_r2"] = (1 - mse / target[mask].var(0, unbiased=False).clamp(min=1e-12)).tolist()
    return DecoderErrors(**out)
