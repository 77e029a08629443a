"""OpenCvCamera: still images, video files, live sources (a fake device and the simulated
camera's MJPEG stream over a real socket), sizes and failures."""

from __future__ import annotations

import queue
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest

from drivers.asyncloop import LoopThread
from drivers.base import Image
from drivers.camera.config import OpenCvCameraConfig
from drivers.camera.opencv import MAX_READ_FAILURES, OpenCvCamera
from drivers.errors import DeviceError, DeviceNotConnectedError, DeviceTimeoutError
from sim.camera_server import CameraServer

from . import HEIGHT_PX, WIDTH_PX, CounterRender, counter_image, read_counter
from .peers import PEER_TIMEOUT_S, MisbehavingCamera, returned_in_time

TIMEOUT_S = 5.0
SHORT_TIMEOUT_S = 0.1
VIDEO_FRAMES = 5
VIDEO_FPS = 10.0


def camera(source: int | str | Path, **options: object) -> OpenCvCamera:
    src = str(source) if isinstance(source, Path) else source
    return OpenCvCamera(
        OpenCvCameraConfig.model_validate({"type": "opencv", "source": src, **options})
    )


@pytest.fixture
def still(tmp_path: Path) -> Path:
    path = tmp_path / "still.png"
    assert cv2.imwrite(str(path), counter_image(42))
    return path


@pytest.fixture
def video(tmp_path: Path) -> Path:
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(
        str(path), cv2.VideoWriter.fourcc(*"MJPG"), VIDEO_FPS, (WIDTH_PX, HEIGHT_PX)
    )
    assert writer.isOpened()
    for n in range(VIDEO_FRAMES):
        writer.write(counter_image(n))
    writer.release()
    return path


# -- still images ---------------------------------------------------------------------------


def test_still_image_every_capture(still: Path) -> None:
    with camera(still) as cam:
        before = time.time_ns()
        first = cam.capture()
        first.image[:] = 0  # a caller scribbling on its frame does not change the next
        second = cam.capture()
        after = time.time_ns()
    assert read_counter(second.image) == 42
    assert second.image.shape == (HEIGHT_PX, WIDTH_PX, 3)
    assert second.image.dtype == np.uint8
    assert [first.seq, second.seq] == [1, 2]
    assert before <= first.t_ns <= second.t_ns <= after
    assert second.meta == {
        "source": str(still),
        "kind": "image",
        "native_size": f"{WIDTH_PX}x{HEIGHT_PX}",
    }


def test_still_capture_after_is_always_fresh(still: Path) -> None:
    with camera(still) as cam:
        t = time.time_ns()
        assert cam.capture_after(t).t_ns >= t


def test_grey_still_comes_out_bgr(tmp_path: Path) -> None:
    path = tmp_path / "grey.png"
    cv2.imwrite(str(path), cv2.cvtColor(counter_image(9), cv2.COLOR_BGR2GRAY))
    with camera(path) as cam:
        frame = cam.capture()
    assert frame.image.shape == (HEIGHT_PX, WIDTH_PX, 3)
    assert read_counter(frame.image) == 9


