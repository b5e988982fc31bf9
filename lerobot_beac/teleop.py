"""Demonstrations by a person, with the mode button (beac-teleop): Alg. 1's demonstration phase.

The exploration policy (the shared `ExplorationPolicy`, c_t = 0) acts by itself while the person
watches the wrist force/torque; the person presses the mode key to take over and drives the end
effector with a LeRobot teleoperator (c_t = 1) until the episode ends. With ``with_switch=False``
("Demo w/o switch") the person does everything and every frame is labelled 1.

The recorder is built on two interfaces:

* the **world** (`World`): reset to a seed, step an action, read the state and the wrist force,
  and turn the teleoperator's action into the world's. `SimWorld` is `InvisiblePush-v0`;
  `lerobot_beac.robot_world.RobotWorld` is any LeRobot `Robot` (``--robot.type=...``), whose
  features make the dataset's and which the person resets by hand between episodes.
* the **controls** (`Controls`, read once per step from `TeleopControls`): a LeRobot
  `Teleoperator` chosen the LeRobot way (``--teleop.type=keyboard_ee``, ``gamepad``, a leader
  arm). In the sim its delta_x / delta_y / delta_z in [-1, 1] are scaled by ``step`` (metres per
  step); its keys or buttons (or, for a leader arm, the keyboard) take over, end the episode,
  discard and redo it, or quit.

The exploration policy is the sweep of the recording's settings, or an explicit action table
(`RecordingConfig.exploration_table`, a robot's; `lerobot_beac.exploration_design` records one
from a person's demonstration).

Episodes go into the same LeRobotDataset features as beac-record's, through the same code
(`lerobot_beac.recording`: opening, resuming and repairing, durable saving, the sidecar), so
scripted and human episodes can share a dataset when the settings that matter for training
(env settings with the sensor noise, exploration parameters) agree. Every attempt is kept in the
sidecar's ``teleop_attempts`` (seed, outcome, switch step, peak force, operator, time); a saved
episode's entry in ``episodes`` gets the same fields.

Outcomes: an episode ends by itself on success (the env's ``is_success``) or at the step limit,
or when the person presses the end key. Successful episodes are saved (failed ones too with
``keep_failures``); ``discard`` drops the episode and redoes the same seed; a wrist force above
``force_limit`` stops the episode at once as an emergency stop (not saved, counted); ``quit``
drops the episode in progress and ends the session.
"""

from __future__ import annotations

import getpass
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from importlib.util import find_spec
from typing import Protocol

import gymnasium as gym
import numpy as np

from gym_invisible_push import ENV_ID
from lerobot_beac.dataset import DatasetSpec
from lerobot_beac.exploration import ExplorationPolicy
from lerobot_beac.recording import (
    RecordingConfig,
    RecordingError,
    _StopRequest,
    close_recording,
    episode_frame,
    open_recording,
    push_recording,
    quiet_dataset_progress,
    save_recorded_episode,
    seed_columns,
)

logger = logging.getLogger(__name__)

EXPLORATION, TASK = 0, 1  # values of the mode label c_t
DELTA_KEYS = ("delta_x", "delta_y", "delta_z")  # what LeRobot's end-effector teleoperators give
# Settings a person's episodes may not share with the dataset's: the first seed (they continue
# the dataset's seeds) and the scripted demonstrator's gains (a person is the demonstrator).
# Everything that shapes the frames (env settings, sensor noise, exploration) must agree.
_NOT_COMPARED = frozenset({"seed", "demonstrator"})


class TeleopError(RecordingError):
    """A teleoperated recording that cannot be carried out; the message says why and what to do."""


@dataclass(frozen=True)
class KeyMap:
    """The keyboard's control keys (pynput names: a character, or a `pynput.keyboard.Key` name).

    The defaults follow LeRobot's keyboard_ee (``s`` success, ``r`` re-record, ``q`` quit); Esc
    also quits (keyboard_ee disconnects on Esc). The arrows and shift keys move the end effector.
    """

    mode: str = "space"
    end: str = "s"
    discard: str = "r"
    quit: str = "q"

    def __post_init__(self):
        keys = [self.mode, self.end, self.discard, self.quit]
        if len(set(keys)) != len(keys):
            raise TeleopError(f"The control keys must differ, got {keys}.")


