"""Where the experiments write what they measured: ``experiments/results/NAME.json``.

Each file records the command that made it, the commit, the date, the machine and the
numbers, so every figure the README quotes can be traced and checked.
"""

from __future__ import annotations

import json
import os
import platform
import shlex
import subprocess
import sys
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def provenance() -> dict:
    """The command line, commit, UTC time and machine of this run."""
    try:
        git = ["git", "-C", str(Path(__file__).parent)]
        commit = subprocess.run([*git, "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                timeout=10).stdout.strip()
        dirty = subprocess.run([*git, "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                               text=True, timeout=10).stdout.strip()
        commit += "+uncommitted changes" if dirty else ""
    except (OSError, subprocess.SubprocessError):
        commit = ""
    script = os.path.relpath(sys.argv[0], Path(__file__).resolve().parent.parent)
    return {"command": " ".join(["python", shlex.quote(script), *map(shlex.quote, sys.argv[1:])]),
            "commit": commit, "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "machine": f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"}


def save(path, results: dict) -> Path:
    """Write ``{"provenance": ..., "results": results}`` as JSON to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"provenance": provenance(), "results": results}, indent=1) + "\n")
    print(f"wrote {path}")
    return path


def load_results(path) -> dict:
    """The ``results`` of a file :func:`save` wrote; SystemExit with one line when it cannot be read."""
    try:
        return json.loads(Path(path).read_text())["results"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise SystemExit(f"error: cannot read {path}: {exc}") from None
