"""What the state normalisation does to the force/torque channels and to the decoders' losses.

Reads the normalization study's results and checkpoints (docs/study/normalization, work folder
outputs/study_work) and writes docs/study/normalization/decoders.json and decoders.md:

* the data: per channel of observation.state, the share of training frames beyond 10 standard
  deviations (how lerobot-doctor counts spikes) and the largest |normalised value|, under
  MEAN_STD and under QUANTILES (q01/q99 to [-1, 1]);
* the decoders: for Ours, per channel group (position, velocity, force, torque), the share of
  L_future (teacher-forced, held-out demonstrations, normalised units) and the future decoder's
  R², which does not depend on the units, so it compares across normalisations.

    python docs/normalization_decoders.py [--out docs/study/normalization] [--work outputs/study_work]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from gym_invisible_push import STATE_NAMES
from lerobot_beac.dataset import load_episodes
from lerobot_beac.offline_metrics import decoder_errors
from lerobot_beac.study.figures import checkpoint
from lerobot_beac.study.report import load
from lerobot_beac.study.spec import DatasetSpec, heldout_key

GROUPS = {"position": slice(0, 3), "velocity": slice(3, 6), "force": slice(6, 9), "torque": slice(9, 12)}


def data_table(root: Path, repo_id: str) -> dict:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_beac.dataset import VIDEO_BACKEND

    stats = LeRobotDataset(repo_id, root=root, video_backend=VIDEO_BACKEND).meta.stats["observation.state"]
    state = np.concatenate([ep["state"] for ep in load_episodes(root, repo_id, mode_key=None)])
    z = (state - stats["mean"]) / stats["std"]
    q = 2 * (state - stats["q01"]) / (stats["q99"] - stats["q01"]) - 1
    return {
        name: {
            "beyond_10_std_pct": float(100 * np.mean(np.abs(z[:, i]) > 10)),
            "max_abs_mean_std": float(np.abs(z[:, i]).max()),
            "max_abs_quantiles": float(np.abs(q[:, i]).max()),
        }
        for i, name in enumerate(STATE_NAMES)
    }


def decoder_table(rows: list[dict], work: Path) -> dict:
    out = {}
    for row in rows:
        if row["method"] != "ours":
            continue
        key = heldout_key(row)
        errors = decoder_errors(checkpoint(work, row), work / "datasets" / key, f"local/{key}")
        mse, r2 = np.array(errors.future_mse), np.array(errors.future_r2)
        out.setdefault(row["variant"], []).append(
            {
                "seed": row["seed"],
                "future_loss": float(mse.sum()),
                "share_pct": {g: float(100 * mse[s].sum() / mse.sum()) for g, s in GROUPS.items()},
                "r2": {g: float(r2[s].mean()) for g, s in GROUPS.items()},
            }
        )
    return out


def markdown(data: dict, decoders: dict) -> str:
    lines = [
        "# State normalisation: the force/torque channels and the decoders",
        "",
        "Written by `python docs/normalization_decoders.py` from the normalization study's checkpoints.",
        "",
        "## The data (training demonstrations)",
        "",
        "| channel | frames beyond 10 std (MEAN_STD) | max abs, MEAN_STD | max abs, QUANTILES |",
        "|---|---|---|---|",
    ]
    for name, d in data.items():
        lines.append(
            f"| {name} | {d['beyond_10_std_pct']:.2f}% | {d['max_abs_mean_std']:.1f} | {d['max_abs_quantiles']:.1f} |"
        )
    lines += [
        "",
        "## Ours: the future decoder on held-out demonstrations (mean over training seeds)",
        "",
        "| variant | L_future (normalised units) | share: position / velocity / force / torque | R²: position / velocity / force / torque |",
        "|---|---|---|---|",
    ]
    for variant, seeds in decoders.items():
        share = " / ".join(f"{np.mean([s['share_pct'][g] for s in seeds]):.0f}%" for g in GROUPS)
        r2 = " / ".join(f"{np.mean([s['r2'][g] for s in seeds]):.2f}" for g in GROUPS)
        loss = np.mean([s["future_loss"] for s in seeds])
        lines.append(f"| {variant} | {loss:.2f} | {share} | {r2} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("docs/study/normalization"))
    parser.add_argument("--work", type=Path, default=Path("outputs/study_work"))
    args = parser.parse_args()
    _, rows = load(args.out)
    row = rows[0]
    key = (
        row.get("dataset_key")
        or DatasetSpec(row["num_demos"], row["demo_seed_start"], row["ft_noise_std"]).key
    )
    data = data_table(args.work / "datasets" / key, f"local/{key}")
    decoders = decoder_table(rows, args.work)
    (args.out / "decoders.json").write_text(json.dumps({"data": data, "decoders": decoders}, indent=2) + "\n")
    (args.out / "decoders.md").write_text(markdown(data, decoders))
    print(markdown(data, decoders))


if __name__ == "__main__":
    main()
