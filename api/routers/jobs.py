"""``/api/v1/jobs`` and ``/api/v1/queue``: submit, list, follow and control jobs."""

from __future__ import annotations

import asyncio
import logging
import re
import shutil
import time
from collections.abc import AsyncIterator, Iterator
from pathlib import Path
from typing import Annotated

from starlette.concurrency import run_in_threadpool

from api._fastapi import APIRouter, Header, Query, Request, Response, StreamingResponse
from api.convert import API, job_public, step_out
from api.deps import Guarded, StateDep, StoreDep, read
from api.errors import (
    AUTH,
    BODY,
    CONFLICT,
    INVALID,
    NOT_FOUND,
    UNAVAILABLE,
    DiskBudgetError,
    NoRecordingError,
    QueueFullError,
    StreamsFullError,
)
from api.plan_input import plan_work, read_plan
from api.retention import delete_job_and_files
from api.routers._plan_body import PLAN_BODY, FormatQuery
from api.routers.stock import refuse_unconfirmed
from api.schemas import ErrorOut, JobListOut, JobPublic, QueueMoveIn, QueueOut, StepListOut
from api.streams import CountedStreamingResponse, OpenStreams
from eif_exec.core.errors import PlanError
from eif_exec.events import TERMINAL_STATES, Event, JobState, JobStateChanged
from eif_exec.executor.service import recording_path
from eif_exec.recorder import complete_prefix
from eif_exec.sources import Format
from eif_exec.store.base import JobNotFoundError, JobRecord, NotFinishedError

log = logging.getLogger(__name__)
router = APIRouter(prefix=API, tags=["jobs"])

_JOB_ID = re.compile(r"[0-9a-z]{16}")
CHUNK = 256 * 1024
POLL_S = 0.5
REPLAY_PAGE = 500
TRANSITION_NOTE = (
    " The change happens at the job's next safe point: the returned job may still show the "
    "old state; follow `/jobs/{id}/events` for the `job_state` event."
)


def check_disk(folder: Path, min_free_mb: int) -> None:
    """``DiskBudgetError`` if ``folder``'s disk (its nearest existing parent's) has less than
    ``min_free_mb`` free."""
    where = folder
    while not where.exists() and where != where.parent:
        where = where.parent
    free_mb = shutil.disk_usage(where).free // (1024 * 1024)
    if free_mb < min_free_mb:
        raise DiskBudgetError(
            f"{free_mb} MB free on the data folder's disk, under the budget of {min_free_mb}"
            " MB (setting min_free_disk_mb): no new job until space is freed"
        )


JOB_HEADERS = {
    "Location": {"schema": {"type": "string"}, "description": "the (first) job"},
    "X-EIF-Job-Ids": {"schema": {"type": "string"}, "description": "every job queued, by id"},
}


@router.post(
    "/jobs",
    status_code=201,
    dependencies=Guarded,
    summary="Submit a plan",
    description="Validate and compile a plan for this cell, then queue it: after the queued "
    "jobs of its `priority` or higher, before those of lower priority (FIFO among equals); "
    "`copies` queues that many jobs of it. The plan is the body (see the content types); "
    "`?format=` overrides the detection. 201 with the (first) job and its `Location`, every "
    "job's id in `X-EIF-Job-Ids`; 422 with every plan error at its file, line and column.",
    responses={
        201: {"headers": JOB_HEADERS},
        **INVALID,
        **BODY,
        **AUTH,
        429: {"model": ErrorOut, "description": "The queue is full (setting max_queued_jobs)"},
        507: {"model": ErrorOut, "description": "Too little free disk (min_free_disk_mb)"},
    },
    openapi_extra=PLAN_BODY,
)
async def submit_job(
    request: Request,
    response: Response,
    state: StateDep,
    fmt: FormatQuery = None,
    cell: CellQuery = None,
    priority: PriorityQuery = 0,
    copies: CopiesQuery = 1,
) -> JobPublic:
    plan = await read_plan(request, state.settings.max_body_bytes, fmt)
    options: dict[str, object] = {"source_name": plan.name}
    return await _queue_jobs(state, response, plan.text, plan.name, plan.fmt, options, cell,
                             priority, copies, request=request)  # fmt: skip


