"""The simulated cell's HTTP camera: one JPEG per GET, and an MJPEG stream.

``make_camera_app(render)`` is a FastAPI app over a render callback (the EiF view of the
simulated world, a BGR ``uint8`` image). Endpoints:

- ``GET /snapshot.jpg``: renders *at request time*, so a GET sent after a move ended shows
  the world after it. The header ``X-Timestamp-Ns`` is ``time.time_ns()`` when the render
  began: the instant of the world state the image shows (which is what "captured after the
  move ended" compares against; the time the JPEG was finished would be later than the
  state it shows). ``X-Frame-Seq`` counts renders (1, 2, ...). A render that raises is a
  500 with the error as text.
- ``GET /stream.mjpg``: ``multipart/x-mixed-replace; boundary=frame`` at ``mjpeg_fps``,
  each part with ``Content-Type``, ``Content-Length``, ``X-Timestamp-Ns`` and
  ``X-Frame-Seq``. A render that raises ends the stream.
- ``GET /healthz``: ``ok``.

The render and the JPEG encoding run off the event loop on the app's own single worker
thread (which also serialises the render callback, so it need not be thread-safe): the other
simulated peers share the loop (the UR's RTDE stream at 125 Hz) and keep their rate while the
camera serves frames. The worker is started and joined by the app's lifespan, so serve the
app with lifespan events on (uvicorn's default).

``CameraServer`` runs the app with uvicorn on the *current* event loop (``start`` /
``stop``), as the other simulated peers run on a ``drivers.asyncloop.LoopThread``;
``AppServer`` does the same for any ASGI app.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
import threading
import time
import warnings
from collections.abc import AsyncIterator, Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import uvicorn

with warnings.catch_warnings():
    # fastapi's telemetry module imports opentelemetry._logs, which opentelemetry deprecates
    # on import (1.46); not ours to fix, and fatal under -W error (the test suite)
    warnings.filterwarnings(
        "ignore",
        message=r"The opentelemetry\._logs module is deprecated",
        category=DeprecationWarning,
    )
    from fastapi import FastAPI
    from fastapi.responses import PlainTextResponse, Response, StreamingResponse

log = logging.getLogger(__name__)

Image = npt.NDArray[np.uint8]
RenderFn = Callable[[], Image]
ClockFn = Callable[[], int]

TIMESTAMP_HEADER = "X-Timestamp-Ns"
SEQ_HEADER = "X-Frame-Seq"
MJPEG_BOUNDARY = "frame"
JPEG_MEDIA_TYPE = "image/jpeg"
NO_CACHE = "no-store"

DEFAULT_JPEG_QUALITY = 90
DEFAULT_MJPEG_FPS = 10.0
MAX_MJPEG_FPS = 120.0

#: seconds a response may still run after ``stop`` before its task is cancelled (MJPEG
#: streams end at once; uvicorn itself polls ``should_exit`` every 0.1 s)
GRACEFUL_SHUTDOWN_S = 2
#: seconds ``AppServer.start`` waits for uvicorn to start listening.
STARTUP_TIMEOUT_S = 10.0
STARTUP_POLL_S = 0.005
#: seconds between checks that the render worker has exited, at shutdown.
JOIN_POLL_S = 0.005
LISTEN_BACKLOG = 128
RENDER_THREAD_NAME = "camera-render"


class RenderError(RuntimeError):
    """The render callback raised, or gave something that is not a BGR uint8 image."""


@dataclass(frozen=True)
class EncodedFrame:
    """One rendered frame as JPEG bytes; ``t_ns`` is when its render began."""

    jpeg: bytes
    t_ns: int
    seq: int


class _CameraService:
    """The app's state: the render worker, the frame counter and the closing flag."""

    def __init__(self, render: RenderFn, jpeg_quality: int, clock: ClockFn) -> None:
        self._render = render
        self._params = [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality]
        self._clock = clock
        self._seq = 0
        self._seq_lock = threading.Lock()
        self._executor: ThreadPoolExecutor | None = None
        self._closing: asyncio.Event | None = None

    # -- lifecycle (the app's lifespan; runs on the serving loop) ---------------------------

    def open(self) -> None:
        self._closing = asyncio.Event()
        # one worker: renders are serialised, and the render callback need not be thread-safe
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix=RENDER_THREAD_NAME)

    def begin_close(self) -> None:
        """End the open MJPEG streams (their next frame is their last)."""
        if self._closing is not None:
            self._closing.set()

    async def close(self) -> None:
        """End the streams and join the render worker without blocking the loop."""
        self.begin_close()
        executor, self._executor = self._executor, None
        if executor is None:
            return
        # shutdown(wait=True) would block the loop for a render in flight: join elsewhere
        joiner = threading.Thread(
            target=executor.shutdown, kwargs={"cancel_futures": True}, name="camera-join"
        )
        joiner.start()
        while joiner.is_alive():
            await asyncio.sleep(JOIN_POLL_S)
        joiner.join()

    @property
    def closing(self) -> bool:
        return self._closing is not None and self._closing.is_set()

    # -- frames ------------------------------------------------------------------------------

    def _render_encode(self) -> EncodedFrame:
        """On the worker thread: stamp, render, encode."""
        t_ns = self._clock()
        try:
            image = self._render()
        except Exception as exc:
            raise RenderError(f"render failed: {type(exc).__name__}: {exc}") from exc
        if not (
            isinstance(image, np.ndarray)
            and image.dtype == np.uint8
            and (image.ndim == 2 or (image.ndim == 3 and image.shape[2] in (1, 3)))
        ):
            raise RenderError("render gave no BGR uint8 image")
        ok, buf = cv2.imencode(".jpg", image, self._params)
        if not ok:
            raise RenderError("JPEG encoding failed")
        with self._seq_lock:
            self._seq += 1
            seq = self._seq
        return EncodedFrame(buf.tobytes(), t_ns, seq)

    async def frame(self) -> EncodedFrame:
        """Render and encode a frame on the worker thread; ``RenderError`` if that fails,
        ``RuntimeError`` if the app is not running (its lifespan has not started)."""
        if self._executor is None:
            raise RuntimeError("the camera app is not running (serve it with lifespan on)")
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self._executor, self._render_encode)

    async def wait_closing(self, timeout_s: float) -> bool:
        """Sleep up to ``timeout_s`` seconds; True as soon as the app begins to close."""
        if self._closing is None:
            return False
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._closing.wait(), max(timeout_s, 0.0))
        return self._closing.is_set()