@dataclass
class Controls:
    """What the person asks for at one step."""

    action: dict = field(default_factory=dict)  # the teleoperator's action, as it gives it
    take_over: bool = False
    end: bool = False
    discard: bool = False
    quit: bool = False


class TeleopControls:
    """The person's controls, read from a LeRobot `Teleoperator`.

    Movement: its action, as it gives it (the world turns it into its own). Control events: for
    LeRobot's keyboard teleoperators, the keys of ``keys``, taken from every key press the listener
    sees (a tap shorter than a step is not lost); for those with ``get_teleop_events()`` (the
    gamepad), its events: intervention takes over, success ends the episode, re-record discards
    it, and termination without either quits; for the others (a leader arm), the keys of ``keys``
    from LeRobot's key listener (`create_key_listener`: pynput, or the terminal's keys).
    """

    def __init__(self, teleop, keys: KeyMap | None = None):
        self.teleop = teleop
        self.keys = keys or KeyMap()
        self._presses: list[str] = []
        self._keyboard = hasattr(teleop, "_on_press") and hasattr(teleop, "misc_keys_queue")
        self._events = not self._keyboard and hasattr(teleop, "get_teleop_events")
        self._listener = None
        if self._keyboard:
            on_press = teleop._on_press  # the listener is made in connect() with this callback

            def record_press(key):
                self._presses.append(_key_name(key))
                on_press(key)

            teleop._on_press = record_press

    def connect(self) -> None:
        try:
            self.teleop.connect()
        except (ImportError, OSError, RuntimeError, ConnectionError) as err:  # a missing SDK or device
            raise TeleopError(f"The {self.teleop.name} teleoperator cannot start: {err}") from None
        listener = getattr(self.teleop, "listener", None)
        if listener is not None and hasattr(listener, "wait"):
            listener.wait()  # pynput starts listening in a thread: keys before it is ready are lost
        if not self.teleop.is_connected and "keyboard" in self.teleop.name and find_spec("pynput") is None:
            raise TeleopError(
                f"The {self.teleop.name} teleoperator reads keys with pynput, which is not installed: "
                "pip install 'lerobot_policy_beac[teleop]' (on Linux its evdev builds from source and "
                "needs gcc and the kernel headers: apt-get install gcc linux-libc-dev)."
            )
        if not self.teleop.is_connected:
            raise TeleopError(
                f"The {self.teleop.name} teleoperator could not connect. The keyboard teleoperators read keys "
                "with pynput, which needs an X11 display (DISPLAY set; not Wayland, not a headless shell): "
                "run beac-teleop in an X session, or use --teleop.type=gamepad."
            )
        if not (self._keyboard or self._events):
            from lerobot.utils.keyboard_input import create_key_listener

            k = self.keys
            self._listener = create_key_listener(
                lambda name: self._presses.append(name),  # read() swaps the list: look it up each time
                controls_help=f"{k.mode} / {k.end} / {k.discard} / {k.quit}",
            )
            if self._listener is None:
                self.disconnect()
                raise TeleopError(
                    f"The {self.teleop.name} teleoperator has no buttons, and no keyboard can be read for the "
                    "control keys (no X display for pynput, and stdin is not a terminal): run beac-teleop "
                    "in a terminal, or in an X session."
                )

    def read(self) -> Controls:
        if not self.teleop.is_connected:  # keyboard_ee disconnects itself on Esc
            return Controls(quit=True)
        action = dict(self.teleop.get_action())
        if not self._events:
            if self._keyboard:
                while not self.teleop.misc_keys_queue.empty():  # keyboard_ee queues held keys: not needed
                    self.teleop.misc_keys_queue.get_nowait()
            presses, self._presses = set(self._presses), []
            k = self.keys
            return Controls(
                action=action,
                take_over=k.mode in presses,
                end=k.end in presses,
                discard=k.discard in presses,
                quit=k.quit in presses or "esc" in presses,
            )
        events = {
            str(getattr(name, "value", name)): value
            for name, value in self.teleop.get_teleop_events().items()
        }
        success, rerecord = bool(events.get("success")), bool(events.get("rerecord_episode"))
        return Controls(
            action=action,
            take_over=bool(events.get("is_intervention")),
            end=success,
            discard=rerecord,
            quit=bool(events.get("terminate_episode")) and not (success or rerecord),
        )

    def disconnect(self) -> None:
        """Let the device go (nothing to do where it never connected), and the key listener."""
        if self._listener is not None:
            self._listener.stop()
            self._listener = None
        if self.teleop.is_connected:
            self.teleop.disconnect()


