"""The paper's simulation figures, from a study's checkpoints (`beac-study figures <out>`).

* ``trajectories.png``: X-Y paths of the end effector (coloured by time, dark blue to light
  green) and of the object (black) from one fixed initial object position, for the scripted
  demonstration and each method (the paper's trajectory figure);
* ``mode_over_time.png``: the predicted pi_lambda(c_t = 1 | b_t) against the demonstrated c_t on
  held-out demonstrations (teacher-forced), for the switching methods; with more than two
  modes (``--policy.extra_exploration``) the predicted c_t, the most probable mode;
* ``tsne.png``: t-SNE of b_t on held-out demonstrations (teacher-forced), coloured by forward
  exploration, backward exploration (lift, backward sweep, descent), task-oriented action and,
  with more than two modes, each further exploration policy (the probe). For a method without
  a belief encoder (BC w/ switch) its heads read o_t, so o_t (normalised) is what is embedded.

Each method's checkpoint is that of one training seed (``--seed``), found through the run's
settings hash in the study's work folder. Rollouts here are in-process (analysis only);
success rates come from lerobot-eval, in results.jsonl.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lerobot_beac.study.report import _figure, load, method_name

TRAJECTORY_OBJECT_XY = (1.25, 0.70)  # one fixed start for every method, inside the U(+-0.10) region
MODE_METHODS = ("ours", "ours_wo_reg", "bc_w_switch")
TSNE_METHODS = ("ours", "bc_w_switch")


def checkpoint(work: Path, row: dict) -> Path:
    from lerobot_beac.study.runner import CHECKPOINT, StudyPaths

    return StudyPaths(out=Path(), work=Path(work)).run_dir(row) / CHECKPOINT


def load_policy(path: Path):
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_beac import processor_beac  # noqa: F401  (registers the checkpoint's processor step)
    from lerobot_beac.modeling_beac import BEACPolicy

    policy = BEACPolicy.from_pretrained(path).eval()
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(path))
    return policy, pre, post


def closed_loop(policy, pre, post, env, seed: int, options: dict | None = None):
    """One episode of ``policy`` in ``env``: yields (obs, info) after the reset and after each
    step, until the episode ends; after a step, ``policy.last_mode`` is the c_t that chose it."""
    import torch
    from lerobot.utils.constants import OBS_STATE

    obs, info = env.reset(seed=seed, options=options)
    policy.reset()
    yield obs, info
    while True:
        with torch.inference_mode():
            action = post(policy.select_action(pre({OBS_STATE: torch.from_numpy(obs["agent_pos"])[None]})))
        obs, _, terminated, truncated, info = env.step(action[0].numpy())
        yield obs, info
        if terminated or truncated:
            return


def rollout_policy(path: Path, object_xy, max_steps: int = 200) -> dict:
    import gymnasium as gym

    from gym_invisible_push import ENV_ID

    policy, pre, post = load_policy(path)
    env = gym.make(ENV_ID, max_episode_steps=max_steps)
    ee, obj = [], []
    for obs, info in closed_loop(policy, pre, post, env, seed=0, options={"object_xy": object_xy}):
        ee.append(obs["agent_pos"][:2])
        obj.append(info["object_pos"][:2])
    env.close()
    return {"ee": np.array(ee), "object": np.array(obj), "success": bool(info["is_success"])}


def rollout_demonstrator(object_xy, max_steps: int = 200, probe: dict | None = None) -> dict:
    """The scripted demonstrator's episode; ``probe``: the study's `DatasetSpec.probe` (the
    three-mode demonstrator, with these `ProbeExplorationConfig` overrides), None for two modes."""
    import gymnasium as gym

    from gym_invisible_push import ENV_ID
    from lerobot_beac.demonstrator import ScriptedDemonstrator
    from lerobot_beac.exploration import ExplorationPolicy, ProbeExplorationConfig

    env = gym.make(ENV_ID, max_episode_steps=max_steps)
    demonstrator = ScriptedDemonstrator(
        env, probe=None if probe is None else ExplorationPolicy(ProbeExplorationConfig(**probe))
    )
    obs, info = env.reset(seed=0, options={"object_xy": object_xy})
    ee, obj = [obs["agent_pos"][:2]], [info["object_pos"][:2]]
    while True:
        action, _ = demonstrator.act(obs)
        obs, _, terminated, truncated, info = env.step(action)
        ee.append(obs["agent_pos"][:2])
        obj.append(info["object_pos"][:2])
        if terminated or truncated:
            break
    env.close()
    return {"ee": np.array(ee), "object": np.array(obj), "success": bool(info["is_success"])}


def plot_trajectories(panels: list[tuple[str, dict]], path: Path) -> None:
    from matplotlib.patches import Circle, Rectangle

    from gym_invisible_push import DEFAULT_LAYOUT as layout

    plt = _figure()
    cols = 4
    rows = -(-len(panels) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.6 * cols, 2.9 * rows), squeeze=False)
    x0, y0 = layout.object_nominal_xy
    r = layout.object_range
    for ax, (title, traj) in zip(axes.flat, panels, strict=False):
        ax.add_patch(Circle(layout.goal_xy, layout.success_threshold, color="tab:pink", alpha=0.35, lw=0))
        ax.add_patch(Rectangle((x0 - r, y0 - r), 2 * r, 2 * r, fill=False, ls=":", color="tab:green", lw=1))
        ee = traj["ee"]
        ax.scatter(ee[:, 0], ee[:, 1], c=np.linspace(0, 1, len(ee)), cmap="winter", s=4, zorder=2)
        ax.plot(*traj["object"].T, color="k", lw=1.5, zorder=3)
        ax.add_patch(Circle(traj["object"][-1], layout.object_radius, color="k", alpha=0.7, zorder=3))
        ax.set_title(f"{title} ({'success' if traj['success'] else 'failure'})", fontsize=8)
        ax.set_aspect("equal")
        ax.set_xlim(0.98, 1.42)
        ax.set_ylim(0.6, 1.12)
        ax.tick_params(labelsize=6)
    for ax in list(axes.flat)[len(panels) :]:
        ax.axis("off")
    fig.suptitle(
        f"Object start {TRAJECTORY_OBJECT_XY}: end effector (time: blue to green), object (black)", fontsize=8
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120, metadata={"Software": None})
    plt.close(fig)


def heldout_episodes(work: Path, row: dict) -> list[dict]:
    from lerobot_beac.dataset import load_episodes
    from lerobot_beac.study.spec import heldout_key

    key = heldout_key(row)
    return load_episodes(Path(work) / "datasets" / key, f"local/{key}")


def teacher_forced(path: Path, episodes: list[dict]) -> list[dict]:
    """Per episode: ``belief`` (T, H), the heads' input b_t; ``mode_prob``, pi_lambda(c_t = 1 | b_t)
    (T,) with two modes, pi_lambda(c_t = m | b_t) (T, M) with more; ``mode``, the c_t that
    select_action would pick from it (T,); and ``mode_names`` (both None without a mode head)."""
    import torch
    from lerobot.utils.constants import ACTION, OBS_STATE

    policy, pre, _ = load_policy(path)
    out = []
    with torch.no_grad():
        for ep in episodes:
            batch = pre(
                {OBS_STATE: torch.from_numpy(ep["state"])[None], ACTION: torch.from_numpy(ep["action"])[None]}
            )
            belief = policy.model.teacher_forced_belief(batch[OBS_STATE], batch[ACTION])[0]
            prob = mode = names = None
            if policy.model.mode_head is not None:
                prob = policy.model.mode_prob(belief)
                mode = policy.model.choose_mode(prob).numpy()
                prob, names = prob.numpy(), policy.config.mode_names
            out.append({"belief": belief.numpy(), "mode_prob": prob, "mode": mode, "mode_names": names})
    return out


def exploration_labels(mode: np.ndarray, exploration: dict) -> np.ndarray:
    """0 forward exploration, 1 backward exploration (lift, backward sweep, descent), 2 task-oriented,
    and 1 + m for the further exploration policy of c_t = m >= 2, for demonstrated c_t ``mode``
    (T,) and the sweep with parameters ``exploration`` (a checkpoint's ``config.exploration``)."""
    from lerobot_beac.dataset import EXPLORATION
    from lerobot_beac.exploration import ExplorationPolicy, SweepExplorationConfig

    mode = np.rint(mode).astype(int)
    names = ExplorationPolicy(SweepExplorationConfig.from_dict(exploration)).segment_names
    phase = np.concatenate([[0], np.cumsum(mode == EXPLORATION)[:-1]])  # steps the sweep had before t
    labels = np.array([0 if names[p % len(names)] == "forward" else 1 for p in phase])
    return np.where(mode == EXPLORATION, labels, 1 + mode)


def plot_mode_over_time(
    series: list[tuple[str, list[dict]]], episodes: list[dict], path: Path, n: int = 3
) -> None:
    """Demonstrated c_t (wide, grey) and each method's prediction over it: pi_lambda(c_t = 1 | b_t)
    with two modes; with M > 2 the predicted c_t on the same 0..M-1 axis, the modes named."""
    plt = _figure()
    n = min(n, len(episodes))
    fig, axes = plt.subplots(len(series), n, figsize=(3.2 * n, 1.8 * len(series)), squeeze=False)
    for row, (title, predictions) in enumerate(series):
        binary = predictions[0]["mode_prob"].ndim == 1
        names = predictions[0]["mode_names"]
        for col in range(n):
            ax = axes[row][col]
            ax.step(
                range(len(episodes[col]["mode"])),
                episodes[col]["mode"],
                where="post",
                color="0.65",
                lw=3.5,  # wide and grey, so that the prediction drawn over it stays visible
                label="demonstrated c_t",
            )
            # Drawn as steps too: the values are per step t.
            predicted, label = (
                (predictions[col]["mode_prob"], "predicted P(c_t = 1)")
                if binary
                else (predictions[col]["mode"], "predicted c_t")
            )
            ax.step(range(len(predicted)), predicted, where="post", color="tab:orange", lw=1.2, label=label)
            top = 1 if binary else len(names) - 1
            ax.set_ylim(-0.05 * top, 1.05 * top)
            if not binary:
                ax.set_yticks(range(len(names)), names if col == 0 else [])
            ax.tick_params(labelsize=6)
            if col == 0:
                ax.set_ylabel(title, fontsize=8)
            if row == 0:
                ax.set_title(f"held-out demonstration {col}", fontsize=8)
        axes[row][0].legend(fontsize=6, loc="center left")
    for ax in axes[-1]:
        ax.set_xlabel("step t", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120, metadata={"Software": None})
    plt.close(fig)


def plot_tsne(
    series: list[tuple[str, np.ndarray]], labels: np.ndarray, path: Path, mode_names: list[str] | None = None
) -> None:
    """``labels`` from `exploration_labels`; ``mode_names`` (a checkpoint's ``config.mode_names``)
    names the further exploration policies, labels 3, 4, ..."""
    from sklearn.manifold import TSNE

    plt = _figure()
    fig, axes = plt.subplots(1, len(series), figsize=(4 * len(series), 3.8), squeeze=False)
    names = ["forward exploration", "backward exploration", "task-oriented action"]
    names += [f"{name} (c_t = {m})" for m, name in enumerate((mode_names or [])[2:], start=2)]
    colours = ["tab:blue", "tab:cyan", "tab:orange", "tab:purple", "tab:red", "tab:brown"]
    for ax, (title, features) in zip(axes[0], series, strict=True):
        embedded = TSNE(n_components=2, perplexity=30, init="pca", random_state=0).fit_transform(features)
        for value, name in enumerate(names):
            pts = embedded[labels == value]
            ax.scatter(pts[:, 0], pts[:, 1], s=2, color=colours[value % len(colours)], label=name)
        ax.set_title(title, fontsize=9)
        ax.set_xticks([]), ax.set_yticks([])
    axes[0][0].legend(fontsize=7, markerscale=4)
    fig.tight_layout()
    fig.savefig(path, dpi=120, metadata={"Software": None})
    plt.close(fig)


def write_figures(out: Path, work: Path, seed: int | None = None, variant: str | None = None) -> list[Path]:
    out, work = Path(out), Path(work)
    _, rows = load(out)
    variant = variant or rows[0]["variant"]
    seed = seed if seed is not None else min(r["seed"] for r in rows)
    chosen = {r["method"]: r for r in rows if r["variant"] == variant and r["seed"] == seed}
    missing = [m for m, r in chosen.items() if not checkpoint(work, r).is_dir()]
    if missing:
        raise FileNotFoundError(
            f"No checkpoints in {work} for {missing}: pass the --work the study ran with."
        )
    figures = out / "figures"
    figures.mkdir(exist_ok=True)
    written = []

    first = next(iter(chosen.values()))
    panels = [
        ("Demo", rollout_demonstrator(TRAJECTORY_OBJECT_XY, probe=(first.get("task") or {}).get("probe")))
    ]
    panels += [
        (method_name(m), rollout_policy(checkpoint(work, r), TRAJECTORY_OBJECT_XY)) for m, r in chosen.items()
    ]
    written.append(figures / "trajectories.png")
    plot_trajectories(panels, written[-1])

    episodes = heldout_episodes(work, first)
    predictions = {
        m: teacher_forced(checkpoint(work, r), episodes)
        for m, r in chosen.items()
        if m in MODE_METHODS + TSNE_METHODS
    }
    mode_series = [(method_name(m), predictions[m]) for m in MODE_METHODS if m in predictions]
    if mode_series:
        written.append(figures / "mode_over_time.png")
        plot_mode_over_time(mode_series, episodes, written[-1])
    tsne_series = [
        (method_name(m), np.concatenate([p["belief"] for p in predictions[m]]))
        for m in TSNE_METHODS
        if m in predictions
    ]
    if tsne_series:
        from lerobot_beac.modeling_beac import BEACPolicy

        config = BEACPolicy.from_pretrained(checkpoint(work, chosen[TSNE_METHODS[0]])).config
        labels = np.concatenate([exploration_labels(ep["mode"], config.exploration) for ep in episodes])
        written.append(figures / "tsne.png")
        plot_tsne(tsne_series, labels, written[-1], mode_names=config.mode_names)
    return written
