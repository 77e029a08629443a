"""Serving the app: the bind rule, ``serve`` (the CLI's ``eif-exec serve``), and
``BackgroundServer`` (uvicorn in a thread on an ephemeral port: tests and benchmarks).
Both serve on a listening socket of their own through the app's ``Guard``
(``api/guard.py``: connection caps and deadlines, refusals at the accept).

The bind rule: the service listens on a loopback address unless API keys are configured;
anywhere else it refuses to start (``BindRefusedError``), since without keys anyone who
can reach the port could move the arm.

The API's priority (``api_nice``, default 0: off): once ``serve`` has started the cell's
worker process, every thread of the API process but the one that starts the workers
(restarts included) runs at ``api_nice`` above the nice value it had: on contended cores
the worker, which drives the arm, is served first and the requests wait (the arm's
protective stops are the controller's and the worker's own, not the API's). Off by
default: under a slowloris on oversubscribed cores it gained no measurable pace (the API's
part is a few hundredths of a core, below its share anyway) and made another address's
answers ten times slower (docs/security.md).
"""

from __future__ import annotations

import contextlib
import ipaddress
import logging
import os
import socket
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import uvicorn

from api.app import create_app
from api.embedded import SUPERVISOR_THREAD
from api.guard import guard_for
from api.settings import Settings
from eif_exec.core.errors import EifError

STARTUP_TIMEOUT_S = 240.0  # the lifespan waits for the worker process's cell
GRACEFUL_SHUTDOWN_S = 3
STARTUP_FAILURE = 3  # uvicorn's exit status when the lifespan failed

log = logging.getLogger(__name__)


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


def lower_api_priority(by: int) -> list[int]:
    """Every thread of this process but the workers' supervisor at ``by`` above the
    supervisor's nice value (none lowered below where it is); the threads lowered. Nothing
    when no worker supervisor runs (no worker process of this one to make room for).
    Threads started later inherit their starter's value."""
    keep = {t.native_id for t in threading.enumerate() if t.name == SUPERVISOR_THREAD}
    tasks = Path("/proc/self/task")  # Linux: a thread's own nice value
    if by <= 0 or not keep or None in keep or not tasks.is_dir():
        return []
    base = min(os.getpriority(os.PRIO_PROCESS, tid) for tid in keep if tid is not None)
    target = min(19, base + by)
    lowered = []
    for task in tasks.iterdir():
        tid = int(task.name)
        if tid in keep:
            continue
        with contextlib.suppress(OSError):  # a thread that just ended
            if os.getpriority(os.PRIO_PROCESS, tid) < target:
                os.setpriority(os.PRIO_PROCESS, tid, target)
                lowered.append(tid)
    return lowered


class _ServiceServer(uvicorn.Server):
    """``serve``'s server: once started (the lifespan has started the worker process), the
    API's threads at ``api_nice``."""

    def __init__(self, config: uvicorn.Config, api_nice: int) -> None:
        super().__init__(config)
        self.api_nice = api_nice

    async def startup(self, sockets: list[socket.socket] | None = None) -> None:
        await super().startup(sockets)
        if self.started and (lowered := lower_api_priority(self.api_nice)):
            log.info("the API's %d threads run at nice +%d of its worker's (api_nice)",
                     len(lowered), self.api_nice)  # fmt: skip


def serve(settings: Settings) -> None:
    """Run the service in the foreground until SIGINT/SIGTERM (``BindRefusedError`` first)."""
    check_bind(settings)
    guard = guard_for(settings)
    config = uvicorn.Config(
        create_app(settings),
        host=settings.host,
        port=settings.port,
        http=guard.protocol,
        lifespan="on",
        timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S,
        log_level="info",
    )
    sock = guard.listener(listen_socket(settings.host, settings.port))
    server = _ServiceServer(config, settings.api_nice)
    try:
        log.info("serving on %s:%d", settings.host, sock.getsockname()[1])
        server.run(sockets=[sock])
    finally:
        guard.close()
        sock.close()
    if not server.started:
        sys.exit(STARTUP_FAILURE)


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
        self.guard = guard_for(settings)
        self.port: int | None = None

    def start(self) -> str:
        host = self.settings.host
        sock = self.guard.listener(listen_socket(host, self.settings.port))
        self._sock = sock
        self.port = sock.getsockname()[1]
        config = uvicorn.Config(
            self.app, host=host, port=self.port, lifespan="on", http=self.guard.protocol,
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
        self.guard.close()

    def __enter__(self) -> BackgroundServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
