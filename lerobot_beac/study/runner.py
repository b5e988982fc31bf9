"""Running a study: every run through the real CLIs, resumable, in parallel, locally or on Slurm.

A run is three commands, each a subprocess with its own log: ``lerobot-train`` (the method's
config file plus the run's overrides), ``lerobot-eval`` on held-out env seeds, and
``beac-offline-metrics`` on held-out demonstrations. Each distinct dataset is recorded once by
``beac-record`` before any run starts, and shared. Nothing trains or evaluates in-process.

Durability. A run writes only inside its own folder ``<work>/runs/<run id>``; its last act is
an atomic ``result.json``, and it counts as done only once its row is appended to
``results.jsonl`` (see `results`). A run found unfinished (killed, even with ``kill -9``, or a
reboot) is deleted and redone from scratch; one with a ``result.json`` but no row (killed
between the two) is collected without rerunning. Subprocesses die with the process that
started them (``PR_SET_PDEATHSIG``), so a killed study leaves nothing training behind. A run
that fails is appended to ``failures.jsonl`` with its exit code and log, and the study goes on;
the next invocation retries it.

Parallelism. ``workers`` runs at a time, each limited to ``cores // workers`` threads (torch,
OpenMP, BLAS) so that they do not oversubscribe the machine. The local launcher is a thread
pool whose threads wait on the subprocesses; ``launcher="submitit"`` submits each run as a
submitit job (Slurm job arrays on a cluster, its local executor elsewhere).
"""

from __future__ import annotations

import ctypes
import fcntl
import importlib.metadata
import json
import logging
import os
import shlex
import shutil
import signal
import subprocess
import sys
import time
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from lerobot_beac.study.results import append_row, read_rows
from lerobot_beac.study.spec import METHODS_DIR, REPO, DatasetSpec, RunSpec, StudySpec

logger = logging.getLogger(__name__)

BIN = Path(sys.executable).parent
CHECKPOINT = Path("train/checkpoints/last/pretrained_model")
LEROBOT_EVAL_DEFAULT_SEED = 1000  # lerobot-eval's --seed default: its episodes use 1000, 1001, ...


class StudyError(RuntimeError):
    """A study that cannot run as asked; the message says why and what to do."""


class RunFailed(RuntimeError):
    def __init__(self, step: str, returncode: int, log: Path):
        super().__init__(f"{step} exited with code {returncode}; see {log}")
        self.step, self.returncode, self.log = step, returncode, log


@dataclass(frozen=True)
class StudyPaths:
    """``out`` holds what is committed (results, report, figures); ``work`` the bulky rest
    (datasets, checkpoints, logs), which several studies may share."""

    out: Path
    work: Path

    @property
    def results(self) -> Path:
        return self.out / "results.jsonl"

    @property
    def failures(self) -> Path:
        return self.out / "failures.jsonl"

    def dataset(self, spec: DatasetSpec) -> Path:
        return self.work / "datasets" / spec.key

    def run_dir(self, run: RunSpec | dict) -> Path:
        """Keyed by the settings' hash, so that studies sharing ``work`` share identical runs
        (``run``: a `RunSpec`, or a results row, which has the same three fields)."""
        method, seed, run_hash = (
            (run["method"], run["seed"], run["run_hash"])
            if isinstance(run, dict)
            else (run.method, run.seed, run.run_hash)
        )
        return self.work / "runs" / f"{method}-seed{seed}-{run_hash}"


# ---------------------------------------------------------------------------- subprocesses
def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    """Linux: the child gets SIGKILL when the thread that started it dies (kill -9 included)."""
    libc = ctypes.CDLL("libc.so.6", use_errno=True)
    libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def thread_env(threads: int) -> dict[str, str]:
    limits = {name: str(threads) for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")}
    return {**os.environ, **limits, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}


def run_logged(cmd: list[str], log: Path, threads: int) -> tuple[int, float]:
    """Run ``cmd`` with its output in ``log`` (headed by the command line); (exit code, seconds)."""
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "w") as f:
        f.write(f"$ {shlex.join(cmd)}\n")
        f.flush()
        t0 = time.perf_counter()
        returncode = subprocess.run(
            cmd,
            stdout=f,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=thread_env(threads),
            cwd=REPO,
            preexec_fn=_die_with_parent if sys.platform == "linux" else None,
        ).returncode
    return returncode, time.perf_counter() - t0


