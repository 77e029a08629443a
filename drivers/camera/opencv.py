"""An OpenCV camera: a UVC device, a stream URL, a video file or a still image file.

``OpenCvCameraConfig.source`` chooses the kind:

- an ``int`` (or a string of digits) is a device index, a string with ``://`` a stream URL
  (FFmpeg: ``http://.../stream.mjpg``, ``rtsp://...``), another existing non-file path (a
  ``/dev/video*`` node) a device too. These are *live*: a grabber thread reads frames as the
  source gives them and keeps only the latest, so the driver's buffered frames never go
  stale and ``capture`` never blocks longer than its timeout even when ``read`` does. The
  thread owns the ``VideoCapture`` and releases it as it stops (on ``disconnect``).
- a file with an image suffix (``.png``, ``.jpg``, ...) is a *still*: read once with
  ``cv2.imread`` and returned (a copy) by every ``capture``, stamped at the call.
- any other file (or an image sequence pattern such as ``frame_%04d.png``) is a *video
  file*, read on demand: each ``capture`` is the file's next frame (a local read is bounded,
  so it runs on the caller's thread), which makes a recording replay one frame per capture.
  At the end of the file ``capture`` raises ``DeviceError`` ("end of video file") unless
  ``loop`` is set, when it starts again from the first frame.

``width``/``height`` (pixels) are asked of a device; a frame of any other size (a device
that does not honour them, a file) is resized to them (one of them alone keeps the aspect
ratio); ``meta["native_size"]`` keeps the size the source gave.

Timestamps are ``time.time_ns()``: for live sources when the grab returned (the driver
handed the frame over), minus the config's ``latency_s`` (the exposure-to-handover delay, 0
unless measured); for files and stills when ``capture`` read it.

Deadlines: ``connect`` opens the source and waits for a live source's first frame within
one ``timeout_s``; FFmpeg's open and read timeouts (``CAP_PROP_OPEN_TIMEOUT_MSEC``,
``CAP_PROP_READ_TIMEOUT_MSEC``, both ``timeout_s``) bound a stream URL's open (the whole
HTTP exchange, however slowly the server answers) and each grab, so the grabber thread
also stops within ``timeout_s`` of ``disconnect``; ``capture`` waits ``timeout_s`` for the
grabber's next frame.

Failures: a source that cannot be opened (no such file, device or stream) ->
``DeviceNotConnectedError`` naming it (``DeviceTimeoutError`` if a stream's open ran out
of time); frames that stop coming within the timeout -> ``DeviceTimeoutError``; a failed
read -> ``DeviceError`` (for a live source after ``MAX_READ_FAILURES`` in a row; the
camera then needs ``disconnect``/``connect``).
"""

from __future__ import annotations

import abc
import logging
import threading
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from drivers.base import Camera, Frame, Image
from drivers.camera.config import OpenCvCameraConfig
from drivers.deadline import Deadline
from drivers.errors import DeviceError, DeviceNotConnectedError, DeviceTimeoutError

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = frozenset(
    {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".pgm", ".ppm", ".pnm"}
)
#: consecutive failed grabs after which a live source is given up as failed
MAX_READ_FAILURES = 5
#: seconds between retries of a failed grab
READ_RETRY_S = 0.01
#: seconds ``disconnect`` waits for the grabber thread (a read stuck in the driver)
JOIN_TIMEOUT_S = 2.0
MIN_TIMEOUT_S = 1e-3
MS_PER_S = 1000
NS_PER_S = 1_000_000_000


def _to_bgr(image: npt.NDArray[Any]) -> Image:
    """Three-channel BGR ``uint8`` from grey, BGRA or BGR (16-bit images are scaled)."""
    if image.dtype != np.uint8:
        image = cv2.convertScaleAbs(image, alpha=255.0 / max(float(image.max()), 1.0))
    if image.ndim == 2 or image.shape[2] == 1:
        image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    elif image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    return np.asarray(image, dtype=np.uint8)


def _target_size(native: tuple[int, int], width: int | None, height: int | None) -> tuple[int, int]:
    """The (width, height) to deliver for a frame of ``native`` (width, height)."""
    w, h = native
    if width is not None and height is not None:
        return width, height
    if width is not None:
        return width, max(1, round(h * width / w))
    if height is not None:
        return max(1, round(w * height / h)), height
    return w, h


class _Source(abc.ABC):
    """One kind of source; ``read`` gives (image, t_ns, seq, meta) or raises DeviceError."""

    kind: str

    @abc.abstractmethod
    def read(self, timeout_s: float) -> tuple[Image, int, int, dict[str, str]]: ...

    @abc.abstractmethod
    def close(self) -> None: ...


class _StillSource(_Source):
    kind = "image"

    def __init__(self, image: Image) -> None:
        self._image = image
        self._seq = 0

    def read(self, timeout_s: float) -> tuple[Image, int, int, dict[str, str]]:
        self._seq += 1
        return self._image.copy(), time.time_ns(), self._seq, {}

    def close(self) -> None:
        pass


