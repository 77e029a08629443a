"""Dependencies: the app's state, its store and cell service, the API-key guard, and
``read`` (a store read from an async handler).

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
from api.state import CellFace, ServiceState
from eif_exec.store.base import JobStore, NotFoundError

API_KEY_HEADER = "X-API-Key"
_api_key = APIKeyHeader(
    name=API_KEY_HEADER,
    auto_error=False,
    description="Needed by every POST, PUT and DELETE when the service has API keys.",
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


async def require_api_key(
    state: StateDep, key: Annotated[str | None, Depends(_api_key)] = None
) -> None:
    """401 without a key, 403 with a wrong one; nothing to check when no keys are set."""
    keys = state.settings.api_keys
    if not keys:
        return
    if not key:
        raise HTTPException(401, "an API key is needed (X-API-Key)")
    given = key.encode("utf-8", "surrogateescape")
    if not any(hmac.compare_digest(given, k.encode()) for k in keys):
        raise HTTPException(403, "wrong API key")


Guarded = [Depends(require_api_key)]
"""``dependencies=`` of every mutating route."""


P = ParamSpec("P")
T = TypeVar("T")


async def read(store: JobStore, fn: Callable[P, T], *args: P.args, **kwargs: P.kwargs) -> T:
    """``fn(*args, **kwargs)``, a read of ``store``, from an async handler: on the event loop
    when the store's reads cannot wait on anything (``JobStore.reads_may_block`` false:
    SQLite's WAL readers never wait for a writer), else in the threadpool."""
    if store.reads_may_block:
        return await run_in_threadpool(fn, *args, **kwargs)
    return fn(*args, **kwargs)
