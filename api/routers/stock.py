"""``/api/v1/jobs/{id}/stock-sheet``: which brick goes in which stock slot, and the operator's
confirmation that the stock is loaded (``eif_exec.stock_sheet``)."""

from __future__ import annotations

import logging

from pydantic import Field
from starlette.concurrency import run_in_threadpool

from api._fastapi import APIRouter
from api.convert import API, job_public
from api.deps import Guarded, StateDep
from api.errors import AUTH, CONFLICT, INVALID, NOT_FOUND
from api.schemas import JobPublic, _Out
from api.state import ServiceState
from eif_exec.executor.cellservice import INCLUDES_OPTION
from eif_exec.sources import PlanLibrary
from eif_exec.stock_sheet import STOCK_WAIT_REASON, stock_sheet
from eif_exec.store.base import IllegalTransitionError, JobRecord

log = logging.getLogger(__name__)

router = APIRouter(prefix=API, tags=["jobs"])


class StockSlotOut(_Out):
    slot: str = Field(description="the slot's id (`stock.slots[].id`, or `s1`... laid out)")
    station: bool = Field(description="a station (a dispenser refilled as it is used)")
    type: str = Field(description="the brick type it holds, e.g. `1x4`")
    at: tuple[int, int, int] = Field(description="stock-plate studs x, y and layer")
    rot: int
    color: str | int | list[int | float] | None = Field(
        description="the plan's colour of its brick (a name, #rrggbb, an LDraw code or RGB)"
    )
    bricks: list[str] = Field(description="the plan's bricks it holds, in pick order")


class StockSheetOut(_Out):
    job_id: str
    plan: str
    mode: str = Field(description="`assemble`: load these slots; `disassemble`: leave them empty")
    stock_studs: tuple[int, int]
    bricks: int
    slots: list[StockSlotOut]
    confirm_required: bool = Field(
        description="the job waits now, paused before its first step, for the confirmation"
    )


def waits_for_stock(record: JobRecord) -> bool:
    """The job is paused before its first step until its stock sheet is confirmed."""
    return record.state == "paused" and record.reason == STOCK_WAIT_REASON


def refuse_unconfirmed(state: ServiceState, job_id: str) -> None:
    """A resume of a job that waits for its stock sheet: 409, confirm it instead."""
    record = state.store.get_job(job_id)
    if waits_for_stock(record):
        raise IllegalTransitionError(
            job_id, record.state, "running",
            f"it waits for its stock sheet: POST {API}/jobs/{job_id}/stock-sheet/confirm",
        )  # fmt: skip


def _sheet(state: ServiceState, job_id: str) -> StockSheetOut:
    store = state.store
    record = store.get_job(job_id)
    source = store.job_source(job_id)
    files = record.options.get(INCLUDES_OPTION)
    loader = state.library.load if not isinstance(files, dict) else PlanLibrary(dict(files)).load
    rp = loader(source.text, record.plan, source.format)
    sheet = stock_sheet(rp, store.job_program(job_id))
    return StockSheetOut(
        job_id=job_id, plan=sheet.plan, mode=sheet.mode, stock_studs=sheet.stock_studs,
        bricks=sheet.bricks,
        slots=[
            StockSlotOut(slot=s.slot, station=s.station, type=s.type, at=s.at, rot=s.rot,
                         color=s.color, bricks=s.bricks)
            for s in sheet.slots
        ],
        confirm_required=waits_for_stock(record),
    )  # fmt: skip


@router.get(
    "/jobs/{job_id}/stock-sheet",
    summary="A job's stock sheet",
    description="Which brick goes in which stock slot before the job runs, in the order the "
    "slots are first used: each slot's id, place on the storage plate, brick type, colour "
    "and the bricks it holds. `confirm_required`: the job waits for `POST "
    "/jobs/{id}/stock-sheet/confirm` (the cell config's `executor.confirm_stock`).",
    responses={**NOT_FOUND, **INVALID},
)
async def get_stock_sheet(job_id: str, state: StateDep) -> StockSheetOut:
    return await run_in_threadpool(_sheet, state, job_id)


@router.post(
    "/jobs/{job_id}/stock-sheet/confirm",
    dependencies=Guarded,
    summary="Confirm a job's stock is loaded",
    description="The operator has loaded the stock as the sheet says: a job waiting for it "
    "(paused before its first step, `executor.confirm_stock`) starts. 409 for a job that "
    "does not wait for it.",
    responses={**NOT_FOUND, **CONFLICT, **AUTH, **INVALID},
)
def confirm_stock(job_id: str, state: StateDep) -> JobPublic:
    record = state.store.get_job(job_id)
    if not waits_for_stock(record):
        raise IllegalTransitionError(
            job_id, record.state, "running", "it does not wait for its stock sheet"
        )
    log.info("job %s: stock sheet confirmed", job_id)
    state.service.resume(job_id)
    return job_public(state.store.get_job(job_id))
