"""One mapping from the error family of eif-exec to HTTP statuses, and the handlers.

=========================================================== ======
``HostNotAllowedError`` (the ``Host`` header)                 400
``CrossOriginError`` (a state change from another origin)     403
``PlanError`` (plans, request parameters)                    422
``NotFoundError`` (``JobNotFoundError``, ``DefectNotFoundError``) 404
``IllegalTransitionError``, ``NotQueuedError``, ``CellBusyError`` 409
``NotFinishedError`` (deleting a job that has not finished)    409
``CalibrateError`` (a calibration the cell cannot take)        409
``BodyTooLargeError``                                         413
``QueueFullError`` (``max_queued_jobs``)                       429
``DiskBudgetError`` (``min_free_disk_mb``)                     507
``StreamsFullError`` (``max_event_streams``, + Retry-After)    503
``UnsupportedMediaTypeError``                                 415
``DeviceError``, ``PerceptionError``                          503
``StoreUnavailableError``, ``StoreBusyError`` (+ Retry-After)  503
any other ``EifError``                                        500
=========================================================== ======
"""

from __future__ import annotations

import logging
import time
from typing import Any

from api._fastapi import FastAPI, JSONResponse, Request, RequestValidationError
from api.origin import CrossOriginError, HostNotAllowedError
from api.plan_input import BodyTooLargeError, UnsupportedMediaTypeError
from api.schemas import ErrorOut, InvalidOut, IssueOut, StateErrorOut
from drivers.errors import DeviceError
from eif_exec.cell.calibrate import CalibrateError
from eif_exec.core.errors import EifError, PerceptionError, PlanError
from eif_exec.executor.cellservice import CellBusyError
from eif_exec.store.base import (
    IllegalTransitionError,
    NotFinishedError,
    NotFoundError,
    NotQueuedError,
    StoreBusyError,
    StoreUnavailableError,
)

log = logging.getLogger(__name__)

MAX_ISSUES = 50
"""Problems listed in one answer at most (the count of all is in the detail)."""


class QueueFullError(EifError):
    """The queue holds ``max_queued_jobs`` already: a new job is refused until some run."""


class StreamsFullError(EifError):
    """``max_event_streams`` SSE streams are open: another waits until one closes."""


class NoRecordingError(NotFoundError):
    """A job has no recording (or no video of one) to serve: the message says why."""


class DiskBudgetError(EifError):
    """The data folder's disk has less free space than ``min_free_disk_mb``: new jobs are
    refused before the disk is full (a running job's events and recording go on)."""


STATUS: tuple[tuple[type[EifError], int], ...] = (
    (HostNotAllowedError, 400),
    (CrossOriginError, 403),
    (PlanError, 422),
    (NotFoundError, 404),
    (IllegalTransitionError, 409),
    (NotQueuedError, 409),
    (NotFinishedError, 409),
    (CellBusyError, 409),
    (CalibrateError, 409),
    (BodyTooLargeError, 413),
    (QueueFullError, 429),
    (DiskBudgetError, 507),
    (UnsupportedMediaTypeError, 415),
    (DeviceError, 503),
    (PerceptionError, 503),
    (StoreUnavailableError, 503),
    (StreamsFullError, 503),
    (StoreBusyError, 503),
)

RETRY_AFTER_S: dict[type[EifError], int] = {
    StoreUnavailableError: 5,
    StoreBusyError: 1,
    StreamsFullError: 5,
}
"""``Retry-After`` (seconds) of the 503s a client should simply send again."""


def retry_after(exc: EifError) -> dict[str, str]:
    for cls, seconds in RETRY_AFTER_S.items():
        if isinstance(exc, cls):
            return {"Retry-After": str(seconds)}
    return {}


def status_of(exc: EifError) -> int:
    for cls, status in STATUS:
        if isinstance(exc, cls):
            return status
    return 500


