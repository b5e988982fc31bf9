"""BEAC's training data path: whole episodes from LeRobot's loader, with the label intact."""

import logging

import numpy as np
import pytest
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.policies.factory import make_policy, make_pre_post_processors
from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_beac.configuration_beac import BEACConfig
from lerobot_beac.dataset import MODE_KEY, VIDEO_BACKEND, load_episodes
from lerobot_beac.modeling_beac import EPISODE_PAD_KEY

REPO_ID = "local/invisible_push_test"


def _pipeline(root, repo_id=REPO_ID, **policy_kwargs):
    """Policy and processors built the way lerobot-train builds them."""
    dataset = LeRobotDataset(repo_id, root=root, video_backend=VIDEO_BACKEND)
    cfg = BEACConfig(device="cpu", push_to_hub=False, **policy_kwargs)
    policy = make_policy(cfg, ds_meta=dataset.meta)
    preprocessor, postprocessor = make_pre_post_processors(cfg, dataset_stats=dataset.meta.stats)
    return dataset, policy, preprocessor, postprocessor


def _batch(dataset, indices):
    return torch.utils.data.default_collate([dataset[i] for i in indices])


def test_label_and_episodes_reach_forward_intact(recorded_dataset):
    root, _ = recorded_dataset
    dataset, policy, preprocessor, _ = _pipeline(root)
    episodes = load_episodes(root, REPO_ID)
    bounds = [(int(e["dataset_from_index"]), int(e["dataset_to_index"])) for e in dataset.meta.episodes]
    indices = [bounds[2][0] + 5, bounds[0][0], bounds[4][1] - 1]  # frames of episodes 2, 0 and 4
    batch = preprocessor(_batch(dataset, indices))
    lengths = [len(episodes[e]["state"]) for e in (2, 0, 4)]
    T = max(lengths)
    assert batch[OBS_STATE].shape == (3, T, 12) and batch[ACTION].shape == (3, T, 3)
    assert batch[MODE_KEY].shape == (3, T) and batch[EPISODE_PAD_KEY].shape == (3, T)
    stats = dataset.meta.stats
    for row, (e, L) in enumerate(zip((2, 0, 4), lengths, strict=True)):
        np.testing.assert_array_equal(
            batch[MODE_KEY][row, :L].numpy(), episodes[e]["mode"]
        )  # the label, aligned
        assert not batch[EPISODE_PAD_KEY][row, :L].any() and batch[EPISODE_PAD_KEY][row, L:].all()
        expected = (episodes[e]["state"] - stats[OBS_STATE]["mean"]) / (stats[OBS_STATE]["std"] + 1e-8)
        np.testing.assert_allclose(batch[OBS_STATE][row, :L].numpy(), expected, rtol=1e-5, atol=1e-5)
    loss, info = policy.forward(batch)
    assert torch.isfinite(loss) and info["loss_mode"] > 0


def test_train_window_gives_the_steps_from_each_sampled_frame(recorded_dataset):
    root, _ = recorded_dataset
    L = 16
    dataset, policy, preprocessor, _ = _pipeline(root, train_window=L)
    episodes = load_episodes(root, REPO_ID)
    ep = dataset.meta.episodes[1]
    start, end = int(ep["dataset_from_index"]), int(ep["dataset_to_index"])
    indices = [start + 3, end - 5]  # a window inside episode 1, and one running past its end
    batch = preprocessor(_batch(dataset, indices))
    assert batch[OBS_STATE].shape == (2, L, 12) and batch[MODE_KEY].shape == (2, L)
    np.testing.assert_array_equal(batch[MODE_KEY][0].numpy(), episodes[1]["mode"][3 : 3 + L])
    np.testing.assert_array_equal(batch[MODE_KEY][1, :5].numpy(), episodes[1]["mode"][-5:])
    assert not batch[EPISODE_PAD_KEY][0].any()
    assert not batch[EPISODE_PAD_KEY][1, :5].any() and batch[EPISODE_PAD_KEY][1, 5:].all()
    loss, info = policy.forward(batch)
    assert torch.isfinite(loss) and info["loss_future"] > 0 and info["loss_past"] > 0
    with pytest.raises(ValueError, match="must be longer than k"):
        BEACConfig(device="cpu", train_window=10, k=10)


