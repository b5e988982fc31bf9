"""A LeRobot `Teleoperator` that plays back a list of steps, for the recorder tests (no device)."""

from lerobot.teleoperators.teleoperator import Teleoperator


class PlaybackTeleoperator(Teleoperator):
    """The `Teleoperator` interface around ``self.steps``, a script the subclass reads in
    `get_action` (and `get_teleop_events`, for a keyboard or gamepad); ``self.i`` is the step."""

    feedback_features = {}
    is_calibrated = True

    def __init__(self, config, steps):
        super().__init__(config)
        self.steps, self.i, self.connected = list(steps), 0, False

    @property
    def is_connected(self):
        return self.connected

    def connect(self, calibrate=True):
        self.connected = True

    def calibrate(self):
        pass

    def configure(self):
        pass

    def send_feedback(self, feedback):
        pass

    def disconnect(self):
        self.connected = False
