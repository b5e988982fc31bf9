"""Closed-loop mode traces of a study's checkpoints (`beac-study traces <out>`).

lerobot-eval gives each checkpoint's success rate; this says how a switching policy got it. It
rolls out each checkpoint in-process on ``episodes`` fresh env seeds (not lerobot-eval's) and
records, per episode, the steps at which the predicted mode c_t changes. The scripted
demonstrator switches once, from the exploration policy (c_t = 0) to the task (c_t = 1), and
never back, so a **fall-back** (c_t = 0 again after the task began) is behaviour that no
demonstration shows: the belief has lost that the object was found.

Written to ``<out>/mode_traces.json``: per run, the success rate, the episodes with a fall-back,
the failures among them, and each episode's switch steps.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

from lerobot_beac.study.figures import checkpoint, closed_loop, load_policy
from lerobot_beac.study.report import load
from lerobot_beac.study.spec import load_method

logger = logging.getLogger(__name__)


def episode_trace(policy, pre, post, env, seed: int) -> dict:
    """One closed-loop episode: its success and the steps t at which c_t != c_{t-1}."""
    modes = []
    for t, (_, step_info) in enumerate(closed_loop(policy, pre, post, env, seed)):
        info = step_info
        if t:  # after a step: the mode that chose its action
            modes.append(int(policy.last_mode[0]))
    modes = np.array(modes)
    switches = (np.flatnonzero(np.diff(modes)) + 1).tolist()
    task = np.flatnonzero(modes == 1)
    fell_back = bool(len(task) and (modes[task[0] :] == 0).any())
    return {
        "seed": seed,
        "success": bool(info["is_success"]),
        "steps": len(modes),
        "switch_steps": switches,
        "fell_back": fell_back,
    }


def run_traces(path: Path, episodes: int, seed_start: int, env_kwargs: dict | None = None) -> dict:
    import gymnasium as gym

    from gym_invisible_push import ENV_ID

    policy, pre, post = load_policy(path)
    env = gym.make(ENV_ID, **(env_kwargs or {}))
    try:
        traces = [
            episode_trace(policy, pre, post, env, seed) for seed in range(seed_start, seed_start + episodes)
        ]
    finally:
        env.close()
    return {
        "pc_success": 100 * float(np.mean([t["success"] for t in traces])),
        "fell_back": sum(t["fell_back"] for t in traces),
        "failed_after_falling_back": sum(t["fell_back"] and not t["success"] for t in traces),
        "failed": sum(not t["success"] for t in traces),
        "episodes": traces,
    }


def _switches(row: dict) -> bool:
    """Whether the run's policy switches modes (its method file's, unless the study overrode it)."""
    policy = {**load_method(row["method"], "traces")["policy"], **(row.get("policy_overrides") or {})}
    return policy.get("use_mode_switching", True)


def env_kwargs(row: dict) -> dict:
    """The evaluation env of a results row: its F/T noise and its task variant's layout and step limit."""
    task = row.get("task") or {}
    kwargs = {"ft_noise_std": row.get("eval_ft_noise_std") or 0.0}
    if task.get("layout") is not None:
        kwargs["layout"] = task["layout"]
    if task.get("max_episode_steps") is not None:
        kwargs["max_episode_steps"] = task["max_episode_steps"]
    return kwargs


def write_traces(
    out: Path, work: Path, variants: list[str] | None = None, episodes: int = 50, seed_start: int = 300_000
) -> Path:
    """Traces of every switching run of ``variants`` (default: all) whose checkpoint is in ``work``;
    a run traced by an earlier call with the same settings is kept, not redone."""
    out, work = Path(out), Path(work)
    _, rows = load(out)
    rows = [r for r in rows if variants is None or r["variant"] in variants]
    if not rows:
        raise FileNotFoundError(f"No runs of the variants {variants} in {out / 'results.jsonl'}.")
    rows = [r for r in rows if _switches(r)]
    path = out / "mode_traces.json"
    found = json.loads(path.read_text()) if path.is_file() else {}
    for row in rows:
        done = found.get(row["run_id"], {})
        if (done.get("run_hash"), done.get("seed_start"), len(done.get("episodes", []))) == (
            row["run_hash"],
            seed_start,
            episodes,
        ):
            continue  # traced already, by an earlier call
        ckpt = checkpoint(work, row)
        if not ckpt.is_dir():
            logger.info("%s: no checkpoint in %s (a reused or cleaned run); skipped.", row["run_id"], work)
            continue
        result = run_traces(ckpt, episodes, seed_start, env_kwargs(row))
        found[row["run_id"]] = {"run_hash": row["run_hash"], "seed_start": seed_start, **result}
        logger.info(
            "%s: %.0f%% success on %d episodes; c_t fell back to 0 in %d, %d of them failed (of %d failures)",
            row["run_id"],
            result["pc_success"],
            episodes,
            result["fell_back"],
            result["failed_after_falling_back"],
            result["failed"],
        )
        path.write_text(json.dumps(found, indent=1, sort_keys=True) + "\n")  # after each run: resumable
    return path