def _frame_headers(frame: EncodedFrame) -> dict[str, str]:
    return {
        TIMESTAMP_HEADER: str(frame.t_ns),
        SEQ_HEADER: str(frame.seq),
        "Cache-Control": NO_CACHE,
    }


def _mjpeg_part(frame: EncodedFrame) -> bytes:
    head = (
        f"--{MJPEG_BOUNDARY}\r\n"
        f"Content-Type: {JPEG_MEDIA_TYPE}\r\n"
        f"Content-Length: {len(frame.jpeg)}\r\n"
        f"{TIMESTAMP_HEADER}: {frame.t_ns}\r\n"
        f"{SEQ_HEADER}: {frame.seq}\r\n\r\n"
    )
    return head.encode("ascii") + frame.jpeg + b"\r\n"


def make_camera_app(
    render: RenderFn,
    *,
    jpeg_quality: int = DEFAULT_JPEG_QUALITY,
    mjpeg_fps: float = DEFAULT_MJPEG_FPS,
    clock: ClockFn = time.time_ns,
) -> FastAPI:
    """The HTTP camera app over ``render`` (see the module docstring).

    ``jpeg_quality`` is 0-100, ``mjpeg_fps`` the stream's frame rate in frames per second
    (0 < fps <= 120), ``clock`` gives the frame timestamps in ns (``time.time_ns``; tests
    substitute their own). ``ValueError`` on an option out of range.
    """
    if not 0 <= jpeg_quality <= 100:
        raise ValueError(f"jpeg_quality must be 0-100, not {jpeg_quality}")
    if not 0 < mjpeg_fps <= MAX_MJPEG_FPS:
        raise ValueError(f"mjpeg_fps must be in (0, {MAX_MJPEG_FPS:g}], not {mjpeg_fps}")
    service = _CameraService(render, jpeg_quality, clock)
    period_s = 1.0 / mjpeg_fps

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        service.open()
        try:
            yield
        finally:
            await service.close()

    app = FastAPI(title="EiF simulated camera", lifespan=lifespan, openapi_url=None)
    app.state.camera = service

    @app.get("/snapshot.jpg")
    async def snapshot() -> Response:
        try:
            frame = await service.frame()
        except RenderError as exc:
            log.warning("camera: %s", exc)
            return PlainTextResponse(str(exc), status_code=500)
        return Response(frame.jpeg, media_type=JPEG_MEDIA_TYPE, headers=_frame_headers(frame))

    @app.get("/stream.mjpg")
    async def stream() -> StreamingResponse:
        async def parts() -> AsyncIterator[bytes]:
            loop = asyncio.get_running_loop()
            next_t = loop.time()
            while not service.closing:
                try:
                    frame = await service.frame()
                except (RenderError, RuntimeError) as exc:
                    log.warning("camera: stream ends: %s", exc)
                    return
                yield _mjpeg_part(frame)
                next_t = max(next_t + period_s, loop.time())
                if await service.wait_closing(next_t - loop.time()):
                    return

        return StreamingResponse(
            parts(),
            media_type=f"multipart/x-mixed-replace; boundary={MJPEG_BOUNDARY}",
            headers={"Cache-Control": NO_CACHE},
        )

    @app.get("/healthz")
    async def healthz() -> PlainTextResponse:
        return PlainTextResponse("ok")

    return app


