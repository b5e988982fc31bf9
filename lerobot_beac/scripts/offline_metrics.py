"""beac-offline-metrics: mode accuracy and action loss of a checkpoint on held-out demonstrations.

Example:
    beac-record --repo-id=local/heldout --root=outputs/datasets/heldout --num-episodes=20 --seed=100000
    beac-offline-metrics --policy-path=outputs/train/beac/checkpoints/last/pretrained_model \\
        --root=outputs/datasets/heldout
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from lerobot.utils.utils import init_logging

from lerobot_beac.offline_metrics import offline_metrics


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="beac-offline-metrics", description=__doc__.split("\n")[0])
    parser.add_argument(
        "--policy-path", required=True, type=Path, help="a checkpoint's pretrained_model folder"
    )
    parser.add_argument(
        "--root", required=True, type=Path, help="held-out dataset (a LeRobotDataset with the mode label)"
    )
    parser.add_argument("--repo-id", default="local/heldout", help="its dataset id")
    parser.add_argument("--output", type=Path, help="also write the metrics to this JSON file")
    args = parser.parse_args(argv)
    init_logging()
    if not (args.policy_path / "config.json").is_file():
        logging.error(
            "%s is not a checkpoint folder (no config.json); pass .../checkpoints/<step>/pretrained_model",
            args.policy_path,
        )
        return 2
    try:
        metrics = offline_metrics(args.policy_path, args.root, args.repo_id)
    except (ValueError, FileNotFoundError) as err:
        logging.error("%s", err)
        return 2
    if args.output:
        args.output.write_text(json.dumps(metrics.to_dict(), indent=2))
    logging.info("%s", metrics)
    return 0


if __name__ == "__main__":
    sys.exit(main())