CellQuery = Annotated[
    str | None, Query(max_length=200, description="the cell to run it (GET /cells); default: any")
]
PriorityQuery = Annotated[
    int,
    Query(
        ge=-1000, le=1000,
        description="higher runs first; a job joins the queue after those of its priority or "
        "higher (equal priorities run in submission order)",
    ),
]  # fmt: skip
CopiesQuery = Annotated[
    int, Query(ge=1, le=100, description="queue this many jobs of the plan, one after another")
]
JOB_IDS_HEADER = "X-EIF-Job-Ids"


async def _queue_jobs(
    state: StateDep,
    response: Response,
    text: str,
    name: str,
    fmt: Format,
    options: dict[str, object],
    cell: str | None,
    priority: int,
    copies: int,
    request: Request | None = None,
) -> JobPublic:
    """Check the disk and the queue's room, queue ``copies`` jobs; the first (``Location``),
    every id in ``X-EIF-Job-Ids``. With the ``request`` that sent the plan, its check stops
    when the client goes (``plan_work``)."""
    check_disk(state.settings.data_dir, state.settings.min_free_disk_mb)
    limit = state.settings.max_queued_jobs
    queued = (await read(state.store, state.store.count_jobs_by_state))["queued"]
    if queued + copies > limit:
        more = f" (and {copies} copies asked)" if copies > 1 else ""
        raise QueueFullError(
            f"the queue holds {queued} jobs{more}, the limit (setting max_queued_jobs) is "
            f"{limit}: submit again once some have run"
        )
    submit = state.service.submit_jobs
    args = (text, name, fmt, options, cell, priority, copies)
    if request is None:
        records = await run_in_threadpool(submit, *args)
    else:
        records = await plan_work(request, name, state.settings.max_plan_cpu_s, submit, *args)
    response.headers["Location"] = f"{API}/jobs/{records[0].id}"
    response.headers[JOB_IDS_HEADER] = ",".join(r.id for r in records)
    return job_public(records[0])


@router.get(
    "/jobs",
    summary="List jobs",
    description="Jobs newest first, optionally only those in the given states (repeat "
    "`state`), paged by `limit` and `offset`; `total` counts every match.",
    responses={**INVALID},
)
async def list_jobs(
    store: StoreDep,
    state: Annotated[list[JobState] | None, Query(description="only jobs in these states")] = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
    offset: Annotated[int, Query(ge=0, le=1_000_000_000)] = 0,
) -> JobListOut:
    states = list(dict.fromkeys(state)) if state else None
    records = await read(store, store.list_jobs, states, limit, offset)
    counts = await read(store, store.count_jobs_by_state)
    total = sum(n for s, n in counts.items() if states is None or s in states)
    now = time.time_ns()
    return JobListOut(
        items=[job_public(r, now) for r in records], limit=limit, offset=offset, total=total
    )


@router.get("/jobs/{job_id}", summary="One job", responses={**NOT_FOUND, **INVALID})
async def get_job(job_id: str, store: StoreDep) -> JobPublic:
    return job_public(await read(store, store.get_job, job_id))


@router.delete(
    "/jobs/{job_id}",
    status_code=204,
    dependencies=Guarded,
    summary="Delete a queued or a finished job",
    description="A job that has not started leaves the queue; a finished one (completed, "
    "failed, cancelled) is deleted with its events, steps, defects and files (its recording "
    "and its video). 409 in any other state (cancel it first).",
    responses={**NOT_FOUND, **CONFLICT, **AUTH, **INVALID},
)
def remove_job(job_id: str, state: StateDep) -> Response:
    record = state.store.get_job(job_id)
    if record.state in TERMINAL_STATES:
        delete_finished(state, record.id)
    else:
        state.service.remove_queued(job_id)
    return Response(status_code=204)


