"""beac-study figures with more than two modes (the predicted c_t, the labels, the plots) and traces."""

import json

import numpy as np
import torch
from lerobot.policies.factory import make_pre_post_processors
from test_policy import A, D, make_config, make_stats

from lerobot_beac.exploration import ExplorationPolicy, SweepExplorationConfig
from lerobot_beac.modeling_beac import BEACPolicy
from lerobot_beac.study import figures


def saved_checkpoint(path, **config):
    torch.manual_seed(0)
    cfg = make_config(**config)
    policy = BEACPolicy(cfg, dataset_stats=make_stats()).eval()
    for saved in (policy, *make_pre_post_processors(cfg, dataset_stats=make_stats())):
        saved.save_pretrained(path)
    return policy


def episodes(modes, lengths=(30, 22)):
    g = np.random.default_rng(0)
    return [
        {
            "state": g.normal(size=(T, D)).astype(np.float32),
            "action": g.normal(size=(T, A)).astype(np.float32) * 0.01,
            "mode": g.integers(0, modes, T).astype(np.float32),
        }
        for T in lengths
    ]


def test_teacher_forced_gives_the_most_probable_of_m_modes_and_p_task_with_two(tmp_path):
    three = saved_checkpoint(tmp_path / "three", extra_exploration=[{"type": "probe"}])
    saved_checkpoint(tmp_path / "two")
    eps = episodes(3)

    predicted = figures.teacher_forced(tmp_path / "three", eps)
    for ep, p in zip(eps, predicted, strict=True):
        assert p["mode_prob"].shape == (len(ep["state"]), 3)
        np.testing.assert_allclose(p["mode_prob"].sum(-1), 1, atol=1e-6)
        np.testing.assert_array_equal(p["mode"], p["mode_prob"].argmax(-1))
        assert p["mode_names"] == three.config.mode_names == ["sweep", "task", "probe"]

    binary = figures.teacher_forced(tmp_path / "two", eps)
    assert binary[0]["mode_prob"].shape == (30,) and set(np.unique(binary[0]["mode"])) <= {0, 1}


def test_exploration_labels_count_sweep_phase_only_on_sweep_steps_and_name_the_probe():
    sweep = ExplorationPolicy(SweepExplorationConfig())
    forward = sum(name == "forward" for name in sweep.segment_names[: sweep.segment_names.index("lift")])
    # sweep for the whole forward stroke, with a probe (2) and task (1) steps in between
    mode = np.array([0] * 3 + [2, 2] + [1] + [0] * (forward - 3) + [0])
    labels = figures.exploration_labels(mode, SweepExplorationConfig().to_dict())
    assert list(labels[:3]) == [0, 0, 0] and list(labels[3:6]) == [3, 3, 2]
    assert (labels[6:-1] == 0).all()  # the probe's and the task's steps did not advance the sweep
    assert labels[-1] == 1  # the first step after the forward stroke


def test_mode_and_tsne_figures_draw_three_modes(tmp_path):
    saved_checkpoint(tmp_path / "three", extra_exploration=[{"type": "probe"}])
    eps = episodes(3, lengths=(40, 40, 40))
    predicted = figures.teacher_forced(tmp_path / "three", eps)

    figures.plot_mode_over_time([("Ours, 3 modes", predicted)], eps, tmp_path / "mode.png")
    labels = np.concatenate(
        [figures.exploration_labels(ep["mode"], SweepExplorationConfig().to_dict()) for ep in eps]
    )
    features = np.concatenate([p["belief"] for p in predicted])
    figures.plot_tsne(
        [("Ours", features)], labels, tmp_path / "tsne.png", mode_names=predicted[0]["mode_names"]
    )
    for png in ("mode.png", "tsne.png"):
        assert (tmp_path / png).stat().st_size > 10_000


class ScriptedModes:
    """A stand-in policy: no motion, c_t from a script (then the last value)."""

    def __init__(self, modes):
        self.script, self.t = modes, 0

    def reset(self):
        self.t = 0

    def select_action(self, batch):
        self.last_mode = torch.tensor([self.script[min(self.t, len(self.script) - 1)]])
        self.t += 1
        return torch.zeros(1, A)


def test_a_trace_finds_the_switches_and_a_fall_back_to_exploration():
    import gymnasium as gym

    from gym_invisible_push import ENV_ID
    from lerobot_beac.study.traces import episode_trace

    env = gym.make(ENV_ID, max_episode_steps=12)
    same = lambda x: x  # noqa: E731
    back = episode_trace(ScriptedModes([0, 0, 1, 1, 0, 0, 1]), same, same, env, seed=0)
    assert back["switch_steps"] == [2, 4, 6] and back["fell_back"] and back["steps"] == 12
    once = episode_trace(ScriptedModes([0, 0, 0, 1]), same, same, env, seed=0)
    assert once["switch_steps"] == [3] and not once["fell_back"] and not once["success"]
    never = episode_trace(ScriptedModes([0]), same, same, env, seed=0)
    assert never["switch_steps"] == [] and not never["fell_back"]
    env.close()


def test_traces_roll_out_each_switching_run_that_has_a_checkpoint(tmp_path, monkeypatch):
    from lerobot_beac.study import traces
    from lerobot_beac.study.results import append_row
    from lerobot_beac.study.runner import CHECKPOINT, StudyPaths

    out, work = tmp_path / "out", tmp_path / "work"
    rows = [
        {"run_id": f"base/{m}/seed{s}", "variant": "base", "method": m, "seed": s, "run_hash": f"h{m}{s}"}
        for m in ("ours", "bc_w_belief")
        for s in (1, 2)
    ]
    for row in rows:
        append_row(out / "results.jsonl", row)
    for row in rows[:1] + rows[2:3]:  # ours seed 1 and bc_w_belief seed 1 have checkpoints
        (StudyPaths(out, work).run_dir(row) / CHECKPOINT).mkdir(parents=True)
    rolled = []

    def fake_run(path, episodes, seed_start, env_kwargs):
        rolled.append(path)
        episode = {"seed": 0, "success": True, "steps": 5, "switch_steps": [2], "fell_back": False}
        counts = {"fell_back": 0, "failed_after_falling_back": 0, "failed": 0}
        return {"pc_success": 100.0, **counts, "episodes": [episode] * episodes}

    monkeypatch.setattr(traces, "run_traces", fake_run)
    written = traces.write_traces(out, work, episodes=3)
    # BC w/ belief does not switch; ours seed 2 has no checkpoint
    assert len(rolled) == 1 and "ours-seed1" in str(rolled[0])
    saved = json.loads(written.read_text())
    assert list(saved) == ["base/ours/seed1"] and saved["base/ours/seed1"]["run_hash"] == "hours1"
    traces.write_traces(out, work, episodes=3)
    assert len(rolled) == 1  # the same settings: kept, not redone
    traces.write_traces(out, work, episodes=3, seed_start=5)
    assert len(rolled) == 2  # other seeds: traced again