class _QuietServer(uvicorn.Server):
    """A uvicorn server that leaves the process's signal handlers alone (it runs as one task
    among the simulated peers, which its owner stops)."""

    @contextlib.contextmanager
    def capture_signals(self) -> Iterator[None]:
        yield


class AppServer:
    """Serve an ASGI app with uvicorn as a task on the current event loop.

    ``start`` binds the socket itself (so a port in use is an ``OSError`` here rather than
    uvicorn's ``sys.exit``), installs no signal handlers and logs at ``warning``.
    """

    def __init__(self, app: Any, *, name: str = "http") -> None:
        self.app = app
        self.name = name
        self._server: _QuietServer | None = None
        self._task: asyncio.Task[None] | None = None
        self.port: int | None = None
        self.host: str | None = None

    async def start(self, host: str = "127.0.0.1", port: int = 0) -> int:
        """Start serving on ``host``:``port`` (0: any free port); returns the bound port.
        ``OSError`` if the address cannot be bound, ``RuntimeError`` if already started or
        if uvicorn does not come up within ``STARTUP_TIMEOUT_S`` seconds."""
        if self._task is not None:
            raise RuntimeError(f"{self.name} server already started")
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_STREAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind((host, port))
            sock.listen(LISTEN_BACKLOG)
            sock.setblocking(False)
        except OSError:
            sock.close()
            raise
        config = uvicorn.Config(
            self.app,
            host=host,
            port=sock.getsockname()[1],
            http="h11",
            ws="none",
            lifespan="on",
            log_config=None,
            log_level="warning",
            access_log=False,
            timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S,
        )
        server = _QuietServer(config)

        async def serve() -> None:
            try:
                await server.serve(sockets=[sock])
            except SystemExit as exc:  # uvicorn exits on a failed startup: not in our loop
                raise RuntimeError(f"{self.name} server failed to start (exit {exc.code})") from exc
            except asyncio.CancelledError:
                await self._release_cancelled(server, sock)
                raise

        task = asyncio.get_running_loop().create_task(serve(), name=f"{self.name}-server")
        self._server, self._task = server, task
        deadline = time.monotonic() + STARTUP_TIMEOUT_S
        while not server.started:
            if task.done() or time.monotonic() > deadline:
                await self._abort()
                sock.close()
                raise RuntimeError(f"{self.name} server did not start on {host}:{port}")
            await asyncio.sleep(STARTUP_POLL_S)
        bound: int = sock.getsockname()[1]
        self.host, self.port = host, bound
        return bound

    async def _abort(self) -> None:
        task, self._task, self._server = self._task, None, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(BaseException):
                await task

    async def _release_cancelled(self, server: uvicorn.Server, sock: socket.socket) -> None:
        """The serving task was cancelled without ``stop`` (its ``LoopThread`` is closing):
        close the listener and the connections at once, and let the app let go of its own."""
        self.before_stop()
        server.force_exit = True  # no waiting for connections, no lifespan shutdown
        try:
            if server.started:
                await server.shutdown(sockets=[sock])
        finally:
            sock.close()
            await self.release()

    def before_stop(self) -> None:
        """Hook: called first by ``stop`` (e.g. to end open streams)."""

    async def release(self) -> None:
        """Hook: release what the app holds when the server is cancelled rather than stopped
        (a graceful ``stop`` runs the app's lifespan shutdown instead)."""

    async def stop(self) -> None:
        """Graceful shutdown: stop listening, let responses in progress finish (cancelled
        after ``GRACEFUL_SHUTDOWN_S`` seconds), close every connection and run the app's
        lifespan shutdown. Idempotent."""
        server, task = self._server, self._task
        if server is None or task is None:
            return
        self.before_stop()
        server.should_exit = True
        try:
            await task
        finally:
            self._server = self._task = None

    @property
    def url(self) -> str:
        """``http://host:port`` of the running server; ``RuntimeError`` if not started."""
        if self.port is None or self.host is None:
            raise RuntimeError(f"{self.name} server not started")
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}"


class CameraServer(AppServer):
    """The simulated HTTP camera served on the current event loop.

    ``CameraServer(render, jpeg_quality=..., mjpeg_fps=..., clock=...)`` takes the options
    of ``make_camera_app``. ``stop`` ends open MJPEG streams at once (after their current
    frame) rather than waiting for their clients to hang up.
    """

    def __init__(self, render: RenderFn, **app_options: Any) -> None:
        super().__init__(make_camera_app(render, **app_options), name="camera")
        self._service: _CameraService = self.app.state.camera

    def before_stop(self) -> None:
        self._service.begin_close()

    async def release(self) -> None:
        await self._service.close()

    @property
    def snapshot_url(self) -> str:
        return f"{self.url}/snapshot.jpg"

    @property
    def stream_url(self) -> str:
        return f"{self.url}/stream.mjpg"
