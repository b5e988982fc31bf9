import numpy as np
import pytest

from lerobot_beac.demonstrator import EXPLORATION, PROBE, TASK, ScriptedDemonstrator, run_episode
from lerobot_beac.exploration import ExplorationPolicy, ProbeExplorationConfig


def test_demonstrator_succeeds(env):
    demonstrator = ScriptedDemonstrator(env)
    results = [run_episode(env, demonstrator, seed=seed) for seed in range(10)]
    assert all(r["success"] for r in results), results
    assert all(r["switch_step"] is not None for r in results)


@pytest.mark.parametrize("seed", [1, 5])
def test_modes_and_exploration_phase(env, seed):
    exploration = ExplorationPolicy()
    demonstrator = ScriptedDemonstrator(env, exploration)
    frames = []

    def on_step(obs, action, mode):
        frames.append((obs["agent_pos"].copy(), action.copy(), mode, demonstrator.phase))

    result = run_episode(env, demonstrator, seed=seed, on_step=on_step)
    modes = np.array([f[2] for f in frames])
    phases = np.array([f[3] for f in frames])  # phase after the step's action was chosen
    switch = result["switch_step"]
    # One switch, exploration then task-oriented actions.
    assert np.all(modes[:switch] == EXPLORATION) and np.all(modes[switch:] == TASK)
    # The phase counts exploration steps only: it stops advancing once the task mode starts.
    np.testing.assert_array_equal(phases, np.cumsum(modes == EXPLORATION))
    # Exploration frames carry exactly the exploration policy's action for their phase.
    for t in range(switch):
        np.testing.assert_array_equal(frames[t][1], exploration.action(t))
    # The switch happens on touch: the observation at the switch shows the contact force.
    assert np.linalg.norm(frames[switch][0][6:9]) > demonstrator.config.contact_force
    assert np.linalg.norm(frames[switch - 1][0][6:9]) < demonstrator.config.contact_force


@pytest.mark.parametrize("seed", [1, 5])
def test_three_mode_demonstrator_sweeps_probes_once_then_pushes(env, seed):
    """Sweep (c=0) until the first touch, the probe (c=2) for one cycle, then the push (c=1); each
    exploration policy's phase advances only on its own steps, and its frames carry its actions."""
    sweep, probe = ExplorationPolicy(), ExplorationPolicy(ProbeExplorationConfig())
    demonstrator = ScriptedDemonstrator(env, sweep, probe=probe)
    frames = []

    def on_step(obs, action, mode):
        frames.append(
            (obs["agent_pos"].copy(), action.copy(), mode, demonstrator.phase, demonstrator.probe_phase)
        )

    result = run_episode(env, demonstrator, seed=seed, on_step=on_step)
    assert result["success"]
    modes = np.array([f[2] for f in frames])
    touch, push = result["probe_step"], result["switch_step"]
    assert push - touch == probe.cycle_length
    assert (
        np.all(modes[:touch] == EXPLORATION)
        and np.all(modes[touch:push] == PROBE)
        and np.all(modes[push:] == TASK)
    )
    np.testing.assert_array_equal([f[3] for f in frames], np.cumsum(modes == EXPLORATION))
    np.testing.assert_array_equal([f[4] for f in frames], np.cumsum(modes == PROBE))
    for t in range(touch):
        np.testing.assert_array_equal(frames[t][1], sweep.action(t))
    for t in range(touch, push):
        np.testing.assert_array_equal(frames[t][1], probe.action(t - touch))
    assert np.linalg.norm(frames[touch][0][6:9]) > demonstrator.config.contact_force
    # The same episode without the probe touches at the same step: the probe comes after the sweep's search.
    two_modes = run_episode(env, ScriptedDemonstrator(env, sweep), seed=seed)
    assert two_modes["switch_step"] == touch and "probe_step" not in two_modes
