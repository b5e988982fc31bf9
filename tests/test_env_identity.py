"""The optimised env step computes exactly what the plain step loop computed.

Recorded datasets must replay identically, so speeding up `InvisiblePushEnv` may not change a
bit of what it computes. Two checks, on scripted demonstrations (seeds 0-4, with their actions
and mode labels), a random-action episode and a short episode with sensor noise:

* against `PlainLoopEnv`, the step loop as first written (rotate each substep's force/torque
  reading and add it to a running sum; lock the fingers through Fetch's by-name helpers), run
  here, now: this holds on any machine;
* against `tests/data/env_golden.npz`, the rollouts recorded before the loop was optimised:
  this also catches a change of the model or of the reference itself. Bit identity across
  CPUs is not to be expected (on a host with AVX-512 the float64 force/torque average differs
  by 6e-9 N and the final qpos by 5e-15, the float32 observations not at all), so this check
  allows rounding: integers exactly, floats to 1e-6 (a change of the model moves them by
  orders of magnitude more). It is skipped where the MuJoCo/NumPy versions differ from the
  recording's.

Regenerate the golden file (only for an intended change of what the env computes, and say so in
the commit):

    MUJOCO_GL=egl python tests/test_env_identity.py --regenerate
"""

from __future__ import annotations

import platform
import sys
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium_robotics.envs.fetch import MujocoFetchEnv

import gym_invisible_push  # noqa: F401  (registers the env)
from gym_invisible_push import ENV_ID, MAX_EPISODE_STEPS, InvisiblePushEnv
from lerobot_beac.demonstrator import ScriptedDemonstrator, run_episode

GOLDEN = Path(__file__).parent / "data" / "env_golden.npz"
DEMO_SEEDS = range(5)
RANDOM_SEED, RANDOM_STEPS = 11, 200  # a whole episode, up to the truncation
NOISE_SEED, NOISE_STEPS = 3, 40


class PlainLoopEnv(InvisiblePushEnv):
    """`InvisiblePushEnv` with the step loop as first written, one substep at a time."""

    def _mujoco_step(self, action):
        ft_sum = np.zeros(6)
        for k in range(1, self.n_substeps + 1):
            s = k / self.n_substeps
            self.data.mocap_pos[0] = (1 - s) * self._mocap_start + s * self._mocap_target
            mujoco.mj_step(self.model, self.data)
            ft_sum += self._ft_world()
        self._ft_mean = ft_sum / self.n_substeps

    def _ft_world(self):
        rot = self.data.site_xmat[self._ft_site].reshape(3, 3)
        force = rot @ self.data.sensordata[self._force_adr : self._force_adr + 3]
        torque = rot @ self.data.sensordata[self._torque_adr : self._torque_adr + 3]
        return np.concatenate([force, torque])

    def _step_callback(self):
        MujocoFetchEnv._step_callback(self)


def make_env(**kwargs):
    return gym.make(ENV_ID, **kwargs)


def make_plain_env(**kwargs):
    return gym.wrappers.TimeLimit(PlainLoopEnv(**kwargs), MAX_EPISODE_STEPS)


def record_rollouts(make=make_env) -> dict[str, np.ndarray]:
    """All rollouts the checks compare, as a flat dict of arrays."""
    out = {}
    env = make()
    demonstrator = ScriptedDemonstrator(env)
    for seed in DEMO_SEEDS:
        frames = {"obs": [], "action": [], "mode": []}

        def on_step(obs, action, mode, frames=frames):
            frames["obs"].append(obs["agent_pos"])
            frames["action"].append(action)
            frames["mode"].append(mode)

        run_episode(env, demonstrator, seed=seed, on_step=on_step)
        out[f"demo{seed}_obs"] = np.array(frames["obs"], dtype=np.float32)
        out[f"demo{seed}_action"] = np.array(frames["action"], dtype=np.float32)
        out[f"demo{seed}_mode"] = np.array(frames["mode"], dtype=np.int8)
        out[f"demo{seed}_object_pos"] = env.unwrapped.object_position()

    # Random actions, some beyond the bound (clipped), over a whole episode. The step's
    # force/torque average is kept in float64 too, before taring and the float32 rounding of
    # the observation, which could hide a change in the last bits.
    rng = np.random.default_rng(RANDOM_SEED)
    obs, _ = env.reset(seed=RANDOM_SEED)
    observations, ft_means = [obs["agent_pos"]], [env.unwrapped._ft_mean.copy()]
    for action in rng.uniform(-0.04, 0.04, size=(RANDOM_STEPS, 3)):
        obs, *_ = env.step(action)
        observations.append(obs["agent_pos"])
        ft_means.append(env.unwrapped._ft_mean.copy())
    out["random_obs"] = np.array(observations, dtype=np.float32)
    out["random_ft_mean"] = np.array(ft_means)
    out["random_final_qpos"] = env.unwrapped.data.qpos.copy()
    env.close()

    # Sensor noise draws from the env's seeded generator: its order of draws is pinned too.
    env = make(ft_noise_std=0.5)
    demonstrator = ScriptedDemonstrator(env)
    obs, _ = env.reset(seed=NOISE_SEED)
    observations = [obs["agent_pos"]]
    for _ in range(NOISE_STEPS):
        action, _ = demonstrator.act(obs)
        obs, *_ = env.step(action)
        observations.append(obs["agent_pos"])
    out["noise_obs"] = np.array(observations, dtype=np.float32)
    env.close()
    return out


def build() -> str:
    return f"mujoco {mujoco.__version__}, numpy {np.__version__}, {platform.machine()}"


def assert_bit_identical(got: dict[str, np.ndarray], expected: dict[str, np.ndarray]) -> None:
    assert set(got) == set(expected)
    for key in sorted(expected):
        assert got[key].dtype == expected[key].dtype and got[key].shape == expected[key].shape, key
        if got[key].tobytes() != expected[key].tobytes():
            diff = np.abs(got[key].astype(np.float64) - expected[key].astype(np.float64)).max()
            raise AssertionError(f"{key}: not bit-identical (max abs difference {diff:.3g})")


def assert_equal_to_rounding(got: dict[str, np.ndarray], expected: dict[str, np.ndarray]) -> None:
    assert set(got) == set(expected)
    for key in sorted(expected):
        assert got[key].dtype == expected[key].dtype and got[key].shape == expected[key].shape, key
        if np.issubdtype(expected[key].dtype, np.floating):
            np.testing.assert_allclose(got[key], expected[key], rtol=1e-6, atol=1e-6, err_msg=key)
        else:
            np.testing.assert_array_equal(got[key], expected[key], err_msg=key)


@pytest.fixture(scope="module")
def rollouts():
    return record_rollouts()


def test_rollouts_are_bit_identical_to_the_plain_step_loop(rollouts):
    assert_bit_identical(rollouts, record_rollouts(make_plain_env))


def test_rollouts_match_the_golden_recording_to_rounding(rollouts):
    golden = dict(np.load(GOLDEN))
    recorded_with = str(golden.pop("build"))
    if recorded_with != build():
        pytest.skip(f"golden rollouts recorded with {recorded_with}; this is {build()}")
    assert_equal_to_rounding(rollouts, golden)


if __name__ == "__main__":
    if "--regenerate" not in sys.argv:
        sys.exit(__doc__)
    GOLDEN.parent.mkdir(exist_ok=True)
    np.savez_compressed(GOLDEN, build=np.array(build()), **record_rollouts())
    print(f"wrote {GOLDEN} ({GOLDEN.stat().st_size / 1000:.0f} kB)")
