"""The benchmarks' worker and server processes, stopped the way a service manager does."""

from __future__ import annotations

import signal
import subprocess
from collections.abc import Iterable


def stop_processes(procs: Iterable[subprocess.Popen[bytes]], grace_s: float = 60.0) -> None:
    """SIGTERM every process still running (each stops its arm and leaves its jobs as a
    stop does), then wait for each; one still running after ``grace_s`` is killed."""
    procs = list(procs)
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(grace_s)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