def test_through_lerobots_dataloader(recorded_dataset):
    root, _ = recorded_dataset
    dataset, policy, preprocessor, _ = _pipeline(root)
    loader = torch.utils.data.DataLoader(dataset, batch_size=8, shuffle=True)
    for _, raw in zip(range(3), loader, strict=False):
        batch = preprocessor(raw)
        assert batch[OBS_STATE].ndim == 3
        loss, _ = policy.forward(batch)
        loss.backward()


def test_a_misaligned_or_lost_label_fails(recorded_dataset):
    root, _ = recorded_dataset
    dataset, _, preprocessor, _ = _pipeline(root)
    raw = _batch(dataset, [3, 40])
    preprocessor(raw)  # loads the table
    windows = preprocessor.steps[0]
    label = windows._table.columns["mode"]
    label.chunks = [1.0 - chunk for chunk in label.chunks]  # labels no longer those of the frames
    with pytest.raises(ValueError, match="mode labels in the batch do not match"):
        preprocessor(_batch(dataset, [3, 40]))
    without_label = {k: v for k, v in _batch(dataset, [3, 40]).items() if k != MODE_KEY}
    with pytest.raises(KeyError, match="no mode label"):
        preprocessor(without_label)


def test_inference_batches_pass_through(recorded_dataset):
    root, _ = recorded_dataset
    _, policy, preprocessor, postprocessor = _pipeline(root)
    obs = {OBS_STATE: torch.zeros(2, 12), "task": ["", ""]}
    batch = preprocessor(obs)
    assert batch[OBS_STATE].shape == (2, 12)
    policy.reset()
    assert postprocessor(policy.select_action(batch)).shape == (2, 3)


def test_any_dataset_with_a_label_real_robot_layout(synthetic_dataset):
    root = synthetic_dataset()
    dataset, policy, preprocessor, _ = _pipeline(root, "local/synthetic", k=5)
    assert policy.config.obs_dim == 14 and policy.config.action_dim == 4
    batch = preprocessor(_batch(dataset, [0, 31, 60]))
    assert batch[OBS_STATE].shape == (3, 40, 14)
    loss, _ = policy.forward(batch)
    loss.backward()


@pytest.mark.parametrize(
    "dataset_kwargs, policy_kwargs, message",
    [
        ({"with_mode": False}, {}, "no mode label feature 'observation.mode'"),
        ({"labels": (0.0, 2.0)}, {}, r"must be 0 \(exploration policy\) or 1"),
        ({"lengths": (8, 9, 10)}, {"k": 10}, r"Every episode .* fewer than 11 frames \(the longest has 10\)"),
    ],
)
def test_bad_datasets_give_clear_errors(synthetic_dataset, dataset_kwargs, policy_kwargs, message):
    root = synthetic_dataset(**dataset_kwargs)
    dataset, _, preprocessor, _ = _pipeline(root, "local/synthetic", **policy_kwargs)
    with pytest.raises(ValueError, match=message):
        preprocessor(_batch(dataset, [0, 1]))


def test_episodes_shorter_than_k_train_the_heads_only(synthetic_dataset, caplog):
    """An episode with no o_{t+k} / o_{t-k} inside it is kept (warned about): the masks leave it
    out of L_future and L_past, and it still trains L_action and L_mode."""
    root = synthetic_dataset(lengths=(30, 8, 40))
    dataset, policy, preprocessor, _ = _pipeline(root, "local/synthetic", k=10)
    with caplog.at_level(logging.WARNING):
        short = preprocessor(_batch(dataset, [30]))  # a frame of the 8-frame episode
    assert "1 of 3 episodes" in caplog.text and "fewer than 11 frames (episodes [1])" in caplog.text
    assert short[OBS_STATE].shape[1] == 8
    _, info = policy.forward(short)
    assert info["loss_future"] == 0.0 and info["loss_past"] == 0.0
    assert info["loss_action"] > 0.0 and info["loss_mode"] > 0.0
    mixed = preprocessor(_batch(dataset, [0, 30]))
    loss, info = policy.forward(mixed)
    assert torch.isfinite(loss) and info["loss_future"] > 0.0 and info["loss_past"] > 0.0
    loss.backward()


