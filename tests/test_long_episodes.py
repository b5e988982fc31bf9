"""Robot-length episodes: the memory-mapped episode table, burn-in, and LeRobot's own windows."""

import numpy as np
import pyarrow as pa
import pytest
import torch
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.policies.factory import make_policy, make_pre_post_processors
from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_beac.belief_encoders import burn_in_state
from lerobot_beac.configuration_beac import BEACConfig
from lerobot_beac.dataset import MODE_KEY, VIDEO_BACKEND, load_episodes
from lerobot_beac.episode_table import ArrowColumn, EpisodeTable
from lerobot_beac.modeling_beac import BEAC

REPO_ID = "local/synthetic"


def _batch(dataset, indices):
    return torch.utils.data.default_collate([dataset[i] for i in indices])


def test_arrow_column_reads_rows_across_record_batches():
    values = np.arange(30, dtype=np.float32).reshape(10, 3)
    chunks = [
        pa.FixedSizeListArray.from_arrays(pa.array(values[a:b].ravel()), 3)
        for a, b in [(0, 4), (4, 5), (5, 10)]
    ]
    column = ArrowColumn(pa.chunked_array(chunks), 3)
    assert len(column) == 10
    for start, stop in [(0, 10), (3, 6), (4, 5), (6, 9)]:
        np.testing.assert_array_equal(column.read(start, stop), values[start:stop])
    assert column.chunks[2].base is not None  # a view of Arrow's buffer, not a copy


def test_table_windows_hold_each_episodes_frames_burn_in_included(synthetic_dataset):
    root = synthetic_dataset(lengths=(30, 25, 40))
    episodes = load_episodes(root, REPO_ID)
    table = EpisodeTable.from_dataset(REPO_ID, str(root), MODE_KEY, min_length=1, k=5)
    first = [int(ep["index"][0]) for ep in episodes]
    # Frames 3 and 20 of episode 1 (length 25), with 8 steps of burn-in and 16-step windows.
    w = table.windows(torch.tensor([first[1] + 3, first[1] + 20]), length=16, burn_in=8)
    assert w["state"].shape == (2, 24, 14) and w["mode"].shape == (2, 24)
    ep = episodes[1]
    # Window 0: 5 steps before the episode's start, then frames 0..18.
    assert w["is_pad"][0, :5].all() and not w["is_pad"][0, 5:].any()
    np.testing.assert_array_equal(w["state"][0, 5:].numpy(), ep["state"][0:19])
    assert (w["state"][0, :5] == 0).all()
    # Window 1: frames 12..24, then padding past the end.
    np.testing.assert_array_equal(w["action"][1, :13].numpy(), ep["action"][12:25])
    np.testing.assert_array_equal(w["mode"][1, :13].numpy(), ep["mode"][12:25])
    assert w["is_pad"][1, 13:].all() and not w["is_pad"][1, :13].any()
    assert w["frame"].tolist() == [8, 8]
    # Whole episodes, padded to the longest of those sampled.
    whole = table.episodes()
    assert whole["state"].shape == (3, 40, 14) and whole["is_pad"].sum(1).tolist() == [10, 15, 0]
    with pytest.raises(IndexError, match="not in the loaded dataset"):
        table.windows(torch.tensor([95]))


