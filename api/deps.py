"""Dependencies: the app's state, its store and cell service, the API keys and their roles
(``Readers``, ``Guarded``, ``Admins``), and ``read`` (a store read from an async handler).

Every dependency is ``async``: FastAPI runs a sync one in the threadpool, and on a busy
process each such hop waits for the GIL behind the executor, perception and the simulator
(four hops made a GET's p99 half a second; docs/performance-history.md).
"""

from __future__ import annotations

import hmac
from collections.abc import Callable
from typing import Annotated, ParamSpec, TypeVar, cast

from fastapi.security import APIKeyHeader
from starlette.concurrency import run_in_threadpool

from api._fastapi import Depends, HTTPException, Request
from api.settings import ROLES, ApiKey, Role, Settings
from api.state import CellFace, ServiceState
from eif_exec.store.base import JobStore, NotFoundError

API_KEY_HEADER = "X-API-Key"
_api_key = APIKeyHeader(
    name=API_KEY_HEADER,
    auto_error=False,
    description="Needed by every POST, PUT and DELETE when the service has API keys (an "
    "operator's; the audit log and the deliveries an admin's), and by every read with "
    "protect_reads (a viewer's at least).",
)


async def get_state(request: Request) -> ServiceState:
    """The state the lifespan built (``RuntimeError`` outside a running app)."""
    state = getattr(request.app.state, "eif", None)
    if state is None:
        raise RuntimeError("the app is not running (serve it with lifespan on)")
    return cast(ServiceState, state)


StateDep = Annotated[ServiceState, Depends(get_state)]


async def get_store(state: StateDep) -> JobStore:
    return state.store


class NoCellError(NotFoundError):
    """A request about the cell to an API process that runs none (a fleet's API)."""


def app_cell(state: ServiceState) -> CellFace:
    """The app's cell (``NoCellError``, a 404, when it has none: a fleet's API)."""
    if state.cell is None:
        raise NoCellError(
            "no cell in this process: it is the API of the workers on its store; their cells"
            " are at /api/v1/cells"
        )
    return state.cell


async def get_service(state: StateDep) -> CellFace:
    return app_cell(state)


StoreDep = Annotated[JobStore, Depends(get_store)]
ServiceDep = Annotated[CellFace, Depends(get_service)]


KEY_COOKIE = "eif_key"
"""The cookie ``PUT /api/v1/session`` sets (HttpOnly, SameSite=Strict): the key of a
browser's reads that cannot carry a header (``<img>`` of the camera, ``EventSource``)."""
RANK: dict[Role, int] = {role: n for n, role in enumerate(ROLES)}


def key_of(settings: Settings, given: str | None) -> ApiKey | None:
    """The configured key ``given`` is (constant-time compares with every key), or None."""
    if not given:
        return None
    raw = given.encode("utf-8", "surrogateescape")
    found = None
    for k in settings.api_keys:
        if hmac.compare_digest(raw, k.key.encode("utf-8", "surrogateescape")):
            found = k
    return found


def _check(request: Request, state: ServiceState, key: str | None, need: Role | None) -> None:
    """401 without a key, 403 with a wrong one or one of a lesser role than ``need``
    (``None``: a read, checked only with ``protect_reads``); the key found is kept on the
    request for the audit log. Nothing to check when the service has no keys."""
    settings = state.settings
    if not settings.api_keys:
        return
    if not key and request.method in ("GET", "HEAD"):
        key = request.cookies.get(KEY_COOKIE)  # a browser's reads only: never a change
    if need is None and not settings.protect_reads:
        return
    if not key:
        raise HTTPException(401, "an API key is needed (X-API-Key)")
    found = key_of(settings, key)
    if found is None:
        raise HTTPException(403, "wrong API key")
    request.state.eif_key = found
    if need is not None and RANK[found.role] < RANK[need]:
        raise HTTPException(403, f"the key {found.name!r} is a {found.role}'s: this needs {need}")


async def require_reader(
    request: Request, state: StateDep, key: Annotated[str | None, Depends(_api_key)] = None
) -> None:
    """Reads: a key of any role when ``protect_reads`` is on (the header, or the cookie)."""
    _check(request, state, key, None)


async def require_api_key(
    request: Request, state: StateDep, key: Annotated[str | None, Depends(_api_key)] = None
) -> None:
    """State changes: an operator's key (or an admin's)."""
    _check(request, state, key, "operator")


async def require_admin(
    request: Request, state: StateDep, key: Annotated[str | None, Depends(_api_key)] = None
) -> None:
    """The audit log and the notification deliveries: an admin's key."""
    _check(request, state, key, "admin")


Readers = [Depends(require_reader)]
"""``dependencies=`` of every read (included with each router: its routes' rule unless
they have a stricter one)."""
Guarded = [Depends(require_api_key)]
"""``dependencies=`` of every mutating route (an operator's)."""
Admins = [Depends(require_admin)]
"""``dependencies=`` of the admin's routes."""


P = ParamSpec("P")
T = TypeVar("T")


async def read(store: JobStore, fn: Callable[P, T], *args: P.args, **kwargs: P.kwargs) -> T:
    """``fn(*args, **kwargs)``, a read of ``store``, from an async handler: on the event loop
    when the store's reads cannot wait on anything (``JobStore.reads_may_block`` false:
    SQLite's WAL readers never wait for a writer), else in the threadpool."""
    if store.reads_may_block:
        return await run_in_threadpool(fn, *args, **kwargs)
    return fn(*args, **kwargs)
