"""``/api/v1/plans/validate``: a dry run (load, check, compile; nothing stored)."""

from __future__ import annotations

from starlette.concurrency import run_in_threadpool

from api._fastapi import APIRouter, Request
from api.convert import API
from api.deps import Guarded, StateDep
from api.errors import AUTH, BODY, INVALID
from api.plan_input import read_plan
from api.routers._plan_body import PLAN_BODY, FormatQuery
from api.schemas import BrickLoad, ValidateOut

router = APIRouter(prefix=API, tags=["plans"])


@router.post(
    "/plans/validate",
    dependencies=Guarded,
    summary="Validate a plan (dry run)",
    description="The same bodies as `POST /jobs`: 200 with the compiled program's summary, "
    "or 422 with every error at its file, line and column. Nothing is stored.",
    responses={**INVALID, **BODY, **AUTH},
    openapi_extra=PLAN_BODY,
)
async def validate_plan(request: Request, state: StateDep, fmt: FormatQuery = None) -> ValidateOut:
    plan = await read_plan(request, state.settings.max_body_bytes, fmt)
    rp, program = await run_in_threadpool(state.service.compile, plan.text, plan.name, plan.fmt)
    loads = [
        BrickLoad(brick=s.brick, load=s.load, needs_support=s.needs_support)
        for s in program.steps
        if s.kind == "place" and s.load is not None
    ]
    return ValidateOut(
        plan=rp.name, bricks=program.bricks, steps=len(program.steps),
        travel_mm=program.travel_mm, loads=loads,
    )  # fmt: skip
