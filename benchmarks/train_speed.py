"""Benchmark: BEAC's training data path against LeRobot's windowed loader, and time to target.

1. Data path, measured in the same run on the same dataset, each giving every sample the
   history since its episode's start (what BEAC's belief needs):
   * baseline: LeRobot's map-style loader with ``delta_timestamps`` windows as long as the
     longest episode, on observation.state, action and observation.mode;
   * BEAC: LeRobot's loader on single frames plus `BEACEpisodeWindowStep`, which expands each
     sampled frame into its whole episode from memory (then LeRobot's normaliser).
   Printed: samples/s (one sample = one episode history) and the ratio.
2. Training to target (``--train-steps`` > 0): `lerobot-train --config_path=configs/ours.json`
   (BEAC, k = 10) on the dataset, then `lerobot-eval` on ``--eval-episodes`` episodes; printed:
   training wall time, the loader's share of each step (lerobot-train's data_s / updt_s), and
   the success rate. Target (issue #3): >= 88% success in <= 10 minutes on the 2-core machine.

    python benchmarks/train_speed.py --root outputs/datasets/invisible_push [--train-steps 4000]
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import torch  # noqa: E402
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402
from lerobot.policies.factory import make_policy, make_pre_post_processors  # noqa: E402
from lerobot.utils.constants import ACTION, OBS_STATE  # noqa: E402

from lerobot_beac.configuration_beac import BEACConfig  # noqa: E402
from lerobot_beac.dataset import MODE_KEY, VIDEO_BACKEND  # noqa: E402

BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[1]


def samples_per_second(loader, batches: int, transform=lambda b: b) -> float:
    iterator = iter(loader)
    transform(next(iterator))  # warm-up (worker start, table load)
    n, t0 = 0, time.perf_counter()
    for _ in range(batches):
        batch = transform(next(iterator))
        n += len(batch[ACTION])
    return n / (time.perf_counter() - t0)


def data_path(root: str, repo_id: str, batch_size: int) -> None:
    meta = LeRobotDataset(repo_id, root=root, video_backend=VIDEO_BACKEND).meta
    t_max = int(max(meta.episodes["length"]))
    window = [(i - t_max + 1) / meta.fps for i in range(t_max)]
    windowed = LeRobotDataset(
        repo_id,
        root=root,
        video_backend=VIDEO_BACKEND,
        delta_timestamps={OBS_STATE: window, ACTION: window, MODE_KEY: window},
    )
    baseline = samples_per_second(
        torch.utils.data.DataLoader(windowed, batch_size=batch_size, shuffle=True), batches=4
    )

    frames = LeRobotDataset(repo_id, root=root, video_backend=VIDEO_BACKEND)
    cfg = BEACConfig(device="cpu", push_to_hub=False)
    make_policy(cfg, ds_meta=frames.meta)  # sets the features, as lerobot-train does
    preprocessor, _ = make_pre_post_processors(cfg, dataset_stats=frames.meta.stats)
    ours = samples_per_second(
        torch.utils.data.DataLoader(frames, batch_size=batch_size, shuffle=True),
        batches=100,
        transform=preprocessor,
    )
    print(f"LeRobot windowed loader ({t_max}-frame windows): {baseline:8.1f} samples/s")
    print(f"BEAC episode windows (frames + in-memory step):  {ours:8.1f} samples/s")
    print(f"data path speed-up: {ours / baseline:.0f}x")


def train_to_target(root: str, repo_id: str, steps: int, eval_episodes: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "train"
        t0 = time.perf_counter()
        log = subprocess.run(
            [
                BIN / "lerobot-train",
                f"--config_path={REPO / 'configs' / 'ours.json'}",
                f"--dataset.repo_id={repo_id}",
                f"--dataset.root={root}",
                "--dataset.video_backend=pyav",
                "--policy.device=cpu",
                f"--steps={steps}",
                f"--save_freq={steps}",
                f"--output_dir={out}",
            ],
            capture_output=True,
            text=True,
            check=True,
        ).stderr
        train_s = time.perf_counter() - t0
        timings = [(float(u), float(d)) for u, d in re.findall(r"updt_s:([\d.]+) data_s:([\d.]+)", log)]
        update_s = sum(u for u, _ in timings) / len(timings)
        data_s = sum(d for _, d in timings) / len(timings)
        evaluation = subprocess.run(
            [
                BIN / "lerobot-eval",
                f"--policy.path={out / 'checkpoints' / 'last' / 'pretrained_model'}",
                "--env.type=invisible_push",
                f"--eval.n_episodes={eval_episodes}",
                "--eval.batch_size=10",
                "--policy.device=cpu",
                f"--output_dir={Path(tmp) / 'eval'}",
            ],
            capture_output=True,
            text=True,
            check=True,
        ).stderr
        success = float(re.findall(r"'pc_success': ([\d.]+)", evaluation)[-1])
    print(
        f"training BEAC (k=10), {steps} steps: {train_s:.0f} s wall (lerobot-train start-up included); "
        f"per step: update {1000 * update_s:.1f} ms, data {1000 * data_s:.1f} ms "
        f"(loader {100 * data_s / (data_s + update_s):.0f}% of the step)"
    )
    print(f"success over {eval_episodes} lerobot-eval episodes: {success:.0f}% (target >= 88% in <= 600 s)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--root", default="outputs/datasets/invisible_push")
    parser.add_argument("--repo-id", default="local/invisible_push")
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--train-steps", type=int, default=4000, help="0 skips the training run")
    parser.add_argument("--eval-episodes", type=int, default=50)
    args = parser.parse_args()
    data_path(args.root, args.repo_id, args.batch_size)
    if args.train_steps > 0:
        train_to_target(args.root, args.repo_id, args.train_steps, args.eval_episodes)


if __name__ == "__main__":
    main()
