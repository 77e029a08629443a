"""A benchmark's figures as a result file: ``docs/results/NAME.json``.

Every ``bench_*.py`` prints its figures and then hands them to :func:`write_result`, which
writes them with what reproduces and qualifies them: the command line, the git commit (and
whether the tree had uncommitted changes), the UTC date, and the machine (CPU, cores,
Python, platform, and the load average when this module was imported, i.e. when the
benchmark started, and when the result was written: the machine may be shared).
``benchmarks/render_docs.py`` renders the tables in ``docs/*.md`` from these files; a
figure in the docs is never typed by hand.

``figures`` is JSON: scalars (a number, a string, a bool or null) keyed by name, and tables
as lists of rows, each row a mapping from column to scalar (the first row's keys, in order,
are the columns). ``targets`` maps a scalar's name to its target as text ("under 1 s"),
rendered next to it.
"""

from __future__ import annotations

import json
import math
import os
import platform
import shlex
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "docs" / "results"

_START_LOAD = os.getloadavg()
_START = time.monotonic()


def _git(*args: str) -> str:
    try:
        out = subprocess.run(
            ["git", *args], cwd=REPO, capture_output=True, text=True, check=True, timeout=30
        )
    except (OSError, subprocess.SubprocessError):
        return ""
    return out.stdout.strip()


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text(encoding="utf-8").splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _rel(path: str) -> str:
    """``path`` relative to the repository when it lies inside it."""
    p = Path(path)
    if p.is_absolute() and p.is_relative_to(REPO):
        return str(p.relative_to(REPO))
    return path


def command_line(argv: Sequence[str] | None = None) -> str:
    """The command that reproduces this run, from the repository's root."""
    args = list(sys.argv if argv is None else argv)
    if Path(sys.prefix).resolve() == (REPO / ".venv").resolve():
        python = ".venv/bin/python"  # sys.executable may be the interpreter the venv links to
    else:
        python = _rel(sys.executable)
    script = _rel(str(Path(args[0]).resolve())) if args else ""
    return shlex.join([python, script, *args[1:]])


def _check(value: Any, where: str) -> None:
    if value is None or isinstance(value, str | bool | int):
        return
    if isinstance(value, float):
        return  # NaN and infinities are written as null
    if isinstance(value, Sequence):
        for i, row in enumerate(value):
            if not isinstance(row, Mapping):
                raise TypeError(f"figures[{where}][{i}]: a table row is a mapping, not {row!r}")
            for k, v in row.items():
                if not isinstance(k, str):
                    raise TypeError(f"figures[{where}][{i}]: column {k!r} is not a string")
                if isinstance(v, Mapping | Sequence) and not isinstance(v, str):
                    raise TypeError(f"figures[{where}][{i}][{k}]: a cell is a scalar, not {v!r}")
        return
    raise TypeError(f"figures[{where}]: a scalar or a list of rows, not {type(value).__name__}")


def _clean(value: Any) -> Any:
    """NaN and infinities as null (JSON has neither)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    return value


def write_result(
    name: str,
    figures: Mapping[str, Any],
    *,
    argv: Sequence[str] | None = None,
    targets: Mapping[str, str] | None = None,
    directory: Path | None = None,
) -> Path:
    """Write ``figures`` as ``docs/results/NAME.json`` (or in ``directory``); return the path."""
    if not name or "/" in name or name.startswith("."):
        raise ValueError(f"result name {name!r}: a plain file name")
    for key, value in figures.items():
        _check(value, key)
    for key in targets or {}:
        if key not in figures:
            raise KeyError(f"targets[{key!r}]: no such figure")
    status = _git("status", "--porcelain", "--untracked-files=no")
    result = {
        "name": name,
        "command": command_line(argv),
        "commit": _git("rev-parse", "--short", "HEAD") or "unknown",
        "dirty": bool(status),
        "date": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "seconds": round(time.monotonic() - _START, 1),
        "machine": {
            "cpu": _cpu_model(),
            "cores": os.cpu_count(),
            "python": platform.python_version(),
            "platform": platform.platform(),
            "load_start": [round(x, 2) for x in _START_LOAD],
            "load_end": [round(x, 2) for x in os.getloadavg()],
        },
        "targets": dict(targets or {}),
        "figures": _clean(dict(figures)),
    }
    out_dir = RESULTS if directory is None else directory
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{name}.json"
    path.write_text(json.dumps(result, indent=1, allow_nan=False) + "\n", encoding="utf-8")
    print(f"result: {path.relative_to(REPO) if path.is_relative_to(REPO) else path}")
    return path
