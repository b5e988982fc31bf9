"""More than two modes (issue 9): the M-way mode head and L_mode, select_action with one phase per
exploration policy, the label check, and binary checkpoints and datasets exactly as before."""

from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot.policies.factory import make_pre_post_processors
from lerobot.utils.constants import ACTION, OBS_STATE
from safetensors.torch import load_file
from test_policy import A, D, make_config, make_stats

from lerobot_beac.configuration_beac import BEACConfig
from lerobot_beac.dataset import SEED_KEY, SETTINGS_KEY
from lerobot_beac.exploration import ExplorationPolicy, ProbeExplorationConfig
from lerobot_beac.modeling_beac import BEAC, EPISODE_PAD_KEY, BEACPolicy
from lerobot_beac.processor_beac import EpisodeTable, check_exploration_matches, make_beac_pre_post_processors

PROBE = [{"type": "probe"}]
BINARY_CHECKPOINT = Path(__file__).parent / "data" / "binary_checkpoint"


def three_mode_episodes(B=3, T=25, lengths=(25, 18, 12), seed=0):
    g = torch.Generator().manual_seed(seed)
    obs, action = torch.randn(B, T, D, generator=g), torch.randn(B, T, A, generator=g)
    mode = torch.randint(0, 3, (B, T), generator=g).float()
    valid = (torch.arange(T)[None] < torch.tensor(lengths)[:, None]).float()
    return obs, action, mode, valid


def test_three_mode_head_and_losses_match_the_equations_written_as_loops():
    """pi_lambda is a softmax over M = 3 modes, L_mode its cross-entropy -log pi_lambda(c_t | b_t),
    L_action counts the task-oriented steps (c_t = 1) only."""
    torch.manual_seed(0)
    cfg = make_config(k=4, extra_exploration=PROBE)
    assert cfg.num_modes == 3 and cfg.mode_names == ["sweep", "task", "probe"]
    model = BEAC(cfg, D, A)
    assert model.mode_head[-1].out_features == 3
    obs, action, mode, valid = three_mode_episodes()
    losses = model.losses(obs, action, mode, valid)
    sums = {"action": [0.0, 0], "mode": [0.0, 0]}
    for b in range(len(obs)):
        L = int(valid[b].sum())
        prev = torch.cat([torch.zeros(1, A), action[b, : L - 1]])
        belief = model.encode(obs[b : b + 1, :L], prev[None])[0][0]
        for t in range(L):
            c = int(mode[b, t])
            probs = torch.softmax(model.mode_head(belief[t]), dim=-1)
            sums["mode"][0] += -torch.log(probs[c])
            sums["mode"][1] += 1
            if c == 1:
                sums["action"][0] += ((action[b, t] - model.action_head(belief[t])) ** 2).sum()
                sums["action"][1] += 1
    for name, (total, count) in sums.items():
        torch.testing.assert_close(losses[name], total / count, rtol=1e-4, atol=1e-6)
    # Moving the actions of both exploration modes changes nothing in L_action of a memoryless model.
    bc_switch = BEAC(make_config(k=4, use_belief=False, beta=0.0, gamma=0.0, extra_exploration=PROBE), D, A)
    moved = action.clone()
    moved[mode != 1] += 5.0
    torch.testing.assert_close(
        bc_switch.losses(obs, moved, mode, valid)["action"],
        bc_switch.losses(obs, action, mode, valid)["action"],
    )


def _force_mode(policy, mode: int):
    """Make pi_lambda choose ``mode`` whatever the belief (three modes: the softmax's logits)."""
    torch.nn.init.zeros_(policy.model.mode_head[-1].weight)
    policy.model.mode_head[-1].bias.data = torch.full((3,), -50.0)
    policy.model.mode_head[-1].bias.data[mode] = 50.0