def cli_value(value) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if value is None:
        return "null"
    if isinstance(value, dict | list):
        return json.dumps(value)
    return str(value)


# ---------------------------------------------------------------------------- commands
def record_command(spec: DatasetSpec, root: Path) -> list[str]:
    return [str(BIN / "beac-record"), f"--repo-id=local/{spec.key}", f"--root={root}", *spec.record_args(), "--no-progress"]  # fmt: skip


def fold_command(spec: DatasetSpec, root: Path, source_root: Path) -> list[str]:
    """beac-fold-modes, run as a module of the interpreter running the study (so that it needs no
    console script of its own in an environment installed before it existed)."""
    return [sys.executable, "-m", "lerobot_beac.scripts.fold_modes", f"--src-root={source_root}", f"--src-repo-id=local/{spec.source.key}", f"--root={root}", f"--repo-id=local/{spec.key}", *spec.fold_args()]  # fmt: skip


def dataset_commands(spec: DatasetSpec, paths: StudyPaths) -> list[list[str]]:
    """The commands that make ``spec``'s dataset: beac-record, or (a folded dataset) those of its
    source and beac-fold-modes."""
    root = paths.dataset(spec)
    if spec.source is None:
        return [record_command(spec, root)]
    return [*dataset_commands(spec.source, paths), fold_command(spec, root, paths.dataset(spec.source))]


def train_command(run: RunSpec, data: Path, run_dir: Path) -> list[str]:
    return [
        str(BIN / "lerobot-train"),
        f"--config_path={METHODS_DIR / f'{run.method}.json'}",
        f"--dataset.repo_id=local/{run.dataset.key}",
        f"--dataset.root={data}",
        "--dataset.video_backend=pyav",
        f"--output_dir={run_dir / 'train'}",
        f"--job_name={run.study}-{run.variant}-{run.method}-seed{run.seed}",
        f"--seed={run.seed}",
        f"--steps={run.steps}",
        f"--save_freq={run.steps}",
        f"--log_freq={max(1, run.steps // 10)}",
        f"--batch_size={run.batch_size}",
        *[f"--policy.{name}={cli_value(value)}" for name, value in sorted(run.policy.items())],
    ]


def eval_command(run: RunSpec, run_dir: Path, async_envs: bool = False) -> list[str]:
    """lerobot-eval on the run's held-out env seeds.

    Vectorised envs step in the evaluating process unless ``async_envs``: LeRobot's async envs
    start one process per env, each importing torch and LeRobot (~1.1 GB resident), so two
    workers evaluating 10 envs each would take most of a 24 GB machine, and on a few cores they
    gain little. The episodes and their results are the same either way (seeded envs).
    """
    return [
        str(BIN / "lerobot-eval"),
        f"--policy.path={run_dir / CHECKPOINT}",
        "--env.type=invisible_push",
        f"--env.ft_noise_std={run.eval_noise:g}",
        f"--eval.n_episodes={run.eval.n_episodes}",
        f"--eval.batch_size={run.eval.batch_size}",
        f"--eval.use_async_envs={cli_value(async_envs)}",
        f"--seed={run.eval.seed_start}",
        f"--output_dir={run_dir / 'eval'}",
        *([f"--env.episode_length={run.eval_episode_length}"] if run.eval_episode_length else []),
        *([f"--env.layout={json.dumps(run.dataset.layout)}"] if run.dataset.layout is not None else []),
    ]


