"""beac-teleop: demonstrations by a person, with the mode button, into a LeRobotDataset.

Examples:
    beac-teleop --repo-id=$HF_USER/invisible_push_human --root=outputs/datasets/human --num-episodes=10
    beac-teleop ... --no-switch               # "Demo w/o switch": the person does everything
    beac-teleop ... --force-limit=40          # above 40 N the episode stops (emergency stop)
    beac-teleop ... --show-object             # practice with the object visible
    beac-teleop ... --teleop.type=gamepad     # any LeRobot teleoperator giving delta_x/y/z
    beac-teleop ... --resume --push-to-hub

On a LeRobot robot (``--robot.type=...`` with its ``--robot.*`` options, as lerobot-record):
    beac-teleop --robot.type=so101_follower --robot.port=/dev/ttyACM0 --robot.id=follower \
        --teleop.type=so101_leader --teleop.port=/dev/ttyACM1 --teleop.id=leader \
        --design-exploration=outputs/so101_table.json       # drive one exploration pass: the table
    beac-teleop --robot.type=so101_follower ... --teleop.type=so101_leader ... \
        --exploration-table=outputs/so101_table.json --repo-id=$HF_USER/so101_push --root=outputs/datasets/so101
    beac-teleop ... --robot-force-keys=wrist_fx,wrist_fy,wrist_fz --force-limit=40  # a robot with F/T

The teleoperator is chosen as in LeRobot's own scripts (``--teleop.type=keyboard_ee``, the
default, or ``gamepad``, or a leader arm, with their ``--teleop.*`` options). Keyboard
(keyboard_ee): arrows move the tool in X/Y as they point on screen, shift / right shift move it
down / up; space takes over from the exploration policy; s ends the episode; r discards it and
redoes the same seed; q or Esc quits. Gamepad: its intervention button takes over, success ends,
re-record discards. A leader arm moves the robot; the same keys come from the keyboard. On a
robot each episode starts with a reset: drive the robot back and place the object (nothing is
recorded), then space starts the episode.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import logging
import pkgutil
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import draccus
from lerobot.robots.config import RobotConfig
from lerobot.teleoperators.config import TeleoperatorConfig
from lerobot.utils.utils import init_logging

from lerobot_beac.recording import RecordingError
from lerobot_beac.scripts.record import add_task_arguments, recording_config
from lerobot_beac.teleop import KeyMap, TeleopConfig, TeleopControls, TeleopError, record_teleop

_DEVICE_PREFIXES = ("--teleop.", "--robot.")
_SIM_ONLY = ("show_object", "ft_noise_std", "layout", "exploration", "max_episode_steps")
_ROBOT_ONLY = ("robot_force_keys", "fps", "task")


@dataclass
class _Devices:
    """The LeRobot device options (``--teleop.*``, ``--robot.*``), parsed by draccus as
    lerobot-record does; no ``--robot.type``: the invisible-push sim."""

    teleop: TeleoperatorConfig
    robot: RobotConfig | None = None


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="beac-teleop",
        description="Record demonstrations of the invisible-push task by a person, with the mode button "
        "(exploration policy until the person takes over), into a LeRobotDataset. Device options "
        "(--teleop.type=keyboard_ee|gamepad, --teleop.*) are LeRobot's.",
    )
    parser.add_argument("--repo-id", help="dataset id, e.g. <hf_user>/invisible_push_human (required)")
    parser.add_argument("--root", type=Path, help="local dataset folder (new, unless --resume; required)")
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
    robot = parser.add_argument_group("on a LeRobot robot (--robot.type=...)")
    robot.add_argument(
        "--robot-force-keys",
        type=lambda text: [key.strip() for key in text.split(",") if key.strip()],
        default=None,
        metavar="KEY,KEY,KEY",
        help="the robot's observation keys of the wrist force, for --force-limit and the display "
        "(default: none, no force limit)",
    )
    robot.add_argument("--fps", type=int, default=None, help="control rate on the robot (default: 30)")
    robot.add_argument("--task", default=None, help="task description of the frames (default: the sim's)")
    table = parser.add_argument_group("exploration table (a robot's exploration policy)")
    table.add_argument(
        "--exploration-table",
        type=Path,
        default=None,
        metavar="TABLE.json",
        help="record with this exploration table (a JSON list of actions, cycled in order)",
    )
    table.add_argument(
        "--design-exploration",
        type=Path,
        default=None,
        metavar="TABLE.json",
        help="drive one exploration pass and write its actions as the table (no dataset)",
    )
    parser.add_argument("--no-window", action="store_true", help=argparse.SUPPRESS)  # tests of the loop
    return parser


def _parse(argv: list[str]) -> tuple[argparse.Namespace, TeleoperatorConfig, RobotConfig | None]:
    device_args = [a for a in argv if a.startswith(_DEVICE_PREFIXES)]
    args = build_parser().parse_args([a for a in argv if a not in device_args])
    if not any(a.startswith("--teleop.type") for a in device_args):
        device_args.append("--teleop.type=keyboard_ee")
    _register_device_types(robots=any(a.startswith("--robot.") for a in device_args))
    devices = draccus.parse(_Devices, args=device_args)
    return args, devices.teleop, devices.robot


def _register_device_types(robots: bool) -> None:
    """Make every LeRobot teleoperator (and, with ``robots``, robot) type known to draccus, as
    lerobot-record does by importing them (each registers its config on import), and third-party
    ``lerobot_teleoperator_*`` / ``lerobot_robot_*`` plugins."""
    import lerobot.robots
    import lerobot.teleoperators
    from lerobot.utils.import_utils import register_third_party_plugins

    packages = [lerobot.teleoperators] + ([lerobot.robots] if robots else [])
    for package in packages:
        for module in pkgutil.iter_modules(package.__path__):
            if module.ispkg:
                with contextlib.suppress(ImportError):  # a device whose SDK is not installed
                    importlib.import_module(f"{package.__name__}.{module.name}")
    register_third_party_plugins()


def _options_problem(args: argparse.Namespace, robot: RobotConfig | None) -> str | None:
    """What is wrong with a combination of options, before anything starts, or None."""
    defaults = build_parser().parse_args([])

    def given(names) -> list[str]:  # the options among ``names`` set to other than their defaults
        return [f"--{n.replace('_', '-')}" for n in names if getattr(args, n) != getattr(defaults, n)]

    if robot is not None and given(_SIM_ONLY):
        return (
            f"{', '.join(given(_SIM_ONLY))}: the sim's options, not for a robot (--robot.type={robot.type})."
        )
    if robot is None and given(_ROBOT_ONLY):
        return f"{', '.join(given(_ROBOT_ONLY))}: only for a LeRobot robot (give --robot.type=...)."
    if args.design_exploration is not None:
        if robot is None:
            return (
                "--design-exploration designs a robot's exploration table: give --robot.type=... "
                "(in the sim the exploration policy is the sweep, set with --exploration)."
            )
        clash = given(("exploration_table", "resume", "push_to_hub", "repo_id", "root", "no_switch"))
        if clash:
            return f"{', '.join(clash)}: not with --design-exploration, which writes a table and no dataset."
        return None
    missing = [f"--{n.replace('_', '-')}" for n in ("repo_id", "root") if getattr(args, n) is None]
    if missing:
        return f"{' and '.join(missing)} required: where to record (or --design-exploration=TABLE.json)."
    return None


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args, teleop_config, robot_config = _parse(argv)
    init_logging()
    try:
        problem = _options_problem(args, robot_config)
        if problem:
            raise TeleopError(problem)
        recording = None
        if args.design_exploration is None:
            recording = recording_config(args)
            if args.exploration_table is not None:
                from lerobot_beac.exploration_design import load_exploration_table

                recording = replace(
                    recording, exploration_table=load_exploration_table(args.exploration_table)
                )
        cfg = TeleopConfig(
            recording=recording,
            with_switch=not args.no_switch,
            force_limit=args.force_limit,
            step=args.step,
            keys=KeyMap(mode=args.mode_key, end=args.end_key, discard=args.discard_key, quit=args.quit_key),
            keep_failures=args.keep_failures,
            **({"operator": args.operator} if args.operator else {}),
        )
        teleop = _make_device(teleop_config, "teleoperator")
        controls = TeleopControls(teleop, cfg.keys)
        if robot_config is None:
            summary = _run_sim(cfg, controls, args)
        elif args.design_exploration is not None:
            return _design(cfg, controls, _robot_world(robot_config, teleop, args), args.design_exploration)
        else:
            from lerobot_beac.robot_world import ConsoleDisplay

            world = _robot_world(robot_config, teleop, args)
            summary = record_teleop(cfg, controls, world=world, display=ConsoleDisplay(cfg.force_limit))
    except RecordingError as err:
        logging.error("%s", err)
        return 2
    logging.info("%s", summary)
    return 130 if summary.interrupted else 0


def _make_device(config, what: str):
    """LeRobot's teleoperator or robot of a config, with a missing package as one line."""
    from lerobot.robots.utils import make_robot_from_config
    from lerobot.teleoperators.utils import make_teleoperator_from_config

    make = make_teleoperator_from_config if what == "teleoperator" else make_robot_from_config
    try:
        return make(config)
    except ImportError as err:
        raise TeleopError(
            f"The {config.type} {what} needs a package that is not installed ({err}); install it (pynput for "
            "keyboard_ee, pygame for gamepad, LeRobot's extra for a robot's motors, e.g. 'lerobot[feetech]' "
            "for the SO-101)."
        ) from None
    except ValueError as err:
        raise TeleopError(f"Cannot make the {config.type} {what}: {err}") from None


def _robot_world(robot_config: RobotConfig, teleop, args):
    from lerobot_beac.robot_world import DEFAULT_FPS, RobotWorld

    return RobotWorld(
        _make_device(robot_config, "robot"),
        teleop.action_features,
        force_keys=args.robot_force_keys or (),
        fps=args.fps or DEFAULT_FPS,
        **({"task": args.task} if args.task else {}),
    )


def _design(cfg: TeleopConfig, controls: TeleopControls, world, path: Path) -> int:
    """--design-exploration: one pass driven by the person, written as the table at ``path``."""
    from lerobot_beac.exploration_design import check_table_path, design_exploration, save_exploration_table
    from lerobot_beac.robot_world import ConsoleDisplay

    check_table_path(path)
    table = design_exploration(cfg, controls, world, ConsoleDisplay(cfg.force_limit))
    if table is None:
        logging.warning("Quit before a pass was done: no table written.")
        return 130
    save_exploration_table(path, table)
    logging.info(
        "Wrote an exploration table of %d actions to %s. Record with --exploration-table=%s; train with "
        '--policy.exploration_table="$(cat %s)".',
        len(table),
        path,
        path,
        path,
    )
    return 0


def _run_sim(cfg: TeleopConfig, controls: TeleopControls, args):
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