def test_select_action_runs_each_exploration_policy_with_its_own_phase():
    stats = make_stats()
    cfg = make_config(extra_exploration=PROBE)
    policy = BEACPolicy(cfg, dataset_stats=stats).eval()
    _, postprocessor = make_beac_pre_post_processors(cfg, dataset_stats=stats)
    sweep, probe = ExplorationPolicy().action_table, ExplorationPolicy(ProbeExplorationConfig()).action_table
    assert policy.extra_exploration_cycles.tolist() == [len(probe)]
    policy.reset()
    # sweep 5 steps, probe 4, task 3, sweep 2, probe the rest of its cycle and 3 more (it cycles)
    plan = [0] * 5 + [2] * 4 + [1] * 3 + [0] * 2 + [2] * (len(probe) - 4 + 3)
    executed = []
    for mode in plan:
        _force_mode(policy, mode)
        executed.append(postprocessor(policy.select_action({OBS_STATE: torch.randn(2, D)}))[0].numpy())
        assert policy.last_mode.tolist() == [mode, mode]
    executed = np.array(executed)
    plan = np.array(plan)
    np.testing.assert_allclose(executed[plan == 0], sweep[:7], atol=1e-7)
    np.testing.assert_allclose(executed[plan == 2], np.concatenate([probe, probe[:3]]), atol=1e-7)
    assert policy._phase.tolist() == [7, 7] and policy._extra_phase.tolist() == [[len(probe) + 3]] * 2
    # The task head's steps are its own, not an exploration policy's.
    task = executed[plan == 1]
    assert not any(np.allclose(row, ref, atol=1e-6) for row in task for ref in np.concatenate([sweep, probe]))
    policy.reset()
    assert policy._extra_phase is None


def test_three_mode_checkpoint_saves_and_loads_identically(tmp_path):
    torch.manual_seed(0)
    policy = BEACPolicy(make_config(extra_exploration=PROBE), dataset_stats=make_stats()).eval()
    observations = torch.randn(40, 2, D)

    def rollout(p):
        p.reset()
        return torch.stack([p.select_action({OBS_STATE: o}) for o in observations])

    before = rollout(policy)
    policy.save_pretrained(tmp_path)
    loaded = BEACPolicy.from_pretrained(tmp_path)
    assert loaded.config.num_modes == 3 and loaded.config.extra_exploration == policy.config.extra_exploration
    torch.testing.assert_close(rollout(loaded), before, rtol=0, atol=0)
    torch.testing.assert_close(loaded.extra_exploration_actions, policy.extra_exploration_actions)


def test_binary_checkpoint_from_before_loads_and_acts_as_before():
    """A checkpoint written by the code before the M-mode option (tests/data/make_binary_checkpoint.py,
    commit 001b47f) loads unchanged: the same state_dict, bit for bit; the same modes step by step,
    and the same actions and losses to float32 rounding (they were recorded on another CPU, and
    AVX-512 kernels round differently); and its saved processors load."""
    path = BINARY_CHECKPOINT / "pretrained_model"
    expected = load_file(BINARY_CHECKPOINT / "expected.safetensors")
    policy = BEACPolicy.from_pretrained(path).eval()
    assert policy.config.num_modes == 2 and policy.config.mode_names == ["exploration", "task"]
    assert policy.model.mode_head[-1].out_features == 1
    saved = load_file(path / "model.safetensors")
    assert set(policy.state_dict()) == set(saved)  # no new buffers
    assert all(torch.equal(policy.state_dict()[key], value) for key, value in saved.items())
    policy.reset()
    for t, obs in enumerate(expected["observations"]):
        action = policy.select_action({OBS_STATE: obs})
        torch.testing.assert_close(action, expected["actions"][t], rtol=1e-5, atol=1e-6, msg=f"step {t}")
        assert torch.equal(policy.last_mode, expected["modes"][t]), t
    assert 0 < expected["modes"].float().mean() < 1  # the rollout ran both the sweep and the task head
    policy.train()
    batch = {
        OBS_STATE: expected["obs"],
        ACTION: expected["action"],
        "observation.mode": expected["mode"],
        EPISODE_PAD_KEY: expected["pad"],
    }
    _, losses = policy.forward(batch)
    for name, value in losses.items():
        assert value == pytest.approx(expected[name].item(), rel=1e-5), name
    preprocessor, _ = make_pre_post_processors(policy.config, pretrained_path=str(path))
    assert preprocessor.steps[0].num_modes == 2