def _key_name(key) -> str:
    """A pynput key as KeyMap names it: its character, or its `Key` name (``space``, ``esc``)."""
    if isinstance(key, str):
        return key
    char = getattr(key, "char", None)
    return char if char is not None else getattr(key, "name", str(key))


class World(Protocol):
    """What the recorder drives: the sim env (`SimWorld`) or a LeRobot robot (`RobotWorld`).

    Attributes:
        spec: the dataset's features, fps, robot type and env id (`DatasetSpec`).
        env_kwargs: the settings that shape its frames, kept in the recording's settings.
        action_dim: the size of an action.
        fps: the control rate.
        force_names: the state's wrist force components (empty: no force reading, no force limit).
        person_resets: a person puts the scene back between episodes (a robot): the recorder
            then lets them drive it, unrecorded, until they press the mode key to start.
        success_when_ended: an episode the person ends with the end key is a success (a robot,
            which cannot tell by itself).
    """

    spec: DatasetSpec
    env_kwargs: dict
    action_dim: int
    fps: int
    force_names: list[str]
    person_resets: bool
    success_when_ended: bool

    def connect(self) -> None:
        """Get ready (a robot connects); raises `TeleopError` if it cannot."""

    def reset(self, seed: int) -> np.ndarray:
        """Start an episode; returns the state o_0 (the dataset's ``observation.state``)."""

    def step(self, action: np.ndarray) -> tuple[np.ndarray, bool, bool]:
        """Apply a_t; returns (o_{t+1}, whether the episode is over by itself, success)."""

    def force(self, state: np.ndarray) -> np.ndarray:
        """The wrist force in a state (empty where the world has no force reading)."""

    def person_action(self, action: dict, step: float) -> np.ndarray:
        """The world's action for the teleoperator's; delta_x/y/z in [-1, 1] move ``step`` metres at full scale."""

    def close(self) -> None: ...


class SimWorld:
    """`InvisiblePush-v0`: the state is ``agent_pos`` (pose, velocity, force/torque)."""

    fps = 25
    force_names = ["force_x", "force_y", "force_z"]  # state[6:9]
    person_resets = False
    success_when_ended = False

    def __init__(self, env_kwargs: dict):
        self.env_kwargs = dict(env_kwargs)
        self.env = gym.make(ENV_ID, **env_kwargs)
        self.unwrapped = self.env.unwrapped
        self.action_dim = int(self.env.action_space.shape[0])
        self.max_step = float(self.env.action_space.high[0])
        self.succeeded = False
        self.spec = DatasetSpec()

    def connect(self) -> None:
        pass

    def reset(self, seed: int) -> np.ndarray:
        obs, _ = self.env.reset(seed=seed)
        self.succeeded = False
        return obs["agent_pos"]

    def step(self, action: np.ndarray) -> tuple[np.ndarray, bool, bool]:
        obs, _, terminated, truncated, info = self.env.step(action)
        self.succeeded = bool(info["is_success"])
        return obs["agent_pos"], bool(terminated or truncated), self.succeeded

    def force(self, state: np.ndarray) -> np.ndarray:
        return np.asarray(state[6:9], dtype=np.float64)

    def person_action(self, action: dict, step: float) -> np.ndarray:
        """Screen-aligned: the window looks at the table from beyond it, towards the robot (-X up
        the screen, +Y to the right), and LeRobot's teleoperators give up = -delta_y, right =
        -delta_x; so up moves the tool away from the viewer and right to the right."""
        delta = np.clip([float(action.get(k, 0.0)) for k in DELTA_KEYS], -1.0, 1.0)
        world = np.array([delta[1], -delta[0], delta[2]]) * step
        return np.clip(world, -self.max_step, self.max_step).astype(np.float32)

    def close(self) -> None:
        self.env.close()


