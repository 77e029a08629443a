"""The check of a submitted plan stops when it should (``api.plan_input.plan_work``,
``eif_exec.core.cancel``): when the client disconnects mid-check, the worker thread stops
at its next brick (the check ends in ``CancelledError``, not in a program); past
``max_plan_cpu_s`` of CPU time the answer is a 422 naming the setting. Real sockets; the
deadline only guards against a hang."""

from __future__ import annotations

import socket
import struct
import threading
import time
from collections.abc import Callable
from typing import Any
from urllib.parse import urlsplit

import pytest

import api.routers.plans as plans_routes
from eif_exec.core.cancel import CancelledError, checkpoint
from eif_exec.executor.estimate import estimate, reach

from .support import TWO_BRICKS, YAML, Running

HANG_GUARD_S = 120.0
HEAVY = """\
version: 1
name: heavy
board: {studs: [400, 400]}
stock: {studs: [400, 400]}
bricks:
  - repeat: 99
    offset: [0, 0, 1]
    items:
      - repeat: 100
        offset: [4, 0, 0]
        items:
          - {type: 2x2, at: [0, 0, 1]}
"""
"""9,900 bricks (near ``max_bricks``): seconds of CPU to check and compile."""


def test_a_check_past_its_cpu_budget_is_a_422_naming_the_setting(
    make_server: Callable[..., Running],
) -> None:
    server = make_server(max_plan_cpu_s=0.01, max_body_bytes=1024 * 1024)
    for path in ("/api/v1/plans/validate", "/api/v1/jobs"):
        r = server.client.post(path, content=HEAVY, headers=YAML)
        assert r.status_code == 422, r.text
        assert "setting max_plan_cpu_s" in r.text, r.text
    assert server.client.get("/api/v1/jobs").json()["total"] == 0  # nothing half queued


def test_a_client_gone_mid_check_stops_the_check(
    make_server: Callable[..., Running], monkeypatch: pytest.MonkeyPatch
) -> None:
    server = make_server(max_body_bytes=1024 * 1024)
    desk = server.state.service
    real = desk.compile
    started = threading.Event()
    outcomes: list[BaseException | str] = []

    def watched(*args: Any, **kwargs: Any) -> Any:
        started.set()
        try:
            result = real(*args, **kwargs)
        except BaseException as exc:
            outcomes.append(exc)
            raise
        outcomes.append("compiled")
        return result

    monkeypatch.setattr(desk, "compile", watched)
    url = urlsplit(server.url)
    assert url.port is not None
    body = HEAVY.encode()
    with socket.create_connection(("127.0.0.1", url.port), timeout=HANG_GUARD_S) as s:
        s.sendall(
            f"POST /api/v1/plans/validate HTTP/1.1\r\nHost: {url.netloc}\r\n"
            f"Content-Type: application/yaml\r\nContent-Length: {len(body)}\r\n\r\n".encode()
            + body
        )
        assert started.wait(HANG_GUARD_S)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    deadline = time.monotonic() + HANG_GUARD_S
    while not outcomes:
        assert time.monotonic() < deadline, "the check never ended"
        time.sleep(0.05)
    assert isinstance(outcomes[0], CancelledError), outcomes
    assert "the client went away" in str(outcomes[0])
    r = server.client.post("/api/v1/plans/validate", content=TWO_BRICKS, headers=YAML)
    assert r.status_code == 200, r.text  # a client that waits: its plan checked whole
    assert outcomes[-1] == "compiled"


def _burn(cpu_s: float) -> None:
    """``cpu_s`` of this thread's CPU time, a checkpoint every little while (as the
    estimate and the reach check have one a step)."""
    start = time.thread_time()
    while time.thread_time() - start < cpu_s:
        checkpoint()
        sum(range(2000))


def test_validate_spends_one_budget_on_the_compile_its_estimate_and_reach(
    make_server: Callable[..., Running], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The estimate and the reach check each take 60 % of ``max_plan_cpu_s``: each alone is
    within it, together they are not, and the answer is the 422 (with a budget each, or
    the reach check outside it, the plan would have passed)."""
    budget = 1.0
    server = make_server(max_plan_cpu_s=budget)
    r = server.client.post("/api/v1/plans/validate", content=TWO_BRICKS, headers=YAML)
    assert r.status_code == 200, r.text  # (the first check imports what it needs)

    def slow_estimate(*args: Any) -> Any:
        _burn(0.6 * budget)
        return estimate(*args)

    def slow_reach(*args: Any) -> Any:
        _burn(0.6 * budget)
        return reach(*args)

    monkeypatch.setattr(plans_routes, "estimate", slow_estimate)
    r = server.client.post("/api/v1/plans/validate", content=TWO_BRICKS, headers=YAML)
    assert r.status_code == 200, r.text  # the estimate alone: within the budget
    monkeypatch.setattr(plans_routes, "reach", slow_reach)
    r = server.client.post("/api/v1/plans/validate", content=TWO_BRICKS, headers=YAML)
    assert r.status_code == 422, r.text
    assert "setting max_plan_cpu_s" in r.text, r.text