@pytest.mark.parametrize(
    "settings, reason",
    [
        ({"extra_exploration": [{"reach": 0.04}]}, "with a 'type' among"),
        ({"extra_exploration": [{"type": "probe", "depth": 1.0}]}, "Unknown probe parameters"),
        ({"extra_exploration": PROBE, "mode_names": ["a", "b"]}, "must name each of the 3 modes once"),
        ({"mode_names": ["x", "x"]}, "must name each of the 2 modes once"),
        (
            {"extra_exploration": PROBE, "use_mode_switching": False, "beta": 0.0, "gamma": 0.0},
            "needs mode switching",
        ),
    ],
)
def test_mode_settings_are_checked(settings, reason):
    with pytest.raises(ValueError, match=reason):
        BEACConfig(device="cpu", **settings)


def test_labels_outside_the_modes_are_refused(synthetic_dataset):
    root = synthetic_dataset(labels=(0.0, 2.0))
    with pytest.raises(
        ValueError,
        match=r"must be 0 \(exploration policy\) or 1.*found the values \[0.0, 2.0\].*extra_exploration",
    ):
        EpisodeTable.from_dataset("local/synthetic", str(root), "observation.mode", 1, 10)
    table = EpisodeTable.from_dataset("local/synthetic", str(root), "observation.mode", 1, 10, num_modes=3)
    assert set(table.episodes()["mode"][~table.episodes()["is_pad"]].unique().tolist()) == {0.0, 2.0}
    beyond = synthetic_dataset(labels=(1.0, 3.0))
    with pytest.raises(
        ValueError, match=r"must be an integer in \[0, 3\).*\[1.0, 3.0\].*more modes than the policy's 3"
    ):
        EpisodeTable.from_dataset("local/synthetic", str(beyond), "observation.mode", 1, 10, num_modes=3)
    with pytest.raises(ValueError, match=r"integer in \[0, 3\).*\[0.0, 0.5\].*whole numbers"):
        EpisodeTable.from_dataset(
            "local/synthetic",
            str(synthetic_dataset(labels=(0.0, 0.5))),
            "observation.mode",
            1,
            10,
            num_modes=3,
        )


def test_training_refuses_a_policy_whose_modes_are_not_the_datasets():
    settings = {
        "exploration": {},
        "mode_names": ["sweep", "task", "probe"],
        "extra_exploration": [
            {"type": "probe", "backoff": 0.03, "offset": 0.03, "reach": 0.04, "step_size": 0.02}
        ],
    }
    features = {SEED_KEY: {"info": {SETTINGS_KEY: settings}}}
    check_exploration_matches(make_config(extra_exploration=PROBE), features)  # defaults spelled out: equal
    with pytest.raises(
        ValueError, match=r"recorded with 3 modes.*--policy.extra_exploration='\[\{\"type\": \"probe\""
    ):
        check_exploration_matches(make_config(), features)
    with pytest.raises(ValueError, match="recorded with 3 modes"):
        check_exploration_matches(make_config(extra_exploration=[{"type": "probe", "reach": 0.05}]), features)
    with pytest.raises(ValueError, match="names its modes"):
        check_exploration_matches(
            make_config(extra_exploration=PROBE, mode_names=["sweep", "task", "tap"]), features
        )
    binary = {SEED_KEY: {"info": {SETTINGS_KEY: {"exploration": {}}}}}
    check_exploration_matches(make_config(), binary)
    with pytest.raises(ValueError, match=r"recorded with 2 modes \['exploration', 'task'\]"):
        check_exploration_matches(make_config(extra_exploration=PROBE), binary)