class Display(Protocol):
    """The live view: the scene, the wrist force/torque and the mode, updated every step."""

    def update(self, status: LiveStatus) -> None: ...

    def is_open(self) -> bool: ...

    def close(self) -> None: ...


@dataclass
class LiveStatus:
    """What the person is shown at one step."""

    state: np.ndarray
    force: np.ndarray
    mode: int
    with_switch: bool
    episode: int
    step: int
    seed: int
    message: str = ""


class NoDisplay:
    """No window (unit tests, or a robot watched directly)."""

    def update(self, status: LiveStatus) -> None:
        pass

    def is_open(self) -> bool:
        return True

    def close(self) -> None:
        pass


@dataclass
class TeleopConfig:
    """A teleoperated recording session.

    Attributes:
        recording: the dataset and the env settings, as for beac-record (`RecordingConfig`);
            ``num_episodes`` is the number of episodes this session saves, ``seed`` the first
            seed of a new dataset (a resumed one continues its own seeds; on a robot the seed
            only numbers the attempts). None where no dataset is written (`design_exploration`).
        with_switch: the exploration policy acts until the mode key; False: "Demo w/o switch".
        force_limit: wrist force (N) above which the episode stops as an emergency stop; None: none.
        step: end-effector displacement (m per step) at full deflection of the teleoperator.
        keys: the keyboard's control keys.
        keep_failures: also save episodes that end without success.
        operator: who demonstrates (kept with every attempt).
        realtime: hold the world's rate (25 Hz); False runs as fast as it can (tests).
        max_seconds_per_episode: an episode still running after this long is ended (failed);
            None: only the env's step limit (a robot has none: then the person ends it).
    """

    recording: RecordingConfig | None = None
    with_switch: bool = True
    force_limit: float | None = None
    step: float = 0.015
    keys: KeyMap = field(default_factory=KeyMap)
    keep_failures: bool = False
    operator: str = field(default_factory=getpass.getuser)
    realtime: bool = True
    max_seconds_per_episode: float | None = None

    def __post_init__(self):
        if self.force_limit is not None and not self.force_limit > 0:
            raise TeleopError(f"force_limit must be a positive force in N, got {self.force_limit}.")
        if not self.step > 0:
            raise TeleopError(f"step must be a positive displacement in m, got {self.step}.")


@dataclass
class Attempt:
    """One episode a person demonstrated (or began), as kept in the sidecar's ``teleop_attempts``."""

    seed: int
    outcome: str  # "saved", "failed" (not kept), "emergency_stop", "discarded", "quit"
    with_switch: bool
    success: bool
    frames: int
    seconds: float
    switch_step: int | None
    max_force: float
    operator: str
    started_at: str
    teleop: str
    episode_index: int | None = None
    loop_hz: float | None = None

    def to_dict(self) -> dict:
        return {name: getattr(self, name) for name in self.__dataclass_fields__}


@dataclass
class TeleopSummary:
    """What a session did, for the person and for a user-study table."""

    root: object
    attempts: list[Attempt]
    episodes: int
    frames: int
    interrupted: bool = False

    def _line(self, with_switch: bool) -> str | None:
        done = [
            a
            for a in self.attempts
            if a.with_switch == with_switch and a.outcome not in ("discarded", "quit")
        ]
        if not done:
            return None
        saved = sum(a.outcome == "saved" for a in done)
        successes = sum(a.success for a in done)
        stops = sum(a.outcome == "emergency_stop" for a in done)
        seconds = np.mean([a.seconds for a in done])
        return (
            f"{'with switch' if with_switch else 'w/o switch'}: {len(done)} episodes, {successes} successes, "
            f"{stops} emergency stops, {saved} saved, {seconds:.1f} s per episode"
        )

    def __str__(self) -> str:
        lines = [line for line in (self._line(True), self._line(False)) if line]
        discarded = sum(a.outcome == "discarded" for a in self.attempts)
        rates = [a.loop_hz for a in self.attempts if a.loop_hz]
        head = "Interrupted" if self.interrupted else "Session done"
        return (
            f"{head}: {'; '.join(lines) or 'no episodes'}; {discarded} discarded and redone"
            + (f"; loop {min(rates):.1f}-{max(rates):.1f} Hz" if rates else "")
            + f"; dataset: {self.episodes} episodes, {self.frames} frames at {self.root}"
        )


