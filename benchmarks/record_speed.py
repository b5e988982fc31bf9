"""Benchmark: recording N demonstrations into a LeRobotDataset, against simulation alone.

Baseline, measured in the same run: the same N episodes (same seeds, same demonstrator) with
no dataset writing. The ratio is the cost of LeRobot's writer on top of the simulation.
Target (issue #2): 100 demonstrations in under 60 s on the 2-core project machine.

    python benchmarks/record_speed.py [--episodes 100]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402

from gym_invisible_push import ENV_ID  # noqa: E402
from lerobot_beac.demonstrator import ScriptedDemonstrator, run_episode  # noqa: E402
from lerobot_beac.recording import RecordingConfig, record_demonstrations  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=100)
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


if __name__ == "__main__":
    main()
