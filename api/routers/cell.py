"""``/api/v1/cell``: the devices, the live EiF camera with the overlay, and jogging."""

from __future__ import annotations

import dataclasses
import time

from api._fastapi import APIRouter, Response, StreamingResponse
from api.convert import API, pose_out
from api.deps import Guarded, ServiceDep, StateDep, app_cell, read
from api.errors import AUTH, CONFLICT, INVALID, UNAVAILABLE, StreamsFullError
from api.frame_feed import FrameFeed
from api.overlay import annotate_jpeg
from api.routers.calibration import cell_calibration
from api.schemas import (
    CellOut,
    CellsOut,
    CellSummaryOut,
    CheckOut,
    DeviceOut,
    DevicesOut,
    JogIn,
    JogOut,
    PerceptionModelOut,
    RecoverIn,
    RecoverOut,
    iso,
)
from api.state import ServiceState
from api.streams import CountedStreamingResponse
from eif_exec.executor.cellservice import HEARTBEAT_S

router = APIRouter(prefix=API, tags=["cell"])

BOUNDARY = "frame"
ALIVE_NS = round(5 * HEARTBEAT_S * 1e9)
"""A worker not heard of for five heartbeats is not alive (killed, or cut off)."""
OFFSET_HEADER = "X-Offset-Mm"
YAW_HEADER = "X-Yaw-Deg"
_HEADERS = {
    OFFSET_HEADER: {
        "schema": {"type": "string"},
        "description": "measured offset of the knob pair from the tool centre: `x,y` (mm)",
    },
    YAW_HEADER: {"schema": {"type": "string"}, "description": "measured yaw of the pair (deg)"},
}


def _device(kind: str, connected: bool) -> DeviceOut:
    return DeviceOut(type=kind, connected=connected)


def _cell_status(state: ServiceState) -> CellOut:
    st = app_cell(state).status()
    types, connected = st.device_types, st.connected
    return CellOut(
        name=st.name,
        simulated=st.simulated,
        devices=DevicesOut(
            arm=_device(types["arm"], connected["arm"]),
            tool=_device(types["tool"], connected["tool"]),
            camera=_device(types["camera"], connected["camera"]),
            support_arm=_device(types["support_arm"], connected.get("support_arm", False))
            if "support_arm" in types
            else None,
        ),
        tcp_pose=None if st.tcp_pose is None else pose_out(st.tcp_pose),
        tool_status=st.tool_status,
        last_fault=st.last_fault,
        running_job=st.running_job,
        connection=st.connection,
        reconnect_attempts=st.reconnect_attempts,
        calibration=cell_calibration(state.store, st.name),
        checks=[
            CheckOut(name=c.name, ok=c.ok, detail=c.detail, action=c.action) for c in st.checks
        ],
        perception=None
        if st.perception is None
        else PerceptionModelOut(
            **{k: v for k, v in dataclasses.asdict(st.perception).items() if k != "path"}
        ),
    )


@router.get(
    "/cells",
    summary="The cells",
    description="Every cell whose worker reports to this service's store (`eif-exec worker`),"
    " and this process's own cell if it runs one: its state (`idle`, `running`, "
    "`reconnecting`, `stopped`), the job it runs, when it was last heard of, and `alive` "
    "(heard of within the last few heartbeats). Submit to one with `POST /jobs?cell=NAME`.",
)
async def list_cells(state: StateDep) -> CellsOut:
    records = await read(state.store, state.store.cells)
    now = time.time_ns()
    items = {
        r.name: CellSummaryOut(
            name=r.name,
            state=r.state,
            current_job=r.job_id,
            worker=r.worker,
            last_seen=iso(r.last_seen_ns) or "",
            alive=r.state != "stopped" and now - r.last_seen_ns < ALIVE_NS,
        )
        for r in records
    }
    local = state.local
    if local is not None:
        items[local.cell.name] = CellSummaryOut(
            name=local.cell.name, state=local.cell_state(), current_job=local.running,
            worker=local.worker or "this service", last_seen=iso(now) or "", alive=True,
        )  # fmt: skip
    return CellsOut(items=sorted(items.values(), key=lambda c: c.name))


@router.get("/cell", summary="The cell's devices and state")
def get_cell(state: StateDep) -> CellOut:
    return _cell_status(state)