def metrics_command(run: RunSpec, heldout: Path, run_dir: Path) -> list[str]:
    return [
        str(BIN / "beac-offline-metrics"),
        f"--policy-path={run_dir / CHECKPOINT}",
        f"--root={heldout}",
        f"--repo-id=local/{run.heldout.key}",
        f"--output={run_dir / 'offline_metrics.json'}",
    ]


# ---------------------------------------------------------------------------- datasets
def record_dataset(spec: DatasetSpec, paths: StudyPaths, threads: int) -> Path:
    """Record ``spec`` once; an unfinished recording (no ``.done`` mark) is redone from scratch.
    A folded dataset is made from its source (recorded first, once) by beac-fold-modes."""
    root = paths.dataset(spec)
    done = root.with_name(root.name + ".done")
    if done.is_file():
        return root
    if spec.source is not None:
        source_root = record_dataset(spec.source, paths, threads)
        command, tool = fold_command(spec, root, source_root), "beac-fold-modes"
    else:
        command, tool = record_command(spec, root), "beac-record"
    if root.exists():
        logger.info("Re-making the unfinished dataset %s", root)
        shutil.rmtree(root)
    log = root.with_name(root.name + ".log")
    returncode, _ = run_logged(command, log, threads)
    if returncode != 0:
        raise StudyError(f"{tool} failed (exit code {returncode}) for {spec}; see {log}")
    done.write_text(shlex.join(command) + "\n")
    return root


def used_seeds(spec: DatasetSpec, paths: StudyPaths) -> set[int]:
    """Every env seed a recording used: its episodes' and its failed attempts'."""
    from lerobot_beac.recording import read_recording

    info, _ = read_recording(paths.dataset(spec), f"local/{spec.key}")
    return {ep["seed"] for ep in info.episodes} | set(info.failed_seeds)


def check_eval_seeds(run: RunSpec, paths: StudyPaths) -> None:
    """Evaluation episodes must be unseen: no demonstration seed, no lerobot-eval default seed."""
    evaluated = set(range(run.eval.seed_start, run.eval.seed_start + run.eval.n_episodes))
    default = set(range(LEROBOT_EVAL_DEFAULT_SEED, LEROBOT_EVAL_DEFAULT_SEED + run.eval.n_episodes))
    for what, seeds in [
        ("the training demonstrations", used_seeds(run.dataset, paths)),
        ("the held-out demonstrations", used_seeds(run.heldout, paths)),
        ("lerobot-eval's default seeds", default),
    ]:
        shared = evaluated & seeds
        if shared:
            raise StudyError(
                f"{run.run_id}: evaluation seeds {min(shared)}..{max(shared)} overlap {what}; "
                "move eval.seed_start in the study file."
            )


# ---------------------------------------------------------------------------- one run
def execute_run(run: RunSpec, paths: StudyPaths, threads: int, async_envs: bool = False) -> dict:
    """Train, evaluate and measure one run from scratch; returns (and saves) its result row.

    Raises:
        RunFailed: a command exited non-zero (its step, exit code and log).
    """
    run_dir = paths.run_dir(run)
    if run_dir.exists():
        shutil.rmtree(run_dir)  # an unfinished attempt: never counted half-done
    run_dir.mkdir(parents=True)
    data, heldout = paths.dataset(run.dataset), paths.dataset(run.heldout)
    commands = {
        "record": " && ".join(map(shlex.join, dataset_commands(run.dataset, paths))),
        "record_heldout": " && ".join(map(shlex.join, dataset_commands(run.heldout, paths))),
    }
    seconds = {}
    for step, cmd in [
        ("train", train_command(run, data, run_dir)),
        ("eval", eval_command(run, run_dir, async_envs)),
        ("offline_metrics", metrics_command(run, heldout, run_dir)),
    ]:
        commands[step] = shlex.join(cmd)
        log = run_dir / f"{step}.log"
        returncode, seconds[step] = run_logged(cmd, log, threads)
        if returncode != 0:
            raise RunFailed(step, returncode, log)

    row = result_row(run, run_dir, commands, seconds)
    tmp = run_dir / "result.json.tmp"
    tmp.write_text(json.dumps(row, indent=2, sort_keys=True))
    os.replace(tmp, run_dir / "result.json")
    return row


