"""Shared fixtures: the repository's plans and the shared reference datasets."""

from __future__ import annotations

import os
import textwrap
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from eif_exec.compiler import compile_plan
from eif_exec.plan.expand import ResolvedPlan, resolve
from eif_exec.plan.loader import parse_plan
from eif_exec.program import Program
from sim.world import World

from .pgserver import NOT_INSTALLED, PgServer, find_bin

REPO = Path(__file__).resolve().parents[1]
PLANS = REPO / "plans"
DATASETS = REPO.parent / "shared" / "datasets"
THREE_SPREAD = """\
version: 1
name: three
board: {studs: [24, 16]}
bricks:
  - {id: a, type: 2x4, at: [2, 2, 1]}
  - {id: b, type: 2x4, at: [18, 3, 1]}
  - {id: c, type: 2x4, at: [9, 11, 1], rot: 90}
"""
"""Three bricks spread over the board, one turned: enough peeks to learn a shift and a yaw."""

AMPLIFIER = """\
version: 1
bricks:
  - repeat: 10000
    offset: [0, 0, 0]
    items:
      - repeat: 100
        offset: [0, 0, 0]
        items: [{type: 1x1, at: [0, 0, 1]}]
"""
"""130 bytes that expand to a million bricks (10,000 repeats of 100): the plan amplifier."""


@dataclass
class ForceWorld(World):
    """A simulated world whose load cell reads what a test sets (``force``, newtons)."""

    force: float = 0.0

    def force_n(self) -> float:
        with self.lock:
            return self.force


def _open_sockets() -> set[str]:
    """The inodes of this process's open sockets (Linux /proc)."""
    found = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:"):
            found.add(target)
    return found


@pytest.fixture(autouse=True)
def no_leaks() -> Iterator[None]:
    """Fail a test that leaves threads or sockets behind (after a short grace period for
    threads that are already stopping)."""
    threads, sockets = set(threading.enumerate()), _open_sockets()
    yield
    deadline = time.monotonic() + 2.0
    while True:
        new_threads = [t for t in threading.enumerate() if t not in threads and t.is_alive()]
        new_sockets = _open_sockets() - sockets
        if (not new_threads and not new_sockets) or time.monotonic() > deadline:
            break
        time.sleep(0.02)
    assert not new_threads, f"threads left running: {[t.name for t in new_threads]}"
    assert not new_sockets, f"{len(new_sockets)} socket(s) left open"


@pytest.fixture(scope="session")
def pg_server() -> Iterator[PgServer]:
    """A PostgreSQL server of the test session (started on first use, stopped at the end);
    skips, saying why, only where PostgreSQL is not installed."""
    bindir = find_bin()
    if bindir is None:
        pytest.skip(NOT_INSTALLED)
    server = PgServer(bindir).start()
    try:
        yield server
    finally:
        server.stop()


@pytest.fixture
def pg_url(pg_server: PgServer) -> str:
    """The URL of a new, empty database on the session's server."""
    return pg_server.new_database()


@pytest.fixture
def datasets() -> Path:
    """The shared reference data; skips only where the folder is absent."""
    if not DATASETS.is_dir():
        pytest.skip(f"{DATASETS} is absent")
    return DATASETS


def resolve_text(text: str, name: str = "plan.yaml") -> ResolvedPlan:
    """A plan from inline YAML (dedented), flattened."""
    return resolve(parse_plan(textwrap.dedent(text), name))


def compile_text(text: str, name: str = "plan.yaml") -> Program:
    return compile_plan(resolve_text(text, name))


@pytest.fixture
def write_plan(tmp_path: Path) -> Callable[[str, str], Path]:
    """Write a dedented plan file under a temporary folder and return its path."""

    def write(name: str, text: str) -> Path:
        path = tmp_path / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text), encoding="utf-8")
        return path

    return write