class _FileSource(_Source):
    kind = "file"

    def __init__(self, cap: cv2.VideoCapture, name: str, label: str, loop: bool) -> None:
        self._cap = cap
        self._name, self._label, self._loop = name, label, loop
        self._seq = 0
        self._in_pass = 0  # frames read since the (last) start of the file

    def read(self, timeout_s: float) -> tuple[Image, int, int, dict[str, str]]:
        ok, image = self._cap.read()
        if not ok and self._loop and self._in_pass > 0:
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            self._in_pass = 0
            ok, image = self._cap.read()
        if not ok or image is None:
            if self._in_pass > 0:
                raise DeviceError(
                    self._name, f"end of video file {self._label} after {self._in_pass} frames"
                )
            raise DeviceError(self._name, f"cannot read a frame from video file {self._label}")
        t_ns = time.time_ns()
        self._in_pass += 1
        self._seq += 1
        return _to_bgr(image), t_ns, self._seq, {"file_frame": str(self._in_pass - 1)}

    def close(self) -> None:
        self._cap.release()


class _LiveSource(_Source):
    """A grabber thread reading ``cap`` and keeping the latest frame."""

    kind = "live"

    def __init__(self, cap: cv2.VideoCapture, name: str, label: str, latency_ns: int) -> None:
        self._cap = cap
        self._name, self._label, self._latency_ns = name, label, latency_ns
        self._cond = threading.Condition()
        self._latest: tuple[Image, int, int] | None = None
        self._delivered = 0
        self._error: DeviceError | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"{name}-grabber", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        seq = failures = 0
        try:
            while not self._stop.is_set():
                ok = self._cap.grab()
                t_ns = time.time_ns() - self._latency_ns
                image = self._cap.retrieve()[1] if ok else None
                if image is None:
                    failures += 1
                    if failures >= MAX_READ_FAILURES:
                        raise DeviceError(
                            self._name, f"{self._label}: {failures} reads failed in a row"
                        )
                    self._stop.wait(READ_RETRY_S)
                    continue
                failures = 0
                seq += 1
                with self._cond:
                    self._latest = (_to_bgr(image), t_ns, seq)
                    self._cond.notify_all()
        except DeviceError as exc:
            self._fail(exc)
        except Exception as exc:  # an OpenCV error: keep it for the caller
            self._fail(DeviceError(self._name, f"{self._label}: read failed: {exc}"))
        finally:
            self._cap.release()
            with self._cond:
                if self._error is None and not self._stop.is_set():
                    self._error = DeviceError(self._name, f"{self._label}: grabber stopped")
                self._cond.notify_all()

    def _fail(self, exc: DeviceError) -> None:
        with self._cond:
            self._error = exc
            self._cond.notify_all()

    def read(self, timeout_s: float) -> tuple[Image, int, int, dict[str, str]]:
        """The latest frame not yet delivered, waiting up to ``timeout_s`` seconds."""
        with self._cond:
            fresh = self._cond.wait_for(
                lambda: (
                    self._error is not None
                    or self._stop.is_set()
                    or (self._latest is not None and self._latest[2] > self._delivered)
                ),
                timeout_s,
            )
            if self._error is not None:
                raise self._error
            if self._stop.is_set():
                raise DeviceNotConnectedError(self._name, f"{self._label}: disconnected")
            if not fresh or self._latest is None:
                raise DeviceTimeoutError(
                    self._name, f"{self._label}: no frame within {timeout_s:g} s"
                )
            image, t_ns, seq = self._latest
            self._delivered = seq
        return image, t_ns, seq, {}

    def wait_first(self, timeout_s: float) -> None:
        """Wait for the first frame: ``DeviceNotConnectedError`` if the source fails first,
        ``DeviceTimeoutError`` if none comes within ``timeout_s`` seconds."""
        with self._cond:
            self._cond.wait_for(
                lambda: self._latest is not None or self._error is not None, timeout_s
            )
            error, first = self._error, self._latest
        if error is not None:
            reason = str(error).removeprefix(f"{self._name}: ")
            raise DeviceNotConnectedError(self._name, reason) from error
        if first is None:
            raise DeviceTimeoutError(self._name, f"{self._label}: no frame within {timeout_s:g} s")

    def close(self) -> None:
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        if threading.current_thread() is not self._thread:
            self._thread.join(JOIN_TIMEOUT_S)
            if self._thread.is_alive():
                log.warning(
                    "%s: grabber thread stuck in a read; it exits when it returns", self._name
                )


