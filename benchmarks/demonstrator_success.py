"""The scripted demonstrator's success rate and episode lengths, on the default task and on a
task variant (`gym_invisible_push.WIDE_REGION`), without a step limit so that the limit a
variant needs can be read off.

    python benchmarks/demonstrator_success.py [--seeds 500] [--out docs/figures/demonstrator_success.json]
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from gym_invisible_push import ENV_ID, WIDE_REGION  # noqa: E402
from lerobot_beac.demonstrator import ScriptedDemonstrator, run_episode  # noqa: E402
from lerobot_beac.exploration import ExplorationPolicy, SweepExplorationConfig  # noqa: E402

TASKS = {"default": {}, "wide_region": WIDE_REGION}
NO_LIMIT = 2000  # steps; far past any demonstration


def measure(task: dict, seeds: int) -> dict:
    env = gym.make(ENV_ID, max_episode_steps=NO_LIMIT, **({"layout": task["layout"]} if task else {}))
    exploration = ExplorationPolicy(SweepExplorationConfig.from_dict(task.get("exploration", {})))
    demonstrator = ScriptedDemonstrator(env, exploration)
    results = [run_episode(env, demonstrator, seed=seed) for seed in tqdm(range(seeds), leave=False)]
    env.close()
    lengths = np.array([r["frames"] for r in results if r["success"]])
    switch = np.array([r["switch_step"] for r in results if r["success"] and r["switch_step"] is not None])
    return {
        "seeds": seeds,
        "successes": int(sum(r["success"] for r in results)),
        "length_mean": float(lengths.mean()),
        "length_p95": float(np.percentile(lengths, 95)),
        "length_max": int(lengths.max()),
        "switch_step_mean": float(switch.mean()),
        "switch_step_max": int(switch.max()),
        "task": task,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=500)
    parser.add_argument("--out", type=Path, help="also write the figures to this JSON file")
    args = parser.parse_args()
    report = {name: measure(task, args.seeds) for name, task in TASKS.items()}
    for name, r in report.items():
        print(
            f"{name}: {r['successes']}/{r['seeds']} successes; episode length mean {r['length_mean']:.0f}, "
            f"95th percentile {r['length_p95']:.0f}, max {r['length_max']}; switch step mean "
            f"{r['switch_step_mean']:.0f}, max {r['switch_step_max']}"
        )
    if args.out:
        args.out.write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
