"""``/api/v1/plans/validate``: a dry run (load, check, compile; nothing stored)."""

from __future__ import annotations

import json
from dataclasses import asdict
from typing import Annotated

from api._fastapi import APIRouter, Query, Request
from api.convert import API
from api.deps import Guarded, StateDep
from api.errors import AUTH, BODY, INVALID
from api.plan_input import plan_work, read_plan
from api.routers import timing
from api.routers._plan_body import PLAN_BODY, FormatQuery
from api.schemas import BrickLoad, EstimateOut, ReachOut, ReachProblemOut, ValidateOut
from eif_exec.executor.config import MotionConfig
from eif_exec.executor.estimate import estimate, reach
from eif_exec.program import program_json
from perception.camera import CameraConfig

router = APIRouter(prefix=API, tags=["plans"])
router.include_router(timing.router)  # a job's timing beside its plan's estimate


@router.post(
    "/plans/validate",
    dependencies=Guarded,
    summary="Validate a plan (dry run)",
    description="The same bodies as `POST /jobs`: 200 with the compiled program's summary, "
    "or 422 with every error at its file, line and column. Nothing is stored.",
    responses={**INVALID, **BODY, **AUTH},
    openapi_extra=PLAN_BODY,
)
async def validate_plan(
    request: Request,
    state: StateDep,
    fmt: FormatQuery = None,
    with_program: Annotated[
        bool, Query(alias="program", description="include the compiled program")
    ] = False,
) -> ValidateOut:
    plan = await read_plan(request, state.settings.max_body_bytes, fmt)
    rp, program = await plan_work(
        request, plan.name, state.settings.max_plan_cpu_s, state.service.compile, plan.text,
        plan.name, plan.fmt,
    )  # fmt: skip
    loads = [
        BrickLoad(brick=s.brick, load=s.load, needs_support=s.needs_support)
        for s in program.steps
        if s.kind == "place" and s.load is not None
    ]
    # the default motion limits and peek height (a cell config's own are the worker's)
    motion, peek = MotionConfig(), CameraConfig().peek_height_mm
    timed = await plan_work(
        request, plan.name, state.settings.max_plan_cpu_s, estimate, program, motion, peek
    )
    problems = reach(program, motion, peek)
    return ValidateOut(
        plan=rp.name, bricks=program.bricks, steps=len(program.steps),
        travel_mm=program.travel_mm, loads=loads,
        estimate=EstimateOut.model_validate(timed.to_json()),
        reach=ReachOut(ok=not problems, reach_mm=motion.reach_mm,
                       problems=[ReachProblemOut.model_validate(asdict(p)) for p in problems]),
        program=json.loads(program_json(program)) if with_program else None,
    )  # fmt: skip
