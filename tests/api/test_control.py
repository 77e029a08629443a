"""Pause, resume and cancel in every state; the queue (reorder, remove); jog refused while a
job moves, allowed while it is paused; an interrupted job after a restart."""

from __future__ import annotations

import time
from collections.abc import Callable

import httpx
import pytest

from .support import PLANS, TWO_BRICKS, Running, sse_events, submit, wait_state


def _post(client: httpx.Client, job_id: str, verb: str) -> httpx.Response:
    return client.post(f"/api/v1/jobs/{job_id}/{verb}")


def _refused(client: httpx.Client, job_id: str, verb: str, state: str) -> None:
    r = _post(client, job_id, verb)
    assert r.status_code == 409, (verb, r.text)
    body = r.json()
    assert body["state"] == state
    assert body["detail"]


def test_controls_in_every_state(server: Running) -> None:
    c = server.client
    a = submit(c, (PLANS / "tower.yaml").read_text())["id"]
    b = submit(c, TWO_BRICKS)["id"]
    d = submit(c, TWO_BRICKS)["id"]
    e = submit(c, TWO_BRICKS)["id"]
    wait_state(c, a, {"running"})

    # queued: no pause or resume; the queue can be reordered; removal and cancel work
    for verb in ("pause", "resume"):
        _refused(c, b, verb, "queued")
    queue = c.get("/api/v1/queue").json()["items"]
    assert [j["id"] for j in queue] == [b, d, e]
    moved = c.put(f"/api/v1/queue/{e}", json={"position": 0})
    assert moved.status_code == 200
    assert [j["id"] for j in moved.json()["items"]] == [e, b, d]
    assert [j["queue_position"] for j in moved.json()["items"]] == [0, 1, 2]
    assert c.delete(f"/api/v1/jobs/{d}").status_code == 204
    assert c.get(f"/api/v1/jobs/{d}").status_code == 404
    cancelled = _post(c, e, "cancel")
    assert cancelled.status_code == 200
    assert cancelled.json()["state"] == "cancelled"
    for verb in ("pause", "resume", "cancel"):
        _refused(c, e, verb, "cancelled")
    with c.stream("GET", f"/api/v1/jobs/{e}/events") as r:  # replays and ends
        assert [ev.data["state"] for ev in sse_events(r)] == ["cancelled"]

    # running: resume refused, jog refused, pause at the next safe point
    _refused(c, a, "resume", "running")
    assert c.delete(f"/api/v1/jobs/{a}").status_code == 409
    assert c.put(f"/api/v1/queue/{a}", json={"position": 0}).status_code == 409
    jog = c.post("/api/v1/cell/jog", json={"dx_mm": 1.0})
    assert jog.status_code == 409
    assert jog.json()["detail"] == (
        f"job {a} is running: jog refused (pause it first: a paused job's arm can be jogged)"
    )
    assert _post(c, a, "pause").status_code == 200
    wait_state(c, a, {"paused"})
    _refused(c, a, "pause", "paused")
    # paused: the arm waits at its travel height, and jogs there (OctoPrint's and
    # Moonraker's jog while paused too)
    here = c.get("/api/v1/cell").json()["tcp_pose"]
    jog = c.post("/api/v1/cell/jog", json={"dx_mm": 1.0})
    assert jog.status_code == 200, jog.text
    assert jog.json()["tcp_pose"]["x_mm"] == pytest.approx(here["x_mm"] + 1.0, abs=0.05)
    assert jog.json()["tcp_pose"]["z_mm"] == pytest.approx(here["z_mm"], abs=0.05)
    assert _post(c, a, "resume").status_code == 200
    wait_state(c, a, {"running"})
    assert _post(c, a, "cancel").status_code == 200
    final = wait_state(c, a, {"cancelled", "completed", "failed"})
    assert final["state"] == "cancelled"
    for verb in ("pause", "resume", "cancel"):
        _refused(c, a, verb, "cancelled")

    # completed: no control (a finished job may be deleted: tests/api/test_job_admin.py)
    done = wait_state(c, b, {"completed", "failed", "cancelled"})
    assert done["state"] == "completed", done
    for verb in ("pause", "resume", "cancel"):
        _refused(c, b, verb, "completed")
    assert _post(c, "no-such-job", "pause").status_code == 404

    listed = c.get("/api/v1/jobs", params={"state": ["cancelled", "completed"]}).json()
    assert listed["total"] == 3
    assert [j["id"] for j in listed["items"]] == [e, b, a]  # newest first
    page = c.get("/api/v1/jobs", params={"limit": 1, "offset": 1}).json()
    assert [j["id"] for j in page["items"]] == [b]
    assert page["total"] == 3

    # the idle cell jogs
    jog = c.post("/api/v1/cell/jog", json={"dx_mm": 2.0, "dyaw_deg": -3.0})
    assert jog.status_code == 200, jog.text
    assert set(jog.json()["tcp_pose"]) >= {"x_mm", "y_mm", "yaw_deg"}
    assert c.post("/api/v1/cell/jog", json={"dx_mm": 50.0}).status_code == 422


