"""Plans as they arrive over HTTP: the request body (size-limited), its format, and a
loader that never reads a file a request names.

A body is read in full up to ``max_body_bytes`` (a larger ``Content-Length`` is refused
before reading, a body that streams past the limit when it does): ``BodyTooLargeError``,
the 413. Its content type chooses how it is read:

- ``application/yaml``, ``application/x-yaml``, ``text/yaml``: a YAML plan;
- ``application/json``: a plan as JSON (an object with ``bricks``, ``version`` or
  ``name``: the YAML plan's data) or a lab task (detected);
- ``multipart/form-data``: the field ``file`` (any importable format, detected by the
  uploaded file's name and content: the way BrickGPT and LDraw text come) and an optional
  ``format`` field.

Any other type is a 415, ``text/plain`` included: it is one of the types a page of any
origin may send without a CORS preflight, so a plan body never takes it (multipart, also
such a type, is left to ``api.origin``'s check of the sender's origin).

``plan_work`` runs the check and compile of a plan in a worker thread that stops
(``eif_exec.core.cancel``, checked once a brick) when the client goes, and past
``max_plan_cpu_s`` of CPU time (a 422 naming the setting).

``?format=`` overrides the detection. The uploaded file's name only chooses the format and
the name errors show: it is reduced to its last component and never opened. Includes in a
submitted plan resolve against the *plan library* (``Settings.plan_library``), read into
memory at start-up; any other include is a plan error.
"""

from __future__ import annotations

import asyncio
import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ParamSpec, TypeVar, get_args

from starlette.concurrency import run_in_threadpool

from eif_exec.core import jsonsrc
from eif_exec.core.cancel import Cancel, CancelledError, cancellable
from eif_exec.core.errors import EifError, PlanError
from eif_exec.sources import FORMATS, Format, detect_format

YAML_TYPES = frozenset({"application/yaml", "application/x-yaml", "text/yaml", "text/x-yaml"})
JSON_TYPES = frozenset({"application/json"})
MULTIPART = "multipart/form-data"
BODY_NAME = "request"
MAX_NAME = 100
_UNSAFE = re.compile(r"[^\w.\-+ ]")
_JSON_PLAN_KEYS = frozenset({"version", "bricks", "name", "board", "existing", "mode", "order"})
CPU_LIMIT_NAME = "max_plan_cpu_s"
CLIENT_GONE = "the client went away"

P = ParamSpec("P")
T = TypeVar("T")


class BodyTooLargeError(EifError):
    """The request body is over the service's limit (413)."""

    def __init__(self, limit: int) -> None:
        super().__init__(f"request body over the limit of {limit} bytes")
        self.limit = limit


class UnsupportedMediaTypeError(EifError):
    """A body in a content type the endpoint does not read (415)."""


@dataclass(frozen=True)
class PlanText:
    """A submitted plan source: its text, the name errors show, its format."""

    text: str
    name: str
    fmt: Format


def safe_name(filename: str | None, default: str) -> str:
    """The last component of an uploaded file's name, with only harmless characters."""
    if not filename:
        return default
    base = re.split(r"[\\/]", filename)[-1]
    base = _UNSAFE.sub("_", base).strip(" .")[:MAX_NAME]
    return base or default


def media_type(content_type: str | None) -> str:
    return (content_type or "").split(";", 1)[0].strip().lower()


def decode(data: bytes, name: str) -> str:
    """UTF-8 text (a BOM allowed); ``PlanError`` at the first undecodable byte."""
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        before = data[: exc.start]
        line = before.count(b"\n") + 1
        column = exc.start - (before.rfind(b"\n") + 1) + 1
        raise PlanError.at(name, line, column, "not UTF-8 text") from None


def json_format(text: str, name: str) -> Format:
    """A JSON body: the YAML plan's data (``yaml``: JSON is YAML) or a lab task."""
    data = jsonsrc.loads(text, name)  # YAML's nesting and number limits, located
    if isinstance(data, dict) and _JSON_PLAN_KEYS & set(data):
        return "yaml"
    return "lab"


def choose_format(text: str, name: str, override: Format | None) -> Format:
    """``override``, else the format ``name``'s extension or the content says."""
    return override if override is not None else detect_format(name, text)


def parse_format(value: Any) -> Format | None:
    """A form field's ``format`` (``PlanError`` when it names no format)."""
    if value is None or value == "":
        return None
    if isinstance(value, str) and value in get_args(Format):
        return value  # type: ignore[return-value]
    raise PlanError.at("format", 0, 0, f"format must be one of {', '.join(FORMATS)}")


