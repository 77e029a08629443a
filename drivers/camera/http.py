"""A camera that serves one JPEG per HTTP GET (the simulated cell's ``/snapshot.jpg``).

Each ``capture`` GETs the snapshot URL over one reused ``httpx.Client`` connection and
decodes the JPEG with OpenCV. Timestamps: the ``X-Timestamp-Ns`` response header where the
server sends one (the simulated camera stamps the instant its render began, i.e. the world
state the image shows; it must share the client's clock, as it does on one host), otherwise
``time.time_ns()`` just before the request was sent. The request time, not the receive time:
a server that renders on request cannot show anything older than the request, whereas the
receive time would stamp the frame later than it was taken, which is the unsafe direction
for ``capture_after`` (a frame taken before a move ended must never pass for a later one).

Deadline: one per capture, ``timeout_s`` seconds for the connect, the request, the
headers and the body together, however the server paces its bytes (``DeadlineTransport``:
every socket operation gets the time left; httpx's own timeouts are per operation). A
capture that misses it raises ``DeviceTimeoutError`` within a scheduling slice of
``timeout_s``, on the caller's thread, and its connection is closed; the next capture
opens a new one. Environment proxies are not used (``trust_env=False``): the camera is on
the cell's own network, and a proxy would bypass the deadline.

Failures, each naming the URL: connection refused or lost -> ``DeviceNotConnectedError``; no
connection or complete answer within the timeout -> ``DeviceTimeoutError``; a status other
than 200, a body that is not a whole JPEG (or cannot be decoded), an answer that is not
HTTP or is cut off (the server closed mid-reply), a malformed timestamp header ->
``ProtocolError``.
"""

from __future__ import annotations

import threading
import time

import cv2
import httpcore
import httpx
import numpy as np

from drivers.base import Camera, Frame, Image
from drivers.camera.config import HttpCameraConfig
from drivers.camera.transport import DeadlineTransport
from drivers.deadline import Deadline
from drivers.errors import DeviceError, DeviceNotConnectedError, DeviceTimeoutError, ProtocolError

TIMESTAMP_HEADER = "x-timestamp-ns"
SEQ_HEADER = "x-frame-seq"
JPEG_SOI = b"\xff\xd8"
JPEG_EOI = b"\xff\xd9"
#: bytes some cameras send after the JPEG's end-of-image marker
JPEG_TRAILING_PADDING = b"\x00\r\n "
MAX_BODY_BYTES = 32 * 1024 * 1024
HTTP_OK = 200
ERROR_BODY_CHARS = 200
MIN_TIMEOUT_S = 1e-3


