"""The cell endpoints: devices, the live camera (JPEG and MJPEG) with the overlay, health."""

from __future__ import annotations

import time
from collections.abc import Callable

import cv2
import numpy as np

from .support import Running


def test_cell_and_camera(server: Running) -> None:
    c = server.client
    cell = c.get("/api/v1/cell").json()
    assert cell["simulated"] is True
    assert cell["running_job"] is None
    assert cell["devices"]["support_arm"] is None  # this simulated cell has none
    assert all(d["connected"] for d in cell["devices"].values() if d is not None)
    assert cell["devices"]["arm"]["type"] == "ur"
    assert set(cell["tcp_pose"]) >= {"x_mm", "y_mm", "z_mm", "yaw_deg"}
    assert cell["tool_status"]["ready"] in (True, False)
    model = cell["perception"]  # the simulated cell reads with the shipped model
    assert model["backend"] == "onnx"
    assert model["model"] == "knobseg.onnx"
    assert model["shipped"] is True
    assert model["adapted"] is False
    assert model["adapted_from"] is None
    assert len(model["sha256"]) == 64
    assert 0 < model["min_confidence"] <= 1
    assert "path" not in model  # no file system paths over the API

    r = c.get("/api/v1/cell/camera.jpg")
    assert r.status_code == 200
    assert r.headers["content-type"] == "image/jpeg"
    image = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR)
    assert image is not None
    assert image.ndim == 3
    if "x-offset-mm" in r.headers:
        x, y = (float(v) for v in r.headers["x-offset-mm"].split(","))
        assert np.isfinite([x, y]).all()

    with c.stream("GET", "/api/v1/cell/camera.mjpg") as stream:
        assert stream.headers["content-type"].startswith("multipart/x-mixed-replace")
        seen = b""
        for chunk in stream.iter_bytes():
            seen += chunk
            if seen.count(b"--frame") >= 2:
                break
    assert seen.count(b"Content-Type: image/jpeg") >= 1

    assert c.get("/healthz").json() == {"status": "ok"}
    assert c.get("/openapi.json").json()["info"]["title"] == "eif-exec"


def test_cell_shows_each_pre_job_check_with_what_to_do(
    make_server: Callable[..., Running],
) -> None:
    from sim.ur.pendant import send

    server = make_server(one_process=True)  # the simulator in reach of the pendant
    c = server.client
    checks = {k["name"]: k for k in c.get("/api/v1/cell").json()["checks"]}
    assert {"remote control", "robot mode", "safety status", "speed slider"} <= set(checks)
    assert {"dashboard", "primary", "rtde", "controller version"} <= set(checks)
    assert all(k["ok"] and k["action"] is None for k in checks.values()), checks
    sim = server.state.sim
    assert sim is not None
    port = sim.ports["pendant"]
    try:
        assert send("127.0.0.1", port, "local").startswith("ok")
        assert send("127.0.0.1", port, "speed 0").startswith("ok")
        checks = {k["name"]: k for k in c.get("/api/v1/cell").json()["checks"]}
        assert not checks["remote control"]["ok"]
        assert "switch it to Remote Control" in checks["remote control"]["action"]
        assert not checks["speed slider"]["ok"]
        assert checks["speed slider"]["detail"] == "0 %"
        assert checks["safety status"]["ok"]
    finally:
        send("127.0.0.1", port, "remote")
        send("127.0.0.1", port, "speed 1")
    checks = {k["name"]: k for k in c.get("/api/v1/cell").json()["checks"]}
    assert all(k["ok"] for k in checks.values()), checks


def test_a_protective_stop_mid_job_recovers_through_the_api_with_no_step_twice(
    make_server: Callable[..., Running],
) -> None:
    """A protective stop mid-job leaves it interrupted with the reason; ``POST
    /cell/recover`` waits out UR's 5 s, unlocks, and resumes the job from its interrupted
    step: it completes, no step finished twice."""
    from eif_exec.events import StepFinished

    from .support import TWO_BRICKS, submit, wait_state

    server = make_server(one_process=True)
    c = server.client
    sim = server.state.sim
    assert sim is not None
    job = submit(c, TWO_BRICKS)
    store = server.state.store
    deadline = time.monotonic() + 120.0  # only keeps a hang from running on
    while not any(isinstance(e, StepFinished) for e in store.events(job["id"])):
        assert time.monotonic() < deadline, "no step finished"
        time.sleep(0.01)
    sim.ur.protective_stop()
    stopped = wait_state(c, job["id"], {"interrupted", "completed", "failed"}, 120.0)
    assert stopped["state"] == "interrupted", stopped
    assert "protective stop" in (stopped["reason"] or ""), stopped
    r = c.post("/api/v1/cell/recover", json={"job_id": job["id"]})
    assert r.status_code == 200, r.text
    assert r.json() == {"done": ["arm: protective stop unlocked"], "resumed": job["id"]}
    assert sim.ur.safety_status.name == "NORMAL"
    wait_state(c, job["id"], {"running", "completed", "failed"}, 120.0)  # taken up again
    done = wait_state(c, job["id"], {"completed", "failed", "interrupted"}, 180.0)
    assert done["state"] == "completed", done["reason"]
    finished = [e.step_id for e in store.events(job["id"]) if isinstance(e, StepFinished) and e.ok]
    assert len(finished) == len(set(finished)), "a step finished twice"


def test_recover_says_what_the_operator_must_do_for_an_emergency_stop(
    make_server: Callable[..., Running],
) -> None:
    server = make_server(one_process=True)
    sim = server.state.sim
    assert sim is not None
    sim.ur.controller.emergency_stop()
    r = server.client.post("/api/v1/cell/recover")
    assert r.status_code == 503, r.text
    assert "release the emergency stop" in r.text
