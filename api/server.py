"""Serving the app: the bind rule, ``serve`` (the CLI's ``eif-exec serve``), and
``BackgroundServer`` (uvicorn in a thread on an ephemeral port: tests and benchmarks).

The bind rule: the service listens on a loopback address unless API keys are configured;
anywhere else it refuses to start (``BindRefusedError``), since without keys anyone who
can reach the port could move the arm.
"""

from __future__ import annotations

import contextlib
import ipaddress
import socket
import threading
import time
from collections.abc import Iterator
from typing import Any

import uvicorn

from api.app import create_app
from api.guard import protocol_for
from api.settings import Settings
from eif_exec.core.errors import EifError

STARTUP_TIMEOUT_S = 240.0  # the lifespan waits for the worker process's cell
GRACEFUL_SHUTDOWN_S = 3


class BindRefusedError(EifError):
    """A non-loopback address without API keys."""


def is_loopback(host: str) -> bool:
    """Whether ``host`` is a loopback address (``localhost`` counts; names otherwise not)."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def check_bind(settings: Settings) -> None:
    """``BindRefusedError`` unless the host is loopback or API keys are configured."""
    if not is_loopback(settings.host) and not settings.api_keys:
        raise BindRefusedError(
            f"refusing to listen on {settings.host}: without API keys the service binds only "
            "to a loopback address (set EIF_API_KEYS=key1,key2 or api_keys in the config file)"
        )


def serve(settings: Settings) -> None:
    """Run the service in the foreground until SIGINT/SIGTERM (``BindRefusedError`` first)."""
    check_bind(settings)
    uvicorn.run(
        create_app(settings),
        host=settings.host,
        port=settings.port,
        http=protocol_for(settings),
        lifespan="on",
        timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S,
        log_level="info",
    )


def listen_socket(host: str, port: int) -> socket.socket:
    """A listening TCP socket whose connections send without delay (TCP_NODELAY).

    IPPROTO_TCP is named outright: asyncio sets TCP_NODELAY only on a socket whose proto
    says TCP, and an accepted socket inherits the listener's (0 by default: Nagle's
    algorithm and the peer's delayed ACK then hold a response ~40 ms). The option is set on
    the listener too (Linux copies it to accepted sockets)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.bind((host, port))
        sock.listen(128)
    except BaseException:
        sock.close()
        raise
    return sock


class _QuietServer(uvicorn.Server):
    """A uvicorn server that installs no signal handlers (it runs in a thread)."""

    @contextlib.contextmanager
    def capture_signals(self) -> Iterator[None]:
        yield


class BackgroundServer:
    """The app served by uvicorn in a background thread; ``url`` once started.

    ``start`` binds ``host:port`` (0: an ephemeral port) itself, so the port is known before
    uvicorn runs; ``stop`` ends open streams, shuts uvicorn down (the app's lifespan stops
    the cell and the store) and joins the thread. Use as a context manager.
    """

    def __init__(self, settings: Settings, app: Any | None = None) -> None:
        check_bind(settings)
        self.settings = settings
        self.app = app if app is not None else create_app(settings)
        self._server: _QuietServer | None = None
        self._thread: threading.Thread | None = None
        self._sock: socket.socket | None = None
        self.port: int | None = None

    def start(self) -> str:
        host = self.settings.host
        sock = listen_socket(host, self.settings.port)
        self._sock = sock
        self.port = sock.getsockname()[1]
        config = uvicorn.Config(
            self.app, host=host, port=self.port, lifespan="on", http=protocol_for(self.settings),
            ws="none",
            log_config=None, log_level="warning", access_log=False,
            timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S,
        )  # fmt: skip
        server = _QuietServer(config)
        self._server = server
        self._thread = threading.Thread(
            target=server.run, kwargs={"sockets": [sock]}, name="api-server", daemon=True
        )
        self._thread.start()
        deadline = time.monotonic() + STARTUP_TIMEOUT_S
        while not server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                self.stop()
                raise RuntimeError("the API server did not start")
            time.sleep(0.01)
        return self.url

    @property
    def url(self) -> str:
        if self.port is None:
            raise RuntimeError("the server is not started")
        host = self.settings.host
        return f"http://[{host}]:{self.port}" if ":" in host else f"http://{host}:{self.port}"

    def stop(self) -> None:
        """Idempotent."""
        server, thread, sock = self._server, self._thread, self._sock
        self._server = self._thread = self._sock = None
        state = getattr(self.app.state, "eif", None)
        if state is not None:
            state.closing.set()
        if server is not None:
            server.should_exit = True
        if thread is not None:
            thread.join(60)
        if sock is not None:
            sock.close()

    def __enter__(self) -> BackgroundServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
