"""``/healthz``, ``/readyz``, ``/metrics`` and the API's browsable page ``/docs`` (at the
root, outside ``/api/v1``)."""

from __future__ import annotations

import asyncio

from starlette.concurrency import run_in_threadpool
from starlette.responses import HTMLResponse

from api._fastapi import APIRouter, Response
from api.deps import Readers, StateDep, read
from api.errors import UNAVAILABLE
from api.metrics import CONTENT_TYPE
from api.schemas import HealthOut
from eif_exec.store.base import StoreUnavailableError

router = APIRouter(tags=["service"])


READY_TIMEOUT_S = 1.0


@router.get("/healthz", summary="Liveness", description="The process answers (nothing else is "
            "checked: see `/readyz`).")  # fmt: skip
async def healthz() -> HealthOut:
    return HealthOut()


@router.get(
    "/readyz",
    summary="Readiness",
    description="The job store answers within a second (503 with Retry-After otherwise, "
    "naming the store).",
    responses=UNAVAILABLE,
)
async def readyz(state: StateDep) -> HealthOut:
    try:
        await asyncio.wait_for(run_in_threadpool(state.store.ping), READY_TIMEOUT_S)
    except TimeoutError:
        raise StoreUnavailableError(
            f"{state.store!r}: no answer within {READY_TIMEOUT_S:g} s"
        ) from None
    return HealthOut()


@router.get(
    "/metrics",
    dependencies=Readers,
    summary="Prometheus metrics",
    description="Text exposition: `eif_jobs{state}`, `eif_steps_total`, "
    "`eif_defects_total{kind}`, `eif_servo_iterations_total`, "
    "`eif_perception_latency_seconds` (histogram), `eif_http_requests_total`.",
    response_class=Response,
    responses={200: {"content": {"text/plain": {"schema": {"type": "string"}}}}},
)
async def metrics(state: StateDep) -> Response:
    text = await read(state.store, state.metrics.render)  # the collectors read the store
    return Response(text, media_type=CONTENT_TYPE)


DOCS_HTML = """<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>eif-exec API</title>
<link rel="stylesheet" href="/vendor/swagger-ui/swagger-ui.css">
</head>
<body>
<div id="swagger-ui"></div>
<script src="/vendor/swagger-ui/swagger-ui-bundle.js"></script>
<script src="/js/docs.js"></script>
</body>
</html>
"""
"""Swagger UI from the service itself (``api/static/vendor/swagger-ui/``, from npm) and its
start-up in a file (``js/docs.js``): the page works offline and under the service's own
Content-Security-Policy, with no inline script and nothing from a CDN."""


@router.get("/docs", include_in_schema=False)
async def docs() -> HTMLResponse:
    return HTMLResponse(DOCS_HTML)
