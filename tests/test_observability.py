import json

import numpy as np
import pytest

from gym_invisible_push import DEFAULT_LAYOUT
from lerobot_beac import replay
from lerobot_beac.observability import history_features, probe, r2_score
from lerobot_beac.replay import ReplayDivergedError, replay_dataset
from lerobot_beac.scripts import observability as cli

REPO_ID = "local/invisible_push_test"


def test_history_features_are_lagged_and_zero_padded():
    state = np.arange(10, dtype=float).reshape(5, 2)  # o_t = (2t, 2t+1)
    action = -np.arange(5, dtype=float).reshape(5, 1)  # a_t = -t
    assert history_features(state, action, 1).tolist() == state.tolist()
    f = history_features(state, action, 3)
    assert f.shape == (5, 3 * 2 + 3 * 1)
    # t = 3: o_3, o_2, o_1, a_2, a_1, a_0
    assert f[3].tolist() == [6, 7, 4, 5, 2, 3, -2, -1, 0]
    # t = 0: o_0 then zeros
    assert f[0].tolist() == [0, 1] + [0] * 7


def test_r2_score():
    y = np.array([[1.0, 2.0], [2.0, 0.0], [3.0, 1.0]])
    np.testing.assert_allclose(r2_score(y, y), 1.0)
    np.testing.assert_allclose(r2_score(y, np.repeat(y.mean(0, keepdims=True), 3, 0)), 0.0)


def test_probe_needs_history_when_the_target_was_only_seen_in_the_past():
    """Synthetic POMDP: the target shows in the first observation only, then is hidden."""
    rng = np.random.default_rng(0)
    episodes = []
    for _ in range(40):
        target = rng.uniform(-1, 1, size=2)
        state = rng.normal(0, 0.01, size=(30, 3))
        state[0, :2] += target
        episodes.append(
            {
                "state": state,
                "action": rng.normal(size=(30, 1)),
                "mode": np.ones(30),
                "object_xy": np.tile(target, (30, 1)),
            }
        )
    instant, history = probe(episodes, 1), probe(episodes, 30)
    assert max(instant.r2_all) < 0.2
    assert min(history.r2_all) > 0.9


def test_replay_recovers_the_hidden_object(recorded_dataset):
    root, _ = recorded_dataset
    episodes = replay_dataset(root, REPO_ID)
    assert len(episodes) == 6
    for ep in episodes:
        assert ep["object_xy"].shape == (len(ep["state"]), 2)
        start = ep["object_xy"][0]
        assert np.all(np.abs(start - DEFAULT_LAYOUT.object_nominal_xy) <= DEFAULT_LAYOUT.object_range + 1e-6)
        # The object ends near the goal (the last frame is one step before success).
        assert (
            np.linalg.norm(ep["object_xy"][-1] - DEFAULT_LAYOUT.goal_xy)
            < DEFAULT_LAYOUT.success_threshold + 0.03
        )


def test_replay_detects_divergence(recorded_dataset, monkeypatch):
    root, _ = recorded_dataset
    real_load = replay.load_episodes

    def tampered(*args):
        episodes = real_load(*args)
        episodes[0]["action"] = episodes[0]["action"] + 0.005
        return episodes

    monkeypatch.setattr(replay, "load_episodes", tampered)
    with pytest.raises(ReplayDivergedError, match="episode 0"):
        replay_dataset(root, REPO_ID)


def test_observability_cli(recorded_dataset, tmp_path, capsys):
    root, _ = recorded_dataset
    out = tmp_path / "obs"
    assert (
        cli.main(
            [
                "--root",
                str(root),
                "--repo-id",
                REPO_ID,
                "--out-dir",
                str(out),
                "--history",
                "10",
                "--plot-episodes",
                "0",
                "1",
            ]
        )
        == 0
    )
    table = capsys.readouterr().out
    assert "| o_t (instantaneous) |" in table and "| history, H = 10 |" in table
    results = json.loads((out / "observability.json").read_text())
    assert results["episodes"] == 6 and [r["history"] for r in results["results"]] == [1, 10]
    assert (out / "demonstrations_xy.png").stat().st_size > 10_000


def test_observability_cli_errors(recorded_dataset, tmp_path):
    root, _ = recorded_dataset
    assert cli.main(["--root", str(tmp_path / "missing"), "--out-dir", str(tmp_path)]) == 2
    assert (
        cli.main(
            ["--root", str(root), "--repo-id", REPO_ID, "--out-dir", str(tmp_path), "--plot-episodes", "99"]
        )
        == 2
    )


def test_belief_probe_of_a_checkpoint(recorded_dataset, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from lerobot_beac.configuration_beac import BEACConfig
    from lerobot_beac.dataset import VIDEO_BACKEND
    from lerobot_beac.observability import belief_states

    root, _ = recorded_dataset
    meta = LeRobotDataset(REPO_ID, root=root, video_backend=VIDEO_BACKEND).meta
    cfg = BEACConfig(device="cpu", push_to_hub=False)
    policy = make_policy(cfg, ds_meta=meta)
    for saved in (policy, *make_pre_post_processors(cfg, dataset_stats=meta.stats)):
        saved.save_pretrained(tmp_path)
    episodes = belief_states(tmp_path, replay_dataset(root, REPO_ID))
    assert all(ep["belief"].shape == (len(ep["state"]), cfg.belief_dim) for ep in episodes)
    result = probe(episodes, 0)
    assert result.label == "BEAC belief b_t" and all(np.isfinite(result.r2_all))
