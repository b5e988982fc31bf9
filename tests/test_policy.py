"""The BEAC policy: losses as the paper writes them, inference state, processors, save/load."""

import numpy as np
import pytest
import torch
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_beac.configuration_beac import BEACConfig
from lerobot_beac.exploration import ExplorationPolicy
from lerobot_beac.modeling_beac import BEAC, EPISODE_PAD_KEY, BEACPolicy, shift
from lerobot_beac.processor_beac import make_beac_pre_post_processors

D, A = 12, 3


def make_config(obs_dim=D, action_dim=A, **kwargs) -> BEACConfig:
    cfg = BEACConfig(device="cpu", **kwargs)
    cfg.input_features = {OBS_STATE: PolicyFeature(type=FeatureType.STATE, shape=(obs_dim,))}
    cfg.output_features = {ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(action_dim,))}
    return cfg


def make_stats(obs_dim=D, action_dim=A):
    return {
        OBS_STATE: {"mean": torch.linspace(-1, 1, obs_dim), "std": torch.linspace(0.5, 2, obs_dim)},
        ACTION: {
            "mean": torch.tensor([0.01, -0.005, 0.0, 0.02][:action_dim]),
            "std": torch.full((action_dim,), 0.01),
        },
    }


def random_episodes(B=3, T=25, lengths=(25, 18, 12), seed=0):
    g = torch.Generator().manual_seed(seed)
    obs, action = torch.randn(B, T, D, generator=g), torch.randn(B, T, A, generator=g)
    mode = (torch.rand(B, T, generator=g) > 0.4).float()
    valid = (torch.arange(T)[None] < torch.tensor(lengths)[:, None]).float()
    return obs, action, mode, valid


def reference_losses(model: BEAC, obs, action, mode, valid):
    """The paper's equations, one (episode, t) at a time."""
    k = model.config.k
    B, T, _ = obs.shape
    sums = {"action": [0.0, 0.0], "mode": [0.0, 0.0], "future": [0.0, 0.0], "past": [0.0, 0.0]}
    for b in range(B):
        L = int(valid[b].sum())
        prev = torch.cat([torch.zeros(1, A), action[b, : L - 1]])  # a_{t-1}, a_{-1} = 0
        belief, _ = model.encode(obs[b : b + 1, :L], prev[None])
        belief = belief[0]
        for t in range(L):
            c = mode[b, t] if model.config.use_mode_switching else torch.tensor(1.0)
            sums["action"][0] += c * ((action[b, t] - model.action_head(belief[t])) ** 2).sum()
            sums["action"][1] += c
            if model.mode_head is not None:
                p = torch.sigmoid(model.mode_head(belief[t]))[0]
                sums["mode"][0] += -(mode[b, t] * torch.log(p) + (1 - mode[b, t]) * torch.log(1 - p))
                sums["mode"][1] += 1
            if model.future_decoder is not None and t + k < L:
                pred = model.future_decoder(torch.cat([belief[t], action[b, t : t + k].reshape(-1)]))
                sums["future"][0] += ((obs[b, t + k] - pred) ** 2).sum()
                sums["future"][1] += 1
            if model.past_decoder is not None and t - k >= 0:
                pred = model.past_decoder(torch.cat([belief[t], action[b, t - k : t].reshape(-1)]))
                sums["past"][0] += ((obs[b, t - k] - pred) ** 2).sum()
                sums["past"][1] += 1
    return {name: total / count for name, (total, count) in sums.items() if count}


@pytest.mark.parametrize(
    "switches",
    [
        {},  # Ours
        {"gamma": 0.0},  # Ours w/o past
        {"use_mode_switching": False, "beta": 0.0, "gamma": 0.0},  # BC w/ belief
        {"use_belief": False, "beta": 0.0, "gamma": 0.0},  # BC w/ switch
    ],
)
def test_losses_match_the_paper_equations(switches):
    torch.manual_seed(0)
    cfg = make_config(k=4, **switches)
    model = BEAC(cfg, D, A)
    obs, action, mode, valid = random_episodes()
    losses = model.losses(obs, action, mode, valid)
    reference = reference_losses(model, obs, action, mode, valid)
    assert set(losses) - {"total"} == set(reference)
    for name, value in reference.items():
        torch.testing.assert_close(losses[name], value, rtol=1e-4, atol=1e-6)
    weights = {"action": 1.0, "mode": cfg.alpha, "future": cfg.beta, "past": cfg.gamma}
    torch.testing.assert_close(losses["total"], sum(weights[n] * v for n, v in reference.items()))


