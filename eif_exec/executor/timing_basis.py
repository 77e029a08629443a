"""What a job's motion-limited bound is computed with, and the bound beside its timing.

The bound is the cell's: its motion limits and view height, at the real arm's speed. The
run that executes a job knows them (``run_stored_job`` keeps them in the job's options, as
``timing_basis``), the API in another process does not: ``GET /jobs/{id}/timing`` and the
run's summary both read them back here, so the two give the same figures. A simulated cell
at another time scale moves ``time_scale`` times faster than the bound allows: its timing
gives the bound with the scale but no measured/bound ratio (``--time-scale 1`` does).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from pydantic import ValidationError

from eif_exec.events import StepFinished
from eif_exec.executor.config import MotionConfig
from eif_exec.executor.estimate import estimate
from eif_exec.executor.timing import job_timing
from eif_exec.program import Program

log = logging.getLogger(__name__)

OPTION = "timing_basis"
"""The job option the run keeps its ``TimingBasis`` in (a JSON text)."""


@dataclass(frozen=True)
class TimingBasis:
    motion: MotionConfig
    peek_height_mm: float
    time_scale: float = 1.0
    """The motion's time scale on the cell that ran the job (1: a real arm)."""

    def to_option(self) -> str:
        return json.dumps({
            "motion": self.motion.model_dump(mode="json"),
            "peek_height_mm": self.peek_height_mm,
            "time_scale": self.time_scale,
        })  # fmt: skip

    @classmethod
    def from_options(cls, options: Mapping[str, Any]) -> TimingBasis | None:
        """The basis a run kept in ``options``; ``None`` if none was kept (a job not run
        yet, or run before the option existed) or it cannot be read (logged)."""
        text = options.get(OPTION)
        if not isinstance(text, str):
            return None
        try:
            raw = json.loads(text)
            return cls(
                MotionConfig.model_validate(raw["motion"]),
                float(raw["peek_height_mm"]),
                float(raw["time_scale"]),
            )
        except (ValueError, KeyError, TypeError, ValidationError) as exc:
            log.warning("a job's %s cannot be read: %s", OPTION, exc)
            return None


def timing_with_bound(
    finished: Sequence[StepFinished], program: Program, basis: TimingBasis
) -> dict[str, Any]:
    """``job_timing`` of the finished steps with the bound under ``basis``; at a time scale
    other than 1, with ``time_scale`` and no ``ratio``."""
    timed = estimate(program, basis.motion, basis.peek_height_mm)
    timing = job_timing(finished, {s.step_id: s.bound_seconds for s in timed.per_step})
    if basis.time_scale != 1.0:
        timing.update(ratio=None, time_scale=basis.time_scale)
    return timing
