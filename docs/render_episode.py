"""Render a scripted demonstration as a strip of frames (the README's picture).

MUJOCO_GL=egl python docs/render_episode.py --seed 1 --out docs/figures/invisible_push.png
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import imageio.v3 as iio  # noqa: E402
import numpy as np  # noqa: E402

from gym_invisible_push import ENV_ID  # noqa: E402
from lerobot_beac.demonstrator import ScriptedDemonstrator, run_episode  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--size", type=int, default=320)
    parser.add_argument("--out", default="docs/figures/invisible_push.png")
    args = parser.parse_args()

    env = gym.make(ENV_ID, render_mode="rgb_array", width=args.size, height=args.size)
    frames = []
    run_episode(
        env,
        ScriptedDemonstrator(env),
        seed=args.seed,
        on_step=lambda o, a, m: frames.append((env.render(), m)),
    )
    modes = np.array([m for _, m in frames])
    switch = int(np.argmax(modes))
    picks = [0, switch // 2, switch, (switch + len(frames)) // 2, len(frames) - 1]
    iio.imwrite(args.out, np.concatenate([frames[i][0] for i in picks], axis=1))
    print(f"wrote {args.out}: frames {picks} of {len(frames)} (switch to task mode at {switch})")
    env.close()


if __name__ == "__main__":
    main()
