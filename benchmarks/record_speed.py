"""Benchmark: recording N demonstrations into a LeRobotDataset, against simulation alone.

Baseline, measured in the same run: the same N episodes (same seeds, same demonstrator) with
no dataset writing. The ratio is the cost of LeRobot's writer on top of the simulation.
Target (issue #2): 100 demonstrations in under 60 s on the 2-core project machine.

What durable recording costs (`lerobot_beac.durable`): the same N episodes are recorded twice
more, with LeRobot's own buffering (``durable=False``) and durably, in the order without, with,
with, without, and the time of saving an episode (`save_episode`, plus `durable.commit_episode`
when durable) is averaged per episode over both runs of each kind.

Both recordings skip LeRobot's per-frame image pass, as beac-record does (`lerobot_beac.fast_save`).

    python benchmarks/record_speed.py [--episodes 100] [--out docs/figures/record_speed.json]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
from figures_json import write_figures  # noqa: E402
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402

from gym_invisible_push import ENV_ID  # noqa: E402
from lerobot_beac import durable  # noqa: E402
from lerobot_beac.demonstrator import ScriptedDemonstrator, run_episode  # noqa: E402
from lerobot_beac.recording import RecordingConfig, record_demonstrations  # noqa: E402


@contextmanager
def timed_saves():
    """Seconds spent in each `save_episode` and `durable.commit_episode` while recording."""
    seconds = {"save": [], "commit": []}
    save, commit = LeRobotDataset.save_episode, durable.commit_episode

    def timing(function, key):
        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            function(*args, **kwargs)
            seconds[key].append(time.perf_counter() - t0)

        return timed

    LeRobotDataset.save_episode = timing(save, "save")
    durable.commit_episode = timing(commit, "commit")
    try:
        yield seconds
    finally:
        LeRobotDataset.save_episode, durable.commit_episode = save, commit


def save_time_per_episode(episodes: int, durable_recording: bool, root: Path) -> tuple[float, float]:
    """Mean seconds per episode in `save_episode` and in `durable.commit_episode` (0 if not durable)."""
    with timed_saves() as seconds:
        record_demonstrations(
            RecordingConfig(
                repo_id="bench/invisible_push", root=root, num_episodes=episodes, durable=durable_recording
            ),
            progress=False,
        )
    commit = sum(seconds["commit"]) / episodes if seconds["commit"] else 0.0
    return sum(seconds["save"]) / episodes, commit


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--out", type=Path, help="write the figures to this JSON file")
    args = parser.parse_args()

    env = gym.make(ENV_ID)
    demonstrator = ScriptedDemonstrator(env)
    t0 = time.perf_counter()
    frames = sum(run_episode(env, demonstrator, seed=seed)["frames"] for seed in range(args.episodes))
    simulation = time.perf_counter() - t0
    env.close()

    with tempfile.TemporaryDirectory() as tmp:
        summary = record_demonstrations(
            RecordingConfig(
                repo_id="bench/invisible_push", root=Path(tmp) / "demos", num_episodes=args.episodes
            ),
            progress=False,
        )
    print(
        f"simulation only : {args.episodes} episodes, {frames} frames in {simulation:6.1f} s ({frames / simulation:7.0f} frames/s)"
    )
    print(
        f"recording       : {summary.episodes} episodes, {summary.frames} frames in {summary.seconds:6.1f} s "
        f"({summary.frames / summary.seconds:7.0f} frames/s)"
    )
    print(
        f"recording / simulation time: {summary.seconds / simulation:.2f}x; "
        f"{args.episodes} demonstrations in {summary.seconds:.1f} s (target < 60 s for 100)"
    )

    runs = {False: [], True: []}
    with tempfile.TemporaryDirectory() as tmp:
        for i, durable_recording in enumerate([False, True, True, False]):
            runs[durable_recording].append(
                save_time_per_episode(args.episodes, durable_recording, Path(tmp) / f"run{i}")
            )
    plain = sum(save for save, _ in runs[False]) / 2
    save = sum(save for save, _ in runs[True]) / 2
    commit = sum(commit for _, commit in runs[True]) / 2
    print(f"save per episode, LeRobot's buffering : {1e3 * plain:6.2f} ms")
    print(
        f"save per episode, durable             : {1e3 * (save + commit):6.2f} ms "
        f"(save_episode {1e3 * save:.2f} ms + commit_episode {1e3 * commit:.2f} ms)"
    )
    print(
        f"durable / buffered save time: {(save + commit) / plain:.2f}x; durability adds "
        f"{1e3 * (save + commit - plain):.2f} ms per episode"
    )
    if args.out:
        write_figures(
            args.out,
            "record_speed",
            episodes=args.episodes,
            frames=frames,
            simulation_seconds=round(simulation, 2),
            recording_seconds=round(summary.seconds, 2),
            ms_per_save={
                "buffered": round(1e3 * plain, 2),
                "durable": round(1e3 * (save + commit), 2),
                "durable_save_episode": round(1e3 * save, 2),
                "durable_commit_episode": round(1e3 * commit, 2),
            },
        )


if __name__ == "__main__":
    main()
