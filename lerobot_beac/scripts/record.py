"""beac-record: record scripted demonstrations of the invisible-push task into a LeRobotDataset.

Examples:
    beac-record --repo-id=$HF_USER/invisible_push --root=outputs/datasets/invisible_push --num-episodes=100
    beac-record ... --resume                # continue an interrupted recording
    beac-record ... --push-to-hub           # upload with LeRobotDataset.push_to_hub when done
    beac-record ... --layout='{"object_range": 0.15, "home_xy": [0.975, 0.6166666666666667]}' \
        --exploration='{"num_lanes": 5, "sweep_length": 0.44}' --max-episode-steps=400
                                            # the wide-region variant, gym_invisible_push.WIDE_REGION
    beac-record ... --probe                 # three modes: sweep (c=0), then a local probe (c=2), then the push (c=1)
    beac-record ... --probe='{"reach": 0.05}'   # the same with other probe parameters
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from lerobot.utils.utils import init_logging

from lerobot_beac.recording import (
    RecordingConfig,
    RecordingError,
    RecordingInterrupted,
    record_demonstrations,
)


def _json_object(text: str) -> dict:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as err:
        raise argparse.ArgumentTypeError(f"not valid JSON ({err}): {text!r}") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object {{...}}, got {text!r}")
    return value


def add_task_arguments(parser: argparse.ArgumentParser) -> None:
    """The env and exploration settings of a recording (beac-record's and beac-teleop's)."""
    parser.add_argument(
        "--ft-noise-std", type=float, default=0.0, help="force/torque sensor noise std (N, N m; default: 0)"
    )
    parser.add_argument(
        "--layout",
        type=_json_object,
        default=None,
        metavar="JSON",
        help="overrides of the task geometry (gym_invisible_push.TaskLayout fields), e.g. "
        '\'{"object_range": 0.15, "home_xy": [0.975, 0.6166666666666667]}\' (default: the default task)',
    )
    parser.add_argument(
        "--exploration",
        type=_json_object,
        default=None,
        metavar="JSON",
        help="overrides of the exploration sweep (SweepExplorationConfig fields), e.g. "
        '\'{"num_lanes": 5, "sweep_length": 0.44}\' (default: the default sweep)',
    )
    parser.add_argument(
        "--max-episode-steps",
        type=int,
        default=None,
        metavar="N",
        help="the env's step limit (default: the registered 200)",
    )


def add_probe_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--probe",
        type=_json_object,
        nargs="?",
        const={},
        default=None,
        metavar="JSON",
        help="record three modes: the sweep (c=0) until the first touch, a local probing pattern (c=2) once, "
        "then the push (c=1); optionally with overrides of the probe (ProbeExplorationConfig fields), e.g. "
        "'{\"reach\": 0.05}' (default: the paper's two modes)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="beac-record",
        description="Record scripted (oracle) demonstrations of gym_invisible_push/InvisiblePush-v0, with the "
        "mode label, into a LeRobotDataset.",
    )
    parser.add_argument("--repo-id", required=True, help="dataset id, e.g. <hf_user>/invisible_push")
    parser.add_argument(
        "--root", required=True, type=Path, help="local dataset folder (must not exist, unless --resume)"
    )
    parser.add_argument(
        "--num-episodes", type=int, default=100, help="demonstrations the dataset should hold (default: 100)"
    )
    parser.add_argument(
        "--seed",
        type=int,
        default=0,
        help="env seed of the first attempt; attempt k uses seed+k (default: 0)",
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="add episodes to the dataset at --root until it holds --num-episodes",
    )
    parser.add_argument(
        "--push-to-hub", action="store_true", help="upload the dataset to the Hugging Face Hub when done"
    )
    parser.add_argument(
        "--private", action="store_true", help="with --push-to-hub: create a private repository"
    )
    add_task_arguments(parser)
    add_probe_argument(parser)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def recording_config(args: argparse.Namespace) -> RecordingConfig:
    """The `RecordingConfig` of parsed arguments (beac-record's, and beac-teleop's of the same names)."""
    return RecordingConfig(
        repo_id=args.repo_id,
        root=args.root,
        num_episodes=args.num_episodes,
        seed=args.seed,
        resume=args.resume,
        push_to_hub=args.push_to_hub,
        private=args.private,
        ft_noise_std=args.ft_noise_std,
        layout=args.layout,
        exploration=args.exploration,
        max_episode_steps=args.max_episode_steps,
        probe=getattr(args, "probe", None),
    )


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    init_logging()
    try:
        summary = record_demonstrations(recording_config(args), progress=not args.no_progress)
    except RecordingError as err:
        logging.error("%s", err)
        return 2
    except RecordingInterrupted as stop:
        logging.warning("%s", stop.summary)
        logging.warning("Run the same command with --resume to continue.")
        return 130
    logging.info("%s", summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