class _Clock:
    """The loop's pace: ``tick()`` waits for the next period (real time) or returns at once."""

    def __init__(self, fps: int, realtime: bool):
        self.period, self.realtime = 1.0 / fps, realtime
        self.next = time.perf_counter()

    def start(self) -> None:
        self.next = time.perf_counter() + self.period

    def tick(self) -> None:
        if not self.realtime:
            return
        delay = self.next - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
            self.next += self.period
        else:  # late: do not try to catch up with a burst of steps
            self.next = time.perf_counter() + self.period


def record_teleop(
    cfg: TeleopConfig,
    controls: TeleopControls,
    world: World | None = None,
    display: Display | None = None,
) -> TeleopSummary:
    """Record a session of ``cfg.recording.num_episodes`` saved episodes demonstrated by a person.

    ``world`` defaults to the sim (`SimWorld`), ``display`` to none. The dataset's features come
    from the world (`World.spec`); the exploration policy is the recording's sweep or table.

    Raises:
        TeleopError / RecordingError: the dataset cannot be recorded into as asked (nothing written).
    """
    if cfg.recording is None:
        raise TeleopError("record_teleop needs the recording's settings (TeleopConfig.recording).")
    world = world or SimWorld(cfg.recording.env_kwargs())
    rec = replace(cfg.recording, spec=world.spec)
    display = display or NoDisplay()
    try:  # the devices first: a teleoperator or robot that cannot start leaves no dataset behind
        check_session(cfg, world)
        table = exploration_actions(rec.exploration_settings(), world.action_dim) if cfg.with_switch else None
        controls.connect()
        world.connect()
        dataset, info, derived = open_recording(rec, world.env_kwargs, ignore=_NOT_COMPARED)
    except BaseException:
        controls.disconnect()
        display.close()
        world.close()
        raise
    start_frames = dataset.meta.total_frames
    attempts: list[Attempt] = []
    stop = _StopRequest()
    interrupted = False
    session = Session(cfg, world, controls, display, stop)
    try:
        with quiet_dataset_progress(), stop:
            saved = 0
            while saved < rec.num_episodes and not stop.requested:
                seed = info.seed + info.attempts
                columns = seed_columns(dataset, seed)

                def add_frame(state, action, mode, columns=columns):
                    dataset.add_frame(episode_frame(state, action, mode, columns, rec.spec.task))

                attempt = session.episode(table, seed, saved, add_frame)
                attempts.append(attempt)
                if attempt.outcome in ("discarded", "quit"):
                    dataset.clear_episode_buffer()
                    logger.info("Episode %s (seed %d).", attempt.outcome, seed)
                    if attempt.outcome == "quit":
                        break
                    continue  # redo the same seed
                info.attempts += 1
                if attempt.outcome == "saved":
                    save_recorded_episode(dataset, rec)
                    attempt.episode_index = len(info.episodes)
                    info.episodes.append(
                        {
                            "episode_index": attempt.episode_index,
                            "seed": seed,
                            "frames": attempt.frames,
                            "switch_step": attempt.switch_step,
                            "demonstrator": "human",
                            **{
                                k: v
                                for k, v in attempt.to_dict().items()
                                if k not in ("seed", "episode_index")
                            },
                        }
                    )
                    saved += 1
                else:
                    dataset.clear_episode_buffer()
                    info.failed_seeds.append(seed)
                info.teleop_attempts.append(attempt.to_dict())
                if rec.durable and not derived:
                    info.save(rec.root)
                logger.info(
                    "Episode %s: %s (seed %d, %d frames, %.1f s, %s).",
                    attempt.episode_index if attempt.episode_index is not None else "-",
                    attempt.outcome,
                    seed,
                    attempt.frames,
                    attempt.seconds,
                    "success" if attempt.success else "no success",
                )
        interrupted = stop.requested
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if derived and attempts:  # keep who demonstrated what even where the sidecar is not kept
            logger.warning(
                "The derived dataset at %s keeps no sidecar: the attempts are only in this log.", rec.root
            )
        close_recording(dataset, info, rec.root, derived)
        controls.disconnect()
        display.close()
        world.close()
    summary = TeleopSummary(
        root=rec.root,
        attempts=attempts,
        episodes=dataset.meta.total_episodes,
        frames=dataset.meta.total_frames,
        interrupted=interrupted,
    )
    if dataset.meta.total_frames > start_frames and not interrupted:
        push_recording(rec, dataset)
    return summary


