"""The audit log: every state change asked of the API (each POST, PUT, PATCH and DELETE
under ``/api/``, refused ones too), with the name and role of the key that asked
(``deps._check`` keeps it on the request), the answer's status, the time and the client's
address: a row of the store's ``audit`` table (``GET /api/v1/audit``, an admin's) and a
line of the ``api.audit`` log."""

from __future__ import annotations

import logging
import time
from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any

from starlette.concurrency import run_in_threadpool

from api.settings import ApiKey
from eif_exec.store.base import AuditRecord, StoreError

log = logging.getLogger(__name__)

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

READS = frozenset({"GET", "HEAD", "OPTIONS"})
NO_KEY = "none"
"""The role the log gives a request that came without a valid key (the service has no
keys, or the request was refused for want of one)."""


def audited(scope: Scope) -> bool:
    return (
        scope["type"] == "http"
        and scope["method"] not in READS
        and str(scope.get("path", "")).startswith("/api/")
    )


class AuditLog:
    """ASGI middleware writing one audit entry per state change. The entry is stored before
    the last part of its answer is sent, so a client that has its answer finds the entry in
    ``GET /api/v1/audit`` (an answer that never finishes is logged when its handler ends)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if not audited(scope):
            await self.app(scope, receive, send)
            return
        status = 500
        written = False

        async def write() -> None:
            nonlocal written
            if written:
                return
            written = True
            await _store(scope, status)

        async def watched(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = int(message["status"])
            elif message["type"] == "http.response.body" and not message.get("more_body"):
                await write()
            await send(message)

        try:
            await self.app(scope, receive, watched)
        finally:
            await write()


async def _store(scope: Scope, status: int) -> None:
    state = getattr(scope["app"].state, "eif", None) if "app" in scope else None
    if state is None:
        return
    key = scope.get("state", {}).get("eif_key")
    client = scope.get("client")
    record = AuditRecord(
        t_ns=time.time_ns(),
        key_name=key.name if isinstance(key, ApiKey) else None,
        role=key.role if isinstance(key, ApiKey) else NO_KEY,
        method=scope["method"],
        path=str(scope.get("path", ""))[:2000],
        status=status,
        client=str(client[0]) if client else None,
    )
    log.info("%s %s %s by %s (%s) from %s", record.status, record.method, record.path,
             record.key_name or "-", record.role, record.client or "?")  # fmt: skip
    try:
        await run_in_threadpool(state.store.add_audit, record)
    except StoreError as exc:
        log.warning("audit entry not stored (%s %s): %s", record.method, record.path,
                    exc)  # fmt: skip
