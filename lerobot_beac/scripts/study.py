"""beac-study: run a study of configs/studies/ through LeRobot's CLIs, and report it.

Examples:
    beac-study run configs/studies/paper.json --out docs/study/paper --workers 2
    beac-study run configs/studies/paper.json --out docs/study/paper --launcher submitit   # Slurm
    beac-study report docs/study/paper
    beac-study figures docs/study/paper       # trajectories, mode over time, t-SNE, from the checkpoints
    beac-study traces docs/study/encoders     # closed-loop mode switches of each checkpoint

`run` is resumable: run it again after an interruption and it skips the finished runs and
redoes the unfinished ones. `report` reads only `<out>/results.jsonl` (and `<out>/study.json`).
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from lerobot.utils.utils import init_logging

from lerobot_beac.study.runner import Launch, StudyError, StudyPaths, describe, run_study
from lerobot_beac.study.spec import StudySpec, StudySpecError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="beac-study", description=__doc__.split("\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)

    run = commands.add_parser("run", help="run (or resume) a study")
    run.add_argument("study", type=Path, help="a study file, e.g. configs/studies/paper.json")
    run.add_argument("--out", type=Path, help="results, report and figures (default: outputs/studies/<name>)")
    run.add_argument(
        "--work",
        type=Path,
        default=Path("outputs/study_work"),
        help="datasets, checkpoints and logs, shared by studies: a run another study already trained with the "
        "same settings is reused (default: outputs/study_work)",
    )
    run.add_argument("--workers", type=int, default=1, help="runs at a time; each gets cores/workers threads")
    run.add_argument("--launcher", choices=["local", "submitit"], default="local")
    run.add_argument(
        "--cluster",
        default=None,
        help="with --launcher=submitit: 'slurm', 'local' or 'debug' (default: Slurm if available, else local)",
    )
    run.add_argument(
        "--timeout-min", type=int, default=120, help="with --launcher=submitit: per-run time limit"
    )
    run.add_argument(
        "--async-envs",
        action="store_true",
        help="lerobot-eval with one process per env (~1.1 GB each; for machines with many cores and memory)",
    )
    run.add_argument("--dry-run", action="store_true", help="print what would run, and run nothing")
    run.add_argument("--no-report", action="store_true", help="do not write the report at the end")
    run.add_argument("--no-progress", action="store_true")

    report = commands.add_parser("report", help="tables and figures from <out>/results.jsonl")
    report.add_argument("out", type=Path, help="the study's --out folder")

    figures = commands.add_parser(
        "figures", help="the paper's trajectory, mode and t-SNE figures from the study's checkpoints"
    )
    figures.add_argument("out", type=Path, help="the study's --out folder")
    figures.add_argument(
        "--work", type=Path, default=Path("outputs/study_work"), help="the work folder it ran with"
    )
    figures.add_argument(
        "--seed", type=int, help="the training seed whose checkpoints are shown (default: the lowest)"
    )
    figures.add_argument("--variant", help="the variant whose checkpoints are shown (default: the first)")

    traces = commands.add_parser(
        "traces", help="closed-loop mode traces of the switching runs' checkpoints (fall-backs to c_t = 0)"
    )
    traces.add_argument("out", type=Path, help="the study's --out folder")
    traces.add_argument(
        "--work", type=Path, default=Path("outputs/study_work"), help="the work folder it ran with"
    )
    traces.add_argument("--variants", nargs="+", help="only these variants (default: all)")
    traces.add_argument("--episodes", type=int, default=50, help="episodes per checkpoint")
    traces.add_argument(
        "--seed-start", type=int, default=300_000, help="the first env seed (apart from lerobot-eval's)"
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    init_logging()
    try:
        if args.command == "report":
            return _report(args.out)
        if args.command == "figures":
            from lerobot_beac.study.figures import write_figures
            from lerobot_beac.study.report import ReportError

            try:
                written = write_figures(args.out, args.work, args.seed, args.variant)
            except (FileNotFoundError, ReportError) as err:
                logging.error("%s", err)
                return 2
            for path in written:
                logging.info("Figure: %s", path)
            return 0
        if args.command == "traces":
            from lerobot_beac.study.report import ReportError
            from lerobot_beac.study.traces import write_traces

            try:
                written = write_traces(args.out, args.work, args.variants, args.episodes, args.seed_start)
            except (FileNotFoundError, ReportError) as err:
                logging.error("%s", err)
                return 2
            logging.info("Traces: %s", written)
            return 0
        spec = StudySpec.load(args.study)
        out = args.out or Path("outputs/studies") / spec.name
        paths = StudyPaths(out=out, work=args.work)
        if args.dry_run:
            logging.info("%s", describe(spec, paths))
            return 0
        launch = Launch(args.workers, args.launcher, args.cluster, args.timeout_min, args.async_envs)
        summary = run_study(spec, paths, launch, progress=not args.no_progress)
    except (StudySpecError, StudyError) as err:
        logging.error("%s", err)
        return 2
    except KeyboardInterrupt:
        logging.warning("Interrupted: run the same command again to continue (finished runs are kept).")
        return 130
    if not args.no_report:
        _report(out)
    logging.info("%s", summary)
    return 1 if summary.failed else 0


def _report(out: Path) -> int:
    from lerobot_beac.study.report import ReportError, write_report

    try:
        written = write_report(out)
    except ReportError as err:
        logging.error("%s", err)
        return 2
    logging.info("Report: %s", written)
    return 0


if __name__ == "__main__":
    sys.exit(main())
