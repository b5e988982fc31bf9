"""How partially observable is the invisible-push task? A linear probe on recorded demos.

The target is the hidden object's XY at frame t (recovered by replay). The probe is ridge
regression from either

* the instantaneous observation o_t, or
* the history (o_t, ..., o_{t-H+1}, a_{t-1}, ..., a_{t-H}) over the last H steps
  (zero-padded before the episode's start), or
* a trained policy's belief b_t (teacher-forced on the recorded episode), if a checkpoint is
  given: how much of the hidden state the learned belief encoder has captured,

fitted on 80% of the episodes and scored (R^2) on the other 20%, on all frames and on the
task-oriented frames (c_t = 1) alone. If o_t told where the object is, the two would agree.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

RIDGE_PENALTIES = (1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0, 1e3, 1e4)


def history_features(state: np.ndarray, action: np.ndarray, history: int) -> np.ndarray:
    """(T, H*D + H*A) lagged features: o_{t-j} for j < H and a_{t-j} for 1 <= j <= H.

    ``history=1`` gives the instantaneous observation o_t alone (no action).
    """
    T = len(state)
    padded_obs = np.concatenate([np.zeros((history - 1, state.shape[1])), state])
    columns = [padded_obs[history - 1 - j : history - 1 - j + T] for j in range(history)]
    if history > 1:
        padded_act = np.concatenate([np.zeros((history, action.shape[1])), action])
        columns += [padded_act[history - j : history - j + T] for j in range(1, history + 1)]
    return np.concatenate(columns, axis=1)


def _ridge(x: np.ndarray, y: np.ndarray, penalty: float) -> np.ndarray:
    """Weights (with bias row) of ridge regression on standardised x."""
    xb = np.concatenate([x, np.ones((len(x), 1))], axis=1)
    reg = penalty * len(x) * np.eye(xb.shape[1])
    reg[-1, -1] = 0.0  # no penalty on the bias
    return np.linalg.solve(xb.T @ xb + reg, xb.T @ y)


def _predict(x: np.ndarray, w: np.ndarray) -> np.ndarray:
    return x @ w[:-1] + w[-1]


def r2_score(y: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """Coefficient of determination per output column."""
    return 1.0 - ((y - pred) ** 2).sum(0) / ((y - y.mean(0)) ** 2).sum(0)


@dataclass
class ProbeResult:
    history: int  # 0: the belief of a checkpoint
    penalty: float
    r2_all: tuple[float, float]  # (X, Y) on all test frames
    r2_task: tuple[float, float]  # (X, Y) on the test frames with c_t = 1

    @property
    def label(self) -> str:
        if self.history == 0:
            return "BEAC belief b_t"
        return "o_t (instantaneous)" if self.history == 1 else f"history, H = {self.history}"


def belief_states(policy_path, episodes: list[dict]) -> list[dict]:
    """The episodes with ``belief`` (T, H): a checkpoint's b_t, fed the recorded o_t and a_{t-1}."""
    import torch
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.utils.constants import ACTION, OBS_STATE

    from lerobot_beac import processor_beac  # noqa: F401  (registers the checkpoint's processor step)
    from lerobot_beac.modeling_beac import BEACPolicy

    policy = BEACPolicy.from_pretrained(policy_path).eval()
    if policy.model.belief_encoder is None:
        raise ValueError(f"The policy at {policy_path} has no belief encoder (use_belief=false).")
    preprocessor, _ = make_pre_post_processors(policy.config, pretrained_path=str(policy_path))
    out = []
    with torch.no_grad():
        for ep in episodes:
            batch = preprocessor(
                {OBS_STATE: torch.from_numpy(ep["state"])[None], ACTION: torch.from_numpy(ep["action"])[None]}
            )
            belief = policy.model.teacher_forced_belief(batch[OBS_STATE], batch[ACTION])
            out.append({**ep, "belief": belief[0].numpy()})
    return out