class OpenCvCamera(Camera):
    """A ``cv2.VideoCapture`` (or still image) camera; see the module docstring for the
    kinds of source, the timestamps and the failures.

    ``capture(timeout_s=...)`` waits up to ``timeout_s`` seconds (default: the config's)
    for a live source's next frame. Frames' ``seq`` counts the source's frames from 1 since
    ``connect`` (for a live source gaps are frames grabbed and dropped as stale); ``meta``
    has ``source``, ``kind`` (``image``, ``file`` or ``live``) and ``native_size``
    (``WxH``). Thread-safe.
    """

    def __init__(self, config: OpenCvCameraConfig) -> None:
        self.config = config
        self.default_timeout_s = config.timeout_s
        self.label = repr(config.source)
        self._source: _Source | None = None
        self._lock = threading.Lock()

    # -- lifecycle --------------------------------------------------------------------------

    def connect(self) -> None:
        """Open the source and, for a live one, wait for its first frame, both within
        ``timeout_s``. ``DeviceNotConnectedError`` if it cannot be opened,
        ``DeviceTimeoutError`` if a stream's open or a live source's first frame is late."""
        with self._lock:
            if self._source is not None:
                return
            deadline = Deadline(self.config.timeout_s)
            source = self._open()
            if isinstance(source, _LiveSource):
                try:
                    source.wait_first(deadline.left())
                except DeviceError:
                    source.close()
                    raise
            self._source = source

    def disconnect(self) -> None:
        """Stop the grabber thread (if any) and release the source. Idempotent."""
        with self._lock:
            source, self._source = self._source, None
        if source is not None:
            source.close()

    @property
    def is_connected(self) -> bool:
        return self._source is not None

    def _open(self) -> _Source:
        source = self.config.source
        if isinstance(source, str) and source.strip().isdigit():
            source = int(source.strip())
        if isinstance(source, int):
            return self._open_live(source, self._open_capture(source))
        if "://" in source:
            timeout_ms = round(self.config.timeout_s * MS_PER_S)
            params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, timeout_ms]
            params += [cv2.CAP_PROP_READ_TIMEOUT_MSEC, timeout_ms]
            return self._open_live(source, self._open_capture(source, params))
        path = Path(source).expanduser()
        pattern = "%" in path.name
        if path.suffix.lower() in IMAGE_SUFFIXES and not pattern:
            return self._open_still(path)
        if pattern or path.is_file():
            cap = self._open_capture(str(path))
            return _FileSource(cap, self.name, self.label, self.config.loop)
        if path.exists():  # a device node
            return self._open_live(str(path), self._open_capture(str(path)))
        raise DeviceNotConnectedError(self.name, f"cannot open {self.label}: no such file")

    def _open_capture(self, source: int | str, params: list[int] | None = None) -> cv2.VideoCapture:
        started = time.monotonic()
        try:
            if params:
                cap = cv2.VideoCapture(source, cv2.CAP_ANY, params)
            else:
                cap = cv2.VideoCapture(source)
        except cv2.error as exc:
            raise DeviceNotConnectedError(self.name, f"cannot open {self.label}: {exc}") from exc
        if not cap.isOpened():
            cap.release()
            if params and time.monotonic() - started >= self.config.timeout_s:
                raise DeviceTimeoutError(
                    self.name, f"cannot open {self.label} within {self.config.timeout_s:g} s"
                )
            raise DeviceNotConnectedError(self.name, f"cannot open {self.label}")
        return cap

    def _open_still(self, path: Path) -> _StillSource:
        if not path.is_file():
            raise DeviceNotConnectedError(self.name, f"cannot open {self.label}: no such file")
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise DeviceNotConnectedError(
                self.name, f"cannot open {self.label}: not an image OpenCV can read"
            )
        return _StillSource(_to_bgr(image))

    def _open_live(self, source: int | str, cap: cv2.VideoCapture) -> _LiveSource:
        if self.config.width is not None:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.config.width)
        if self.config.height is not None:
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.config.height)
        latency_ns = round(self.config.latency_s * NS_PER_S)
        return _LiveSource(cap, self.name, self.label, latency_ns)

    # -- frames -----------------------------------------------------------------------------

    def capture(self, *, timeout_s: float | None = None) -> Frame:
        """The next frame (see the class docstring); ``DeviceNotConnectedError`` if not
        connected, ``DeviceTimeoutError`` or ``DeviceError`` as the module docstring says."""
        limit = max(timeout_s if timeout_s is not None else self.default_timeout_s, MIN_TIMEOUT_S)
        source = self._source
        if source is None:
            raise DeviceNotConnectedError(self.name, f"{self.label}: not connected")
        if isinstance(source, _LiveSource):
            image, t_ns, seq, meta = source.read(limit)
        else:
            with self._lock:
                if self._source is not source:
                    raise DeviceNotConnectedError(self.name, f"{self.label}: disconnected")
                image, t_ns, seq, meta = source.read(limit)
        native = (image.shape[1], image.shape[0])
        size = _target_size(native, self.config.width, self.config.height)
        if size != native:
            image = np.asarray(cv2.resize(image, size, interpolation=cv2.INTER_AREA), np.uint8)
        meta = {
            "source": str(self.config.source),
            "kind": source.kind,
            "native_size": f"{native[0]}x{native[1]}",
            **meta,
        }
        return Frame(image=image, t_ns=t_ns, seq=seq, meta=meta)
