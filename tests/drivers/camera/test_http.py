"""HttpCamera against the simulated camera (and misbehaving servers) over real sockets."""

from __future__ import annotations

import itertools
import socket
import threading
import time
from collections.abc import Callable, Iterator

import cv2
import pytest
from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import Response
from starlette.routing import Route

from drivers.asyncloop import LoopThread
from drivers.base import Image
from drivers.camera.config import HttpCameraConfig
from drivers.camera.http import HttpCamera
from drivers.errors import (
    DeviceError,
    DeviceNotConnectedError,
    DeviceTimeoutError,
    ProtocolError,
)
from sim.camera_server import AppServer, CameraServer

from . import CounterRender, counter_image, read_counter
from .peers import PEER_TIMEOUT_S, MisbehavingCamera, returned_in_time

SHORT_TIMEOUT_S = 0.3
TIMEOUT_S = 5.0


def camera(url: str, timeout_s: float = TIMEOUT_S) -> HttpCamera:
    return HttpCamera(HttpCameraConfig(type="http", url=url, timeout_s=timeout_s))


@pytest.fixture
def loop() -> Iterator[LoopThread]:
    with LoopThread("test-camera-loop") as lt:
        yield lt


@pytest.fixture
def serve(loop: LoopThread) -> Iterator[Callable[..., CameraServer]]:
    """Start a CameraServer (render, **options) on the loop; stopped after the test."""
    started: list[CameraServer] = []

    def start(render: Callable[[], Image], **options: object) -> CameraServer:
        srv = CameraServer(render, **options)
        loop.run(srv.start())
        started.append(srv)
        return srv

    yield start
    for srv in started:
        loop.run(srv.stop())


JPEG = bytes(cv2.imencode(".jpg", counter_image(5))[1])