def delete_finished(state: StateDep, job_id: str) -> None:
    """A finished job's row, then its files (``api.retention``: the same deletion)."""
    if not _JOB_ID.fullmatch(job_id):  # the files are found by the stored id only
        raise JobNotFoundError(job_id)
    size = delete_job_and_files(state.store, state.settings.data_dir, job_id)
    log.info("job %s deleted with %d bytes of files", job_id, size)


@router.get(
    "/jobs/{job_id}/steps",
    summary="A job's finished steps",
    description="In the order they finished; a step run again has one entry per attempt.",
    responses={**NOT_FOUND, **INVALID},
)
async def job_steps(job_id: str, store: StoreDep) -> StepListOut:
    return StepListOut(items=[step_out(s) for s in await read(store, store.steps, job_id)])


@router.get(
    "/jobs/{job_id}/program",
    summary="A job's compiled program",
    description="The program the job runs (`eif-exec compile --json`): its steps with their "
    "targets in the plate and robot frames.",
    response_class=Response,
    responses={
        200: {"content": {"application/json": {"schema": {"type": "object"}}}},
        **NOT_FOUND,
        **INVALID,
    },
)
def job_program(job_id: str, store: StoreDep) -> Response:
    # the stored text as it is: never the program parsed and written again (a 10,000-brick
    # program is a few MB of text and ten times that as objects)
    return Response(store.job_program_text(job_id), media_type="application/json")


def _control(verb: str, summary: str, description: str) -> dict[str, object]:
    return {
        "path": f"/jobs/{{job_id}}/{verb}",
        "dependencies": Guarded,
        "summary": summary,
        "description": description + TRANSITION_NOTE + " 409 with the state on an illegal one.",
        "responses": {**NOT_FOUND, **CONFLICT, **AUTH, **INVALID},
    }


@router.post(
    **_control("pause", "Pause a running job", "Pause at the next safe point (between steps).")  # type: ignore[arg-type]
)
def pause_job(job_id: str, state: StateDep) -> JobPublic:
    state.service.pause(job_id)
    return job_public(state.store.get_job(job_id))


@router.post(
    **_control(  # type: ignore[arg-type]
        "resume",
        "Resume a paused or interrupted job",
        "A paused job continues; an interrupted one (the service stopped mid-run) runs next.",
    )
)
def resume_job(job_id: str, state: StateDep) -> JobPublic:
    refuse_unconfirmed(state, job_id)  # a job waiting for its stock sheet: confirm it
    state.service.resume(job_id)
    return job_public(state.store.get_job(job_id))


@router.post(
    **_control(  # type: ignore[arg-type]
        "cancel",
        "Cancel a job",
        "A queued or interrupted job is cancelled at once; a running or paused one at its "
        "next safe point.",
    )
)
def cancel_job(job_id: str, state: StateDep) -> JobPublic:
    state.service.cancel(job_id)
    return job_public(state.store.get_job(job_id))


@router.post(
    "/jobs/{job_id}/rerun",
    status_code=201,
    dependencies=Guarded,
    summary="Run a finished job again",
    description="Queue a new job of the plan a finished job (completed, failed, cancelled) "
    "ran, as it was submitted (the same text, format and cell; compiled again against the "
    "cell as it is now), at its priority unless `priority` is given; `copies` as for a "
    "submission. 201 with the new job (its `options.rerun_of` names the old one); 409 if "
    "the job has not finished.",
    responses={201: {"headers": JOB_HEADERS}, **NOT_FOUND, **CONFLICT, **AUTH, **INVALID},
)
async def rerun_job(
    job_id: str,
    response: Response,
    state: StateDep,
    priority: Annotated[
        int | None, Query(ge=-1000, le=1000, description="default: the job's")
    ] = None,
    copies: CopiesQuery = 1,
) -> JobPublic:
    record = await read(state.store, state.store.get_job, job_id)
    if record.state not in TERMINAL_STATES:
        raise NotFinishedError(record.id, record.state, "run again")
    source = await read(state.store, state.store.job_source, record.id)
    name = str(record.options.get("source_name") or record.plan)
    options: dict[str, object] = {"source_name": name, "rerun_of": record.id}
    return await _queue_jobs(
        state, response, source.text, name, source.format, options, record.for_cell,
        record.priority if priority is None else priority, copies,
    )  # fmt: skip


