"""BEAC (Belief Exploration-Action Cloning) for LeRobot, and its invisible-push task.

Modules:
    exploration   the pre-designed exploration policy, shared by demonstrator and policy
    demonstrator  the scripted oracle demonstrator for `gym_invisible_push`
    dataset       the LeRobotDataset layout (features, the mode label)
    recording     recording demonstrations into a LeRobotDataset
    env_config    the LeRobot env config `invisible_push`
"""

__version__ = "0.1.0"
