"""Belief encoders (--policy.belief_encoder=lstm|gru|transformer): training and inference agree,
the Transformer's context is bounded, and every kind trains, saves and loads."""

import pytest
import torch
from lerobot.utils.constants import OBS_STATE
from test_policy import D, make_config, make_stats, random_episodes, run_policy

from lerobot_beac.belief_encoders import BELIEF_ENCODERS, CausalTransformerEncoder, make_belief_encoder
from lerobot_beac.modeling_beac import BEACPolicy

SMALL_CONTEXT = {"n_layers": 2, "n_heads": 2, "context_length": 4}


@pytest.mark.parametrize("kind", BELIEF_ENCODERS)
def test_one_step_at_a_time_gives_the_whole_sequence_beliefs(kind):
    """Inference (T = 1 per call, the state passed back) reproduces training's b_t, also past
    the Transformer's context, where its rolling cache drops the oldest steps."""
    torch.manual_seed(0)
    encoder = make_belief_encoder(kind, 5, 8, **SMALL_CONTEXT).eval()
    x = torch.randn(3, 20, 5)
    whole, _ = encoder(x)
    state, steps = None, []
    for t in range(x.shape[1]):
        b, state = encoder(x[:, t : t + 1], state)
        steps.append(b)
    torch.testing.assert_close(torch.cat(steps, dim=1), whole, atol=1e-5, rtol=1e-5)


def test_transformer_sees_exactly_its_receptive_field():
    """b_t depends on x_j for t - j < L (C - 1) + 1 and on nothing older (L layers, context C)."""
    torch.manual_seed(0)
    encoder = CausalTransformerEncoder(5, 8, **SMALL_CONTEXT).eval()
    field = SMALL_CONTEXT["n_layers"] * (SMALL_CONTEXT["context_length"] - 1) + 1  # 7
    x = torch.randn(1, 20, 5)
    changed = x.clone()
    changed[:, 0] += 1.0
    difference = (encoder(x)[0] - encoder(changed)[0]).abs().amax(-1)[0]
    assert (difference[:field] > 1e-4).all()
    assert (difference[field:] == 0).all()
    # The cache holds C - 1 steps per layer whatever the episode's length.
    state = None
    for t in range(50):
        _, state = encoder(x[:, t % 20 : t % 20 + 1], state)
    assert [tuple(k.shape) for k, _ in state] == [(1, 2, 3, 4)] * 2


@pytest.mark.parametrize("kind", BELIEF_ENCODERS)
def test_every_encoder_trains_runs_per_env_and_saves(kind, tmp_path):
    torch.manual_seed(0)
    cfg = make_config(belief_encoder=kind, transformer_context=8)
    policy = BEACPolicy(cfg, dataset_stats=make_stats())
    obs, action, mode, valid = random_episodes()
    losses = policy.model.losses(obs, action, mode, valid)
    assert set(losses) == {"action", "mode", "future", "past", "total"}
    losses["total"].backward()
    assert all(p.grad is not None for p in policy.model.belief_encoder.parameters())

    policy.eval()
    observations = torch.randn(30, 3, D)
    batched = run_policy(policy, observations)
    for b in range(3):  # each env as if alone
        torch.testing.assert_close(run_policy(policy, observations[:, b : b + 1])[:, 0], batched[:, b])
    policy.save_pretrained(tmp_path)
    loaded = BEACPolicy.from_pretrained(tmp_path)
    assert loaded.config.belief_encoder == kind
    torch.testing.assert_close(run_policy(loaded, observations), batched, rtol=0, atol=0)


@pytest.mark.parametrize("kind", BELIEF_ENCODERS)
def test_select_action_follows_the_teacher_forced_belief(kind):
    """The b_t that select_action acts on is the one training sees on the same trajectory
    (its own executed actions fed back as a_{t-1})."""
    torch.manual_seed(0)
    policy = BEACPolicy(
        make_config(belief_encoder=kind, transformer_context=8), dataset_stats=make_stats()
    ).eval()
    observations = torch.randn(20, 2, D)
    policy.reset()
    actions, modes = [], []
    for o in observations:
        actions.append(policy.select_action({OBS_STATE: o}))
        modes.append(policy.last_mode)
    mode_prob, task_action = policy.model.teacher_forced(
        observations.transpose(0, 1), torch.stack(actions).transpose(0, 1)
    )
    mode = torch.stack(modes).transpose(0, 1)
    assert torch.equal((mode_prob >= 0.5).long(), mode)
    executed = torch.stack(actions).transpose(0, 1)
    torch.testing.assert_close(task_action[mode == 1], executed[mode == 1], atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize(
    "settings, reason",
    [
        ({"belief_encoder": "mamba"}, "belief_encoder must be one of lstm, gru, transformer, got 'mamba'"),
        ({"belief_encoder": "transformer", "transformer_heads": 3}, r"belief_dim \(64\) must be a multiple"),
        ({"belief_encoder": "transformer", "transformer_context": 0}, "transformer_context must be >= 1"),
    ],
)
def test_bad_encoder_settings_are_refused(settings, reason):
    with pytest.raises(ValueError, match=reason):
        make_config(**settings)


def test_lstm_default_keeps_the_checkpoint_layout():
    """Checkpoints saved before the option existed load unchanged: the LSTM's parameter names."""
    policy = BEACPolicy(make_config(), dataset_stats=make_stats())
    assert policy.config.belief_encoder == "lstm"
    names = {n for n in policy.state_dict() if n.startswith("model.belief_encoder.")}
    assert names == {f"model.belief_encoder.{p}_l0" for p in ("weight_ih", "weight_hh", "bias_ih", "bias_hh")}