def test_bc_variants_train_without_a_label(synthetic_dataset):
    root = synthetic_dataset(with_mode=False)
    dataset, policy, preprocessor, _ = _pipeline(
        root, "local/synthetic", use_mode_switching=False, beta=0.0, gamma=0.0
    )
    loss, info = policy.forward(preprocessor(_batch(dataset, [0, 40])))
    assert set(info) == {"loss_action"} and torch.isfinite(loss)


def test_offline_metrics(recorded_dataset, tmp_path):
    from lerobot_beac.offline_metrics import offline_metrics

    root, _ = recorded_dataset
    _, policy, preprocessor, postprocessor = _pipeline(root)
    head = policy.model.mode_head[-1]
    torch.nn.init.zeros_(head.weight)
    head.bias.data.fill_(50.0)  # predicts c_t = 1 everywhere
    torch.nn.init.zeros_(policy.model.action_head[-1].weight)
    torch.nn.init.zeros_(policy.model.action_head[-1].bias)  # predicts the mean action
    for saved in (policy, preprocessor, postprocessor):
        saved.save_pretrained(tmp_path)
    metrics = offline_metrics(tmp_path, root, REPO_ID)
    episodes = load_episodes(root, REPO_ID)
    modes = np.concatenate([e["mode"] for e in episodes])
    assert metrics.frames == len(modes) and metrics.task_frames == int(modes.sum())
    assert metrics.mode_accuracy == pytest.approx(100 * modes.mean())
    task_actions = np.concatenate([e["action"][e["mode"] > 0.5] for e in episodes])
    all_actions = np.concatenate([e["action"] for e in episodes])
    mean = LeRobotDataset(REPO_ID, root=root, video_backend=VIDEO_BACKEND).meta.stats[ACTION]["mean"]
    assert metrics.action_mse_task == pytest.approx(((task_actions - mean) ** 2).mean(), rel=1e-4)
    assert metrics.action_mse_all == pytest.approx(((all_actions - mean) ** 2).mean(), rel=1e-4)


def test_decoder_errors_add_up_to_the_decoder_losses(recorded_dataset, tmp_path):
    """Per dimension, in normalised units: summed over the dimensions they are L_future and L_past."""
    from lerobot_beac.offline_metrics import decoder_errors
    from lerobot_beac.processor_beac import EpisodeTable

    root, _ = recorded_dataset
    _, policy, preprocessor, postprocessor = _pipeline(root, k=5)
    for saved in (policy, preprocessor, postprocessor):
        saved.save_pretrained(tmp_path)
    errors = decoder_errors(tmp_path, root, REPO_ID)
    assert len(errors.future_mse) == len(errors.past_r2) == 12

    episodes = EpisodeTable.from_dataset(REPO_ID, str(root), MODE_KEY, min_length=1, k=5).episodes()
    valid = ~episodes["is_pad"]
    batch = preprocessor(
        {
            OBS_STATE: episodes["state"],
            ACTION: episodes["action"],
            MODE_KEY: episodes["mode"],
            EPISODE_PAD_KEY: ~valid,
        }
    )
    with torch.no_grad():
        losses = policy.model.losses(batch[OBS_STATE], batch[ACTION], episodes["mode"], valid.float())
    assert sum(errors.future_mse) == pytest.approx(losses["future"].item(), rel=1e-4)
    assert sum(errors.past_mse) == pytest.approx(losses["past"].item(), rel=1e-4)


def test_training_refuses_a_sweep_other_than_the_recorded_one(recorded_dataset):
    root, _ = recorded_dataset
    with pytest.raises(ValueError, match="not the one the dataset was recorded with"):
        _pipeline(root, exploration={"num_lanes": 5})
    _pipeline(
        root, exploration={"num_lanes": 5}, use_mode_switching=False, beta=0.0, gamma=0.0
    )  # BC: no sweep
