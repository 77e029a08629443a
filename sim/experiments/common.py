"""What both experiments share: the one-brick plan, the simulated cell they run on, the
paper's reference figures, and the CSV writer.

Every trial and measurement goes through the real drivers (UR, Modbus tool, HTTP camera)
against one in-process ``SimCell``; the ground truth is the cell's ``World``.
"""

from __future__ import annotations

import contextlib
import csv
import statistics
import textwrap
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Self

from eif_exec.cell.open import open_cell
from eif_exec.compiler import compile_plan
from eif_exec.executor.cell import Cell
from eif_exec.plan.expand import ResolvedPlan, resolve
from eif_exec.plan.loader import parse_plan
from eif_exec.program import Program
from perception.camera import CameraConfig
from sim.cell import SimCell
from sim.config import SimConfig
from sim.physics import PAPER_PICK_CURVE, PAPER_PLACE_CURVE, Curve
from sim.populate import world_from_plan

TIME_SCALE = 50.0
"""Simulated seconds of motion per wall-clock second (the experiments' default)."""

TRIAL_PLAN = textwrap.dedent(
    """\
    version: 1
    name: experiment
    description: One 2x4 brick from the stock onto the board (the paper's trial).
    board: {studs: [16, 16]}
    bricks:
      - {type: 2x4, at: [6, 5, 1], rot: 90, id: b1}
    """
)
"""The trial: a 2x4 at rot 90 (its knob pairs vertical in the image with the tool at
yaw +-90, as in the rendered sweep)."""
TRIAL_BRICK = "b1"
TRIAL_TYPES = ("2x4", "1x1")
"""The bricks a trial can use: the paper's 2x4, or a 1x1 (one knob, in one tool cavity)."""

PAPER_MAGNITUDES_MM = (0.0, 0.4, 0.8, 1.2, 1.6, 2.0, 2.4, 2.8, 3.2)


def _extended(curve: Curve) -> Curve:
    """The open-loop curve over the paper's whole x axis (0 beyond its last point)."""
    last = curve[-1][0]
    return curve + tuple((m, 0.0) for m in PAPER_MAGNITUDES_MM if m > last)


PAPER_CURVES: dict[tuple[str, str], Curve] = {
    ("pick", "open"): _extended(PAPER_PICK_CURVE),
    ("place", "open"): _extended(PAPER_PLACE_CURVE),
    ("pick", "closed"): tuple(
        zip(PAPER_MAGNITUDES_MM, (1, 1, 1, 1, 1, 1, 0.75, 0.61, 0.47), strict=True)
    ),
    ("place", "closed"): tuple(
        zip(PAPER_MAGNITUDES_MM, (1, 1, 1, 1, 1, 1, 0.89, 0.67, 0.55), strict=True)
    ),
}
"""Success rate against calibration error (mm), the paper's "Calibration Error Correction"
figure (12 trials per point): (kind, loop) -> points."""

PAPER_STD = {"x": 0.024, "y": 0.019, "yaw": 0.158, "pitch": 0.125, "roll": 0.139}
"""The paper's EiF measurement accuracy (std of the error; mm for x, y, degrees else)."""
TARGET_STD = {"x": 0.012, "y": 0.012, "yaw": 0.08, "pitch": 0.07, "roll": 0.07}
"""The issue's perception targets (``docs/performance.md``, perception section)."""


def paper_rate(kind: str, loop: str, magnitude_mm: float) -> float | None:
    """The paper's success rate at ``magnitude_mm`` (None off its measured points)."""
    for m, rate in PAPER_CURVES[(kind, loop)]:
        if abs(m - magnitude_mm) < 1e-6:
            return float(rate)
    return None


def trial_plan(brick: str = "2x4") -> ResolvedPlan:
    """The one-brick trial plan, with ``brick`` (one of ``TRIAL_TYPES``) as its brick: a
    1x1 stands at the 2x4's first stud."""
    if brick not in TRIAL_TYPES:
        raise ValueError(f"trial brick {brick!r}: expected one of {', '.join(TRIAL_TYPES)}")
    text = (
        TRIAL_PLAN
        if brick == "2x4"
        else TRIAL_PLAN.replace(
            "{type: 2x4, at: [6, 5, 1], rot: 90, id: b1}", "{type: 1x1, at: [6, 5, 1], id: b1}"
        )
    )
    return resolve(parse_plan(text, "experiment.yaml"))


class ExperimentCell:
    """A ``SimCell`` for ``trial_plan()`` (error free) with a connected ``Cell`` on it and
    the compiled program; the context manager stops both whatever happens. ``camera``: the
    simulated endoscope and the perception the cell measures with (default: the default
    camera config and the shipped model)."""

    def __init__(
        self,
        time_scale: float = TIME_SCALE,
        seed: int = 0,
        camera: CameraConfig | None = None,
        brick: str = "2x4",
    ) -> None:
        self.plan = trial_plan(brick)
        config = SimConfig(time_scale=time_scale, seed=seed, camera=camera or CameraConfig())
        self.sim = SimCell(config, world_from_plan(self.plan, seed=seed))
        self.cell: Cell | None = None
        self.program: Program | None = None
        self._open = contextlib.ExitStack()

    def __enter__(self) -> Self:
        with self._open as undo:
            opened = undo.enter_context(open_cell(self.sim))
            view = opened.cell.perception.config.peek_view()
            self.program = compile_plan(self.plan, opened.cell.board, opened.cell.stock, view)
            self.cell = opened.cell
            self.cell.tool.set_led(True, 100)
            self._open = undo.pop_all()
        return self

    def close(self) -> None:
        self.cell = None
        self._open.close()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def write_csv(path: Path, rows: Iterable[Mapping[str, object]], columns: Sequence[str]) -> Path:
    """Write ``rows`` (dicts keyed by ``columns``; None as an empty cell) to ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(columns), extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _cell(row.get(k)) for k in columns})
    return path


def _cell(value: object) -> object:
    if value is None:
        return ""
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, float):
        return f"{value:.6g}"
    return value


def median_or_none(values: Sequence[float]) -> float | None:
    return statistics.median(values) if values else None