def probe(episodes: list[dict], history: int, test_fraction: float = 0.2) -> ProbeResult:
    """Fit and score the probe for one history length (episodes need ``object_xy``); history 0
    probes the episodes' ``belief`` instead (see `belief_states`)."""
    n_test = max(1, round(test_fraction * len(episodes)))
    n_val = max(1, round(test_fraction * (len(episodes) - n_test)))
    if len(episodes) - n_test - n_val < 1:
        raise ValueError(f"The probe needs at least 3 episodes, got {len(episodes)}.")
    split = {
        "train": episodes[: -n_test - n_val],
        "val": episodes[-n_test - n_val : -n_test],
        "test": episodes[-n_test:],
    }
    data = {
        name: (
            np.concatenate(
                [
                    e["belief"] if history == 0 else history_features(e["state"], e["action"], history)
                    for e in eps
                ]
            ),
            np.concatenate([e["object_xy"] for e in eps]),
            np.concatenate([e["mode"] for e in eps]) > 0.5,
        )
        for name, eps in split.items()
    }
    mean, std = data["train"][0].mean(0), data["train"][0].std(0) + 1e-8
    standard = {name: ((x - mean) / std, y, m) for name, (x, y, m) in data.items()}

    def score(penalty, fit_on, eval_on):
        w = _ridge(standard[fit_on][0], standard[fit_on][1], penalty)
        x, y, m = standard[eval_on]
        pred = _predict(x, w)
        return r2_score(y, pred), r2_score(y[m], pred[m])

    best = max(RIDGE_PENALTIES, key=lambda p: score(p, "train", "val")[0].mean())
    # Refit on train + validation with the chosen penalty, score on the held-out test episodes.
    standard["train+val"] = tuple(
        np.concatenate([standard["train"][i], standard["val"][i]]) for i in range(3)
    )
    r2_all, r2_task = score(best, "train+val", "test")
    return ProbeResult(history, best, tuple(map(float, r2_all)), tuple(map(float, r2_task)))


def results_table(results: list[ProbeResult]) -> str:
    lines = [
        "| probe input | R² X (all) | R² Y (all) | R² X (c_t = 1) | R² Y (c_t = 1) |",
        "|---|---|---|---|---|",
    ]
    for r in results:
        lines.append(
            f"| {r.label} | {r.r2_all[0]:.3f} | {r.r2_all[1]:.3f} | {r.r2_task[0]:.3f} | {r.r2_task[1]:.3f} |"
        )
    return "\n".join(lines)


def plot_demonstrations(
    episodes: list[dict], path, layout, exploration_first_lane_y: float | None = None
) -> None:
    """X-Y plot of a few demonstrations: end effector coloured by mode, object in black."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Rectangle

    n = len(episodes)
    fig, axes = plt.subplots(1, n, figsize=(2.8 * n, 3.6), sharey=True, squeeze=False)
    x0, y0 = layout.object_nominal_xy
    r = layout.object_range
    for ax, ep in zip(axes[0], episodes, strict=True):
        ax.add_patch(Circle(layout.goal_xy, layout.success_threshold, color="tab:red", alpha=0.2, lw=0))
        ax.plot(*layout.goal_xy, "o", color="tab:red", ms=6)
        ax.add_patch(Rectangle((x0 - r, y0 - r), 2 * r, 2 * r, fill=False, ls="--", color="tab:green", lw=1))
        xy, mode = ep["state"][:, :2], ep["mode"] > 0.5
        low = ep["state"][:, 2] < layout.home_pos[2] + 0.02  # at object height (not lifted)
        ax.plot(xy[:, 0], xy[:, 1], color="0.75", lw=0.8, zorder=1)
        ax.scatter(*xy[~mode & low].T, s=7, color="tab:blue", label="exploration, c=0", zorder=2)
        ax.scatter(
            *xy[~mode & ~low].T, s=7, color="tab:blue", alpha=0.3, label="exploration (lifted)", zorder=2
        )
        ax.scatter(*xy[mode].T, s=7, color="tab:orange", label="task-oriented, c=1", zorder=3)
        obj = ep["object_xy"]
        ax.plot(obj[:, 0], obj[:, 1], color="k", lw=1.5, zorder=4)
        ax.add_patch(Circle(obj[0], layout.object_radius, fill=False, color="k", lw=1, ls=":", zorder=4))
        ax.add_patch(Circle(obj[-1], layout.object_radius, color="k", alpha=0.8, zorder=4))
        ax.set_title(f"seed {ep['seed']}: {len(xy)} steps", fontsize=9)
        ax.set_aspect("equal")
        ax.set_xlim(0.98, 1.42)
        ax.set_ylim(0.6, 1.12)
        ax.set_xlabel("X [m]")
    axes[0][0].set_ylabel("Y [m]")
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=8, frameon=False)
    fig.suptitle(
        "Scripted demonstrations: end effector by mode, object (black: start dotted, end filled)", fontsize=9
    )
    fig.tight_layout(rect=(0, 0.13, 1, 1))
    fig.savefig(path, dpi=130)
    plt.close(fig)