def error_body(exc: EifError) -> dict[str, Any]:
    if isinstance(exc, PlanError):
        found = exc.issues
        issues = [IssueOut.model_validate(i) for i in PlanError(found[:MAX_ISSUES]).as_dicts()]
        detail = "invalid plan"
        if len(found) > MAX_ISSUES:
            detail = f"invalid plan: the first {MAX_ISSUES} of {len(found)} problems"
        return InvalidOut(detail=detail, errors=issues).model_dump()
    if isinstance(exc, IllegalTransitionError):
        return StateErrorOut(detail=str(exc), state=exc.current).model_dump()
    if isinstance(exc, NotQueuedError | NotFinishedError):
        return StateErrorOut(detail=str(exc), state=exc.state).model_dump()
    if isinstance(exc, CellBusyError):
        return StateErrorOut(detail=str(exc), state="running").model_dump()
    if isinstance(exc, StoreUnavailableError | StoreBusyError):
        kind = "unreachable" if isinstance(exc, StoreUnavailableError) else "busy"
        return ErrorOut(detail=f"the job store is {kind}, try again shortly: {exc}").model_dump()
    return ErrorOut(detail=str(exc)).model_dump()


RETRY_LOG_EVERY_S = 10.0
"""A 503 the client should send again (``RETRY_AFTER_S``: streams full, the store away) is
logged once, then counted in one line this often: 180 viewers refused at once, or every
request while the store is down, are not a line each."""

_retry_logged: dict[type[EifError], tuple[float, int]] = {}
"""Of each kind of such 503: when it was last logged and how many since."""


def _log_retry_later(request: Request, exc: EifError) -> None:
    kind = type(exc)
    now = time.monotonic()
    last, since = _retry_logged.get(kind, (float("-inf"), 0))
    if now - last < RETRY_LOG_EVERY_S:
        _retry_logged[kind] = (last, since + 1)
        return
    _retry_logged[kind] = (now, 0)
    more = f" ({since} more like it in the last {now - last:.0f} s)" if since else ""
    log.warning("%s %s: %s%s", request.method, request.url.path, exc, more)


async def _eif_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, EifError)
    status = status_of(exc)
    headers = retry_after(exc)
    if headers:
        _log_retry_later(request, exc)
    elif status >= 500:
        log.error("%s %s: %s", request.method, request.url.path, exc)
    return JSONResponse(error_body(exc), status_code=status, headers=headers)


async def _validation_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    errors = [
        {
            "file": ".".join(str(part) for part in e.get("loc", ())),
            "line": 0,
            "column": 0,
            "message": str(e.get("msg", "invalid")),
        }
        for e in exc.errors()
    ]
    return JSONResponse({"detail": "invalid request", "errors": errors}, status_code=422)


def install(app: FastAPI) -> None:
    """Register the handlers on ``app``."""
    app.add_exception_handler(EifError, _eif_error)
    app.add_exception_handler(RequestValidationError, _validation_error)


# documented responses, for the routes' ``responses=``
NOT_FOUND: dict[int | str, dict[str, Any]] = {404: {"model": ErrorOut, "description": "No such"}}
INVALID: dict[int | str, dict[str, Any]] = {
    422: {"model": InvalidOut, "description": "Invalid plan or request parameters"}
}
CONFLICT: dict[int | str, dict[str, Any]] = {
    409: {"model": StateErrorOut, "description": "Not allowed in the job's (or cell's) state"}
}
UNAVAILABLE: dict[int | str, dict[str, Any]] = {
    503: {
        "model": ErrorOut,
        "description": "A device of the cell failed, or the job store is "
        "unreachable (with Retry-After)",
    }
}
AUTH: dict[int | str, dict[str, Any]] = {
    401: {"model": ErrorOut, "description": "No X-API-Key (the service has keys)"},
    403: {
        "model": ErrorOut,
        "description": "Wrong X-API-Key, or sent by a page of another origin",
    },
}
BODY: dict[int | str, dict[str, Any]] = {
    413: {"model": ErrorOut, "description": "Request body over the size limit"},
    415: {"model": ErrorOut, "description": "Unsupported content type"},
}
