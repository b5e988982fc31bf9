"""The JSON file a benchmark's ``--out`` writes: its figures, with the command and the machine."""

import json
import os
import platform
import sys
from pathlib import Path

import torch


def write_figures(path: Path, benchmark: str, **figures) -> None:
    """Write ``figures`` to ``path`` under the benchmark's name, the command line, the machine,
    its load average over the last 1, 5 and 15 minutes (what else shared the cores) and torch."""
    path.parent.mkdir(parents=True, exist_ok=True)
    record = {
        "benchmark": benchmark,
        "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
        **figures,
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
        "load_average": [round(x, 2) for x in os.getloadavg()],
        "torch": torch.__version__,
    }
    path.write_text(json.dumps(record, indent=2) + "\n")
