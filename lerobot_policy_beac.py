"""LeRobot plugin entry module for the `lerobot_policy_beac` distribution.

`lerobot-train`, `lerobot-eval` and the other LeRobot scripts call
`register_third_party_plugins()`, which imports every installed distribution named
`lerobot_policy_*` by that exact module name. Importing this module registers what the
project adds to LeRobot, and nothing else:

* ``--env.type=invisible_push`` (`lerobot_beac.env_config.InvisiblePushEnvConfig`).
"""

from lerobot_beac import env_config  # noqa: F401  (registers the env config)
