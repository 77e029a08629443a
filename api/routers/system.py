"""``/healthz``, ``/readyz`` and ``/metrics`` (at the root, outside ``/api/v1``)."""

from __future__ import annotations

import asyncio

from starlette.concurrency import run_in_threadpool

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
