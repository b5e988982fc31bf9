"""beac-fold-modes: fold modes of a BEAC dataset into others, e.g. three modes into the binary labelling.

Examples:
    beac-record --repo-id=local/probe --root=outputs/datasets/probe --num-episodes=100 --probe
    beac-fold-modes --src-root=outputs/datasets/probe --src-repo-id=local/probe \\
        --root=outputs/datasets/probe_binary --repo-id=local/probe_binary --fold probe=task
                                 # the probe's steps become task-oriented (c=1): binary, mode 0 the sweep alone
    beac-fold-modes ... --fold probe=sweep      # or exploration (c=0)
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from lerobot.utils.utils import init_logging

from lerobot_beac.fold_modes import fold_modes
from lerobot_beac.recording import RecordingError


def _fold(text: str) -> tuple[str, str]:
    source, sep, target = text.partition("=")
    if not sep or not source or not target:
        raise argparse.ArgumentTypeError(f"expected MODE=INTO, e.g. probe=task; got {text!r}")
    return source, target


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="beac-fold-modes", description=__doc__.split("\n")[0])
    parser.add_argument("--src-root", required=True, type=Path, help="the dataset to fold (not changed)")
    parser.add_argument("--src-repo-id", default="local/invisible_push", help="its dataset id")
    parser.add_argument("--root", required=True, type=Path, help="the new dataset's folder (must not exist)")
    parser.add_argument("--repo-id", default="local/invisible_push_folded", help="the new dataset's id")
    parser.add_argument(
        "--fold",
        type=_fold,
        action="append",
        required=True,
        metavar="MODE=INTO",
        help="fold the mode named MODE (one of c=2, 3, ...) into the mode named INTO, e.g. probe=task; repeatable",
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    init_logging()
    try:
        summary = fold_modes(args.src_root, args.root, dict(args.fold), args.src_repo_id, args.repo_id)
    except RecordingError as err:
        logging.error("%s", err)
        return 2
    logging.info("%s", summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