async def read_body(request: Any, limit: int) -> bytes:
    """The whole body of a Starlette request, at most ``limit`` bytes (``BodyTooLargeError``
    from the ``Content-Length`` header, or once the streamed body passes the limit)."""
    declared = request.headers.get("content-length")
    if declared is not None and declared.strip().isdigit() and int(declared) > limit:
        raise BodyTooLargeError(limit)
    chunks: list[bytes] = []
    size = 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            raise BodyTooLargeError(limit)
        chunks.append(chunk)
    return b"".join(chunks)


async def read_plan(request: Any, limit: int, override: Format | None) -> PlanText:
    """The plan a request carries (see the module docstring); ``PlanError`` (422),
    ``BodyTooLargeError`` (413), ``UnsupportedMediaTypeError`` (415)."""
    kind = media_type(request.headers.get("content-type"))
    if kind not in YAML_TYPES | JSON_TYPES | {MULTIPART}:
        raise UnsupportedMediaTypeError(
            f"content type {kind or '(none)'!r} is not a plan: send application/yaml, "
            "application/json or multipart/form-data (a file upload: any importable format)"
        )
    body = await read_body(request, limit)
    if kind == MULTIPART:
        return await _multipart(request, body, limit, override)
    if kind in JSON_TYPES:
        name = f"{BODY_NAME}.json"
        text = decode(body, name)
        return PlanText(text, name, override or json_format(text, name))
    name = f"{BODY_NAME}.yaml"
    return PlanText(decode(body, name), name, override or "yaml")


async def _multipart(request: Any, body: bytes, limit: int, override: Format | None) -> PlanText:
    from starlette.datastructures import UploadFile
    from starlette.exceptions import HTTPException
    from starlette.requests import Request

    sent = False

    async def replay() -> dict[str, Any]:
        nonlocal sent
        if sent:
            return {"type": "http.disconnect"}
        sent = True
        return {"type": "http.request", "body": body, "more_body": False}

    inner = Request(request.scope, replay)
    try:
        form = await inner.form(max_files=1, max_fields=8, max_part_size=limit)
    except HTTPException as exc:
        raise PlanError.at(BODY_NAME, 0, 0, f"malformed multipart body: {exc.detail}") from None
    try:
        field_format = parse_format(form.get("format"))
        upload = form.get("file")
        if upload is None:
            raise PlanError.at(BODY_NAME, 0, 0, "the multipart body needs a 'file' field")
        if isinstance(upload, UploadFile):
            name = safe_name(upload.filename, "upload")
            data = await upload.read()
        else:
            name, data = "upload", upload.encode("utf-8")
    finally:
        await form.close()
    text = decode(data, name)
    chosen = override or field_format
    if chosen is None and name.lower().endswith(".json"):
        chosen = json_format(text, name)
    return PlanText(text, name, choose_format(text, name, chosen))


async def plan_work(
    request: Any,
    name: str,
    cpu_budget_s: float,
    fn: Callable[P, T],
    *args: P.args,
    **kwargs: P.kwargs,
) -> T:
    """``fn(*args, **kwargs)`` (checking and compiling the plan ``name``) in a worker
    thread, stopped at its next checkpoint when the client disconnects or once it has spent
    ``cpu_budget_s`` of CPU time: then a ``PlanError`` at ``name`` naming the setting."""
    cancel = Cancel(cpu_budget_s, CPU_LIMIT_NAME)

    def run() -> T:
        with cancellable(cancel):
            return fn(*args, **kwargs)

    work = asyncio.ensure_future(run_in_threadpool(run))
    gone = asyncio.ensure_future(_disconnected(request))
    try:
        await asyncio.wait({work, gone}, return_when=asyncio.FIRST_COMPLETED)
        if not work.done():
            cancel.cancel(CLIENT_GONE)
        return await work
    except CancelledError as exc:
        raise PlanError.at(name, 1, 1, str(exc)) from None
    finally:
        gone.cancel()
        if not work.done():  # this request was cancelled itself: the thread stops too
            cancel.cancel(CLIENT_GONE)


async def _disconnected(request: Any) -> None:
    """Returns when the client has gone (the body is read already: what ``receive`` gives
    next is the disconnect)."""
    while True:
        message = await request.receive()
        if message["type"] == "http.disconnect":
            return
