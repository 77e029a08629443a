"""``/api/v1/jobs/{id}/timelapse``: a finished job's video (``eif_exec.recorder.timelapse``)."""

from __future__ import annotations

import re

from starlette.responses import FileResponse

from api._fastapi import APIRouter
from api.convert import API
from api.deps import StateDep
from api.errors import CONFLICT, INVALID, NOT_FOUND, NoRecordingError
from api.routers.jobs import no_recording_reason
from eif_exec.events import TERMINAL_STATES
from eif_exec.executor.service import recording_path
from eif_exec.recorder.timelapse import cached_timelapse
from eif_exec.store.base import IllegalTransitionError, JobNotFoundError, StoreError

router = APIRouter(prefix=API, tags=["jobs"])

MEDIA_TYPE = "video/webm"
_JOB_ID = re.compile(r"[0-9a-z]{16}")


class VideoNotReadyError(IllegalTransitionError):
    """The job has not finished: its video is made once it has (a 409 with its state)."""

    def __init__(self, job_id: str, state: str) -> None:
        StoreError.__init__(
            self,
            f"job {job_id} is {state}: its video is made from its recording once the job has "
            "finished (completed, failed or cancelled)",
        )
        self.job_id, self.current, self.requested = job_id, state, "finished"


@router.get(
    "/jobs/{job_id}/timelapse",
    summary="A finished job's video (WebM)",
    description="The endoscope frames with their measurement drawn, beside the board as "
    "built, one video frame per recorded camera frame at 10 frames/s: VP8 in WebM, which "
    "Chromium's `<video>` plays. Made from the job's recording on the first request after "
    "the job finished (that request waits for it: about a second per 10 frames on a busy "
    "host) and kept beside the recording; served from the file, with `Range`. 409 while the "
    "job has not finished, 404 when it has no recording.",
    response_class=FileResponse,
    responses={
        200: {"content": {MEDIA_TYPE: {"schema": {"type": "string", "format": "binary"}}}},
        **NOT_FOUND,
        **CONFLICT,
        **INVALID,
    },
)
def job_timelapse(job_id: str, state: StateDep) -> FileResponse:
    record = state.store.get_job(job_id)
    if record.state not in TERMINAL_STATES:
        raise VideoNotReadyError(record.id, record.state)
    if not _JOB_ID.fullmatch(record.id):  # the paths below are built from the stored id only
        raise JobNotFoundError(job_id)
    recording = recording_path(state.settings.data_dir / "recordings", record.id)
    if not recording.is_file():
        raise NoRecordingError(no_recording_reason(record, state.settings.record))
    path = cached_timelapse(recording)
    return FileResponse(
        path,
        media_type=MEDIA_TYPE,
        filename=f"{record.id}.webm",
        content_disposition_type="inline",
    )
