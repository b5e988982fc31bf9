"""Benchmark: `save_episode` of one robot-length episode, LeRobot's writer against fast_save.

A person recording with beac-teleop waits for `LeRobotDataset.save_episode` after every episode.
LeRobot 0.6 spends most of it in a per-frame image-embedding pass, even for a dataset without
images (`lerobot_beac.fast_save`). This writes episodes of --frames frames (the issue's
robot-length layout: 14-D state, 4-D action, the mode label) into a fresh dataset, alternating
LeRobot's own writer and the writer with fast_save's skip, --repeats times each, and prints the
median seconds per save of each and their ratio; with ``--out``, the figures as JSON.

    python benchmarks/long_episode_save.py [--frames 3000] [--repeats 3] [--out docs/figures/long_episode_save.json]
"""

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from figures_json import write_figures
from lerobot.datasets import dataset_writer
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_beac import fast_save

FEATURES = {
    "observation.state": {"dtype": "float32", "shape": (14,), "names": None},
    "action": {"dtype": "float32", "shape": (4,), "names": None},
    "mode": {"dtype": "float32", "shape": (1,), "names": None},
}


def save_seconds(root: Path, frames: int, embed_images) -> float:
    dataset_writer.embed_images = embed_images
    dataset = LeRobotDataset.create(
        "bench/long_episode", fps=30, root=root, features=FEATURES, use_videos=False
    )
    g = np.random.default_rng(0)
    for _ in range(frames):
        frame = {key: g.normal(size=f["shape"]).astype(np.float32) for key, f in FEATURES.items()}
        dataset.add_frame({**frame, "task": "push"})
    t0 = time.perf_counter()
    dataset.save_episode()
    seconds = time.perf_counter() - t0
    dataset.finalize()
    return seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=3000, help="frames per episode (100 s at 30 Hz)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, help="write the figures to this JSON file")
    args = parser.parse_args()
    lerobot = dataset_writer.embed_images
    skipping = fast_save._embed_images_if_any(lerobot)
    times = {"lerobot": [], "fast_save": []}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeats):
            for name, embed in (("lerobot", lerobot), ("fast_save", skipping)):
                times[name].append(save_seconds(Path(tmp) / f"{name}{i}", args.frames, embed))
    dataset_writer.embed_images = lerobot
    median = {name: statistics.median(seconds) for name, seconds in times.items()}
    for name, seconds in median.items():
        print(f"save_episode, {args.frames} frames, {name:<9}: {seconds:6.3f} s (median of {args.repeats})")
    print(
        f"fast_save: {median['lerobot'] / median['fast_save']:.1f}x faster; "
        f"{median['lerobot'] - median['fast_save']:.2f} s less to wait per {args.frames}-frame episode"
    )
    if args.out:
        write_figures(
            args.out,
            "long_episode_save",
            frames=args.frames,
            repeats=args.repeats,
            seconds={name: [round(s, 4) for s in seconds] for name, seconds in times.items()},
            median_seconds={name: round(s, 4) for name, s in median.items()},
            speedup=round(median["lerobot"] / median["fast_save"], 2),
        )


if __name__ == "__main__":
    main()
