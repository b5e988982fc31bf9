"""`results.jsonl`: one JSON object per finished run, appended as runs finish.

An append is the moment a run counts as done: the row is written in one `write`, flushed and
fsynced under an exclusive lock, so parallel workers never interleave rows. A process killed in
the middle of an append leaves at most a partial last line without its newline; readers skip
it, and the next append first cuts it off, so it can never merge with a real row.
"""

from __future__ import annotations

import fcntl
import json
import logging
import os
from contextlib import contextmanager
from pathlib import Path

logger = logging.getLogger(__name__)


@contextmanager
def locked(path: Path):
    """An exclusive advisory lock on ``path``.lock for the duration of the block."""
    with open(path.with_name(path.name + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def read_rows(path: Path) -> list[dict]:
    """Every complete row of a results file (an unfinished last line is skipped)."""
    if not path.is_file():
        return []
    rows = []
    for number, line in enumerate(path.read_text().splitlines(keepends=True), start=1):
        if not line.endswith("\n"):
            logger.warning(
                "%s: ignoring the unfinished last line %d (a run killed while writing).", path, number
            )
            break
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            logger.warning("%s: ignoring line %d, which is not valid JSON.", path, number)
    return rows


def append_row(path: Path, row: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    line = json.dumps(row, sort_keys=True) + "\n"
    with locked(path), open(path, "a+b") as f:
        _drop_unfinished_tail(f)
        f.write(line.encode())
        f.flush()
        os.fsync(f.fileno())


def _drop_unfinished_tail(f) -> None:
    size = f.seek(0, os.SEEK_END)
    if size == 0:
        return
    f.seek(size - 1)
    if f.read(1) == b"\n":
        return
    f.seek(0)
    keep = f.read().rfind(b"\n") + 1
    logger.warning("Dropping an unfinished results line (%d bytes) left by a killed run.", size - keep)
    f.truncate(keep)
    f.seek(0, os.SEEK_END)


def latest_by_run(rows: list[dict]) -> dict[str, dict]:
    """The last row of each run id: a rerun (after the study file changed) supersedes older rows."""
    latest = {}
    for row in rows:
        latest[row["run_id"]] = row
    return latest
