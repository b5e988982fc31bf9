"""How much of a Table 3 spread is evaluation noise: our runs scored on 10 episodes, as the paper.

The paper evaluates each model on 10 tests; the study evaluates on 50. From each committed
run's 50 per-episode successes (`successes` in results.jsonl), this draws 10 without
replacement per run, takes the mean ± std over the 5 training seeds as the paper does (std
ddof 0), and repeats that 10,000 times with a fixed seed. Written: the median and the 5-95%
range of that std and of that mean beside ours on 50 episodes and the paper's, to
docs/study/paper/ten_episodes.{json,md}.

    python docs/ten_episodes.py [--out docs/study/paper] [--draws 10000]
"""

import argparse
import json
from pathlib import Path

import numpy as np

from lerobot_beac.study.report import grouped, load, method_name

EPISODES = 10  # the paper's tests per model


def subsampled(successes: np.ndarray, rng: np.random.Generator, draws: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std over seeds (each (draws,)) of success % on EPISODES episodes per seed.

    successes: (seeds, 50) 0/1, one row per training seed.
    """
    seeds, n = successes.shape
    picks = rng.random((draws, seeds, n)).argsort(-1)[..., :EPISODES]  # 10 distinct episodes per seed
    rates = 100 * np.take_along_axis(np.broadcast_to(successes, (draws, seeds, n)), picks, -1).mean(-1)
    return rates.mean(-1), rates.std(-1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("docs/study/paper"))
    parser.add_argument("--draws", type=int, default=10_000)
    args = parser.parse_args()
    study, rows = load(args.out)
    paper = study.get("paper", {}).get("base", {})
    rng = np.random.default_rng(0)
    table = []
    for (method,), group in grouped(rows, "method").items():
        successes = np.array([r["successes"] for r in group], dtype=float)
        means, stds = subsampled(successes, rng, args.draws)
        ours50 = successes.mean(-1) * 100
        table.append(
            {
                "method": method,
                "seeds": len(group),
                "ours_50": [round(float(ours50.mean()), 1), round(float(ours50.std()), 1)],
                "ours_10_mean": [round(float(q), 1) for q in np.percentile(means, [5, 50, 95])],
                "ours_10_std": [round(float(q), 1) for q in np.percentile(stds, [5, 50, 95])],
                "paper": paper.get(method, {}).get("success"),
            }
        )
    (args.out / "ten_episodes.json").write_text(
        json.dumps({"episodes": EPISODES, "draws": args.draws, "rng_seed": 0, "rows": table}, indent=2) + "\n"
    )
    lines = [
        "# Table 3 on 10 episodes per model, as the paper evaluates",
        "",
        f"`python docs/ten_episodes.py`: each run's 50 lerobot-eval episodes subsampled to {EPISODES} "
        f"without replacement, {args.draws} draws (numpy seed 0); mean ± std over the training seeds "
        "as the paper (ddof 0). Median [5%, 95%] over the draws.",
        "",
        "| method | ours, 50 episodes | ours, 10 episodes: mean | ours, 10 episodes: std over seeds | paper (10 tests) |",
        "|---|---|---|---|---|",
    ]
    for row in table:
        m, s = row["ours_10_mean"], row["ours_10_std"]
        ref = f"{row['paper'][0]:g} ± {row['paper'][1]:g}" if row["paper"] else "--"
        lines.append(
            f"| {method_name(row['method'])} | {row['ours_50'][0]:.1f} ± {row['ours_50'][1]:.1f} | "
            f"{m[1]:.1f} [{m[0]:.1f}, {m[2]:.1f}] | {s[1]:.1f} [{s[0]:.1f}, {s[2]:.1f}] | {ref} |"
        )
    (args.out / "ten_episodes.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines[-len(table) - 2 :]))


if __name__ == "__main__":
    main()