class HttpCamera(Camera):
    """A snapshot camera over HTTP (``HttpCameraConfig``): ``capture`` is one GET.

    ``capture(timeout_s=...)`` bounds the whole request, seconds (default: the config's
    ``timeout_s``), as one deadline; opening a connection is bounded by
    ``connect_timeout_s`` too. ``connect``
    takes one snapshot to check that the URL is a camera. Frames: ``seq`` counts this
    camera's frames from 1; ``meta`` has ``url``, ``t_source`` (``server`` or ``request``)
    and, if the server sends it, ``server_seq``. Thread-safe (captures are serialised).
    """

    def __init__(self, config: HttpCameraConfig) -> None:
        self.config = config
        self.url = config.url
        self.default_timeout_s = config.timeout_s
        self._client: httpx.Client | None = None
        self._transport: DeadlineTransport | None = None
        self._lock = threading.Lock()
        self._seq = 0

    # -- lifecycle --------------------------------------------------------------------------

    def connect(self) -> None:
        """Open the client and take one snapshot (discarded) to check that the URL serves
        JPEGs; the errors of ``capture`` on failure. No-op if connected."""
        with self._lock:
            if self._client is not None:
                return
            self._transport = DeadlineTransport()
            self._client = httpx.Client(
                transport=self._transport,
                timeout=self._timeout(self.config.timeout_s),
                follow_redirects=False,
                trust_env=False,
            )
            try:
                self._fetch(self.config.timeout_s)
            except DeviceError:
                client, self._client, self._transport = self._client, None, None
                client.close()
                raise
            self._seq = 0

    def disconnect(self) -> None:
        """Close the client and its connections. Idempotent."""
        with self._lock:
            client, self._client, self._transport = self._client, None, None
        if client is not None:
            client.close()

    @property
    def is_connected(self) -> bool:
        return self._client is not None

    # -- frames -----------------------------------------------------------------------------

    def capture(self, *, timeout_s: float | None = None) -> Frame:
        """One fresh frame: GET the URL, decode the JPEG (see the module docstring for the
        timestamp and the errors). ``timeout_s`` seconds bound the whole request."""
        with self._lock:
            image, t_ns, meta = self._fetch(timeout_s)
            self._seq += 1
            return Frame(image=image, t_ns=t_ns, seq=self._seq, meta=meta)

    def _fetch(self, timeout_s: float | None) -> tuple[Image, int, dict[str, str]]:
        """One GET, decoded: (image, t_ns, meta). The caller holds the lock."""
        limit = max(timeout_s if timeout_s is not None else self.default_timeout_s, MIN_TIMEOUT_S)
        client, transport = self._client, self._transport
        if client is None or transport is None:
            raise DeviceNotConnectedError(self.name, f"{self.url}: not connected")
        sent_ns = time.time_ns()
        transport.deadline = Deadline(limit)
        try:
            body, headers = self._get(client, limit)
        finally:
            transport.deadline = None
        image = self._decode(body, headers.get("content-type"))
        t_ns, t_source = self._timestamp(headers, sent_ns)
        meta = {"url": self.url, "t_source": t_source}
        if SEQ_HEADER in headers:
            meta["server_seq"] = headers[SEQ_HEADER]
        return image, t_ns, meta

    def _timeout(self, limit_s: float) -> httpx.Timeout:
        return httpx.Timeout(limit_s, connect=min(self.config.connect_timeout_s, limit_s))

    def _get(self, client: httpx.Client, limit_s: float) -> tuple[bytes, httpx.Headers]:
        """The body and headers of a 200 answer, read within ``limit_s`` seconds in all
        (the transport's deadline; httpx's own timeouts only bound each socket operation)."""
        try:
            with client.stream("GET", self.url, timeout=self._timeout(limit_s)) as response:
                if response.status_code != HTTP_OK:
                    text = response.read()[:ERROR_BODY_CHARS].decode("utf-8", "replace")
                    raise ProtocolError(
                        self.name,
                        f"GET {self.url}: HTTP {response.status_code} {response.reason_phrase}"
                        + (f": {text.strip()}" if text.strip() else ""),
                    )
                chunks: list[bytes] = []
                size = 0
                for chunk in response.iter_bytes():
                    chunks.append(chunk)
                    size += len(chunk)
                    if size > MAX_BODY_BYTES:
                        raise ProtocolError(
                            self.name, f"GET {self.url}: body over {MAX_BODY_BYTES} bytes"
                        )
                return b"".join(chunks), response.headers
        except (httpx.TimeoutException, httpcore.TimeoutException) as exc:
            raise DeviceTimeoutError(
                self.name,
                f"GET {self.url}: no complete answer within {limit_s:g} s ({_describe(exc)})",
            ) from exc
        except (httpx.NetworkError, httpcore.NetworkError) as exc:  # refused, reset, unreachable
            raise DeviceNotConnectedError(self.name, f"GET {self.url}: {_describe(exc)}") from exc
        except (httpx.HTTPError, httpcore.ProtocolError, httpcore.UnsupportedProtocol) as exc:
            # not HTTP, cut off mid-reply, a bad URL, ...
            raise ProtocolError(self.name, f"GET {self.url}: {_describe(exc)}") from exc

    def _decode(self, body: bytes, content_type: str | None) -> Image:
        if content_type is not None and not content_type.lower().startswith("image/"):
            raise ProtocolError(
                self.name, f"GET {self.url}: expected a JPEG image, got {content_type!r}"
            )
        if not body.startswith(JPEG_SOI):
            raise ProtocolError(self.name, f"GET {self.url}: the body is not a JPEG")
        if not body.rstrip(JPEG_TRAILING_PADDING).endswith(JPEG_EOI):
            # libjpeg decodes a truncated JPEG with a grey tail and only a warning
            raise ProtocolError(
                self.name, f"GET {self.url}: truncated JPEG ({len(body)} bytes, no end marker)"
            )
        image = cv2.imdecode(np.frombuffer(body, dtype=np.uint8), cv2.IMREAD_COLOR)
        if image is None or image.dtype != np.uint8 or image.ndim != 3:
            raise ProtocolError(self.name, f"GET {self.url}: undecodable JPEG")
        return np.asarray(image, dtype=np.uint8)

    def _timestamp(self, headers: httpx.Headers, sent_ns: int) -> tuple[int, str]:
        raw = headers.get(TIMESTAMP_HEADER)
        if raw is None:
            return sent_ns, "request"
        try:
            t_ns = int(raw)
        except ValueError:
            t_ns = -1
        if t_ns < 0:
            raise ProtocolError(self.name, f"GET {self.url}: bad {TIMESTAMP_HEADER}: {raw!r}")
        return t_ns, "server"


def _describe(exc: Exception) -> str:
    text = str(exc)
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__