def check_session(cfg: TeleopConfig, world: World) -> None:
    """Refuse, before anything starts, a session the world cannot carry out as asked.

    Raises:
        TeleopError: a force limit without a force reading; a recording with the switch on a robot
            without an explicit exploration table (the sweep is the sim's).
    """
    if cfg.force_limit is not None and not world.force_names:
        raise TeleopError(
            f"A force limit of {cfg.force_limit:g} N needs a wrist force reading, and none of the "
            f"{world.spec.robot_type} robot's observations is named as one: give the observation keys of its "
            "force with --robot-force-keys=KEY,KEY,KEY, or drop --force-limit."
        )
    rec = cfg.recording
    if rec is not None and cfg.with_switch and world.spec.env_id != ENV_ID and rec.exploration_table is None:
        raise TeleopError(
            f"On a robot ({world.spec.robot_type}) the exploration policy is an explicit action table, not the "
            "sim's sweep: design one by demonstrating it (beac-teleop --design-exploration=TABLE.json), then "
            "record with --exploration-table=TABLE.json; or record w/o switch (--no-switch)."
        )


def exploration_actions(settings: dict, action_dim: int) -> np.ndarray:
    """The exploration policy's action table for the recording's exploration settings: the sweep's
    parameters, or ``{"table": [...]}``; shape (cycle, action_dim).

    Raises:
        TeleopError: a table whose actions are not of the world's size, or a sweep for a world whose
            actions are not X/Y/Z displacements (fewer than 3 values).
    """
    try:
        if "table" in settings:
            return ExplorationPolicy.for_actions(action_dim, table=settings["table"])
        return ExplorationPolicy.for_actions(action_dim, sweep=settings)
    except ValueError as err:
        raise TeleopError(f"{err} The actions of this world have {action_dim} values.") from None