# -- the queue ---------------------------------------------------------------------------------


@router.get("/queue", summary="The queue", description="Queued jobs in the order they will run.")
async def get_queue(store: StoreDep) -> QueueOut:
    queue = await read(store, store.queue)
    now = time.time_ns()
    return QueueOut(items=[job_public(r, now) for r in queue])


@router.put(
    "/queue/{job_id}",
    dependencies=Guarded,
    summary="Move a queued job",
    description="Put a queued job at `position` (0 runs next; past the end: last). The new "
    "queue; 409 if the job is not queued.",
    responses={**NOT_FOUND, **CONFLICT, **AUTH, **INVALID},
)
def move_job(job_id: str, body: QueueMoveIn, state: StateDep) -> QueueOut:
    queue = state.service.move_in_queue(job_id, body.position)
    now = time.time_ns()
    return QueueOut(items=[job_public(r, now) for r in queue])


# -- events ------------------------------------------------------------------------------------


SSE_EVENT = {
    "type": "object",
    "description": "One event of the stream (before OpenAPI 3.2 `schema` describes each event)",
    "required": ["id", "event", "data"],
    "properties": {
        "id": {"type": "string", "pattern": "^[0-9]+$", "description": "the event's seq"},
        "event": {"type": "string", "description": "the event's kind"},
        "data": {"type": "string", "contentMediaType": "application/json"},
    },
}


def sse_message(event: Event) -> bytes:
    """One event as Server-Sent Events: ``id``, ``event`` (its kind), ``data`` (its JSON)."""
    return f"id: {event.seq}\nevent: {event.kind}\ndata: {event.model_dump_json()}\n\n".encode()


def _ends(event: Event) -> bool:
    return isinstance(event, JobStateChanged) and event.state in TERMINAL_STATES


def _resume_after(after: int | None, last_event_id: str | None) -> int:
    if last_event_id is not None and last_event_id.strip():
        value = last_event_id.strip()
        if not value.isdigit() or len(value) > 18:
            raise PlanError.at("header.Last-Event-ID", 0, 0, "Last-Event-ID must be an event seq")
        return int(value)
    return after or 0


@router.get(
    "/jobs/{job_id}/events",
    summary="Follow a job's events (Server-Sent Events)",
    description="Every event as `id: <seq>`, `event: <kind>`, `data: <event JSON>`. "
    "`Last-Event-ID` (or `?after=`) resumes after that seq with no event lost or repeated. "
    "The stream ends after the event that takes the job to completed, failed or cancelled; "
    "a finished job's stream replays its events and ends. A `: keep-alive` comment comes "
    "every 15 s.",
    response_class=StreamingResponse,
    responses={
        200: {"content": {"text/event-stream": {"schema": SSE_EVENT}}},
        **NOT_FOUND,
        **INVALID,
        **UNAVAILABLE,
    },
)
async def job_events(
    job_id: str,
    state: StateDep,
    after: Annotated[int | None, Query(ge=0, le=10**15, description="resume after seq")] = None,
    last_event_id: Annotated[str | None, Header(include_in_schema=False)] = None,
) -> StreamingResponse:
    start = _resume_after(after, last_event_id)
    await read(state.store, state.store.get_job, job_id)
    return _counted(state, _event_stream(state, job_id, start))


_OPEN_STREAMS: dict[int, OpenStreams] = {}
"""Open SSE streams by app (``id`` of its state; the event loop is their one thread)."""


def _counted(state: StateDep, stream: AsyncIterator[bytes]) -> StreamingResponse:
    """``stream`` as an SSE response counted in ``_OPEN_STREAMS`` while it is being sent
    (``api/streams.py``: counted out at once however it ends, the client gone mid-send
    too); a 503 naming ``max_event_streams`` past it."""
    count = _OPEN_STREAMS.setdefault(id(state), OpenStreams())
    limit = state.settings.max_event_streams
    if count.count >= limit:
        raise StreamsFullError(
            f"{limit} event streams are open (setting max_event_streams): try again shortly"
        )
    return CountedStreamingResponse(
        stream,
        count,
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )


