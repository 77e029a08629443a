"""The app factory: ``create_app(settings)`` (nothing is built at import time).

The lifespan builds what the app serves and takes it down again: the SQLite store under
``settings.data_dir``, the cell's worker process (``api.embedded``: the cell from
``settings.cell_config``, or with ``settings.sim`` the simulated cell on ephemeral ports,
staged for each job, with the ``CellService`` that queues and runs jobs on it; with
``settings.one_process`` all of that in this process), and the metrics. At shutdown open
event and camera streams end, the running job stops at its next safe point (left
``interrupted``: resumable), the devices disconnect, the worker exits and the store closes.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator, Awaitable, Callable, MutableMapping
from pathlib import Path
from typing import Any

from starlette.concurrency import run_in_threadpool

from api import errors
from api._fastapi import FastAPI, JSONResponse, StaticFiles
from api.audit import AuditLog
from api.deps import Readers
from api.embedded import WorkerCell, WorkerSupervisor, start_worker, store_location
from api.fleet import FleetDesk, start_rescuer
from api.hub import EventHub, StoreFeed
from api.metrics import Metrics
from api.notify import Notifier, StoreNotices
from api.origin import SameOriginPolicy
from api.retention import Retention
from api.routers import admin, calibration, cell, defects, jobs, plans, stock, system, timelapse
from api.settings import Settings
from api.state import ServiceState
from eif_exec import __version__
from eif_exec.cell.open import LocalCell, open_cell
from eif_exec.core.errors import EifError
from eif_exec.executor.cellservice import CellService
from eif_exec.executor.link import ServiceCell
from eif_exec.sources import PlanLibrary
from eif_exec.store import open_store
from eif_exec.store.retry import API_RETRY, API_WAIT_S, retrying

log = logging.getLogger(__name__)

STORE_FILE = "eif.sqlite"
STATIC_DIR = Path(__file__).resolve().parent / "static"

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]


def build_state(settings: Settings, hub: EventHub) -> ServiceState:
    """Open the store, start the cell's worker process (``api.embedded``; with
    ``one_process`` bring the cell up and start its service here) (undone on any failure);
    the job events reach the SSE streams through ``hub``. Without a cell (neither ``sim``
    nor ``cell_config``) the app is an API of the workers on a shared store, its events
    heard through the store's notifications."""
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    with contextlib.ExitStack() as undo:
        raw = open_store(settings.store or settings.data_dir / STORE_FILE, wait_s=API_WAIT_S)
        undo.callback(raw.close)
        store = retrying(raw, API_RETRY)  # a cut connection retried, an outage a 503 at once
        notifier = Notifier.from_settings(settings, store)
        if notifier is not None:  # closed after the cell stops: its last events delivered
            undo.callback(notifier.close)
        notify = [] if notifier is None else [notifier.on_event]
        library = PlanLibrary.from_folder(
            settings.plan_library, max_bricks=settings.max_bricks, limit_name="max_bricks"
        )
        if (settings.sim or settings.cell_config is not None) and not settings.one_process:
            location = store_location(settings, settings.data_dir / STORE_FILE)
            worker = WorkerSupervisor(
                lambda listeners, on_lost: start_worker(settings, location, listeners, on_lost),
                store, settings.worker_restarts, [hub.publish, *notify],
            )  # fmt: skip
            undo.callback(worker.close)
            desk = WorkerCell(store, library, worker)
            state = ServiceState(
                settings=settings, store=store, service=desk, local=None, cell=desk,
                metrics=Metrics(store), library=library, hub=hub,
            )  # fmt: skip
            worker.listeners.append(state.on_event)
            _finish(state, notifier, undo)
            return state
        sim = None
        source: LocalCell | Path
        if settings.sim:
            from sim.cell import SimCell
            from sim.config import SimConfig

            sim = SimCell(
                SimConfig(
                    time_scale=settings.sim_time_scale,
                    seed=settings.sim_seed,
                    calibration_error_mm=settings.sim_calibration_error_mm,
                    calibration_yaw_deg=settings.sim_calibration_yaw_deg,
                )
            )
            source = sim
        elif settings.cell_config is not None:
            source = settings.cell_config
        else:
            stop = store.listen(StoreFeed(store, hub).on_event)
            if stop is None:
                raise ValueError(
                    "no cell: give a cell config (--cell FILE), --sim, or a store that "
                    "announces its events to an API apart from the workers (postgresql://...)"
                )
            undo.callback(stop)
            if notifier is not None:
                stop_notices = store.listen(StoreNotices(store, notifier.on_event))
                if stop_notices is not None:
                    undo.callback(stop_notices)
            undo.callback(start_rescuer(store))
            state = ServiceState(
                settings=settings, store=store, service=FleetDesk(store, library),
                local=None, cell=None, metrics=Metrics(store), library=library, hub=hub,
            )  # fmt: skip
            _finish(state, notifier, undo)
            return state
        # serve a cell that failed to connect anyway: /cell shows what is not connected
        opened = undo.enter_context(open_cell(source, require_connected=False))
        service = CellService(
            raw, opened.cell, settings.data_dir, stage=sim.stage if sim is not None else None,
            record=settings.record, loader=library.load,
        )  # fmt: skip
        state = ServiceState(
            settings=settings, store=store, service=service, local=service,
            cell=ServiceCell(service, sim is not None, opened.fault),
            metrics=Metrics(store), library=library, hub=hub, sim=sim,
        )  # fmt: skip
        service.subscribe(state.on_event)
        service.subscribe(hub.publish)
        for listener in notify:
            service.subscribe(listener)
        service.start()
        _finish(state, notifier, undo)
    return state