@pytest.mark.parametrize("encoder", ["lstm", "gru"])
def test_burn_in_warms_the_state_the_whole_episode_would_have(encoder):
    """A window whose burn-in reaches back to the episode's start sees exactly the beliefs of the
    whole episode; burn-in steps before the start change nothing; the burn-in gets no gradient."""
    torch.manual_seed(0)
    cfg = BEACConfig(device="cpu", belief_encoder=encoder, train_window=12, burn_in=6, k=3)
    model = BEAC(cfg, obs_dim=5, action_dim=2)
    obs, action = torch.randn(1, 20, 5), torch.randn(1, 20, 2)
    whole = model.teacher_forced_belief(obs, action)  # (1, 20, H), from the episode's start
    # Windows sampled at frames 4 and 6: burn-in steps 4-6 .. 4-1 (2 of them padding) and 0 .. 5.
    W = torch.zeros(2, 18, 5), torch.zeros(2, 18, 2)
    valid = torch.zeros(2, 18)
    W[0][0, 2:], W[1][0, 2:], valid[0, 2:] = obs[0, :16], action[0, :16], 1
    W[0][1], W[1][1], valid[1] = obs[0, :18], action[0, :18], 1
    belief = model.teacher_forced_belief(W[0], W[1], valid, burn_in=6)
    torch.testing.assert_close(belief[0], whole[0, 4:16], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(belief[1], whole[0, 6:18], rtol=1e-5, atol=1e-6)
    obs_in = W[0].clone().requires_grad_()
    model.losses(obs_in, W[1], torch.ones(2, 18), valid, burn_in=6)["total"].backward()
    assert (obs_in.grad[:, :6] == 0).all() and (obs_in.grad[:, 6:] != 0).any()


def test_no_valid_burn_in_step_is_a_fresh_episode():
    torch.manual_seed(0)
    lstm = torch.nn.LSTM(4, 8, batch_first=True)
    h, c = burn_in_state(lstm, torch.randn(2, 5, 4), torch.tensor([[False] * 5, [False] * 4 + [True]]))
    assert (h[0, 0] == 0).all() and (c[0, 0] == 0).all() and (h[0, 1] != 0).any()


def test_lerobots_windows_train_the_same_losses_as_the_table(synthetic_dataset):
    """window_loader=lerobot asks LeRobot's loader for range(-burn_in, L); the same frames give
    the same losses as BEAC's table (LeRobot repeats edge frames where the table pads zeros:
    both are masked)."""
    root = synthetic_dataset(lengths=(30, 25, 40))
    kwargs = dict(device="cpu", push_to_hub=False, train_window=16, burn_in=6, k=5)
    table_cfg, lerobot_cfg = BEACConfig(**kwargs), BEACConfig(window_loader="lerobot", **kwargs)
    assert (
        lerobot_cfg.observation_delta_indices == list(range(-6, 16))
        and table_cfg.action_delta_indices is None
    )
    meta = LeRobotDataset(REPO_ID, root=root, video_backend=VIDEO_BACKEND).meta
    policies = [make_policy(cfg, ds_meta=meta) for cfg in (table_cfg, lerobot_cfg)]
    policies[1].load_state_dict(policies[0].state_dict())
    frames = [2, 40, 54, 90]  # near an episode's start, in the middle, at an end, the last frame
    losses = []
    for cfg, policy in zip((table_cfg, lerobot_cfg), policies, strict=True):
        delta = resolve_delta_timestamps(cfg, meta)
        dataset = LeRobotDataset(REPO_ID, root=root, delta_timestamps=delta, video_backend=VIDEO_BACKEND)
        preprocessor, _ = make_pre_post_processors(cfg, dataset_stats=meta.stats)
        batch = preprocessor(_batch(dataset, frames))
        assert batch[OBS_STATE].shape == (4, 22, 14)
        losses.append(policy.forward(batch, reduction="none")[0])
    torch.testing.assert_close(losses[0], losses[1], rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"burn_in": 4}, "set --policy.train_window too"),
        ({"burn_in": -1, "train_window": 16}, "burn_in must be >= 0"),
        ({"burn_in": 4, "train_window": 16, "belief_encoder": "transformer"}, "has none"),
        ({"window_loader": "lerobot"}, "set --policy.train_window"),
        ({"window_loader": "stream", "train_window": 16}, "window_loader must be one of table, lerobot"),
    ],
)
def test_bad_window_settings_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        BEACConfig(device="cpu", **kwargs)


def test_a_dataset_without_local_frames_is_refused_with_the_streaming_path(synthetic_dataset):
    root = synthetic_dataset()
    for path in (root / "data").glob("*/*.parquet"):
        path.unlink()  # what a streamed dataset's local folder holds: meta/ only
    with pytest.raises(FileNotFoundError, match="drop --dataset.streaming"):
        EpisodeTable.from_dataset(REPO_ID, str(root), MODE_KEY, min_length=1, k=5)


def test_the_table_holds_no_copy_of_the_frames(synthetic_dataset):
    root = synthetic_dataset(lengths=(200, 300))
    table = EpisodeTable.from_dataset(REPO_ID, str(root), MODE_KEY, min_length=1, k=5)
    arrow = LeRobotDataset(REPO_ID, root=root, video_backend=VIDEO_BACKEND).hf_dataset.data
    assert table.columns["state"].chunks[0].base is not None
    owned = sum(chunk.nbytes for col in table.columns.values() for chunk in col.chunks if chunk.flags.owndata)
    assert owned == 0, f"{owned} bytes copied out of {arrow.nbytes}"
    assert ACTION in arrow.column_names


@pytest.mark.slow
def test_lerobot_train_streams_a_local_dataset_on_windows_with_burn_in(synthetic_dataset, tmp_path):
    """--dataset.streaming=true through lerobot-train: BEAC's table reads the local files while
    LeRobot streams the sampled frames (with --num_workers >= 1; 0 gives LeRobot's stream no shard)."""
    import subprocess
    import sys
    from pathlib import Path

    root = synthetic_dataset(lengths=(60, 50, 70))
    done = subprocess.run(
        [
            str(Path(sys.executable).parent / "lerobot-train"),
            "--policy.type=beac",
            "--policy.push_to_hub=false",
            "--policy.device=cpu",
            "--policy.k=5",
            "--policy.train_window=16",
            "--policy.burn_in=8",
            f"--dataset.repo_id={REPO_ID}",
            f"--dataset.root={root}",
            "--dataset.streaming=true",
            "--num_workers=1",
            "--batch_size=4",
            "--steps=6",
            "--log_freq=3",
            "--save_freq=6",
            f"--output_dir={tmp_path / 'train'}",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert "16-step training windows" in done.stderr and "step:6" in done.stderr
    assert (tmp_path / "train" / "checkpoints" / "000006" / "pretrained_model" / "model.safetensors").exists()