@pytest.mark.parametrize(
    ("size", "shape"),
    [
        ({"width": 48, "height": 36}, (36, 48, 3)),
        ({"width": 48}, (HEIGHT_PX // 2, 48, 3)),
        ({"height": 48}, (48, WIDTH_PX * 2, 3)),
    ],
)
def test_requested_size(still: Path, size: dict[str, int], shape: tuple[int, ...]) -> None:
    with camera(still, **size) as cam:
        frame = cam.capture()
    assert frame.image.shape == shape
    assert frame.meta["native_size"] == f"{WIDTH_PX}x{HEIGHT_PX}"
    assert read_counter(frame.image) == 42


@pytest.mark.parametrize("name", ["missing.png", "missing.avi", "missing"])
def test_missing_file(tmp_path: Path, name: str) -> None:
    cam = camera(tmp_path / name)
    with pytest.raises(DeviceNotConnectedError, match=rf"cannot open '.*{name}'"):
        cam.connect()
    assert not cam.is_connected


def test_unreadable_image(tmp_path: Path) -> None:
    path = tmp_path / "broken.jpg"
    path.write_bytes(b"not an image")
    with pytest.raises(DeviceNotConnectedError, match=r"broken\.jpg.*not an image"):
        camera(path).connect()


def test_not_connected(still: Path) -> None:
    cam = camera(still)
    with pytest.raises(DeviceNotConnectedError, match="not connected"):
        cam.capture()
    cam.connect()
    cam.disconnect()
    cam.disconnect()
    with pytest.raises(DeviceNotConnectedError):
        cam.capture()


# -- video files ----------------------------------------------------------------------------


def test_video_file_frame_by_frame_then_end(video: Path) -> None:
    with camera(video) as cam:
        frames = [cam.capture() for _ in range(VIDEO_FRAMES)]
        with pytest.raises(DeviceError, match=f"end of video file .* after {VIDEO_FRAMES} frames"):
            cam.capture()
    assert [read_counter(f.image) for f in frames] == list(range(VIDEO_FRAMES))
    assert [f.seq for f in frames] == list(range(1, VIDEO_FRAMES + 1))
    assert all(f.meta["kind"] == "file" for f in frames)
    assert [f.meta["file_frame"] for f in frames] == [str(n) for n in range(VIDEO_FRAMES)]
    stamps = [f.t_ns for f in frames]
    assert stamps == sorted(stamps)


def test_video_file_loops(video: Path) -> None:
    with camera(video, loop=True, width=48) as cam:
        frames = [cam.capture() for _ in range(VIDEO_FRAMES + 2)]
    assert [read_counter(f.image) for f in frames] == [*range(VIDEO_FRAMES), 0, 1]
    assert frames[-1].seq == VIDEO_FRAMES + 2
    assert frames[0].image.shape == (HEIGHT_PX // 2, 48, 3)


def test_empty_video_file(tmp_path: Path, video: Path) -> None:
    path = tmp_path / "empty.avi"
    path.write_bytes(b"")
    with pytest.raises(DeviceNotConnectedError, match=r"empty\.avi"):
        camera(path).connect()


# -- live sources: a fake device ------------------------------------------------------------


class FakeCapture:
    """A stand-in ``cv2.VideoCapture``: ``grab`` blocks for the next frame the test feeds
    (``None``: a failed read); ``waiting`` counts the grabs that started."""

    def __init__(self) -> None:
        self.frames: queue.Queue[Image | None] = queue.Queue()
        self.props: dict[int, float] = {}
        self.grabs = 0
        self.grabbing = threading.Condition()
        self.released = threading.Event()
        self._current: Image | None = None

    def isOpened(self) -> bool:  # noqa: N802 (the OpenCV name)
        return True

    def set(self, prop: int, value: float) -> bool:
        self.props[prop] = value
        return True

    def grab(self) -> bool:
        with self.grabbing:
            self.grabs += 1
            self.grabbing.notify_all()
        self._current = self.frames.get()
        return self._current is not None

    def retrieve(self) -> tuple[bool, Image | None]:
        return self._current is not None, self._current

    def release(self) -> None:
        self.released.set()

    def wait_grabs(self, n: int) -> None:
        """Wait until the grabber has started its ``n``-th grab (so it stored the others)."""
        with self.grabbing:
            assert self.grabbing.wait_for(lambda: self.grabs >= n, TIMEOUT_S)


@pytest.fixture
def fake(monkeypatch: pytest.MonkeyPatch) -> FakeCapture:
    device = FakeCapture()
    monkeypatch.setattr(cv2, "VideoCapture", lambda *args: device)
    return device


def test_live_keeps_only_the_latest_frame(fake: FakeCapture) -> None:
    fake.frames.put(counter_image(1))
    cam = camera(3, timeout_s=TIMEOUT_S, width=48, height=36)
    try:
        cam.connect()  # waits for the first frame
        assert fake.props == {cv2.CAP_PROP_FRAME_WIDTH: 48, cv2.CAP_PROP_FRAME_HEIGHT: 36}
        first = cam.capture()
        assert (read_counter(first.image), first.seq) == (1, 1)
        assert first.image.shape == (36, 48, 3)
        assert first.meta["kind"] == "live"
        for n in range(2, 6):
            fake.frames.put(counter_image(n))
        fake.wait_grabs(6)  # frames 2..5 grabbed; 2..4 are stale now
        stamp = time.time_ns()
        latest = cam.capture()
        assert (read_counter(latest.image), latest.seq) == (5, 5)
        assert first.t_ns <= latest.t_ns <= stamp
        # no frame newer than the one delivered: wait, then time out
        with pytest.raises(DeviceTimeoutError, match="no frame within"):
            cam.capture(timeout_s=SHORT_TIMEOUT_S)
        with pytest.raises(DeviceTimeoutError):
            cam.capture_after(stamp, timeout_s=SHORT_TIMEOUT_S)
        fake.frames.put(counter_image(6))
        fresh = cam.capture_after(stamp)
        assert (read_counter(fresh.image), fresh.seq) == (6, 6)
        assert fresh.t_ns >= stamp
    finally:
        fake.frames.put(None)  # the grabber may be blocked in a grab
        cam.disconnect()
    assert fake.released.is_set()
    assert not cam.is_connected


def test_live_latency_is_subtracted(fake: FakeCapture) -> None:
    fake.frames.put(counter_image(1))
    latency_s = 0.5
    with camera(0, latency_s=latency_s) as cam:
        before = time.time_ns()
        fake.frames.put(counter_image(2))
        fake.wait_grabs(3)
        frame = cam.capture()
        after = time.time_ns()
        fake.frames.put(None)
    assert read_counter(frame.image) == 2
    assert before - latency_s * 1e9 <= frame.t_ns <= after - latency_s * 1e9


def test_live_read_failures(fake: FakeCapture) -> None:
    fake.frames.put(counter_image(1))
    with camera("0") as cam:
        cam.capture()
        for _ in range(MAX_READ_FAILURES):
            fake.frames.put(None)
        with pytest.raises(DeviceError, match=f"{MAX_READ_FAILURES} reads failed in a row"):
            cam.capture(timeout_s=TIMEOUT_S)
        with pytest.raises(DeviceError, match="reads failed"):
            cam.capture()  # it stays failed until reconnected
        assert fake.released.wait(TIMEOUT_S)


def test_live_without_a_first_frame(fake: FakeCapture) -> None:
    cam = camera(0, timeout_s=SHORT_TIMEOUT_S)
    # the device answers its grab only later: connect gives up first, then joins the grabber
    late = threading.Timer(2 * SHORT_TIMEOUT_S, fake.frames.put, [None])
    late.start()
    try:
        with pytest.raises(DeviceTimeoutError, match="no frame within"):
            cam.connect()
    finally:
        late.join()
    assert fake.released.wait(TIMEOUT_S)
    assert not cam.is_connected


def test_live_failing_at_once(fake: FakeCapture) -> None:
    for _ in range(MAX_READ_FAILURES):
        fake.frames.put(None)
    with pytest.raises(DeviceNotConnectedError, match="reads failed"):
        camera(0).connect()


# -- live sources: the simulated camera's MJPEG stream --------------------------------------


@pytest.fixture
def loop() -> Iterator[LoopThread]:
    with LoopThread("test-camera-loop") as lt:
        yield lt


def test_mjpeg_stream_url(loop: LoopThread) -> None:
    render = CounterRender()
    srv = CameraServer(render, mjpeg_fps=50.0)
    loop.run(srv.start())
    try:
        with camera(srv.stream_url, timeout_s=TIMEOUT_S, width=48) as cam:
            frames = [cam.capture() for _ in range(3)]
            stamp = time.time_ns()
            fresh = cam.capture_after(stamp)
    finally:
        loop.run(srv.stop())
    counters = [read_counter(f.image) for f in [*frames, fresh]]
    assert counters == sorted(set(counters))  # each frame newer than the one before
    assert fresh.t_ns >= stamp
    assert fresh.image.shape == (HEIGHT_PX // 2, 48, 3)
    assert fresh.meta["native_size"] == f"{WIDTH_PX}x{HEIGHT_PX}"


def test_refused_stream_url() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        url = f"http://127.0.0.1:{s.getsockname()[1]}/stream.mjpg"
        with pytest.raises(DeviceNotConnectedError, match=f"cannot open '{url}'"):
            camera(url, timeout_s=1.0).connect()


# -- live sources: stream servers that misbehave ----------------------------------------------


@pytest.mark.parametrize(
    ("mode", "error"),
    [
        ("slow headers", DeviceTimeoutError),
        ("silent", DeviceTimeoutError),
        ("garbage", DeviceTimeoutError),  # FFmpeg reads on, for an end of the headers
        ("half-closed mid-headers", DeviceNotConnectedError),
    ],
)
def test_misbehaving_stream_server_ends_connect_in_time(
    loop: LoopThread, mode: str, error: type[DeviceError]
) -> None:
    peer = MisbehavingCamera([mode])
    peer.url = loop.run(peer.start())
    try:
        cam = camera(peer.url, timeout_s=PEER_TIMEOUT_S)
        started = time.monotonic()
        with pytest.raises(error, match="cannot open"):
            cam.connect()
        elapsed = time.monotonic() - started
        assert returned_in_time(elapsed, PEER_TIMEOUT_S), f"connect took {elapsed:.1f} s"
        assert not cam.is_connected
    finally:
        loop.run(peer.stop())


def capture_until_it_fails(cam: OpenCvCamera, started: float) -> None:
    """Capture the frames still in flight; the first capture to fail raises."""
    while True:
        cam.capture()
        assert returned_in_time(time.monotonic() - started, PEER_TIMEOUT_S)


def test_stalled_stream_times_out_and_the_grabber_stops(loop: LoopThread) -> None:
    counter = CounterRender()
    stalled, stall_over = threading.Event(), threading.Event()

    def render() -> Image:
        if stalled.is_set():
            stall_over.wait(PEER_TIMEOUT_S * 10)  # the stream stops sending frames
        return counter()

    srv = CameraServer(render, mjpeg_fps=50.0)
    loop.run(srv.start())
    try:
        with camera(srv.stream_url, timeout_s=PEER_TIMEOUT_S) as cam:
            cam.capture()
            stalled.set()
            started = time.monotonic()
            with pytest.raises(DeviceTimeoutError, match="no frame within"):
                capture_until_it_fails(cam, started)
        # disconnect joined the grabber: FFmpeg's read timeout ended its stuck grab
    finally:
        stall_over.set()
        loop.run(srv.stop())
