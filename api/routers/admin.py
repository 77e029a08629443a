"""``/api/v1/audit``, ``/api/v1/webhooks/deliveries`` (an admin's) and ``/api/v1/session``
(the browser's read cookie)."""

from __future__ import annotations

from typing import Annotated

from api._fastapi import APIRouter, Header, HTTPException, Query, Request, Response
from api.convert import API
from api.deps import KEY_COOKIE, Admins, StateDep, StoreDep, key_of, read
from api.errors import AUTH, INVALID
from api.schemas import _Out, iso
from eif_exec.store.base import DeliveryState

router = APIRouter(prefix=API, tags=["admin"])
session_router = APIRouter(prefix=API, tags=["admin"])
"""``/session``: included without the readers' rule (``PUT`` checks the key it is given)."""


class AuditOut(_Out):
    """One state change asked of the API: by which key (its name; null: none or a wrong
    one) of which role (`none` without a valid key), what, the answer's status."""

    at: str
    key: str | None
    role: str
    method: str
    path: str
    status: int
    client: str | None


class AuditListOut(_Out):
    items: list[AuditOut]
    limit: int
    offset: int


class DeliveryOut(_Out):
    """One notification of one event to one target (a webhook's URL, or an Apprise URL with
    its secrets masked): `pending` while it is tried, then `delivered` or `failed`."""

    id: str
    target: str
    topic: str
    job_id: str
    seq: int
    outcome: DeliveryState
    attempts: int
    status: int | None
    error: str | None
    created_at: str
    updated_at: str


class DeliveryListOut(_Out):
    items: list[DeliveryOut]
    limit: int
    offset: int


Limit = Annotated[int, Query(ge=1, le=1000)]
Offset = Annotated[int, Query(ge=0, le=1_000_000_000)]


@router.get(
    "/audit",
    dependencies=Admins,
    summary="The audit log",
    description="Every state change asked of the API (each POST, PUT, PATCH and DELETE, "
    "refused ones too), newest first: which key (by name) did what, and the answer. The "
    "retention's deletions are by `retention`. An admin's key.",
    responses={**AUTH, **INVALID},
)
async def audit_log(store: StoreDep, limit: Limit = 100, offset: Offset = 0) -> AuditListOut:
    rows = await read(store, store.audit, limit, offset)
    return AuditListOut(
        items=[
            AuditOut(
                at=iso(r.t_ns) or "",
                key=r.key_name,
                role=r.role,
                method=r.method,
                path=r.path,
                status=r.status,
                client=r.client,
            )
            for r in rows
        ],
        limit=limit,
        offset=offset,
    )


@router.get(
    "/webhooks/deliveries",
    dependencies=Admins,
    summary="The notification deliveries",
    description="Each event sent to each webhook and Apprise target, newest first, with its "
    "outcome, attempts, the last HTTP status and error. An admin's key.",
    responses={**AUTH, **INVALID},
)
async def deliveries(
    store: StoreDep,
    limit: Limit = 100,
    offset: Offset = 0,
    outcome: Annotated[DeliveryState | None, Query(description="only these")] = None,
) -> DeliveryListOut:
    rows = await read(store, store.deliveries, limit, offset, outcome)
    return DeliveryListOut(
        items=[
            DeliveryOut(
                id=r.id,
                target=r.target,
                topic=r.topic,
                job_id=r.job_id,
                seq=r.seq,
                outcome=r.state,
                attempts=r.attempts,
                status=r.status,
                error=r.error,
                created_at=iso(r.created_ns) or "",
                updated_at=iso(r.updated_ns) or "",
            )
            for r in rows
        ],
        limit=limit,
        offset=offset,
    )


@session_router.put(
    "/session",
    status_code=204,
    summary="Keep the key for the browser's reads",
    description="Sets an HttpOnly, SameSite=Strict cookie holding the `X-API-Key` sent (401 "
    "without one, 403 if it is no key of the service): with `protect_reads`, what a browser "
    "reads without a header of its own (the camera's `<img>`, `EventSource`) carries it. "
    "The cookie counts for reads only: a state change always needs the header.",
    responses={**AUTH},
)
async def open_session(
    request: Request,
    state: StateDep,
    key: Annotated[str | None, Header(alias="X-API-Key", include_in_schema=False)] = None,
) -> Response:
    if state.settings.api_keys:
        if not key:
            raise HTTPException(401, "an API key is needed (X-API-Key)")
        found = key_of(state.settings, key)
        if found is None:
            raise HTTPException(403, "wrong API key")
        request.state.eif_key = found
    response = Response(status_code=204)
    if key:
        response.set_cookie(
            KEY_COOKIE, key, httponly=True, samesite="strict", path="/",
            secure=request.url.scheme == "https",
        )  # fmt: skip
    return response


@session_router.delete(
    "/session",
    status_code=204,
    summary="Forget the browser's key",
    description="Clears the cookie `PUT /session` set.",
)
async def close_session() -> Response:
    response = Response(status_code=204)
    response.delete_cookie(KEY_COOKIE, path="/", httponly=True, samesite="strict")
    return response
