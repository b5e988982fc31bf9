"""Design the exploration policy by demonstrating it (``beac-teleop --design-exploration=TABLE.json``).

On a robot BEAC's exploration policy is an explicit action table: the actions are cycled in order
whatever the robot observes (`ExplorationPolicy.for_actions`). A person drives the robot through
one pass of the exploration they want (a sweep over where the object may be, say), with the same
teleoperator, keys, force limit and pace as a recording; the actions of that pass, in order,
become the table. It is written as a JSON list of actions, one per line, which
``beac-teleop --exploration-table=TABLE.json`` records with and
``lerobot-train --policy.exploration_table="$(cat TABLE.json)"`` trains with; the recording keeps
the table in its settings, and training refuses another one.
"""

from __future__ import annotations

import json
import logging
from dataclasses import replace
from pathlib import Path

import numpy as np

from lerobot_beac import durable
from lerobot_beac.recording import _StopRequest, exploration_table_settings
from lerobot_beac.teleop import NoDisplay, Session, TeleopConfig, TeleopError, check_session

logger = logging.getLogger(__name__)


def design_exploration(cfg: TeleopConfig, controls, world, display=None) -> np.ndarray | None:
    """One pass driven by the person (after their reset, on a robot), as an action table (n,
    action_dim); None if they quit. A pass they discard, or one that ends in an emergency stop,
    is redone. ``cfg.with_switch`` and ``cfg.recording`` are not used: the person drives throughout.
    """
    cfg = replace(cfg, with_switch=False, keep_failures=True, recording=None)
    display = display or NoDisplay()
    stop = _StopRequest()
    try:
        check_session(cfg, world)
        controls.connect()
        world.connect()
        session = Session(cfg, world, controls, display, stop)
        with stop:
            attempt = 0
            while not stop.requested:
                actions: list[np.ndarray] = []
                result = session.episode(
                    None, attempt, 0, lambda _state, action, _mode, to=actions: to.append(action)
                )
                if result.outcome == "quit":
                    return None
                if result.outcome == "saved":
                    return np.asarray(actions, dtype=np.float32)
                logger.info("Exploration pass %s: do it again.", result.outcome)
                attempt += 1
        return None
    finally:
        controls.disconnect()
        display.close()
        world.close()


def check_table_path(path: Path) -> None:
    """Refuse to design a table over an existing file (before anything starts)."""
    if Path(path).exists():
        raise TeleopError(f"{path} exists: choose another --design-exploration path, or delete it first.")


def save_exploration_table(path: Path, table) -> None:
    """Write ``table`` as a JSON list of actions, one per line (atomically: never half a file)."""
    actions = exploration_table_settings(table)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    text = "[\n" + ",\n".join("  " + json.dumps(action) for action in actions) + "\n]\n"
    durable.write_atomically(Path(path), text)


def load_exploration_table(path: Path) -> list[list[float]]:
    """Read a table written by `save_exploration_table` (or by hand: a JSON list of actions).

    Raises:
        TeleopError: no such file, not JSON, or not a non-empty list of actions of one size.
    """
    path = Path(path)
    try:
        return exploration_table_settings(json.loads(path.read_text()))
    except FileNotFoundError:
        raise TeleopError(
            f"No exploration table at {path}: design one with beac-teleop --design-exploration={path}."
        ) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, ValueError) as err:
        raise TeleopError(f"{path} is not an exploration table ({err}).") from None
