"""beac-study: study files, results.jsonl, and the quick study through the real CLIs."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from lerobot_beac.study.results import append_row, read_rows
from lerobot_beac.study.spec import StudySpec, StudySpecError

REPO = Path(__file__).resolve().parents[1]
STUDIES = REPO / "configs" / "studies"
BIN = Path(sys.executable).parent
REQUIRED_FIELDS = {
    "study", "method", "seed", "k", "num_demos", "ft_noise_std", "train_window", "steps", "pc_success",
    "n_episodes", "eval_seed_start", "demo_seed_start", "mode_accuracy", "action_loss", "train_seconds",
    "commands", "versions",
}  # fmt: skip


def spec(**changes) -> StudySpec:
    raw = {"name": "t", "methods": ["ours", "bc"], "seeds": [1, 2], **changes}
    return StudySpec.from_dict(raw)


@pytest.mark.parametrize("name", sorted(p.stem for p in STUDIES.glob("*.json")))
def test_every_committed_study_file_resolves(name):
    study = StudySpec.load(STUDIES / f"{name}.json")
    runs = study.runs()
    assert len({r.run_id for r in runs}) == len(runs)


def test_runs_are_methods_by_seeds_by_variants_with_overrides():
    study = spec(
        train={"steps": 100, "policy": {"k": 5}},
        variants=[
            {"name": "a"},
            {
                "name": "b",
                "methods": ["ours"],
                "train": {"policy": {"k": 3}},
                "dataset": {"ft_noise_std": 1.0},
            },
        ],
    )
    runs = study.runs()
    assert [r.run_id for r in runs] == [
        "a/ours/seed1", "a/ours/seed2", "a/bc/seed1", "a/bc/seed2", "b/ours/seed1", "b/ours/seed2",
    ]  # fmt: skip
    b = runs[-1]
    assert b.setting("k") == 3 and b.steps == 100 and b.dataset.ft_noise_std == 1.0
    assert b.heldout.ft_noise_std == 1.0  # held-out demonstrations come from the same sensor
    assert runs[0].setting("k") == 5 and runs[0].batch_size == 16  # the method file's batch size
    assert b.eval_noise == 1.0  # evaluated with the sensor it was trained on, unless told otherwise


def test_the_modes_study_records_once_folds_and_gives_each_policy_its_modes(tmp_path):
    from lerobot_beac.study import runner

    study = StudySpec.load(Path(__file__).parents[1] / "configs" / "studies" / "modes.json")
    runs = {run.variant: run for run in study.runs() if run.seed == 1}
    three, as_task, as_sweep = (
        runs["three_modes"],
        runs["binary_probe_as_task"],
        runs["binary_probe_as_sweep"],
    )
    assert three.setting("extra_exploration") == [{"type": "probe"}]  # the policy explores as the data did
    assert as_task.setting("extra_exploration") is None and as_sweep.setting("extra_exploration") is None
    # One recording of the demonstrations; the binary datasets are folded from it (held-out ones alike).
    assert as_task.dataset.source == three.dataset and as_task.heldout.source == three.heldout
    assert len({three.dataset.key, as_task.dataset.key, as_sweep.dataset.key}) == 3
    paths = runner.StudyPaths(out=tmp_path / "out", work=tmp_path / "work")
    record, fold = runner.dataset_commands(as_task.dataset, paths)
    assert (
        record == runner.record_command(three.dataset, paths.dataset(three.dataset))
        and "--probe={}" in record
    )
    assert fold[1:3] == ["-m", "lerobot_beac.scripts.fold_modes"] and "--fold=probe=task" in fold
    assert f"--root={paths.dataset(as_task.dataset)}" in fold
    assert f"--src-root={paths.dataset(three.dataset)}" in fold
    # Datasets without the new settings keep their hashes (and so their finished runs).
    assert spec(methods=["ours"], seeds=[1]).runs()[0].dataset.key == "demos100_seed0_noise0"
    with pytest.raises(StudySpecError, match="'fold' needs"):
        spec(methods=["ours"], seeds=[1], dataset={"fold": {"probe": "task"}})


def test_a_task_variant_reaches_the_recordings_the_policy_and_the_evaluation(tmp_path):
    from gym_invisible_push import WIDE_REGION
    from lerobot_beac.study import runner

    (run,) = spec(methods=["ours"], seeds=[1], dataset=WIDE_REGION).runs()
    default = spec(methods=["ours"], seeds=[1]).runs()[0]
    assert run.heldout.layout == WIDE_REGION["layout"] and run.heldout.seed == 100000
    assert run.dataset.key != default.dataset.key and run.heldout.key != default.heldout.key
    assert default.dataset.key == "demos100_seed0_noise0"  # default datasets keep their folders
    assert run.setting("exploration") == WIDE_REGION["exploration"]  # the policy sweeps as the data did
    record = runner.record_command(run.dataset, tmp_path)
    assert f"--max-episode-steps={WIDE_REGION['max_episode_steps']}" in record
    assert any(
        a.startswith("--layout=") and json.loads(a.split("=", 1)[1]) == WIDE_REGION["layout"] for a in record
    )
    evaluate = runner.eval_command(run, tmp_path)
    assert f"--env.episode_length={WIDE_REGION['max_episode_steps']}" in evaluate
    assert f"--env.layout={json.dumps(WIDE_REGION['layout'])}" in evaluate
    assert not any(a.startswith("--env.layout") for a in runner.eval_command(default, tmp_path))


def test_run_hash_is_the_settings_and_only_them():
    one, other = spec().runs()[0], spec(name="other").runs()[0]
    assert one.run_hash == other.run_hash  # another study, same settings: the same training
    assert spec(train={"steps": 7}).runs()[0].run_hash != one.run_hash
    assert spec(eval={"n_episodes": 3}).runs()[0].run_hash != one.run_hash
    assert spec(train={"policy": {"k": 10}}).runs()[0].run_hash == one.run_hash  # the method file's k


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"methods": ["nope"]}, "unknown method 'nope'"),
        ({"trian": {}}, "unknown keys \\['trian'\\]"),
        ({"eval": {"episodes": 3}}, "eval: unknown keys"),
        ({"variants": [{"name": "a"}, {"name": "a"}]}, "unique 'name'"),
        ({"seeds": []}, "must not be empty"),
        ({"dataset": {"num_demos": 0}}, "num_demos must be >= 1"),
    ],
)
def test_study_file_errors_name_the_problem(changes, message):
    with pytest.raises(StudySpecError, match=message):
        spec(**changes)


def test_results_survive_a_kill_in_the_middle_of_an_append(tmp_path):
    results = tmp_path / "results.jsonl"
    append_row(results, {"run_id": "a", "x": 1})
    with open(results, "a") as f:
        f.write('{"run_id": "b", "x"')  # what a kill -9 during a write leaves
    assert [r["run_id"] for r in read_rows(results)] == ["a"]
    append_row(results, {"run_id": "c", "x": 3})
    assert [r["run_id"] for r in read_rows(results)] == ["a", "c"]


def _study(*args, timeout=600):
    done = subprocess.run(
        [str(BIN / "beac-study"), *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, "MUJOCO_GL": "egl"},
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return done.stderr


def _wait_for(predicate, timeout=300):
    deadline = time.time() + timeout
    while time.time() < deadline and not predicate():
        time.sleep(0.5)


@pytest.mark.slow
def test_quick_study_through_the_real_clis(tmp_path):
    """The quick study end to end: killed hard in its first training, resumed through submitit's
    local executor, reported, figured, and skipped when run again."""
    out, work = tmp_path / "quick", tmp_path / "work"
    args = ["run", STUDIES / "quick.json", f"--out={out}", f"--work={work}", "--no-progress"]

    # kill -9 the study in its first lerobot-train: its subprocesses die with it, nothing counts.
    proc = subprocess.Popen(
        [str(BIN / "beac-study"), *map(str, args)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env={**os.environ, "MUJOCO_GL": "egl"},
    )
    _wait_for(lambda: "Creating optimizer" in "".join(p.read_text() for p in work.glob("runs/*/train.log")))
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    _wait_for(lambda: not _trainers(work), timeout=10)
    assert not _trainers(work), "a lerobot-train outlived the killed study"
    assert not (out / "results.jsonl").exists()

    log = _study(*args, "--launcher=submitit", "--cluster=local", "--workers=2")
    assert "2 finished now, 0 already done, 0 failed" in log
    rows = read_rows(out / "results.jsonl")
    assert sorted(r["method"] for r in rows) == ["bc", "ours"]
    for row in rows:
        assert set(row) >= REQUIRED_FIELDS
        assert row["n_episodes"] == 2 and len(row["successes"]) == 2
        assert row["eval_seed_start"] == 200000 and row["demo_seed_start"] == 0
        assert set(row["commands"]) == {"record", "record_heldout", "train", "eval", "offline_metrics"}
        assert row["commands"]["train"].startswith(str(BIN / "lerobot-train"))
    assert next(r for r in rows if r["method"] == "bc")["mode_accuracy"] is None
    for run_dir in work.glob("runs/*"):  # the killed run was redone from scratch: one clean training
        assert (run_dir / "train.log").read_text().count("End of training") == 1
    report = (out / "report.md").read_text()
    assert "| Ours | 1 |" in report and "| BC | 1 |" in report
    figure = out / "figures" / "success_base.png"
    assert figure.stat().st_size > 1000

    # The paper's figures from the checkpoints: trajectories, mode over time, t-SNE of b_t.
    _study("figures", out, f"--work={work}")
    for name in ("trajectories", "mode_over_time", "tsne"):
        assert (out / "figures" / f"{name}.png").stat().st_size > 1000

    # A second run skips what is done; the report is rebuilt byte for byte from results.jsonl.
    before = figure.read_bytes(), report
    log = _study(*args)
    assert "0 finished now, 2 already done, 0 failed" in log
    _study("report", out)
    assert (figure.read_bytes(), (out / "report.md").read_text()) == before
    assert len(read_rows(out / "results.jsonl")) == 2


def _trainers(work: Path) -> str:
    return subprocess.run(
        ["pgrep", "-f", f"output_dir={work}"], capture_output=True, text=True
    ).stdout.strip()


def test_runs_with_the_same_settings_train_once_and_failures_are_retried(tmp_path, monkeypatch):
    """The bookkeeping of run_study, with the CLIs replaced by a stand-in that records its calls."""
    from lerobot_beac.study import runner

    calls, bc_attempts = [], []

    def fake_execute(run, paths, threads, async_envs=False):
        calls.append(run.run_id)
        if run.method == "bc":
            bc_attempts.append(run.run_id)
            if len(bc_attempts) == 1:  # the first bc training fails
                raise runner.RunFailed("train", 1, tmp_path / "train.log")
        return {"run_id": run.run_id, "run_hash": run.run_hash, "pc_success": 50.0, "method": run.method}

    monkeypatch.setattr(runner, "execute_run", fake_execute)
    monkeypatch.setattr(runner, "record_dataset", lambda *a, **k: None)
    monkeypatch.setattr(runner, "check_eval_seeds", lambda *a, **k: None)
    study = spec(seeds=[1], variants=[{"name": "a"}, {"name": "b"}, {"name": "c", "train": {"steps": 5}}])
    paths = runner.StudyPaths(out=tmp_path / "out", work=tmp_path / "work")

    summary = runner.run_study(study, paths, progress=False)
    assert sorted(calls) == ["a/bc/seed1", "a/ours/seed1", "c/bc/seed1", "c/ours/seed1"]  # b is a's settings
    assert (summary.finished, summary.failed) == (4, 2)  # a/bc failed, and b/bc with it
    assert sorted(r["run_id"] for r in read_rows(paths.results)) == [
        "a/ours/seed1", "b/ours/seed1", "c/bc/seed1", "c/ours/seed1",
    ]  # fmt: skip
    failures = read_rows(paths.failures)
    assert sorted(r["run_id"] for r in failures) == ["a/bc/seed1", "b/bc/seed1"]
    assert failures[0]["step"] == "train" and failures[0]["returncode"] == 1

    calls.clear()
    summary = runner.run_study(study, paths, progress=False)
    assert calls == ["a/bc/seed1"]  # only the failed settings are retried
    assert (summary.finished, summary.already_done, summary.failed) == (2, 4, 0)
    assert len(read_rows(paths.results)) == 6


def test_a_run_committed_by_a_study_beside_out_is_reused_not_retrained(tmp_path, monkeypatch):
    """A clean clone has no work folder: a run with the same settings in another study's committed
    results.jsonl (docs/study/paper for --out docs/study/encoders) is taken from there."""
    from lerobot_beac.study import runner

    calls = []

    def fake_execute(run, paths, threads, async_envs=False):
        calls.append(run.run_id)
        return {"run_id": run.run_id, "run_hash": run.run_hash, "pc_success": 50.0, "method": run.method}

    monkeypatch.setattr(runner, "execute_run", fake_execute)
    monkeypatch.setattr(runner, "record_dataset", lambda *a, **k: None)
    monkeypatch.setattr(runner, "check_eval_seeds", lambda *a, **k: None)
    first = spec(name="first", methods=["ours"], seeds=[1, 2])
    runner.run_study(
        first, runner.StudyPaths(tmp_path / "docs" / "first", tmp_path / "work1"), progress=False
    )
    second = spec(
        name="second",
        methods=["ours"],
        seeds=[1, 2],
        variants=[{"name": "same"}, {"name": "k3", "train": {"policy": {"k": 3}}}],
    )
    calls.clear()
    paths = runner.StudyPaths(tmp_path / "docs" / "second", tmp_path / "work2")
    summary = runner.run_study(second, paths, progress=False)

    assert sorted(calls) == ["k3/ours/seed1", "k3/ours/seed2"]  # only the new settings train
    assert (summary.already_done, summary.finished) == (2, 2)
    reused = {r["run_id"]: r for r in read_rows(paths.results)}
    assert reused["same/ours/seed1"]["computed_for"] == "first/base/ours/seed1"
    assert reused["same/ours/seed1"]["study"] == "second"


@pytest.mark.parametrize("name", ["paper", "normalization", "k_ablation"])
def test_committed_results_still_match_their_study_files(name):
    """A change to how runs are identified must not orphan the committed results (a rerun of the
    study would then train everything again)."""
    from lerobot_beac.study.runner import StudyPaths, pending_runs

    paths = StudyPaths(out=REPO / "docs" / "study" / name, work=REPO / "outputs" / "unused")
    todo, done = pending_runs(StudySpec.load(STUDIES / f"{name}.json"), paths)
    assert todo == [] and done > 0


def test_report_shows_the_papers_columns_that_the_study_file_gives(tmp_path):
    """A paper column per figure the study file gives for the methods (Table 3: success, mode
    accuracy, action loss; Table 4: success and training time), and none for the others. The
    report is built from results.jsonl and study.json alone, byte for byte the same twice."""
    from lerobot_beac.study.report import write_report

    rows = [
        r for r in read_rows(REPO / "docs" / "study" / "paper" / "results.jsonl") if r["method"] == "ours"
    ]
    for row in rows:
        append_row(tmp_path / "results.jsonl", row)
    study = {"name": "t", "methods": ["ours"], "paper": {"base": {"ours": {"success": [88, 7.5]}}}}
    (tmp_path / "study.json").write_text(json.dumps(study))
    table = write_report(tmp_path).read_text()
    assert "| train s | paper: success % |\n" in table and "| 88 ± 7.5 |\n" in table
    assert "paper: mode acc." not in table and "paper: train s" not in table

    study["paper"]["base"]["ours"].update(train_seconds=2877, mode_accuracy=[97.4, 2.69])
    (tmp_path / "study.json").write_text(json.dumps(study))
    first = write_report(tmp_path).read_text()
    assert "| paper: success % | paper: mode acc. % | paper: train s |\n" in first
    assert "| 88 ± 7.5 | 97.40 ± 2.69 | 2877 |\n" in first
    assert write_report(tmp_path).read_text() == first


def test_report_tabulates_each_axis_with_the_papers_figures(tmp_path):
    """One table per axis: methods by axis values, as Table 4 (here from two fake k values)."""
    from lerobot_beac.study.report import write_report

    rows = [
        r for r in read_rows(REPO / "docs" / "study" / "paper" / "results.jsonl") if r["method"] == "ours"
    ]
    for i, row in enumerate(rows):
        k = 3 if i < 2 else 10
        append_row(
            tmp_path / "results.jsonl",
            {**row, "variant": f"k={k}", "axis": "k", "value": k, "run_id": str(i)},
        )
    study = {
        "name": "t",
        "methods": ["ours"],
        "variants": [{"name": "k=3"}, {"name": "k=10"}],
        "paper": {"k=10": {"ours": {"success": [88, 7.5]}}},
    }
    (tmp_path / "study.json").write_text(json.dumps(study))
    report = write_report(tmp_path).read_text()
    k3 = [r["pc_success"] for r in rows[:2]]
    k10 = [r["pc_success"] for r in rows[2:]]
    assert "Success % (mean ± std over seeds; the paper's in parentheses):" in report
    assert "| method | 3 | 10 |\n" in report
    assert (
        f"| Ours | {np.mean(k3):.1f} ± {np.std(k3):.1f} | {np.mean(k10):.1f} ± {np.std(k10):.1f} (88 ± 7.5) |\n"
        in report
    )


def test_versions_are_dirty_for_changed_code_but_not_for_the_studys_own_results(tmp_path, monkeypatch):
    from lerobot_beac.study import runner

    def git(*args):
        subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True)

    (tmp_path / "docs" / "study" / "s").mkdir(parents=True)
    (tmp_path / "docs" / "study" / "s" / "results.jsonl").write_text("")
    (tmp_path / "code.py").write_text("")
    git("init", "-q")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "init")
    monkeypatch.setattr(runner, "REPO", tmp_path)
    (tmp_path / "docs" / "study" / "s" / "results.jsonl").write_text("{}\n")  # a study appending a row
    assert not runner.versions()["lerobot_policy_beac"].endswith("-dirty")
    (tmp_path / "code.py").write_text("changed = True\n")
    assert runner.versions()["lerobot_policy_beac"].endswith("-dirty")
