"""The calibration estimate over HTTP: a job's estimate of the injected plate error, the
cell's latest, and the action that makes it the cell's calibration (the next job's peeks
then start on the knobs)."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from .support import TERMINAL, TWO_BRICKS, Running, submit, wait_state

ERROR_MM, YAW_DEG = 2.0, 0.4


def injected(seed: int = 0) -> tuple[float, float]:
    """The xy error ``sim.populate.world_from_plan`` draws for ``seed``."""
    a = math.radians(float(np.random.default_rng(seed).uniform(0.0, 360.0)))
    return ERROR_MM * math.cos(a), ERROR_MM * math.sin(a)


def first_peek_iterations(server: Running, job_id: str) -> int:
    steps = server.client.get(f"/api/v1/jobs/{job_id}/steps").json()["items"]
    peek = next(s for s in steps if s["kind"] == "peek")
    return int(peek["iterations"])


def test_estimate_reported_applied_and_used(make_server: Callable[..., Running]) -> None:
    server = make_server(sim_calibration_error_mm=ERROR_MM, sim_calibration_yaw_deg=YAW_DEG)
    c = server.client
    first = submit(c, TWO_BRICKS)["id"]
    assert wait_state(c, first, TERMINAL, timeout_s=120)["state"] == "completed"

    cal = c.get(f"/api/v1/jobs/{first}/calibration").json()
    board = cal["plates"]["board"]
    dx, dy = injected()
    # two peeks near each other: the shift is measured at the sites, and the yaw (from the
    # pairs, noisy) moves what it means at the plate's origin: loose bounds, exact below
    assert board["peeks"] == 2
    assert board["outliers"] == 0
    assert set(cal["plates"]) == {"board", "stock"}
    nominal, corrected = board["nominal"], board["corrected"]
    assert corrected["x_mm"] == round(nominal["x_mm"] + board["dx_mm"], 4)
    assert corrected["yaw_deg"] == round(nominal["yaw_deg"] + board["yaw_deg"], 4)
    assert c.get("/api/v1/cell").json()["calibration"]["job_id"] == first
    iterations_before = first_peek_iterations(server, first)
    assert iterations_before >= 2  # 2 mm off: the first reading moves the tool

    r = c.post(f"/api/v1/jobs/{first}/calibration/apply")
    assert r.status_code == 200, r.text
    applied = r.json()
    assert applied["config_file"] is None  # the simulated cell: changed in memory
    assert applied["plates"]["board"] == corrected
    again = c.post(f"/api/v1/jobs/{first}/calibration/apply")
    assert again.status_code == 409
    assert "changed since" in again.json()["detail"]

    second = submit(c, TWO_BRICKS)["id"]
    assert wait_state(c, second, TERMINAL, timeout_s=120)["state"] == "completed"
    # compiled against the corrected poses: the same sites' first peek is on the knobs
    assert first_peek_iterations(server, second) == 1
    residual = c.get(f"/api/v1/jobs/{second}/calibration").json()["plates"]["board"]
    assert math.hypot(residual["dx_mm"], residual["dy_mm"]) < 0.1
    # what the two jobs learned adds up to the injected error at the sites
    program = c.get(f"/api/v1/jobs/{first}/program").json()
    site = next(s["target"]["robot"] for s in program["steps"] if s["kind"] == "peek")
    ox, oy = board_offset_at(board, site)
    t = math.radians(YAW_DEG)
    vx, vy = site["x_mm"] - nominal["x_mm"], site["y_mm"] - nominal["y_mm"]
    tx = dx + math.cos(t) * vx - math.sin(t) * vy - vx
    ty = dy + math.sin(t) * vx + math.cos(t) * vy - vy
    assert math.hypot(ox - tx, oy - ty) < 0.08


def board_offset_at(est: dict[str, Any], at: dict[str, float]) -> tuple[float, float]:
    """The correction an estimate (``PlateCalibrationOut``) predicts at a robot point."""
    t = math.radians(est["yaw_deg"])
    n = est["nominal"]
    vx, vy = at["x_mm"] - n["x_mm"], at["y_mm"] - n["y_mm"]
    return (
        est["dx_mm"] + math.cos(t) * vx - math.sin(t) * vy - vx,
        est["dy_mm"] + math.sin(t) * vx + math.cos(t) * vy - vy,
    )


def test_a_job_without_an_estimate_cannot_be_applied(server: Running) -> None:
    c = server.client
    running = submit(c, TWO_BRICKS)["id"]
    queued = submit(c, TWO_BRICKS)["id"]
    assert c.post(f"/api/v1/jobs/{queued}/cancel").status_code == 200
    assert c.get(f"/api/v1/jobs/{queued}/calibration").json()["plates"] == {}
    r = c.post(f"/api/v1/jobs/{queued}/calibration/apply")
    assert r.status_code == 409
    assert "no calibration estimate" in r.json()["detail"]
    assert c.post("/api/v1/jobs/0000000000000000/calibration/apply").status_code == 404
    c.post(f"/api/v1/jobs/{running}/cancel")
    wait_state(c, running, TERMINAL)
