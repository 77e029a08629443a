"""Where a step's time goes: a wall-clock account by phase (issue 31).

Every phase is timed exclusively: a phase entered inside another (a camera frame inside a
servo) stops the outer one's clock until it ends, so a step's phases add up to the step's
duration (``other`` holds what no phase covered: the step's own bookkeeping, events).

Phases (``PHASES``): ``travel`` (horizontal moves at the travel height), ``approach``
(moves down to the structure or the stock, and the servo's corrections), ``lift`` (moves up
off it), ``press``, ``twist``, ``inspect`` (the move to the reflection target), ``frames``
(waiting for a camera frame after the arm came to rest), ``perception`` (measuring a frame
and encoding it for the recording, on the step's thread: the part of perception on the
critical path), ``controller`` (a move's wall time beyond its time-optimal profile: the
program's round trip, the start handshake, the settle and a loaded host) and ``other``.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import Any, Literal

from eif_exec.events import StepFinished

Phase = Literal[
    "travel",
    "approach",
    "lift",
    "press",
    "twist",
    "inspect",
    "frames",
    "perception",
    "controller",
    "other",
]
PHASES: tuple[Phase, ...] = (
    "travel", "approach", "lift", "press", "twist", "inspect", "frames", "perception",
    "controller", "other",
)  # fmt: skip


class StepClock:
    """The phases of the running step (one per job; the step's thread only)."""

    def __init__(self) -> None:
        self._totals: dict[str, float] = {}
        self._stack: list[str] = []
        self._since = time.perf_counter()

    def _charge(self, now: float) -> None:
        if self._stack:
            top = self._stack[-1]
            self._totals[top] = self._totals.get(top, 0.0) + now - self._since
        self._since = now

    @contextmanager
    def phase(self, name: Phase) -> Iterator[None]:
        """Time the block as ``name`` (exclusively of the phases entered inside it)."""
        self._charge(time.perf_counter())
        self._stack.append(name)
        try:
            yield
        finally:
            self._charge(time.perf_counter())
            self._stack.pop()

    def shift(self, source: Phase, target: Phase, seconds: float) -> None:
        """Move up to ``seconds`` of ``source``'s time to ``target`` (a move's wall time
        beyond its time-optimal profile is the controller's)."""
        moved = min(max(seconds, 0.0), self._totals.get(source, 0.0))
        if moved > 0.0:
            self._totals[source] -= moved
            self.add(target, moved)

    def add(self, name: Phase, seconds: float) -> None:
        if seconds > 0.0:
            self._totals[name] = self._totals.get(name, 0.0) + seconds

    def start(self) -> None:
        """Start a step's account (anything before it is dropped)."""
        self._totals, self._stack = {}, []
        self._since = time.perf_counter()

    def take(self, duration_s: float) -> dict[str, float]:
        """The step's phases (seconds, rounded to 0.1 ms; ``other``: the rest of
        ``duration_s``) in ``PHASES`` order, zero phases left out; the account restarts."""
        totals = dict(self._totals)
        rest = duration_s - sum(totals.values())
        if rest > 0.0:
            totals["other"] = totals.get("other", 0.0) + rest
        self.start()
        return {p: round(totals[p], 4) for p in PHASES if round(totals.get(p, 0.0), 4) > 0.0}


def job_timing(
    steps: Sequence[StepFinished], bound_by_step: Mapping[str, float] | None = None
) -> dict[str, Any]:
    """A job's time from its finished steps: by phase, by step kind and by brick (each a
    ``seconds`` and its ``phases``), the share of ``perception`` on the step's path, and
    the measured time over the motion-limited bound of the steps finished
    (``bound_by_step``: each step's, ``executor.estimate``)."""
    by_phase: dict[str, float] = {}
    kinds: dict[str, dict[str, Any]] = {}
    bricks: dict[str, dict[str, Any]] = {}
    total = 0.0
    for s in steps:
        total += s.duration_s
        for bucket in (
            kinds.setdefault(s.step_kind, {"seconds": 0.0, "phases": {}}),
            bricks.setdefault(s.brick, {"brick": s.brick, "seconds": 0.0, "phases": {}}),
        ):
            bucket["seconds"] += s.duration_s
            for p, v in s.timing.items():
                bucket["phases"][p] = bucket["phases"].get(p, 0.0) + v
        for p, v in s.timing.items():
            by_phase[p] = by_phase.get(p, 0.0) + v
    placed = {s.brick for s in steps if s.step_kind == "place" and s.ok}
    bound = (
        sum(bound_by_step.get(i, 0.0) for i in {s.step_id for s in steps})
        if bound_by_step is not None
        else None
    )

    def rounded(d: dict[str, Any]) -> dict[str, Any]:
        return {
            **d,
            "seconds": round(d["seconds"], 3),
            "phases": {p: round(d["phases"][p], 3) for p in PHASES if p in d["phases"]},
        }

    return {
        "elapsed_s": round(total, 3),
        "bricks": len(placed),
        "per_brick_s": round(total / len(placed), 3) if placed else None,
        "perception_share": round(by_phase.get("perception", 0.0) / total, 4) if total else None,
        "by_phase": {p: round(by_phase[p], 3) for p in PHASES if p in by_phase},
        "by_kind": {k: rounded(v) for k, v in kinds.items()},
        "per_brick": [rounded(b) for b in bricks.values()],
        "bound_seconds": None if bound is None else round(bound, 3),
        "ratio": round(total / bound, 3) if bound else None,
    }
