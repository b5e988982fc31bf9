"""Benchmark: `select_action` time per step for each belief encoder, early and late in an episode.

For --policy.belief_encoder in lstm, gru, transformer (the defaults of BEACConfig: 64 units;
the Transformer 2 layers, 4 heads, a 32-step context), at batch 1 and 10 on the CPU, this
times `select_action` over steps 10-29 and over steps 2,000-2,019 of one episode (median
per step). The Transformer's rolling cache keeps the cost per step bounded, so the two must
be about equal; the target is at most 1 ms per step at batch 1. Timed as lerobot-eval calls it,
inside ``torch.inference_mode()``. Printed with the ratio to the LSTM measured in the same run;
with ``--out``, the figures as JSON.

    python benchmarks/belief_encoder_speed.py [--threads 1] [--out docs/figures/belief_encoder_speed.json]
"""

import argparse
import statistics
import time
from pathlib import Path

import torch
from figures_json import write_figures
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_beac.belief_encoders import BELIEF_ENCODERS
from lerobot_beac.configuration_beac import BEACConfig
from lerobot_beac.modeling_beac import BEACPolicy

D, A = 12, 3  # the invisible-push task's observation.state and action
WINDOWS = {"early (steps 10-29)": 10, "late (steps 2000-2019)": 2000}
TIMED = 20


def make_policy(kind: str) -> BEACPolicy:
    cfg = BEACConfig(device="cpu", belief_encoder=kind)
    cfg.input_features = {OBS_STATE: PolicyFeature(type=FeatureType.STATE, shape=(D,))}
    cfg.output_features = {ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(A,))}
    stats = {
        OBS_STATE: {"mean": torch.zeros(D), "std": torch.ones(D)},
        ACTION: {"mean": torch.zeros(A), "std": torch.full((A,), 0.01)},
    }
    return BEACPolicy(cfg, dataset_stats=stats).eval()


@torch.inference_mode()  # as lerobot-eval's rollout calls select_action
def step_times(policy: BEACPolicy, batch_size: int) -> dict[str, float]:
    """Median seconds per select_action call in each window of one episode."""
    policy.reset()
    obs = {OBS_STATE: torch.randn(batch_size, D)}
    times, t = {}, 0
    for name, start in WINDOWS.items():
        while t < start:
            policy.select_action(obs)
            t += 1
        samples = []
        for _ in range(TIMED):
            t0 = time.perf_counter()
            policy.select_action(obs)
            samples.append(time.perf_counter() - t0)
            t += 1
        times[name] = statistics.median(samples)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=1, help="torch threads (lerobot-eval on a small CPU)")
    parser.add_argument("--out", type=Path, help="write the figures to this JSON file")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    rows = []
    for batch_size in (1, 10):
        base = None
        for kind in BELIEF_ENCODERS:
            times = step_times(make_policy(kind), batch_size)
            base = base or times
            for window, seconds in times.items():
                rows.append(
                    {
                        "encoder": kind,
                        "batch": batch_size,
                        "window": window,
                        "ms_per_step": round(1000 * seconds, 3),
                        "vs_lstm": round(seconds / base[window], 2),
                    }
                )
                print(
                    f"{kind:>11}  batch {batch_size:>2}  {window:<22} {1000 * seconds:6.3f} ms/step "
                    f"({seconds / base[window]:.2f}x LSTM)"
                )
    worst = max(r["ms_per_step"] for r in rows if r["batch"] == 1)
    growth = max(
        r_late["ms_per_step"] / r_early["ms_per_step"]
        for r_early, r_late in zip(rows[::2], rows[1::2], strict=True)
    )
    print(
        f"select_action: slowest at batch 1 {worst:.3f} ms/step (target <= 1 ms); "
        f"step 2000 against step 10: at most {growth:.2f}x"
    )
    if args.out:
        write_figures(args.out, "belief_encoder_speed", threads=args.threads, rows=rows)


if __name__ == "__main__":
    main()