def test_interrupted_job_after_a_restart(make_server: Callable[..., Running]) -> None:
    first = make_server()
    job_id = submit(first.client, (PLANS / "tower.yaml").read_text())["id"]
    wait_state(first.client, job_id, {"running"})
    first.close()  # stops the job at its next safe point
    second = make_server()
    c = second.client
    job = c.get(f"/api/v1/jobs/{job_id}").json()
    assert job["state"] == "interrupted"
    _refused(c, job_id, "pause", "interrupted")
    assert _post(c, job_id, "cancel").json()["state"] == "cancelled"
    _refused(c, job_id, "resume", "cancelled")


def test_an_interrupted_job_resumes_through_the_api_and_completes(
    make_server: Callable[..., Running],
) -> None:
    first = make_server()
    job_id = submit(first.client, (PLANS / "tower.yaml").read_text())["id"]
    deadline = time.monotonic() + 120
    while first.client.get(f"/api/v1/jobs/{job_id}").json()["progress"]["bricks_done"] < 1:
        assert time.monotonic() < deadline, "the first brick was never placed"
        time.sleep(0.05)
    first.close()  # interrupted at the next safe point, a brick or more in place
    second = make_server()
    c = second.client
    before = [s["step_id"] for s in c.get(f"/api/v1/jobs/{job_id}/steps").json()["items"]]
    assert c.get(f"/api/v1/jobs/{job_id}").json()["state"] == "interrupted"
    assert _post(c, job_id, "resume").status_code == 200
    job = wait_state(c, job_id, {"completed", "failed", "paused"}, timeout_s=240)
    assert job["state"] == "completed", job
    steps = [s["step_id"] for s in c.get(f"/api/v1/jobs/{job_id}/steps").json()["items"]]
    assert steps[: len(before)] == before
    assert len(steps) == len(set(steps)) == 24
    assert job["progress"]["bricks_done"] == 6


def test_a_job_jogged_while_paused_resumes_and_builds_right(server: Running) -> None:
    # the jog moves the arm off where the pause left it; the next step travels to its own
    # target from there, so the job still places every brick, none defective
    c = server.client
    job_id = submit(c, TWO_BRICKS)["id"]
    wait_state(c, job_id, {"running"})
    assert _post(c, job_id, "pause").status_code == 200
    paused = wait_state(c, job_id, {"paused", "completed"})
    assert paused["state"] == "paused", "the job ended before its pause"
    here = c.get("/api/v1/cell").json()["tcp_pose"]
    for move in ({"dx_mm": 5.0}, {"dy_mm": -5.0}, {"dyaw_deg": 10.0}):
        assert c.post("/api/v1/cell/jog", json=move).status_code == 200
    moved = c.get("/api/v1/cell").json()["tcp_pose"]
    assert moved["x_mm"] == pytest.approx(here["x_mm"] + 5.0, abs=0.05)
    assert moved["y_mm"] == pytest.approx(here["y_mm"] - 5.0, abs=0.05)
    assert moved["z_mm"] == pytest.approx(here["z_mm"], abs=0.05)
    assert _post(c, job_id, "resume").status_code == 200
    done = wait_state(c, job_id, {"completed", "failed", "cancelled"}, 240)
    assert done["state"] == "completed", done
    assert done["progress"]["bricks_done"] == done["progress"]["bricks_total"] == 2
    assert c.get(f"/api/v1/jobs/{job_id}/defects").json()["items"] == []
