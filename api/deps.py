"""Dependencies: the app's state, its store and cell service, and the API-key guard."""

from __future__ import annotations

import hmac
from typing import Annotated, cast

from fastapi.security import APIKeyHeader

from api._fastapi import Depends, HTTPException, Request
from api.state import ServiceState
from eif_exec.executor.cellservice import CellService
from eif_exec.store.base import JobStore

API_KEY_HEADER = "X-API-Key"
_api_key = APIKeyHeader(
    name=API_KEY_HEADER,
    auto_error=False,
    description="Needed by every POST, PUT and DELETE when the service has API keys.",
)


def get_state(request: Request) -> ServiceState:
    """The state the lifespan built (``RuntimeError`` outside a running app)."""
    state = getattr(request.app.state, "eif", None)
    if state is None:
        raise RuntimeError("the app is not running (serve it with lifespan on)")
    return cast(ServiceState, state)


StateDep = Annotated[ServiceState, Depends(get_state)]


def get_store(state: StateDep) -> JobStore:
    return state.store


def get_service(state: StateDep) -> CellService:
    return state.service


StoreDep = Annotated[JobStore, Depends(get_store)]
ServiceDep = Annotated[CellService, Depends(get_service)]


def require_api_key(state: StateDep, key: Annotated[str | None, Depends(_api_key)] = None) -> None:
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