def test_exploration_steps_and_padding_are_masked():
    torch.manual_seed(0)
    model = BEAC(make_config(k=3), D, A)
    obs, action, mode, valid = random_episodes()
    base = model.losses(obs, action, mode, valid)
    # Exploration actions (c_t = 0) are not imitated ... (only their effect as a_{t-1} on the
    # belief remains, so look at the action head's error with a memoryless model)
    bc_switch = BEAC(make_config(k=3, use_belief=False, beta=0.0, gamma=0.0), D, A)
    a2 = action.clone()
    a2[mode == 0] += 5.0
    torch.testing.assert_close(
        bc_switch.losses(obs, a2, mode, valid)["action"], bc_switch.losses(obs, action, mode, valid)["action"]
    )
    # ... and nothing past an episode's end counts.
    obs2, a3 = obs.clone(), action.clone()
    obs2[valid == 0] = 1e3
    a3[valid == 0] = -1e3
    padded = model.losses(obs2, a3, mode, valid)
    for name in base:
        torch.testing.assert_close(padded[name], base[name])


def test_shift():
    x = torch.arange(5.0)[None, :, None]
    assert shift(x, 2)[0, :, 0].tolist() == [0, 0, 0, 1, 2]
    assert shift(x, -2)[0, :, 0].tolist() == [2, 3, 4, 0, 0]


@pytest.mark.parametrize(
    "settings, reason",
    [
        ({"k": 0}, "k must be >= 1"),
        ({"alpha": -1.0}, "alpha must be >= 0"),
        ({"beta": -1.0}, "beta must be >= 0"),
        ({"gamma": -0.5}, "gamma must be >= 0"),
        ({"use_belief": False}, "beta=0 and gamma=0"),
        ({"mode_threshold": 1.0}, "mode_threshold must be in"),
        ({"exploration": {"speed": 1.0}}, "Unknown exploration parameters"),
        ({"exploration": {"num_lanes": 0}}, "num_lanes must be >= 1"),
        ({"exploration_table": []}, "exploration_table must be a non-empty list"),
    ],
)
def test_every_config_check_raises_and_logs_its_reason(settings, reason, caplog):
    """lerobot-train's parser hides the ValueError behind "Couldn't instantiate class BEACConfig",
    so the reason must also be logged."""
    with pytest.raises(ValueError, match=reason):
        BEACConfig(device="cpu", **settings)
    assert reason in caplog.text


def test_config_validation():
    cfg = make_config()
    cfg.input_features["observation.mode"] = PolicyFeature(type=FeatureType.STATE, shape=(1,))
    cfg.validate_features()
    assert list(cfg.input_features) == [OBS_STATE]  # the label is a target, not an input
    with pytest.raises(ValueError, match="exploration_table actions have 3 values"):
        make_config(action_dim=4, exploration_table=[[0.1, 0.0, 0.0]]).validate_features()


def run_policy(policy, observations):
    """select_action over a (T, B, D) sequence of normalised observations -> (T, B, A)."""
    policy.reset()
    return torch.stack([policy.select_action({OBS_STATE: o}) for o in observations])


def test_inference_state_is_per_env_and_reset_clears_it():
    torch.manual_seed(0)
    policy = BEACPolicy(make_config(), dataset_stats=make_stats()).eval()
    observations = torch.randn(30, 3, D)
    batched = run_policy(policy, observations)
    assert batched.shape == (30, 3, A)
    for b in range(3):  # each env as if alone: the batch never mixes envs' beliefs or phases
        torch.testing.assert_close(run_policy(policy, observations[:, b : b + 1])[:, 0], batched[:, b])
    again = run_policy(policy, observations)  # reset() cleared everything
    torch.testing.assert_close(again, batched)
    with pytest.raises(ValueError, match="call policy.reset"):
        policy.select_action({OBS_STATE: torch.randn(2, D)})


def _force_mode(policy, mode: int):
    bias = policy.model.mode_head[-1].bias
    torch.nn.init.zeros_(policy.model.mode_head[-1].weight)
    bias.data.fill_(50.0 if mode else -50.0)


def test_exploration_actions_reach_the_env_exactly_and_phase_advances_only_in_mode_0():
    stats = make_stats()
    cfg = make_config()
    policy = BEACPolicy(cfg, dataset_stats=stats).eval()
    _, postprocessor = make_beac_pre_post_processors(cfg, dataset_stats=stats)
    table = ExplorationPolicy().action_table
    _force_mode(policy, 0)
    policy.reset()
    executed = [
        postprocessor(policy.select_action({OBS_STATE: torch.randn(2, D)})) for _ in range(table.shape[0] + 5)
    ]
    expected = np.concatenate([table, table[:5]])
    np.testing.assert_allclose(torch.stack(executed)[:, 0].numpy(), expected, atol=1e-7)
    assert policy._phase.tolist() == [table.shape[0] + 5] * 2
    _force_mode(policy, 1)
    for _ in range(4):
        policy.select_action({OBS_STATE: torch.randn(2, D)})
    assert policy._phase.tolist() == [table.shape[0] + 5] * 2  # frozen while the task head acts
    assert policy.last_mode.tolist() == [1, 1]


def test_bc_variants_never_explore():
    policy = BEACPolicy(
        make_config(use_mode_switching=False, beta=0.0, gamma=0.0), dataset_stats=make_stats()
    ).eval()
    assert policy.model.mode_head is None
    run_policy(policy, torch.randn(5, 2, D))
    assert policy.last_mode.tolist() == [1, 1] and policy._phase.tolist() == [0, 0]


