"""Benchmark: robot-length episodes, BEAC's training data path against LeRobot's windowed loader.

On a generated dataset of ``--episodes`` x ``--frames`` (default 200 x 3,000: 600,000 frames,
the paper's real-robot layout of a 14-D state, a 4-D action and the mode label), measured in one
run, each variant in its own process so that its peak memory is its own:

1. Data path at the same window (``--window`` L steps after ``--burn-in`` N steps):
   * baseline: LeRobot's map-style loader with ``delta_timestamps`` = range(-N, L) on
     observation.state, action and observation.mode (``--policy.window_loader=lerobot``);
   * BEAC: LeRobot's loader on single frames plus `BEACEpisodeWindowStep`, which reads the
     windows from LeRobot's memory-mapped Arrow files (`lerobot_beac.episode_table`).
   Printed: samples/s (one sample = one window), peak resident memory (VmHWM) and the private
   (anonymous) memory at the end; the memory-mapped frames are page cache, shared and
   reclaimable, and counted in VmHWM only as far as they were touched.
2. Training step, BEAC (k = 10) at batch 16: whole episodes (the paper's setting, every step
   reads 3,000-frame histories) against windows with burn-in: ms per step and peak memory.
3. ``--train-steps`` steps of `lerobot-train --policy.type=beac` with the windows and burn-in on
   the dataset: wall time, the loader's share of a step and the loss at the start and the end.

    python benchmarks/long_episodes.py [--out docs/figures/long_episodes.json]

The dataset is written once under ``--root`` and reused (a folder there that is not a finished
dataset of this size is refused, never overwritten).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import torch  # noqa: E402
from lerobot.datasets.factory import resolve_delta_timestamps  # noqa: E402
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402
from lerobot.policies.factory import make_policy, make_pre_post_processors  # noqa: E402
from lerobot.utils.constants import ACTION, OBS_STATE  # noqa: E402
from tqdm import tqdm  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from figures_json import write_figures  # noqa: E402

from lerobot_beac.configuration_beac import BEACConfig  # noqa: E402
from lerobot_beac.dataset import MODE_KEY, VIDEO_BACKEND  # noqa: E402
from lerobot_beac.fast_save import skip_embedding_without_images  # noqa: E402

BIN = Path(sys.executable).parent
REPO_ID = "local/long_episodes"
DONE = ".benchmark-complete"  # written after finalize(): the dataset is whole


def ensure_dataset(root: Path, episodes: int, frames: int, state_dim: int = 14, action_dim: int = 4) -> None:
    """Write the dataset once with LeRobot's API: a random walk of the state driven by the
    actions, each episode switching from mode 0 to 1 at a random step."""
    marker = root / DONE
    if marker.exists():
        if json.loads(marker.read_text()) == {"episodes": episodes, "frames": frames}:
            return
        raise SystemExit(
            f"{root} holds a benchmark dataset of another size ({marker.read_text()}); pass another --root."
        )
    if root.exists():
        raise SystemExit(
            f"{root} exists but is not a finished benchmark dataset; remove it or pass another --root."
        )
    features = {
        OBS_STATE: {"dtype": "float32", "shape": (state_dim,), "names": None},
        ACTION: {"dtype": "float32", "shape": (action_dim,), "names": None},
        MODE_KEY: {"dtype": "float32", "shape": (1,), "names": ["mode"]},
    }
    skip_embedding_without_images()  # LeRobot's per-frame image pass: most of each save_episode
    dataset = LeRobotDataset.create(REPO_ID, fps=30, features=features, root=root, use_videos=False)
    rng = np.random.default_rng(0)
    for _ in tqdm(range(episodes), desc=f"Writing {episodes} x {frames} frames", unit="episode"):
        action = rng.normal(scale=0.01, size=(frames, action_dim)).astype(np.float32)
        state = np.cumsum(rng.normal(scale=0.01, size=(frames, state_dim)), axis=0).astype(np.float32)
        switch = int(rng.integers(frames // 4, 3 * frames // 4))
        for t in range(frames):
            mode = np.array([float(t >= switch)], dtype=np.float32)
            dataset.add_frame({OBS_STATE: state[t], ACTION: action[t], MODE_KEY: mode, "task": "long"})
        dataset.save_episode()
    dataset.finalize()
    marker.write_text(json.dumps({"episodes": episodes, "frames": frames}))


def memory_mb() -> dict:
    status = dict(line.split(":", 1) for line in Path("/proc/self/status").read_text().splitlines())
    return {key: int(status[key].split()[0]) / 1024 for key in ("VmHWM", "RssAnon", "RssFile")}


def _config(args, **kwargs) -> BEACConfig:
    return BEACConfig(
        device="cpu", push_to_hub=False, train_window=args.window, burn_in=args.burn_in, **kwargs
    )


def measure_loader(args, loader_name: str) -> dict:
    """Samples/s of one data path (run in a process of its own)."""
    cfg = _config(args, window_loader=loader_name)
    meta = LeRobotDataset(REPO_ID, root=args.root, video_backend=VIDEO_BACKEND).meta
    delta = resolve_delta_timestamps(cfg, meta)
    dataset = LeRobotDataset(REPO_ID, root=args.root, delta_timestamps=delta, video_backend=VIDEO_BACKEND)
    make_policy(cfg, ds_meta=meta)  # sets the features, as lerobot-train does
    preprocessor, _ = make_pre_post_processors(cfg, dataset_stats=meta.stats)
    loader = torch.utils.data.DataLoader(dataset, batch_size=args.batch_size, shuffle=True)
    iterator = iter(loader)
    preprocessor(next(iterator))  # warm-up: the table's first load
    batches = args.table_batches if loader_name == "table" else args.lerobot_batches
    t0 = time.perf_counter()
    for _ in range(batches):
        batch = preprocessor(next(iterator))
    seconds = time.perf_counter() - t0
    assert batch[OBS_STATE].shape[1] == args.burn_in + args.window
    return {"samples_per_s": batches * args.batch_size / seconds, **memory_mb()}


def measure_training(args, whole: bool) -> dict:
    """ms per optimizer step of BEAC on whole episodes or on windows (a process of its own)."""
    cfg = BEACConfig(device="cpu", push_to_hub=False) if whole else _config(args)
    meta = LeRobotDataset(REPO_ID, root=args.root, video_backend=VIDEO_BACKEND).meta
    dataset = LeRobotDataset(REPO_ID, root=args.root, video_backend=VIDEO_BACKEND)
    policy = make_policy(cfg, ds_meta=meta)
    preprocessor, _ = make_pre_post_processors(cfg, dataset_stats=meta.stats)
    optimizer = torch.optim.Adam(policy.parameters(), lr=1e-3)
    iterator = iter(torch.utils.data.DataLoader(dataset, batch_size=args.batch_size, shuffle=True))
    steps = args.whole_steps if whole else args.window_steps
    times = []
    for _ in range(steps + 1):  # the first step warms up
        t0 = time.perf_counter()
        loss, _ = policy.forward(preprocessor(next(iterator)))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        times.append(time.perf_counter() - t0)
    return {"ms_per_step": 1000 * float(np.mean(times[1:])), **memory_mb()}


def run_measurement(args, what: str) -> dict:
    """One measurement in a fresh process, so that its peak memory is its own."""
    argv = [sys.executable, __file__, f"--measure={what}", *sys.argv[1:]]
    done = subprocess.run(argv, capture_output=True, text=True)
    if done.returncode:
        raise SystemExit(f"measurement {what} failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def lerobot_train(args) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        done = subprocess.run(
            [
                BIN / "lerobot-train",
                "--policy.type=beac",
                "--policy.push_to_hub=false",
                "--policy.device=cpu",
                f"--policy.train_window={args.window}",
                f"--policy.burn_in={args.burn_in}",
                f"--dataset.repo_id={REPO_ID}",
                f"--dataset.root={args.root}",
                "--dataset.video_backend=pyav",
                f"--batch_size={args.batch_size}",
                "--num_workers=0",
                f"--steps={args.train_steps}",
                f"--log_freq={max(args.train_steps // 10, 1)}",
                f"--save_freq={args.train_steps}",
                f"--output_dir={Path(tmp) / 'train'}",
            ],
            capture_output=True,
            text=True,
        )
        wall = time.perf_counter() - t0
    if done.returncode:
        raise SystemExit(f"lerobot-train failed:\n{done.stderr[-3000:]}")
    logged = re.findall(r"loss:([\d.]+) .*?updt_s:([\d.]+) data_s:([\d.]+)", done.stderr)
    return {
        "steps": args.train_steps,
        "wall_s": wall,
        "loss_first_log": float(logged[0][0]),
        "loss_last_log": float(logged[-1][0]),
        "data_share": float(np.mean([float(d) / (float(d) + float(u)) for _, u, d in logged[1:]])),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--root", type=Path, default=Path("outputs/benchmarks/long_episodes"))
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--frames", type=int, default=3000)
    parser.add_argument("--window", type=int, default=64)
    parser.add_argument("--burn-in", type=int, default=32)
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--table-batches", type=int, default=200)
    parser.add_argument("--lerobot-batches", type=int, default=10)
    parser.add_argument("--whole-steps", type=int, default=3)
    parser.add_argument("--window-steps", type=int, default=50)
    parser.add_argument("--train-steps", type=int, default=300, help="0 skips the lerobot-train run")
    parser.add_argument("--out", type=Path, help="also write the figures to this JSON file")
    parser.add_argument("--measure", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.measure:  # a child process: one measurement, printed as JSON
        kind, _, name = args.measure.partition(":")
        result = measure_loader(args, name) if kind == "loader" else measure_training(args, name == "whole")
        print(json.dumps(result))
        return

    ensure_dataset(args.root, args.episodes, args.frames)
    print(f"dataset: {args.episodes} episodes x {args.frames} frames at {args.root}")
    window = f"{args.burn_in} + {args.window}-step windows, batch {args.batch_size}"
    loaders = {name: run_measurement(args, f"loader:{name}") for name in ("lerobot", "table")}
    for name, label in [("lerobot", "LeRobot's windowed loader"), ("table", "BEAC's memory-mapped table")]:
        m = loaders[name]
        print(
            f"{label:28s} ({window}): {m['samples_per_s']:8.1f} samples/s, peak RSS {m['VmHWM']:6.0f} MB "
            f"(private {m['RssAnon']:5.0f} MB, mapped files {m['RssFile']:5.0f} MB)"
        )
    speedup = loaders["table"]["samples_per_s"] / loaders["lerobot"]["samples_per_s"]
    print(f"data path speed-up: {speedup:.1f}x")
    training = {name: run_measurement(args, f"train:{name}") for name in ("whole", "window")}
    for name, label in [("whole", f"whole {args.frames}-frame episodes"), ("window", window)]:
        m = training[name]
        print(f"BEAC training step, {label:34s}: {m['ms_per_step']:8.1f} ms, peak RSS {m['VmHWM']:6.0f} MB")
    train = lerobot_train(args) if args.train_steps > 0 else None
    if train:
        print(
            f"lerobot-train --policy.type=beac --policy.train_window={args.window} --policy.burn_in={args.burn_in}: "
            f"{train['steps']} steps in {train['wall_s']:.0f} s (start-up included), loader "
            f"{100 * train['data_share']:.0f}% of a step, loss {train['loss_first_log']:.3f} -> {train['loss_last_log']:.3f}"
        )
    if args.out:
        write_figures(
            args.out,
            "long_episodes",
            dataset={
                "episodes": args.episodes,
                "frames_per_episode": args.frames,
                "state_dim": 14,
                "action_dim": 4,
            },
            window=args.window,
            burn_in=args.burn_in,
            batch_size=args.batch_size,
            loaders=loaders,
            data_path_speedup=speedup,
            training_step=training,
            lerobot_train=train,
        )


if __name__ == "__main__":
    main()
