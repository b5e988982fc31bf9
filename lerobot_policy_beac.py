"""LeRobot plugin entry module for the `lerobot_policy_beac` distribution.

`lerobot-train`, `lerobot-eval` and the other LeRobot scripts call
`register_third_party_plugins()`, which imports every installed distribution named
`lerobot_policy_*` by that exact module name. Importing this module registers what the
project adds to LeRobot, and nothing else:

* ``--policy.type=beac`` (`lerobot_beac.configuration_beac.BEACConfig`; LeRobot finds
  `BEACPolicy` in `lerobot_beac.modeling_beac` and `make_beac_pre_post_processors` in
  `lerobot_beac.processor_beac` by its naming convention);
* the processor step ``beac_episode_windows`` (`lerobot_beac.processor_beac`), so that
  checkpoints' processor pipelines load;
* ``--env.type=invisible_push`` (`lerobot_beac.env_config.InvisiblePushEnvConfig`).
"""

from lerobot_beac import configuration_beac, env_config, processor_beac  # noqa: F401  (registration on import)
