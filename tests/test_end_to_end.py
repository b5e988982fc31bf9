"""The whole loop through the real CLIs: beac-record, lerobot-train (and --resume), lerobot-eval."""

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent
ENV = {**os.environ, "MUJOCO_GL": "egl"}


def _run(*cmd, timeout=600):
    done = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, env=ENV, timeout=timeout)
    assert done.returncode == 0, f"{cmd[0]} failed:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    return done.stdout + done.stderr


@pytest.mark.slow
def test_record_train_resume_evaluate(tmp_path):
    data, out = tmp_path / "demos", tmp_path / "train"
    _run(BIN / "beac-record", "--repo-id=local/e2e", f"--root={data}", "--num-episodes=4", "--no-progress")

    common = ["--dataset.repo_id=local/e2e", f"--dataset.root={data}", "--dataset.video_backend=pyav"]
    log = _run(
        BIN / "lerobot-train",
        "--policy.type=beac",
        *common,
        "--policy.push_to_hub=false",
        "--policy.device=cpu",
        "--batch_size=4",
        "--steps=20",
        "--save_freq=10",
        "--log_freq=10",
        "--num_workers=0",
        f"--output_dir={out}",
    )
    assert re.search(
        r"step:20 .*loss_action:[\d.]+ loss_mode:[\d.]+ loss_future:[\d.]+ loss_past:[\d.]+", log
    )
    checkpoint = out / "checkpoints" / "last" / "pretrained_model"
    preprocessor = json.loads((checkpoint / "policy_preprocessor.json").read_text())
    assert preprocessor["steps"][0]["registry_name"] == "beac_episode_windows"
    assert preprocessor["steps"][0]["config"]["root"] == str(data)

    # --resume=true restores the processors (and their dataset) from the checkpoint.
    log = _run(
        BIN / "lerobot-train",
        f"--config_path={checkpoint / 'train_config.json'}",
        "--resume=true",
        "--steps=30",
    )
    assert re.search(r"step:30 .*loss_mode:[\d.]+", log)

    log = _run(
        BIN / "lerobot-eval",
        f"--policy.path={out / 'checkpoints' / 'last' / 'pretrained_model'}",
        "--env.type=invisible_push",
        "--eval.n_episodes=2",
        "--eval.batch_size=2",
        "--policy.device=cpu",
        f"--output_dir={tmp_path / 'eval'}",
    )
    assert re.search(r"'pc_success': [\d.]+, 'n_episodes': 2", log)


@pytest.mark.slow
def test_two_process_cpu_training_writes_a_loadable_checkpoint(tmp_path):
    """LeRobot's route past one machine is Accelerate; on CPUs its processes come from torchrun.

    (`accelerate launch --cpu --num_processes 2` starts one process: on CPU, Accelerate's
    launcher expects mpirun to start the others.)
    """
    import torch

    from lerobot_beac.modeling_beac import BEACPolicy

    data, out = tmp_path / "demos", tmp_path / "train"
    _run(BIN / "beac-record", "--repo-id=local/ddp", f"--root={data}", "--num-episodes=3", "--no-progress")
    env = {**ENV, "ACCELERATE_USE_CPU": "true"}
    cmd = [
        BIN / "torchrun", "--standalone", "--nproc_per_node=2", BIN / "lerobot-train",
        f"--config_path={Path(__file__).resolve().parents[1] / 'configs' / 'ours.json'}",
        "--dataset.repo_id=local/ddp", f"--dataset.root={data}", "--dataset.video_backend=pyav",
        "--batch_size=4", "--steps=6", "--log_freq=3", "--save_freq=6", f"--output_dir={out}",
    ]  # fmt: skip
    log_path = tmp_path / "torchrun.log"
    with open(log_path, "w") as log_file:
        proc = subprocess.Popen(
            [str(c) for c in cmd], stdout=log_file, stderr=subprocess.STDOUT, env=env, start_new_session=True
        )
        # Upstream: lerobot-train never calls destroy_process_group, and a rank sometimes hangs at
        # interpreter exit in ProcessGroupGloo's destructor (pytorch/pytorch#109478), after the
        # checkpoint is written. Give the ranks a minute to exit once training has ended.
        deadline, ended_at = time.time() + 600, None
        while proc.poll() is None and time.time() < deadline:
            if ended_at is None and log_path.read_text().count("End of training"):
                ended_at = time.time()
            if ended_at is not None and time.time() - ended_at > 60:
                os.killpg(proc.pid, signal.SIGKILL)
                break
            time.sleep(0.5)
        else:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    log = log_path.read_text()
    assert "End of training" in log, log[-3000:]
    assert proc.returncode == 0 or ended_at is not None, log[-3000:]
    assert "Effective batch size: 4 x 2 = 8" in log
    policy = BEACPolicy.from_pretrained(out / "checkpoints" / "last" / "pretrained_model")
    assert policy.select_action({"observation.state": torch.zeros(2, 12)}).shape == (2, 3)
