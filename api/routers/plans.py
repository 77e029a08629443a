"""``/api/v1/plans/validate``: a dry run (load, check, compile; nothing stored)."""

from __future__ import annotations

import json
from dataclasses import asdict
from typing import Annotated, Any

from api._fastapi import APIRouter, Query, Request, Response
from api.convert import API
from api.deps import Guarded, StateDep
from api.errors import AUTH, BODY, INVALID
from api.plan_input import plan_work, read_plan
from api.routers import timing
from api.routers._plan_body import PLAN_BODY, FormatQuery
from api.schemas import ValidateOut
from eif_exec.core.cancel import checkpoint
from eif_exec.executor.config import MotionConfig
from eif_exec.executor.estimate import Estimate, ReachProblem, estimate, reach
from eif_exec.program import Program, program_json
from perception.camera import CameraConfig

router = APIRouter(prefix=API, tags=["plans"])
router.include_router(timing.router)  # a job's timing beside its plan's estimate


@router.post(
    "/plans/validate",
    dependencies=Guarded,
    summary="Validate a plan (dry run)",
    description="The same bodies as `POST /jobs`: 200 with the compiled program's summary, "
    "or 422 with every error at its file, line and column. Nothing is stored.",
    response_model=ValidateOut,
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
) -> Response:
    plan = await read_plan(request, state.settings.max_body_bytes, fmt)
    compile_ = state.service.compile

    def check() -> bytes:
        """Load, compile, time and reach-check the plan, and write the answer: one piece of
        work under one ``max_plan_cpu_s`` (a plan near ``max_bricks`` spends most of it in
        the estimate, whose answer lists every step)."""
        rp, program = compile_(plan.text, plan.name, plan.fmt)
        # the default motion limits and peek height (a cell config's own are the worker's)
        motion, peek = MotionConfig(), CameraConfig().peek_height_mm
        timed = estimate(program, motion, peek)
        problems = reach(program, motion, peek)
        checkpoint()
        out = validate_out(rp.name, program, timed, motion, problems, with_program)
        return json.dumps(out, separators=(",", ":")).encode()

    body = await plan_work(request, plan.name, state.settings.max_plan_cpu_s, check)
    return Response(body, media_type="application/json")


def validate_out(
    name: str,
    program: Program,
    timed: Estimate,
    motion: MotionConfig,
    problems: list[ReachProblem],
    with_program: bool,
) -> dict[str, Any]:
    """``ValidateOut``'s JSON, written directly: for a plan near ``max_bricks`` the answer
    lists tens of thousands of steps, and building the model of it (then FastAPI checking
    it again) took longer than the estimate (``tests/api/test_jobs.py`` checks it against
    the model)."""
    return {
        "ok": True,
        "plan": name,
        "bricks": program.bricks,
        "steps": len(program.steps),
        "travel_mm": program.travel_mm,
        "loads": [
            {"brick": s.brick, "load": s.load, "needs_support": s.needs_support}
            for s in program.steps
            if s.kind == "place" and s.load is not None
        ],
        "estimate": timed.to_json(),
        "reach": {
            "ok": not problems,
            "reach_mm": motion.reach_mm,
            "problems": [asdict(p) for p in problems],
        },
        "program": json.loads(program_json(program)) if with_program else None,
    }
