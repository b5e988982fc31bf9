"""beac-observability: measure how partially observable the recorded task is, and plot demos.

Replays the demonstrations of a beac-record dataset to recover the hidden object positions,
fits the linear probes of `lerobot_beac.observability`, prints the R^2 table, and writes
``observability.json`` and ``demonstrations_xy.png`` to --out-dir.

Example:
    beac-observability --root=outputs/datasets/invisible_push --out-dir=docs/figures
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from dataclasses import asdict
from pathlib import Path

from lerobot.utils.utils import init_logging

from gym_invisible_push import DEFAULT_LAYOUT
from lerobot_beac.observability import belief_states, plot_demonstrations, probe, results_table
from lerobot_beac.recording import RecordingError
from lerobot_beac.replay import ReplayDivergedError, replay_dataset


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="beac-observability", description=__doc__.split("\n")[0])
    parser.add_argument("--root", required=True, type=Path, help="dataset folder written by beac-record")
    parser.add_argument(
        "--repo-id", default="local/invisible_push", help="dataset id (default: local/invisible_push)"
    )
    parser.add_argument(
        "--out-dir", type=Path, default=Path("outputs/observability"), help="where to write the results"
    )
    parser.add_argument(
        "--history", type=int, nargs="+", default=[10, 25, 50, 100], help="history lengths H to probe"
    )
    parser.add_argument(
        "--policy-path",
        type=Path,
        help="also probe this BEAC checkpoint's belief b_t (a pretrained_model folder)",
    )
    parser.add_argument(
        "--plot-episodes", type=int, nargs="+", default=[0, 1, 2, 3], help="episode indices to plot"
    )
    args = parser.parse_args(argv)
    init_logging()
    try:
        episodes = replay_dataset(args.root, args.repo_id)
    except (RecordingError, ReplayDivergedError, FileNotFoundError) as err:
        logging.error("%s", err)
        return 2
    bad = [i for i in args.plot_episodes if not 0 <= i < len(episodes)]
    if bad:
        logging.error("--plot-episodes %s out of range: the dataset has %d episodes", bad, len(episodes))
        return 2
    results = [probe(episodes, h) for h in [1, *args.history]]
    if args.policy_path is not None:
        try:
            results.append(probe(belief_states(args.policy_path, episodes), 0))
        except (ValueError, FileNotFoundError) as err:
            logging.error("%s", err)
            return 2
    args.out_dir.mkdir(parents=True, exist_ok=True)
    (args.out_dir / "observability.json").write_text(
        json.dumps({"episodes": len(episodes), "results": [asdict(r) for r in results]}, indent=2)
    )
    figure = args.out_dir / "demonstrations_xy.png"
    plot_demonstrations([episodes[i] for i in args.plot_episodes], figure, DEFAULT_LAYOUT)
    print(results_table(results))
    best = max((r for r in results if r.history > 1), key=lambda r: sum(r.r2_task))
    logging.info(
        "Object XY on the task-oriented frames of %d held-out episodes: R^2 from o_t X %.2f / Y %.2f, "
        "from the history (best H=%d) X %.2f / Y %.2f; wrote %s and %s",
        round(0.2 * len(episodes)),
        *results[0].r2_task,
        best.history,
        *best.r2_task,
        args.out_dir / "observability.json",
        figure,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