async def _replay(state: StateDep, job_id: str, after: int) -> AsyncIterator[Event]:
    """The stored events past ``after``, a page at a time (a long job's replay does not hold
    the loop), up to the one that ends the job."""
    store = state.store
    while True:
        page = await read(store, store.events, job_id, after, REPLAY_PAGE)
        for event in page:
            yield event
            after = event.seq
            if _ends(event):
                return
        if len(page) < REPLAY_PAGE:
            return


async def _event_stream(state: StateDep, job_id: str, after: int) -> AsyncIterator[bytes]:
    """Subscribe first, replay from the store, then live events past the last one sent. The
    stream ends with the job: at the event that ends it, even one at or before ``after``
    (``?after=9999`` past a running job's last event still ends when the job does), and at
    a keep-alive that finds the job finished (the store's word, its events sent first)."""
    loop = asyncio.get_running_loop()
    store = state.store
    heartbeat = state.settings.sse_heartbeat_s
    with state.hub.subscribe(job_id) as queue:
        last = after
        async for event in _replay(state, job_id, last):
            yield sse_message(event)
            last = event.seq
            if _ends(event):
                return
        record = await read(store, store.get_job, job_id)
        if record.state in TERMINAL_STATES:
            return
        quiet_since = loop.time()
        while not state.closing.is_set():
            try:
                event = await asyncio.wait_for(queue.get(), POLL_S)
            except TimeoutError:
                if loop.time() - quiet_since >= heartbeat:
                    record = await read(store, store.get_job, job_id)
                    if record.state in TERMINAL_STATES:  # its end missed by the hub
                        async for event in _replay(state, job_id, last):
                            yield sse_message(event)
                        return
                    yield b": keep-alive\n\n"
                    quiet_since = loop.time()
                continue
            if event.seq <= last:
                if _ends(event):
                    return
                continue
            yield sse_message(event)
            last, quiet_since = event.seq, loop.time()
            if _ends(event):
                return


# -- the recording -----------------------------------------------------------------------------


def no_recording_reason(record: JobRecord, recording_on: bool) -> str:
    """Why a job has no recording file, as its 404 says it."""
    if record.state == "queued" and record.started_ns is None:
        return f"job {record.id} has no recording: it has not started"
    if not recording_on:
        return f"job {record.id} has no recording: this service does not record (setting record)"
    return (
        f"job {record.id} has no recording: it ran with recording off, or its file "
        "was removed from the data folder's recordings/"
    )


@router.get(
    "/jobs/{job_id}/recording.mcap",
    summary="A job's recording (MCAP)",
    description="Streamed. A running job's recording is the part written so far, cut after "
    "its last whole record (readable as a truncated MCAP file); 404 if there is none.",
    response_class=StreamingResponse,
    responses={
        200: {"content": {"application/octet-stream": {"schema": {"type": "string"}}}},
        **NOT_FOUND,
        **INVALID,
    },
)
def job_recording(job_id: str, state: StateDep) -> StreamingResponse:
    record = state.store.get_job(job_id)
    if not _JOB_ID.fullmatch(record.id):  # the path below is built from the stored id only
        raise JobNotFoundError(job_id)
    path = recording_path(state.settings.data_dir / "recordings", record.id)
    try:
        f = path.open("rb")
    except OSError:
        raise NoRecordingError(no_recording_reason(record, state.settings.record)) from None
    try:
        size = complete_prefix(f)
    except BaseException:
        f.close()
        raise
    if size == 0:
        f.close()
        raise NoRecordingError(f"job {record.id} has no recording yet: nothing written so far")

    def chunks() -> Iterator[bytes]:
        with f:
            f.seek(0)
            left = size
            while left > 0:
                data = f.read(min(CHUNK, left))
                if not data:
                    return
                left -= len(data)
                yield data

    return StreamingResponse(
        chunks(),
        media_type="application/octet-stream",
        headers={
            "Content-Length": str(size),
            "Content-Disposition": f'attachment; filename="{record.id}.mcap"',
        },
    )