def _frame(service: ServiceDep) -> tuple[bytes, dict[str, str]]:
    """The live frame with the overlay, and the offset headers."""
    live = service.capture()
    headers = {"Cache-Control": "no-store"}
    m = live.measurement
    offset, yaw = (None, None) if m is None else (m.offset_mm, m.yaw_deg)
    if offset is not None:
        headers[OFFSET_HEADER] = f"{offset[0]:.3f},{offset[1]:.3f}"
    if yaw is not None:
        headers[YAW_HEADER] = f"{yaw:.2f}"
    return annotate_jpeg(live.jpeg, live.measurement), headers


@router.get(
    "/cell/camera.jpg",
    summary="The live EiF view with the perception overlay",
    description="While a job runs: its latest frame; otherwise a fresh capture, measured. "
    "Fitted knob circles, the pair midpoint, the tool-centre crosshair and the reflection are "
    "drawn; the measured offset is also in the headers.",
    response_class=Response,
    responses={
        200: {
            "content": {"image/jpeg": {"schema": {"type": "string", "format": "binary"}}},
            "headers": _HEADERS,
        },
        **UNAVAILABLE,
    },
)
def camera_jpg(service: ServiceDep) -> Response:
    jpeg, headers = _frame(service)
    return Response(jpeg, media_type="image/jpeg", headers=headers)


@router.get(
    "/cell/camera.mjpg",
    summary="The live EiF view as MJPEG",
    description="`multipart/x-mixed-replace` at a few frames per second, each part with the "
    "offset headers; runs until the client goes away.",
    response_class=StreamingResponse,
    responses={
        200: {
            "content": {
                f"multipart/x-mixed-replace; boundary={BOUNDARY}": {"schema": {"type": "string"}}
            }
        },
        **UNAVAILABLE,
    },
)
async def camera_mjpg(state: StateDep) -> StreamingResponse:
    app_cell(state)  # a 404 before the stream starts when this process has no cell
    feed = _FEEDS.get(id(state))
    if feed is None:
        feed = _FEEDS[id(state)] = FrameFeed(1.0 / state.settings.mjpeg_fps)
    limit = state.settings.max_camera_streams
    if feed.viewers >= limit:
        raise StreamsFullError(
            f"{limit} camera streams are open (setting max_camera_streams): try again shortly"
        )

    def part() -> bytes:
        jpeg, headers = _frame(app_cell(state))
        head = f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(jpeg)}\r\n"
        head += "".join(f"{k}: {v}\r\n" for k, v in headers.items() if k.startswith("X-"))
        return head.encode("ascii") + b"\r\n" + jpeg + b"\r\n"

    return CountedStreamingResponse(
        feed.parts(part, state.closing),
        feed,
        media_type=f"multipart/x-mixed-replace; boundary={BOUNDARY}",
        headers={"Cache-Control": "no-store"},
    )


_FEEDS: dict[int, FrameFeed] = {}
"""The MJPEG feed of each app (``id`` of its state): one frame made for all its viewers."""


@router.post(
    "/cell/jog",
    dependencies=Guarded,
    summary="Jog the arm (teleoperation)",
    description="Move the TCP by a small step through the arm's driver (each of x, y at most "
    "5 mm, yaw at most 10 deg), at its height. Allowed while the cell is idle and while its "
    "job is paused (at a safe point, lifted to its travel height: on resume the next step "
    "travels to its target from where the jog left the arm); 409 while a job moves.",
    responses={**CONFLICT, **UNAVAILABLE, **AUTH, **INVALID},
)
def jog(body: JogIn, service: ServiceDep) -> JogOut:
    pose = service.jog(body.dx_mm, body.dy_mm, body.dyaw_deg)
    return JogOut(tcp_pose=pose_out(pose))


@router.post(
    "/cell/recover",
    dependencies=Guarded,
    summary="Recover the cell after a stop, then resume a job",
    description="As UR requires: a protective stop is unlocked once 5 s have passed since it "
    "(the request waits them out), the arm powered on and its brakes released if needed; "
    "nothing moves. Then the given interrupted job is queued to resume: it continues from its "
    "interrupted step (its first move lifts clear), no finished step repeated. 409 while a job "
    "runs; 503 with what the operator must do for a stop only the operator may clear (a "
    "safeguard stop, an emergency stop, a fault).",
    responses={**CONFLICT, **UNAVAILABLE, **AUTH, **INVALID},
)
def recover(state: StateDep, service: ServiceDep, body: RecoverIn | None = None) -> RecoverOut:
    done = service.recover()
    job_id = body.job_id if body is not None else None
    if job_id is not None:
        state.service.resume(job_id)
    return RecoverOut(done=done, resumed=job_id)