def result_row(run: RunSpec, run_dir: Path, commands: dict, seconds: dict) -> dict:
    eval_info = json.loads((run_dir / "eval" / "eval_info.json").read_text())
    successes = [bool(s) for task in eval_info["per_task"] for s in task["metrics"]["successes"]]
    metrics = json.loads((run_dir / "offline_metrics.json").read_text())
    return {
        **_labels(run),
        "method": run.method,
        "seed": run.seed,
        "run_hash": run.run_hash,
        "k": run.setting("k"),
        "train_window": run.setting("train_window"),
        "policy_overrides": run.policy,
        "dataset_key": run.dataset.key,
        "heldout_key": run.heldout.key,
        "task": run.dataset.variant_settings,
        "num_demos": run.dataset.num_demos,
        "ft_noise_std": run.dataset.ft_noise_std,
        "eval_ft_noise_std": run.eval_noise,
        "steps": run.steps,
        "batch_size": run.batch_size,
        "pc_success": 100.0 * sum(successes) / len(successes),
        "n_episodes": len(successes),
        "successes": [int(s) for s in successes],
        "eval_seed_start": run.eval.seed_start,
        "demo_seed_start": run.dataset.seed,
        "heldout_seed_start": run.heldout.seed,
        "heldout_episodes": metrics["episodes"],
        "mode_accuracy": metrics["mode_accuracy"],
        "action_loss": metrics["action_mse_task"],
        "action_loss_all": metrics["action_mse_all"],
        "train_seconds": round(seconds["train"], 1),
        "eval_seconds": round(seconds["eval"], 1),
        "commands": commands,
        "versions": versions(),
        "finished_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def versions() -> dict:
    found = {name: importlib.metadata.version(name) for name in ("lerobot", "torch", "mujoco")}
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True, check=True
        ).stdout.strip()
        # Uncommitted changes to what computes a result; the studies' own outputs (results.jsonl
        # grows while a study runs) do not count, or every row would say dirty.
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", ".", ":(exclude)docs/study"],
            cwd=REPO,
            capture_output=True,
            text=True,
        ).stdout.strip()
        found["lerobot_policy_beac"] = commit + ("-dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        found["lerobot_policy_beac"] = importlib.metadata.version("lerobot_policy_beac")
    return found


def collected_result(run: RunSpec, paths: StudyPaths, committed: dict[str, dict]) -> dict | None:
    """A result already saved for these settings: this run's, killed between saving it and
    appending its row; the same training done for another study sharing ``work``; or a row of
    another study's committed results next to ``out`` (``docs/study/paper/results.jsonl`` for
    ``--out docs/study/encoders``), so that a clean clone does not retrain what is committed.
    It is labelled as this run; ``computed_for`` says which run it was computed for.
    ``committed``: `committed_rows` (read once per study, not once per run)."""
    path = paths.run_dir(run) / "result.json"
    row = json.loads(path.read_text()) if path.is_file() else None
    if row is None or row.get("run_hash") != run.run_hash:
        row = committed.get(run.run_hash)
    if row is None:
        return None
    computed_for = row.get("computed_for") or f"{row['study']}/{row['run_id']}"
    return {**row, **_labels(run), "computed_for": computed_for}


def committed_rows(paths: StudyPaths) -> dict[str, dict]:
    """Run hash -> the first finished row with it in the results of the studies beside ``paths.out``."""
    found = {}
    for results in sorted(paths.out.resolve().parent.glob("*/results.jsonl")):
        if results.parent != paths.out.resolve():
            for row in read_rows(results):
                if "pc_success" in row:
                    found.setdefault(row["run_hash"], row)
    return found


def _labels(run: RunSpec) -> dict:
    return {
        "study": run.study,
        "variant": run.variant,
        "axis": run.axis,
        "value": run.value,
        "run_id": run.run_id,
    }


# ---------------------------------------------------------------------------- the study
@dataclass(frozen=True)
class Launch:
    """How runs are executed (none of it changes a result, so none of it is in a run's hash).

    Attributes:
        workers: runs at a time; each gets cores // workers threads.
        launcher: "local" (a thread pool on this machine) or "submitit".
        cluster: with submitit: "slurm", "local", "debug", or None (Slurm if available).
        timeout_min: with submitit: the time limit of each job.
        async_envs: lerobot-eval with one process per env (see `eval_command`).
    """

    workers: int = 1
    launcher: str = "local"
    cluster: str | None = None
    timeout_min: int = 120
    async_envs: bool = False

    def __post_init__(self):
        if self.workers < 1:
            raise StudyError(f"--workers must be >= 1, got {self.workers}.")
        if self.launcher not in ("local", "submitit"):
            raise StudyError(f"--launcher must be 'local' or 'submitit', got {self.launcher!r}.")

    @property
    def threads(self) -> int:
        return max(1, (os.cpu_count() or 1) // self.workers)


@dataclass
class StudySummary:
    study: str
    total: int
    already_done: int
    finished: int
    failed: int
    seconds: float
    paths: StudyPaths

    def __str__(self) -> str:
        minutes, secs = divmod(int(self.seconds), 60)
        return (
            f"Study {self.study!r}: {self.total} runs; {self.finished} finished now, {self.already_done} already "
            f"done, {self.failed} failed; {minutes} min {secs} s. Results: {self.paths.results}"
            + (f"; failures: {self.paths.failures}" if self.failed else "")
        )


def pending_runs(spec: StudySpec, paths: StudyPaths) -> tuple[list[RunSpec], int]:
    done = {(row["run_id"], row["run_hash"]) for row in read_rows(paths.results)}
    runs = spec.runs()
    todo = [run for run in runs if (run.run_id, run.run_hash) not in done]
    return todo, len(runs) - len(todo)


def run_study(
    spec: StudySpec, paths: StudyPaths, launch: Launch = Launch(), progress: bool = True
) -> StudySummary:
    paths.out.mkdir(parents=True, exist_ok=True)
    paths.work.mkdir(parents=True, exist_ok=True)
    with open(paths.work / ".study.lock", "w") as lock:  # one study at a time per work folder
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise StudyError(
                f"Another beac-study is running on {paths.work}; wait for it or stop it."
            ) from None
        return _run_study(spec, paths, launch, progress)


def _run_study(spec: StudySpec, paths: StudyPaths, launch: Launch, progress: bool) -> StudySummary:
    t0 = time.perf_counter()
    (paths.out / "study.json").write_text(json.dumps(spec.source, indent=2) + "\n")
    todo, already = pending_runs(spec, paths)
    collected, committed = [], committed_rows(paths)
    for run in todo:
        row = collected_result(run, paths, committed)
        if row is not None:
            append_row(paths.results, row)
            collected.append(run)
    todo = [run for run in todo if run not in collected]
    if collected:
        logger.info(
            "%d runs reused from results already computed for the same settings (their rows say "
            "which run in 'computed_for').",
            len(collected),
        )
    total = len(todo) + already + len(collected)

    needed = {run.dataset for run in todo} | {run.heldout for run in todo}
    for dataset in sorted(needed, key=lambda d: d.key):
        record_dataset(dataset, paths, threads=os.cpu_count() or 1)
    for run in todo:
        check_eval_seeds(run, paths)

    # Variants with the same settings (the base point of several sensitivity axes) train once.
    sharing: dict[str, list[RunSpec]] = {}
    for run in todo:
        sharing.setdefault(run.run_hash, []).append(run)
    finished = failed = 0
    bar = tqdm(
        total=total,
        initial=already + len(collected),
        desc=f"Study {spec.name}",
        unit="run",
        disable=not progress,
    )
    try:
        # Seed by seed across variants: a study stopped early has every variant at the same seeds.
        distinct = sorted((runs[0] for runs in sharing.values()), key=lambda run: spec.seeds.index(run.seed))
        for run, outcome in _launch(distinct, paths, launch):
            for same in sharing[run.run_hash]:
                if isinstance(outcome, dict):
                    append_row(paths.results, {**outcome, **_labels(same)})
                    finished += 1
                    bar.set_postfix_str(f"{same.run_id}: {outcome['pc_success']:.0f}%")
                else:
                    failed += 1
                    append_row(paths.failures, failure_row(same, outcome))
                    logger.error("%s failed: %s", same.run_id, outcome)
                bar.update(1)
    finally:
        bar.close()
    return StudySummary(
        spec.name, total, already + len(collected), finished, failed, time.perf_counter() - t0, paths
    )


def failure_row(run: RunSpec, error: BaseException) -> dict:
    row = {
        "run_id": run.run_id,
        "run_hash": run.run_hash,
        "error": str(error),
        "failed_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    if isinstance(error, RunFailed):
        row.update(step=error.step, returncode=error.returncode, log=str(error.log))
    return row


def _launch(todo: list[RunSpec], paths: StudyPaths, launch: Launch):
    """Yield (run, result row or the exception) as runs finish, ``launch.workers`` at a time."""
    if launch.launcher == "submitit":
        yield from _launch_submitit(todo, paths, launch)
        return
    with ThreadPoolExecutor(max_workers=launch.workers) as pool:
        futures: dict[Future, RunSpec] = {
            pool.submit(execute_run, run, paths, launch.threads, launch.async_envs): run for run in todo
        }
        pending = set(futures)
        try:
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    error = future.exception()
                    yield futures[future], future.result() if error is None else error
        finally:
            for future in pending:
                future.cancel()


def _launch_submitit(todo: list[RunSpec], paths: StudyPaths, launch: Launch):
    """Each run a submitit job: one Slurm job array (``workers`` at a time) on a cluster; on the
    local executor, a sliding window of ``workers`` jobs."""
    import submitit

    executor = submitit.AutoExecutor(folder=paths.work / "submitit", cluster=launch.cluster)
    executor.update_parameters(
        timeout_min=launch.timeout_min,
        cpus_per_task=launch.threads,
        name="beac-study",
        slurm_array_parallelism=launch.workers,
    )
    args = (paths, launch.threads, launch.async_envs)
    if executor.cluster == "slurm":
        with executor.batch():
            jobs = [executor.submit(execute_run, run, *args) for run in todo]
        queue, running = [], dict(zip(jobs, todo, strict=True))
    else:
        queue, running = list(todo), {}
    while queue or running:
        while queue and len(running) < launch.workers:
            run = queue.pop(0)
            running[executor.submit(execute_run, run, *args)] = run
        for job in [job for job in running if job.done()]:
            run = running.pop(job)
            yield run, _job_outcome(job)
        time.sleep(1.0)


def _job_outcome(job):
    import submitit

    try:
        return job.result()
    except submitit.core.utils.FailedJobError as err:
        return RuntimeError(f"submitit job {job.job_id} failed: {str(err).splitlines()[0]}")


def describe(spec: StudySpec, paths: StudyPaths) -> str:
    todo, already = pending_runs(spec, paths)
    committed = committed_rows(paths)
    reused = sum(collected_result(run, paths, committed) is not None for run in todo)
    datasets = {run.dataset.key for run in spec.runs()} | {run.heldout.key for run in spec.runs()}
    return (
        f"Study {spec.name!r}: {len(spec.runs())} runs ({already} done, {reused} reused from "
        f"results already computed, {len(todo) - reused} to run), "
        f"{len(datasets)} datasets; out {paths.out}, work {paths.work}"
    )
