"""Write `tests/data/binary_checkpoint/`: a binary BEAC checkpoint and what it computes, made by
the code from before the M-mode option (commit 001b47f), so that `tests/test_modes.py` can check
that today's code loads it and acts bit-identically.

Run with that commit's code first on the path, e.g.:
    git archive 001b47f lerobot_beac envs | tar -x -C /tmp/beac_001b47f
    PYTHONPATH=/tmp/beac_001b47f:/tmp/beac_001b47f/envs python tests/data/make_binary_checkpoint.py
"""

from pathlib import Path

import torch
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.utils.constants import ACTION, OBS_STATE
from safetensors.torch import save_file

import lerobot_beac
from lerobot_beac.configuration_beac import BEACConfig
from lerobot_beac.modeling_beac import EPISODE_PAD_KEY, BEACPolicy
from lerobot_beac.processor_beac import make_beac_pre_post_processors

OUT = Path(__file__).parent / "binary_checkpoint"
D, A, B, T = 12, 3, 2, 60


def main() -> None:
    print("code:", lerobot_beac.__file__)
    torch.manual_seed(0)
    cfg = BEACConfig(device="cpu", k=4)
    cfg.input_features = {OBS_STATE: PolicyFeature(type=FeatureType.STATE, shape=(D,))}
    cfg.output_features = {ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(A,))}
    stats = {
        OBS_STATE: {"mean": torch.linspace(-1, 1, D), "std": torch.linspace(0.5, 2, D)},
        ACTION: {"mean": torch.tensor([0.01, -0.005, 0.0]), "std": torch.full((A,), 0.01)},
    }
    policy = BEACPolicy(cfg, dataset_stats=stats)
    # A mode head that switches within the rollout: the bias puts pi_lambda near the threshold.
    policy.model.mode_head[-1].bias.data.fill_(0.05)
    policy.save_pretrained(OUT / "pretrained_model")
    for processor in make_beac_pre_post_processors(cfg, dataset_stats=stats):  # as lerobot-train saves them
        processor.save_pretrained(OUT / "pretrained_model")

    g = torch.Generator().manual_seed(1)
    observations = torch.randn(T, B, D, generator=g)
    obs, action = torch.randn(B, T, D, generator=g), torch.randn(B, T, A, generator=g)
    mode = (torch.rand(B, T, generator=g) > 0.4).float()
    pad = torch.zeros(B, T, dtype=torch.bool)
    pad[1, 45:] = True
    policy.eval()
    policy.reset()
    actions, modes = [], []
    for o in observations:
        actions.append(policy.select_action({OBS_STATE: o}))
        modes.append(policy.last_mode)
    policy.train()
    _, losses = policy.forward(
        {OBS_STATE: obs, ACTION: action, "observation.mode": mode, EPISODE_PAD_KEY: pad}
    )
    save_file(
        {
            "observations": observations,
            "actions": torch.stack(actions),
            "modes": torch.stack(modes),
            "obs": obs,
            "action": action,
            "mode": mode,
            "pad": pad,
            **{name: torch.tensor([value], dtype=torch.float64) for name, value in losses.items()},
        },
        OUT / "expected.safetensors",
    )
    print("modes chosen:", torch.stack(modes).float().mean().item(), losses)


if __name__ == "__main__":
    main()
