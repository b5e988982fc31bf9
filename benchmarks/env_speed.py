"""Benchmark: env steps/s of InvisiblePush-v0 against FetchPush-v4, the env it is built from.

Both envs are made with `gym.make` (so both run behind gymnasium's default wrappers) and step
the same number of times with uniform random actions from their action spaces, drawn in
advance from the same seeded generator; an episode that ends is reset inside the timed loop
(Fetch's after 50 steps, ours after 200 or on success). The repetitions alternate between the
two envs, so that slow phases of a shared machine hit both; the figures are medians.
Target (issue): InvisiblePush-v0 at >= 0.75x FetchPush-v4's steps/s.

    python benchmarks/env_speed.py [--steps 2000] [--repeats 5] [--profile] [--out docs/figures/env_speed.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import gymnasium_robotics  # noqa: E402
import numpy as np  # noqa: E402

from gym_invisible_push import ENV_ID  # noqa: E402

gym.register_envs(gymnasium_robotics)
FETCH_ID = "FetchPush-v4"
TARGET_RATIO = 0.75


def random_actions(env: gym.Env, steps: int, seed: int) -> np.ndarray:
    space = env.action_space
    rng = np.random.default_rng(seed)
    return rng.uniform(space.low, space.high, size=(steps, *space.shape)).astype(space.dtype)


def steps_per_second(env: gym.Env, actions: np.ndarray, seed: int) -> float:
    env.reset(seed=seed)
    t0 = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return len(actions) / (time.perf_counter() - t0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=2000, help="env steps per measurement")
    parser.add_argument("--repeats", type=int, default=5, help="measurements of each env, interleaved")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--profile", action="store_true", help="also cProfile InvisiblePush-v0's loop")
    parser.add_argument("--out", type=Path, help="also write the figures to this JSON file")
    args = parser.parse_args()

    envs = {FETCH_ID: gym.make(FETCH_ID), ENV_ID: gym.make(ENV_ID)}
    actions = {name: random_actions(env, args.steps, args.seed) for name, env in envs.items()}
    for name, env in envs.items():  # warm-up: first-call costs out of the timings
        steps_per_second(env, actions[name][:50], args.seed)

    rates = {name: [] for name in envs}
    for rep in range(args.repeats):
        for name, env in envs.items():
            rates[name].append(steps_per_second(env, actions[name], args.seed + rep))
        print(
            f"repeat {rep + 1}/{args.repeats}: "
            + ", ".join(f"{name} {rates[name][-1]:6.0f} steps/s" for name in envs)
            + f", ratio {rates[ENV_ID][-1] / rates[FETCH_ID][-1]:.2f}x"
        )

    if args.profile:
        import cProfile
        import pstats

        profiler = cProfile.Profile()
        profiler.runcall(steps_per_second, envs[ENV_ID], actions[ENV_ID], args.seed)
        pstats.Stats(profiler).sort_stats("tottime").print_stats(15)

    for env in envs.values():
        env.close()
    fetch, ours = (statistics.median(rates[name]) for name in (FETCH_ID, ENV_ID))
    print(
        f"{args.steps} random-action steps x {args.repeats} repeats (median): {FETCH_ID} {fetch:.0f} steps/s, "
        f"{ENV_ID} {ours:.0f} steps/s; ratio {ours / fetch:.2f}x (target >= {TARGET_RATIO}x)"
    )
    if args.out:
        figures = {"steps": args.steps, "repeats": args.repeats, "steps_per_s": rates, "ratio": ours / fetch}
        args.out.write_text(json.dumps(figures, indent=2) + "\n")


if __name__ == "__main__":
    main()