def test_save_and_load_give_identical_actions(tmp_path):
    torch.manual_seed(0)
    policy = BEACPolicy(make_config(), dataset_stats=make_stats()).eval()
    observations = torch.randn(40, 2, D)
    before = run_policy(policy, observations)
    policy.save_pretrained(tmp_path)
    loaded = BEACPolicy.from_pretrained(tmp_path)
    torch.testing.assert_close(run_policy(loaded, observations), before, rtol=0, atol=0)
    torch.testing.assert_close(loaded.exploration_actions, policy.exploration_actions)


def test_real_robot_layout_14d_state_4d_action():
    """Nothing is tied to the simulation's sizes: the paper's real-robot layout works."""
    stats = make_stats(14, 4)
    policy = BEACPolicy(make_config(14, 4), dataset_stats=stats)
    obs, action = torch.randn(2, 20, 14), torch.randn(2, 20, 4)
    batch = {
        OBS_STATE: obs,
        ACTION: action,
        "observation.mode": (torch.rand(2, 20) > 0.5).float(),
        EPISODE_PAD_KEY: torch.zeros(2, 20, dtype=torch.bool),
    }
    loss, info = policy.forward(batch)
    loss.backward()
    assert set(info) == {"loss_action", "loss_mode", "loss_future", "loss_past"}
    policy.eval()
    assert run_policy(policy, torch.randn(3, 2, 14)).shape == (3, 2, 4)
    # The sweep acts in X, Y, Z; the fourth (rotation) component stays 0 while exploring.
    _, post = make_beac_pre_post_processors(policy.config, dataset_stats=stats)
    np.testing.assert_allclose(post(policy.exploration_actions)[:, 3].numpy(), 0.0, atol=1e-7)


def test_clear_errors_for_wrong_inputs():
    policy = BEACPolicy(make_config(), dataset_stats=make_stats())
    with pytest.raises(ValueError, match="whole episodes"):
        policy.forward({OBS_STATE: torch.randn(4, D), ACTION: torch.randn(4, A)})
    batch = {
        OBS_STATE: torch.randn(2, 5, D),
        ACTION: torch.randn(2, 5, A),
        EPISODE_PAD_KEY: torch.zeros(2, 5, dtype=torch.bool),
    }
    with pytest.raises(KeyError, match="no mode label"):
        policy.forward(batch)
    policy.eval()
    with pytest.raises(ValueError, match="has 14 values but the policy was trained on 12"):
        policy.select_action({OBS_STATE: torch.randn(2, 14)})
    no_stats = BEACPolicy(make_config()).eval()
    with pytest.raises(RuntimeError, match="never normalised"):
        no_stats.select_action({OBS_STATE: torch.randn(2, D)})


@pytest.mark.parametrize(
    "name, belief, switching, future, past",
    [
        ("ours", True, True, True, True),
        ("ours_wo_past", True, True, True, False),
        ("ours_wo_future", True, True, False, True),
        ("ours_wo_reg", True, True, False, False),
        ("bc_w_switch", False, True, False, False),
        ("bc_w_belief", True, False, False, False),
        ("bc", False, False, False, False),
    ],
)
def test_method_configs(name, belief, switching, future, past):
    """configs/ holds the paper's seven methods, as lerobot-train parses them."""
    from pathlib import Path

    from lerobot.configs.train import TrainPipelineConfig

    path = Path(__file__).resolve().parents[1] / "configs" / f"{name}.json"
    cfg = TrainPipelineConfig.from_pretrained(
        path, cli_args=["--dataset.repo_id=local/x", "--policy.device=cpu"]
    )
    policy = cfg.policy
    assert isinstance(policy, BEACConfig)
    assert (policy.use_belief, policy.use_mode_switching, policy.uses_future, policy.uses_past) == (
        belief,
        switching,
        future,
        past,
    )
    assert policy.k == 10 and cfg.steps == 4000 and cfg.batch_size == 16


def test_per_episode_losses_for_sample_weighting():
    """forward(batch, reduction="none") gives each episode's L_total, as if it were alone."""
    torch.manual_seed(0)
    policy = BEACPolicy(make_config(k=3), dataset_stats=make_stats())
    obs, action, mode, valid = random_episodes()
    batch = {OBS_STATE: obs, ACTION: action, "observation.mode": mode, EPISODE_PAD_KEY: valid == 0}
    per_episode, _ = policy.forward(batch, reduction="none")
    assert per_episode.shape == (3,)
    for b in range(3):
        L = int(valid[b].sum())
        alone = {
            OBS_STATE: obs[b : b + 1, :L],
            ACTION: action[b : b + 1, :L],
            "observation.mode": mode[b : b + 1, :L],
            EPISODE_PAD_KEY: torch.zeros(1, L, dtype=torch.bool),
        }
        torch.testing.assert_close(per_episode[b], policy.forward(alone)[0], rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="reduction"):
        policy.forward(batch, reduction="sum")
