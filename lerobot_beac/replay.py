"""Recover the hidden object trajectory of recorded demonstrations by replaying them.

The dataset holds only what the policy may see. Because the env is deterministic for a given
seed, replaying an episode's recorded actions from its recorded seed reproduces it exactly, and
the simulation then tells where the invisible object was at every frame. The seeds and the env
settings come from `read_recording`: the dataset's `meta/beac_recording.json`, or, in a dataset
derived by LeRobot's dataset tools (which drop that file), the seed every frame carries and the
settings kept with its feature. The replayed observations are compared with the recorded ones,
so a replay that diverged (another MuJoCo build, say) is reported, not silently used.
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np

from lerobot_beac.dataset import load_episodes
from lerobot_beac.recording import read_recording

# Observations are stored as float32; a faithful replay matches them to float32 rounding.
REPLAY_TOLERANCE = 1e-4


class ReplayDivergedError(RuntimeError):
    pass


def replay_dataset(root: str | Path, repo_id: str = "local/invisible_push") -> list[dict[str, np.ndarray]]:
    """Per episode: the recorded ``state``, ``action``, ``mode`` plus the replayed
    ``object_xy`` (T, 2), the object's position when o_t was observed, and the ``seed``.

    Raises:
        RecordingError: nothing says how the episodes were made, or what does is damaged.
        ReplayDivergedError: a replay does not reproduce its recorded observations.
    """
    info, _ = read_recording(Path(root), repo_id)  # it checks that info.episodes are the dataset's
    episodes = load_episodes(root, repo_id)
    env = gym.make(info.env_id, **info.env_kwargs)
    try:
        for episode, meta in zip(episodes, info.episodes, strict=True):
            obs, step_info = env.reset(seed=meta["seed"])
            states, object_xy = [obs["agent_pos"]], [step_info["object_pos"][:2]]
            for action in episode["action"][:-1]:
                obs, _, _, _, step_info = env.step(action)
                states.append(obs["agent_pos"])
                object_xy.append(step_info["object_pos"][:2])
            error = np.max(np.abs(np.asarray(states) - episode["state"]))
            if error > REPLAY_TOLERANCE:
                raise ReplayDivergedError(
                    f"Replaying episode {meta['episode_index']} (seed {meta['seed']}) diverged from the recording "
                    f"(max observation error {error:.2e}); was it recorded with another MuJoCo version?"
                )
            episode["object_xy"] = np.asarray(object_xy)
            episode["seed"] = meta["seed"]
    finally:
        env.close()
    return episodes
