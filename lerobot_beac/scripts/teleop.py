"""beac-teleop: demonstrations by a person, with the mode button, into a LeRobotDataset.

Examples:
    beac-teleop --repo-id=$HF_USER/invisible_push_human --root=outputs/datasets/human --num-episodes=10
    beac-teleop ... --no-switch               # "Demo w/o switch": the person does everything
    beac-teleop ... --force-limit=40          # above 40 N the episode stops (emergency stop)
    beac-teleop ... --show-object             # practice with the object visible
    beac-teleop ... --teleop.type=gamepad     # any LeRobot teleoperator giving delta_x/y/z
    beac-teleop ... --resume --push-to-hub

The teleoperator is chosen as in LeRobot's own scripts (``--teleop.type=keyboard_ee``, the
default, or ``gamepad``, with their ``--teleop.*`` options). Keyboard (keyboard_ee): arrows move
the tool in X/Y as they point on screen, shift / right shift move it down / up; space takes
over from the exploration policy; s ends the episode; r discards it and redoes the same seed;
q or Esc quits. Gamepad: its intervention button takes over, success ends, re-record discards.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import logging
import pkgutil
import sys
from dataclasses import dataclass
from pathlib import Path

import draccus
from lerobot.teleoperators.config import TeleoperatorConfig
from lerobot.utils.utils import init_logging

from lerobot_beac.recording import RecordingError
from lerobot_beac.scripts.record import add_task_arguments, recording_config
from lerobot_beac.teleop import KeyMap, TeleopConfig, TeleopControls, record_teleop


@dataclass
class _Devices:
    """The LeRobot device options (``--teleop.*``), parsed by draccus as lerobot-record does."""

    teleop: TeleoperatorConfig


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="beac-teleop",
        description="Record demonstrations of the invisible-push task by a person, with the mode button "
        "(exploration policy until the person takes over), into a LeRobotDataset. Device options "
        "(--teleop.type=keyboard_ee|gamepad, --teleop.*) are LeRobot's.",
    )
    parser.add_argument("--repo-id", required=True, help="dataset id, e.g. <hf_user>/invisible_push_human")
    parser.add_argument(
        "--root", required=True, type=Path, help="local dataset folder (new, unless --resume)"
    )
    parser.add_argument(
        "--num-episodes", type=int, default=10, help="episodes this session saves (default: 10)"
    )
    parser.add_argument("--seed", type=int, default=0, help="first env seed of a new dataset (default: 0)")
    parser.add_argument("--resume", action="store_true", help="add episodes to the dataset at --root")
    parser.add_argument("--push-to-hub", action="store_true", help="upload the dataset when done")
    parser.add_argument("--private", action="store_true", help="with --push-to-hub: a private repository")
    parser.add_argument("--no-switch", action="store_true", help='"Demo w/o switch": no exploration policy')
    parser.add_argument(
        "--force-limit",
        type=float,
        default=None,
        metavar="N",
        help="emergency stop above this wrist force (N)",
    )
    parser.add_argument("--show-object", action="store_true", help="show the object (practice)")
    parser.add_argument(
        "--keep-failures", action="store_true", help="also save episodes that end without success"
    )
    parser.add_argument(
        "--step", type=float, default=0.015, help="tool displacement per step at full deflection (m; 0.015)"
    )
    parser.add_argument("--operator", default=None, help="who demonstrates (default: the login name)")
    for name, default in [("mode", "space"), ("end", "s"), ("discard", "r"), ("quit", "q")]:
        parser.add_argument(
            f"--{name}-key", default=default, help=f"keyboard key to {name} (default: {default})"
        )
    add_task_arguments(parser)
    parser.add_argument("--no-window", action="store_true", help=argparse.SUPPRESS)  # tests of the loop
    return parser


def _parse(argv: list[str]) -> tuple[argparse.Namespace, TeleoperatorConfig]:
    device_args = [a for a in argv if a.startswith("--teleop.")]
    args = build_parser().parse_args([a for a in argv if a not in device_args])
    if not any(a.startswith("--teleop.type") for a in device_args):
        device_args.append("--teleop.type=keyboard_ee")
    _register_device_types()
    devices = draccus.parse(_Devices, args=device_args)
    return args, devices.teleop


def _register_device_types() -> None:
    """Make every LeRobot teleoperator type known to draccus, as lerobot-record does by importing
    them (each registers its config on import), and third-party ``lerobot_teleoperator_*`` plugins."""
    import lerobot.teleoperators
    from lerobot.utils.import_utils import register_third_party_plugins

    for module in pkgutil.iter_modules(lerobot.teleoperators.__path__):
        if module.ispkg:
            with contextlib.suppress(ImportError):  # a device whose SDK is not installed
                importlib.import_module(f"lerobot.teleoperators.{module.name}")
    register_third_party_plugins()


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args, teleop_config = _parse(argv)
    init_logging()
    try:
        from lerobot.teleoperators.utils import make_teleoperator_from_config

        cfg = TeleopConfig(
            recording=recording_config(args),
            with_switch=not args.no_switch,
            force_limit=args.force_limit,
            step=args.step,
            keys=KeyMap(mode=args.mode_key, end=args.end_key, discard=args.discard_key, quit=args.quit_key),
            keep_failures=args.keep_failures,
            **({"operator": args.operator} if args.operator else {}),
        )
        try:
            teleop = make_teleoperator_from_config(teleop_config)
        except ImportError as err:
            raise RecordingError(
                f"The {teleop_config.type} teleoperator needs a package that is not installed ({err}); "
                "install it (pynput for keyboard_ee, pygame for gamepad)."
            ) from None
        controls = TeleopControls(teleop, cfg.keys)
        summary = _run(cfg, controls, args)
    except RecordingError as err:
        logging.error("%s", err)
        return 2
    logging.info("%s", summary)
    return 130 if summary.interrupted else 0


def _run(cfg: TeleopConfig, controls: TeleopControls, args):
    """The session in the sim, with its window (none with --no-window)."""
    from lerobot_beac.teleop import SimWorld

    world = SimWorld(cfg.recording.env_kwargs())
    display = None
    if not args.no_window:
        from lerobot_beac.teleop_window import TeleopWindow

        display = TeleopWindow(
            world, show_object=args.show_object, force_limit=cfg.force_limit, keys=cfg.keys
        )
    return record_teleop(cfg, controls, world=world, display=display)


if __name__ == "__main__":
    sys.exit(main())