class Session:
    """The person's side of one session: episodes, and the resets between them on a robot, paced
    at the world's rate, with the controls, the display and the force limit."""

    def __init__(self, cfg: TeleopConfig, world, controls: TeleopControls, display, stop: _StopRequest):
        self.cfg, self.world, self.controls, self.display, self.stop = cfg, world, controls, display, stop
        self.teleop_name = getattr(controls.teleop, "name", type(controls.teleop).__name__)

    def episode(
        self,
        table: np.ndarray | None,
        seed: int,
        saved: int,
        on_frame: Callable[[np.ndarray, np.ndarray, int], None],
    ) -> Attempt:
        """One attempt (after the person's reset where the world needs one); each frame (o_t, a_t,
        c_t) goes to ``on_frame``. ``table`` is the exploration policy (None: w/o switch)."""
        cfg, world = self.cfg, self.world
        started_at = datetime.now(UTC).isoformat(timespec="seconds")
        if world.person_resets and not self._reset_by_person(seed, saved):
            return self._attempt(seed, "quit", 0, 0.0, None, 0.0, started_at, None)
        state = world.reset(seed)
        mode = EXPLORATION if cfg.with_switch else TASK
        phase, frames, switch_step, max_force = 0, 0, None if cfg.with_switch else 0, 0.0
        success, outcome = False, None
        k = cfg.keys
        logger.info(
            "Episode %d (seed %d): %s; %s ends it, %s discards and redoes it, %s quits.",
            saved + 1,
            seed,
            f"the exploration policy acts until you press {k.mode}"
            if cfg.with_switch
            else "you drive (w/o switch)",
            k.end,
            k.discard,
            k.quit,
        )
        clock = _Clock(world.fps, cfg.realtime)
        t0 = time.perf_counter()
        clock.start()
        first_step_at = last_step_at = None
        while outcome is None:
            self.display.update(
                LiveStatus(state, world.force(state), mode, cfg.with_switch, saved, frames, seed)
            )
            c = self.controls.read()
            if c.quit or self.stop.requested or not self.display.is_open():
                outcome = "quit"
                break
            if c.discard:
                outcome = "discarded"
                break
            if c.end:  # on a robot the person judges success (`World.success_when_ended`)
                success = success or world.success_when_ended
                outcome = "ended"
                break
            if mode == EXPLORATION and c.take_over:
                mode, switch_step = TASK, frames
            if mode == EXPLORATION:
                action = table[phase % len(table)].astype(np.float32)
            else:
                action = world.person_action(c.action, cfg.step)
            phase = ExplorationPolicy.advance(phase, mode)
            last_step_at = time.perf_counter()
            first_step_at = first_step_at or last_step_at
            on_frame(state, action, mode)
            state, done, success = world.step(action)
            frames += 1
            force = float(np.linalg.norm(world.force(state)))
            max_force = max(max_force, force)
            if cfg.force_limit is not None and force > cfg.force_limit:
                outcome = "emergency_stop"
                logger.warning(
                    "Emergency stop: wrist force %.1f N above the limit of %g N.", force, cfg.force_limit
                )
            elif done or (
                cfg.max_seconds_per_episode is not None
                and time.perf_counter() - t0 > cfg.max_seconds_per_episode
            ):
                outcome = "ended"
            else:
                clock.tick()
        seconds = time.perf_counter() - t0
        if outcome == "ended":  # ended before the first frame: nothing to keep
            outcome = "discarded" if frames == 0 else "saved" if success or cfg.keep_failures else "failed"
        self.display.update(
            LiveStatus(state, world.force(state), mode, cfg.with_switch, saved, frames, seed, outcome)
        )
        loop_hz = round((frames - 1) / (last_step_at - first_step_at), 2) if frames > 1 else None
        attempt = self._attempt(seed, outcome, frames, seconds, switch_step, max_force, started_at, loop_hz)
        attempt.success = bool(success) and outcome != "emergency_stop"
        return attempt

    def _reset_by_person(self, seed: int, saved: int) -> bool:
        """Let the person drive the world back to its start, unrecorded, until they press the mode
        key (True: start the episode) or quit (False). The force limit does not apply here."""
        cfg, world, k = self.cfg, self.world, self.cfg.keys
        state = world.reset(seed)
        logger.info(
            "Reset for episode %d: put the scene back and drive the robot to its start; %s starts the "
            "episode, %s quits.",
            saved + 1,
            k.mode,
            k.quit,
        )
        clock = _Clock(world.fps, cfg.realtime)
        clock.start()
        while True:
            self.display.update(
                LiveStatus(state, world.force(state), TASK, cfg.with_switch, saved, 0, seed, "reset")
            )
            c = self.controls.read()
            if c.quit or self.stop.requested or not self.display.is_open():
                return False
            if c.take_over:
                return True
            state, _, _ = world.step(world.person_action(c.action, cfg.step))
            clock.tick()

    def _attempt(
        self, seed, outcome, frames, seconds, switch_step, max_force, started_at, loop_hz
    ) -> Attempt:
        return Attempt(
            seed=seed,
            outcome=outcome,
            with_switch=self.cfg.with_switch,
            success=False,
            frames=frames,
            seconds=round(seconds, 3),
            switch_step=switch_step,
            max_force=round(max_force, 3),
            operator=self.cfg.operator,
            started_at=started_at,
            teleop=self.teleop_name,
            loop_hz=loop_hz,
        )
