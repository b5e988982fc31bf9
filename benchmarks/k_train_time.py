"""Benchmark: BEAC's training time per step against the regulariser horizon k (Table 4's times).

The paper trains Ours with k = 3, 10 and 20 in 1,655, 2,877 and 4,146 s on an RTX 3090
(Table 4). This measures the cost of one training step (forward, L_total, backward, Adam) of
`configs/ours.json` at each k on the CPU, in one process, on the same batches of whole
episodes, with the ks interleaved round-robin so that whatever else shares the cores slows
every k alike. Printed: ms per step, the ratio to k = 3, and the paper's ratios; with
``--out``, the figures as JSON.

    python benchmarks/k_train_time.py --root outputs/study_work/datasets/demos100_seed0_noise0 \\
        --repo-id local/demos100_seed0_noise0 --out docs/figures/k_train_time.json
"""

import argparse
import json
import os
import statistics
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import torch  # noqa: E402
from figures_json import write_figures
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402
from lerobot.policies.factory import make_policy, make_pre_post_processors  # noqa: E402

from lerobot_beac.configuration_beac import BEACConfig  # noqa: E402
from lerobot_beac.dataset import VIDEO_BACKEND  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
PAPER_SECONDS = {3: 1655, 10: 2877, 20: 4146}  # Table 4, RTX 3090


def ours_config(k: int) -> BEACConfig:
    """`configs/ours.json`'s policy settings with horizon k."""
    settings = json.loads((REPO / "configs" / "ours.json").read_text())["policy"]
    settings.pop("type")
    return BEACConfig(**{**settings, "k": k, "device": "cpu"})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--root", default="outputs/datasets/invisible_push")
    parser.add_argument("--repo-id", default="local/invisible_push")
    parser.add_argument("--ks", type=int, nargs="+", default=[3, 10, 20])
    parser.add_argument("--batch-size", type=int, default=16, help="configs/ours.json's batch size")
    parser.add_argument("--steps", type=int, default=30, help="timed steps per k (after 3 warm-up steps)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (a study worker uses 1)")
    parser.add_argument("--out", type=Path, help="write the figures to this JSON file")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    dataset = LeRobotDataset(args.repo_id, root=args.root, video_backend=VIDEO_BACKEND)
    loader = iter(torch.utils.data.DataLoader(dataset, batch_size=args.batch_size, shuffle=True))
    trainers = {}
    for k in args.ks:
        cfg = ours_config(k)
        policy = make_policy(cfg, ds_meta=dataset.meta)
        preprocessor, _ = make_pre_post_processors(cfg, dataset_stats=dataset.meta.stats)
        trainers[k] = (policy, preprocessor, cfg.get_optimizer_preset().build(policy.get_optim_params()))

    def train_step(k: int, raw: dict) -> float:
        policy, preprocessor, optimizer = trainers[k]
        batch = preprocessor(dict(raw))
        t0 = time.perf_counter()
        loss, _ = policy.forward(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        return time.perf_counter() - t0

    times: dict[int, list[float]] = {k: [] for k in args.ks}
    for step in range(3 + args.steps):
        raw = next(loader)
        for k in args.ks:  # the same batch for every k, one after the other
            elapsed = train_step(k, raw)
            if step >= 3:
                times[k].append(elapsed)

    base = statistics.median(times[args.ks[0]])
    paper_base = PAPER_SECONDS.get(args.ks[0])
    rows = []
    for k in args.ks:
        median = statistics.median(times[k])
        paper = PAPER_SECONDS.get(k)
        rows.append(
            {
                "k": k,
                "ms_per_step": round(1000 * median, 2),
                "ratio": round(median / base, 3),
                "paper_seconds": paper,
                "paper_ratio": round(paper / paper_base, 3) if paper and paper_base else None,
            }
        )
        paper_text = f"paper {paper} s, {paper / paper_base:.2f}x" if paper and paper_base else "paper: -"
        print(f"k={k:>3}: {1000 * median:7.1f} ms/step  {median / base:5.2f}x k={args.ks[0]}  ({paper_text})")
    summary = ", ".join(f"k={r['k']} {r['ratio']:.2f}x" for r in rows)
    print(f"training time per step against k={args.ks[0]}: {summary} (median of {args.steps} steps each)")
    if args.out:
        write_figures(
            args.out,
            "k_train_time",
            batch_size=args.batch_size,
            steps=args.steps,
            threads=args.threads,
            rows=rows,
        )


if __name__ == "__main__":
    main()
