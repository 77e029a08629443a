"""Rows to records, for ``sql.SqlStore``: the column lists its SELECTs name (in this
order) and the functions that turn a row into a record."""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any, cast

from eif_exec.events import DefectKind, Offset
from eif_exec.program import StepKind
from eif_exec.store.base import DefectRecord, JobRecord, StepRecord

JOB_COLUMNS = (
    "id, state, plan, source_format, cell, options_json, created_ns, updated_ns, started_ns,"
    " finished_ns, queue_pos, steps_total, bricks_total, bricks_done, cursor, current_step,"
    " reason, error, servo_iterations, defects_json, for_cell, worker, priority"
)
STEP_COLUMNS = (
    "job_id, seq, step_id, step_index, kind, brick, ok, iterations, duration_s, offset_json,"
    " site, site_offset_json, measured_json, error, started_ns, finished_ns"
)
AUDIT_COLUMNS = "t_ns, key_name, role, method, path, status, client"
DELIVERY_COLUMNS = (
    "id, target, topic, job_id, seq, outcome, attempts, status, error, created_ns, updated_ns"
)
DEFECT_COLUMNS = (
    "id, job_id, seq, t_ns, kind, brick, step_id, values_json, action, message, plan, has_frame"
)


def dumps(value: Any) -> str:
    return json.dumps(value, separators=(",", ":"), allow_nan=False)


def offset_json(offset: Offset | None) -> str | None:
    return None if offset is None else offset.model_dump_json()


def offset_of(text: str | None) -> Offset | None:
    return None if text is None else Offset.model_validate_json(text)


def job_record(r: Sequence[Any]) -> JobRecord:
    return JobRecord(
        id=r[0], state=r[1], plan=r[2], source_format=r[3], cell=r[4],
        options=json.loads(r[5]), created_ns=r[6], updated_ns=r[7], started_ns=r[8],
        finished_ns=r[9], queue_position=r[10], steps_total=r[11], bricks_total=r[12],
        bricks_done=r[13], cursor=r[14], current_step=r[15], reason=r[16],
        error=r[17], servo_iterations=r[18], defects=json.loads(r[19]), for_cell=r[20],
        worker=r[21], priority=r[22],
    )  # fmt: skip


def step_record(r: Sequence[Any]) -> StepRecord:
    return StepRecord(
        job_id=r[0], seq=r[1], step_id=r[2], index=r[3], kind=cast(StepKind, r[4]),
        brick=r[5], ok=bool(r[6]), iterations=r[7], duration_s=r[8],
        offset=offset_of(r[9]), site=r[10], site_offset=offset_of(r[11]),
        measured=json.loads(r[12]), error=r[13], started_ns=r[14], finished_ns=r[15],
    )  # fmt: skip


def defect_record(r: Sequence[Any]) -> DefectRecord:
    return DefectRecord(
        id=r[0], job_id=r[1], seq=r[2], t_ns=r[3], kind=cast(DefectKind, r[4]), brick=r[5],
        step_id=r[6], values=json.loads(r[7]), action=r[8], message=r[9], plan=r[10],
        has_frame=bool(r[11]),
    )  # fmt: skip