async def _weird(request: Request) -> Response:
    kind = request.path_params["kind"]
    if kind == "text":
        return Response(b"<html>hello</html>", media_type="text/html")
    if kind == "garbage":
        return Response(b"not a jpeg at all", media_type="image/jpeg")
    if kind == "truncated":
        return Response(JPEG[: len(JPEG) // 2], media_type="image/jpeg")
    if kind == "untyped":
        return Response(JPEG)
    if kind == "badstamp":
        return Response(JPEG, media_type="image/jpeg", headers={"X-Timestamp-Ns": "soon"})
    return Response(b"boom", status_code=500)


@pytest.fixture
def weird(loop: LoopThread) -> Iterator[str]:
    """The base URL of a server that answers /{kind} with broken or odd bodies."""
    srv = AppServer(Starlette(routes=[Route("/{kind}", _weird)]))
    loop.run(srv.start())
    yield srv.url
    loop.run(srv.stop())


def test_frames_are_fresh_and_stamped_by_the_server(
    serve: Callable[..., CameraServer],
) -> None:
    render = CounterRender()
    srv = serve(render)
    with camera(srv.snapshot_url) as cam:
        assert cam.is_connected
        before = time.time_ns()
        frames = [cam.capture() for _ in range(3)]
        after = time.time_ns()
    assert not cam.is_connected
    # connect took one snapshot (discarded): every capture renders anew
    assert [read_counter(f.image) for f in frames] == [2, 3, 4]
    assert [f.seq for f in frames] == [1, 2, 3]
    assert [f.meta["server_seq"] for f in frames] == ["2", "3", "4"]
    assert all(f.meta["t_source"] == "server" for f in frames)
    assert all(f.meta["url"] == srv.snapshot_url for f in frames)
    assert before <= frames[0].t_ns <= frames[1].t_ns <= frames[2].t_ns <= after
    assert frames[0].image.shape == (*counter_image(0).shape[:2], 3)


def test_capture_after_drops_stale_frames(serve: Callable[..., CameraServer]) -> None:
    # the server stamps frames 100, 200, 300, ... (connect's probe takes 100)
    srv = serve(CounterRender(), clock=itertools.count(100, 100).__next__)
    with camera(srv.snapshot_url) as cam:
        frame = cam.capture_after(350)
    assert frame.t_ns == 400
    assert frame.meta["server_seq"] == "4"  # 200 and 300 were read and dropped
    assert read_counter(frame.image) == 4


def test_capture_after_times_out_when_every_frame_is_stale(
    serve: Callable[..., CameraServer],
) -> None:
    srv = serve(CounterRender(), clock=lambda: 0)
    with camera(srv.snapshot_url) as cam, pytest.raises(DeviceTimeoutError):
        cam.capture_after(1, timeout_s=SHORT_TIMEOUT_S)


def test_without_a_timestamp_header_the_request_time_is_used(weird: str) -> None:
    with camera(f"{weird}/untyped") as cam:
        before = time.time_ns()
        frame = cam.capture()
        after = time.time_ns()
    assert frame.meta["t_source"] == "request"
    assert before <= frame.t_ns <= after
    assert read_counter(frame.image) == 5


def test_not_connected() -> None:
    cam = camera("http://127.0.0.1:9/snapshot.jpg")
    with pytest.raises(DeviceNotConnectedError, match="not connected"):
        cam.capture()
    cam.disconnect()  # idempotent


def test_refused_port() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # bound, not listening: connections are refused
        url = f"http://127.0.0.1:{port}/snapshot.jpg"
        cam = camera(url)
        with pytest.raises(DeviceNotConnectedError, match=url):
            cam.connect()
    assert not cam.is_connected


def test_server_that_never_answers() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)  # the kernel accepts the connection; nobody ever answers
        url = f"http://127.0.0.1:{s.getsockname()[1]}/snapshot.jpg"
        cam = camera(url, timeout_s=SHORT_TIMEOUT_S)
        with pytest.raises(DeviceTimeoutError, match=url):
            cam.connect()
    assert not cam.is_connected


def test_capture_timeout_while_rendering(serve: Callable[..., CameraServer]) -> None:
    release = threading.Event()
    calls = itertools.count()

    def render() -> Image:
        if next(calls) > 0:  # connect's probe passes; then the render hangs
            release.wait(TIMEOUT_S)
        return counter_image(1)

    srv = serve(render)
    try:
        with camera(srv.snapshot_url) as cam:
            with pytest.raises(DeviceTimeoutError, match=srv.snapshot_url):
                cam.capture(timeout_s=SHORT_TIMEOUT_S)
            release.set()
            assert read_counter(cam.capture().image) == 1  # it recovers
    finally:
        release.set()


def test_not_found_is_a_protocol_error(serve: Callable[..., CameraServer]) -> None:
    srv = serve(CounterRender())
    url = f"{srv.url}/nope.jpg"
    with pytest.raises(ProtocolError, match=f"GET {url}: HTTP 404"):
        camera(url).connect()


def test_render_failure_is_a_protocol_error(serve: Callable[..., CameraServer]) -> None:
    def broken() -> Image:
        raise RuntimeError("scene lost")

    srv = serve(broken)
    with pytest.raises(ProtocolError, match=r"HTTP 500 .*render failed: RuntimeError: scene lost"):
        camera(srv.snapshot_url).connect()


@pytest.mark.parametrize(
    ("kind", "message"),
    [
        ("text", "expected a JPEG image, got 'text/html"),
        ("garbage", "the body is not a JPEG"),
        ("truncated", "truncated JPEG"),
        ("badstamp", "bad x-timestamp-ns: 'soon'"),
        ("error", "HTTP 500 Internal Server Error: boom"),
    ],
)
def test_bad_answers_are_protocol_errors(weird: str, kind: str, message: str) -> None:
    url = f"{weird}/{kind}"
    cam = camera(url)
    with pytest.raises(ProtocolError, match=f"{url}: {message}"):
        cam.connect()
    assert not cam.is_connected


def test_server_going_away_then_coming_back(
    loop: LoopThread, serve: Callable[..., CameraServer]
) -> None:
    srv = serve(CounterRender())
    with camera(srv.snapshot_url) as cam:
        port = srv.port
        loop.run(srv.stop())
        with pytest.raises(DeviceNotConnectedError, match=srv.snapshot_url):
            cam.capture()
        again = CameraServer(CounterRender())
        assert loop.run(again.start(port=port or 0)) == port
        try:
            assert read_counter(cam.capture().image) == 1
        finally:
            loop.run(again.stop())


# -- misbehaving peers: one deadline for connect, headers and body ----------------------------


@pytest.fixture
def misbehaving(loop: LoopThread) -> Iterator[Callable[[list[str]], MisbehavingCamera]]:
    """Start a MisbehavingCamera with the given modes (its ``url`` set). Stopped after."""
    peers: list[MisbehavingCamera] = []

    def start(modes: list[str]) -> MisbehavingCamera:
        peer = MisbehavingCamera(modes)
        peers.append(peer)
        peer.url = loop.run(peer.start())
        return peer

    yield start
    for peer in peers:
        loop.run(peer.stop())


@pytest.mark.parametrize(
    ("mode", "error"),
    [
        ("slow headers", DeviceTimeoutError),
        ("slow body", DeviceTimeoutError),
        ("silent", DeviceTimeoutError),
        ("garbage", ProtocolError),
        ("wrong protocol", DeviceTimeoutError),
        ("half-closed mid-headers", ProtocolError),
        ("half-closed mid-body", ProtocolError),
    ],
)
def test_misbehaving_peer_ends_the_capture_in_time(
    loop: LoopThread,
    misbehaving: Callable[[list[str]], MisbehavingCamera],
    mode: str,
    error: type[DeviceError],
) -> None:
    # connect's probe is answered well, the capture misbehaves, the next one is good again
    peer = misbehaving(["good", mode, "good"])
    with camera(peer.url, timeout_s=PEER_TIMEOUT_S) as cam:
        started = time.monotonic()
        with pytest.raises(error, match=peer.url):
            cam.capture()
        elapsed = time.monotonic() - started
        assert returned_in_time(elapsed, PEER_TIMEOUT_S), f"capture took {elapsed:.1f} s"
        # the camera hung up on the misbehaving connection: no socket kept for it
        loop.run(peer.wait_hung_up_on(mode), PEER_TIMEOUT_S * 3)
        assert read_counter(cam.capture().image) == 5  # the next capture works