def _finish(state: ServiceState, notifier: Notifier | None, undo: contextlib.ExitStack) -> None:
    """The last of ``build_state``: the notifier kept, the retention started (it runs now and
    every ``retention_every_s``), and what ``close_state`` undoes handed to the state."""
    state.notifier = notifier
    undo.callback(Retention(state.settings, state.store).start())
    state.resources = undo.pop_all()


def close_state(state: ServiceState) -> None:
    """Stop the service (the running job at a safe point), then the cell and the store."""
    state.closing.set()
    try:
        if state.local is not None:
            state.local.stop()
    finally:
        state.resources.close()


class RequestCounter:
    """ASGI middleware counting requests by method, route template and status."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        status = 500

        async def counted(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = int(message["status"])
            await send(message)

        try:
            await self.app(scope, receive, counted)
        finally:
            state = getattr(scope["app"].state, "eif", None) if "app" in scope else None
            if state is not None:
                route = getattr(scope.get("route"), "path", None) or "unmatched"
                state.metrics.http.labels(scope["method"], route, str(status)).inc()


class SameOriginGuard:
    """ASGI middleware refusing a wrong ``Host`` (400) and a state change from another
    origin (403) before routing (``api.origin``; the body is the error handlers')."""

    def __init__(self, app: ASGIApp, policy: SameOriginPolicy) -> None:
        self.app = app
        self.policy = policy

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers: dict[str, str] = {}
        for name, value in scope["headers"]:  # the first of a repeated header counts
            headers.setdefault(name.decode("latin-1").lower(), value.decode("latin-1"))
        server = scope.get("server")
        local = (str(server[0]), int(server[1])) if server and server[1] is not None else None
        try:
            host = self.policy.check_host(headers.get("host"), local)
            self.policy.check_origin(scope["method"], scope["scheme"], host, headers)
        except EifError as exc:
            log.warning("%s %s: %s", scope["method"], scope["path"], exc)
            response = JSONResponse(errors.error_body(exc), status_code=errors.status_of(exc))
            await response(scope, receive, send)
            return
        await self.app(scope, receive, send)


CSP = (
    "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' blob: data:;"
    " connect-src 'self'; object-src 'none'; base-uri 'none'; form-action 'self';"
    " frame-ancestors 'none'"
)
"""The Content-Security-Policy of every page (the dashboard and ``/docs``, whose Swagger UI
is served from ``static/vendor/`` with its start-up in a file): own scripts and styles
only, never framed."""


class SecurityHeaders:
    """ASGI middleware adding ``X-Frame-Options: DENY``, the CSP and
    ``X-Content-Type-Options: nosniff`` to every response (refusals and errors too), and
    ``Referrer-Policy: same-origin``: no other site may frame the dashboard to trick a click
    on it, and no response is read as another type than it says."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        extra = [
            (b"x-frame-options", b"DENY"),
            (b"content-security-policy", CSP.encode()),
            (b"x-content-type-options", b"nosniff"),
            (b"referrer-policy", b"same-origin"),
        ]

        async def with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                present = {k.lower() for k, _ in message.get("headers", [])}
                headers = list(message.get("headers", []))
                headers += [(k, v) for k, v in extra if k not in present]
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, with_headers)


def create_app(settings: Settings) -> FastAPI:
    """The service's app for ``settings`` (served with lifespan events on)."""

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        hub = EventHub(asyncio.get_running_loop())
        state = await run_in_threadpool(build_state, settings, hub)
        app.state.eif = state
        try:
            yield
        finally:
            state.closing.set()
            await run_in_threadpool(close_state, state)
            app.state.eif = None

    app = FastAPI(
        title="eif-exec",
        version=__version__,
        summary="Assembly executive for robotic LEGO assembly with an Eye-in-Finger tool",
        description="Submit build plans, follow and control jobs, audit defects, watch the "
        "cell. Every POST, PUT and DELETE needs `X-API-Key` when the service has API keys, "
        "and is refused (403) when a page of another origin sends it; a `Host` the service "
        "does not answer to is a 400. See docs/api.md.",
        lifespan=lifespan,
        docs_url=None,  # api.routers.system serves /docs from static/vendor/ (offline)
        redoc_url=None,  # FastAPI's ReDoc page loads ReDoc from a CDN: not offered
    )
    app.state.eif = None
    errors.install(app)
    for module in (jobs, timelapse, stock, calibration, defects, cell, plans, admin):
        # every route's rule is at least a reader's (a key with protect_reads); state
        # changes need an operator's, the audit log an admin's (api.deps)
        app.include_router(module.router, dependencies=Readers)
    app.include_router(system.router)  # the probes are open; /metrics has its own rule
    app.include_router(admin.session_router)  # PUT checks the key it is given
    policy = SameOriginPolicy.build(settings.host, settings.allowed_hosts, settings.allowed_origins)
    app.add_middleware(SameOriginGuard, policy=policy)
    app.add_middleware(AuditLog)  # refused state changes are logged too
    app.add_middleware(RequestCounter)  # refused requests are counted too
    app.add_middleware(SecurityHeaders)  # outermost: on every response
    if STATIC_DIR.is_dir() and (STATIC_DIR / "index.html").is_file():
        app.mount("/", StaticFiles(directory=STATIC_DIR, html=True), name="dashboard")
    return app
