"""The paper's "Measurement Accuracy" protocol through the real drivers.

The 2x4 of ``common.TRIAL_PLAN`` sits on the board (accurately calibrated, its pair under
the place step's target). The tool is put exactly over the pair (the paper's manual
alignment: in the simulated cell the true pose is known) and one reading there calibrates
the perception (``pair_midpoint_px``, ``yaw_deg``; at the reflection target,
``reflection_px``), as the paper does. Then, every frame captured through the HTTP camera
driver and measured by ``Servo.look`` (the servo's own code: ``Perception.measure`` with
the servo's pair constraints):

* x, y: the arm jogs (``move_linear``) 0.5 mm steps, three each way on both axes (7 x 7 =
  49 positions); the measured pair offset in the robot frame (``image_to_robot``) is the
  correction back to the pair, so the error is ``correction + jog`` per axis;
* yaw: the arm turns 2 degree steps, four each way (9); the error is ``pair yaw - turn``
  (the servo turns by ``-pair yaw``);
* pitch, roll: the brick is tilted in the world (``WorldBrick.pitch_deg``/``roll_deg``) by
  2 degree steps, three each way on both (49), the tool over the reflection target (the
  brick's top centre) at yaw 90 (the camera at the renderer's yaw 0, whose axes
  ``sim.experiments.sweep.brick_tilt_deg`` converts); the error is measured - commanded.

A frame that gives no pair (no reflection for pitch and roll) is counted as failed.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TextIO

from eif_exec.core.geometry import STUD_PITCH_MM, Pose, wrap_deg
from eif_exec.events import EventBus
from eif_exec.executor.config import ExecutorConfig
from eif_exec.executor.motion import Motion, image_to_robot, target_pose
from eif_exec.executor.servo import Look, Servo
from eif_exec.program import Step
from perception.camera import CameraConfig
from perception.evaluate import AXES, UNITS, axis_report
from perception.pipeline import Perception
from sim.experiments.common import (
    PAPER_STD,
    TARGET_STD,
    TIME_SCALE,
    TRIAL_BRICK,
    ExperimentCell,
    write_csv,
)
from sim.experiments.sweep import (
    TILT_STEP_DEG,
    TILT_STEPS,
    XY_STEP_MM,
    XY_STEPS,
    YAW_STEP_DEG,
    YAW_STEPS,
    brick_tilt_deg,
    protocol_steps,
)
from sim.populate import world_from_plan
from sim.world import WorldBrick

TILT_VIEW_YAW_DEG = 90.0
"""Tool yaw over the reflection target: the renderer's camera at yaw 0."""
SAFE_Z_MM = 60.0

ROW_COLUMNS = (
    "group", "jog_x_mm", "jog_y_mm", "jog_yaw_deg", "pitch_deg", "roll_deg", "measured",
    "meas_x_mm", "meas_y_mm", "meas_yaw_deg", "meas_pitch_deg", "meas_roll_deg", "err_x_mm",
    "err_y_mm", "err_yaw_deg", "err_pitch_deg", "err_roll_deg", "error",
)  # fmt: skip
SUMMARY_COLUMNS = ("axis", "unit", "commanded", "failed", "std", "mean", "max_abs", "paper",
                   "target")  # fmt: skip


@dataclass(frozen=True)
class Sample:
    """One measurement: what was commanded, what was measured, the error (None: failed)."""

    group: str
    """``xy``, ``yaw`` or ``tilt``."""
    jog_x_mm: float = 0.0
    jog_y_mm: float = 0.0
    jog_yaw_deg: float = 0.0
    pitch_deg: float = 0.0
    roll_deg: float = 0.0
    measured: bool = False
    meas_x_mm: float | None = None
    meas_y_mm: float | None = None
    meas_yaw_deg: float | None = None
    meas_pitch_deg: float | None = None
    meas_roll_deg: float | None = None
    err_x_mm: float | None = None
    err_y_mm: float | None = None
    err_yaw_deg: float | None = None
    err_pitch_deg: float | None = None
    err_roll_deg: float | None = None
    error: str | None = None


@dataclass(frozen=True)
class AxisStats:
    axis: str
    unit: str
    commanded: int
    failed: int
    std: float | None
    mean: float | None
    max_abs: float | None
    paper: float
    target: float


@dataclass
class AccuracyReport:
    samples: list[Sample] = field(default_factory=list)
    calibration: dict[str, object] = field(default_factory=dict)
    seconds: float = 0.0

    def axes(self) -> list[AxisStats]:
        groups = {"x": "xy", "y": "xy", "yaw": "yaw", "pitch": "tilt", "roll": "tilt"}
        out: list[AxisStats] = []
        for axis in AXES:
            rows = [s for s in self.samples if s.group == groups[axis]]
            attr = f"err_{axis}_{UNITS[axis]}"
            errors = [v for s in rows if (v := getattr(s, attr)) is not None]
            r = axis_report(axis, len(rows), errors)
            out.append(
                AxisStats(
                    axis=axis,
                    unit=r.unit,
                    commanded=r.commanded,
                    failed=r.failed,
                    std=r.std,
                    mean=r.mean,
                    max_abs=r.max_abs,
                    paper=PAPER_STD[axis],
                    target=TARGET_STD[axis],
                )
            )
        return out


def _serpentine(values: Sequence[float]) -> list[tuple[float, float]]:
    """The x, y grid in jog order: rows alternating direction, as a person jogs."""
    out: list[tuple[float, float]] = []
    for row, dy in enumerate(values):
        xs = values if row % 2 == 0 else list(reversed(values))
        out.extend((dx, dy) for dx in xs)
    return out


class AccuracyRun:
    """The protocol on a running experiment cell (see the module docstring)."""

    def __init__(self, ec: ExperimentCell, seed: int = 0) -> None:
        if ec.cell is None or ec.program is None:
            raise RuntimeError("enter the experiment cell first")
        self.ec, self.cell = ec, ec.cell
        inspect = next(s for s in ec.program.steps if s.kind == "inspect")
        self.step: Step = inspect
        self.stage(seed)
        self.config = ExecutorConfig()
        self.motion = Motion(self.cell, self.config.motion, SAFE_Z_MM)
        self.peek_height = self.cell.perception.config.peek_height_mm

    def stage(self, seed: int) -> None:
        """The trial's brick on the board where the program places it, nothing else."""
        template = world_from_plan(self.ec.plan, seed=seed)
        src = template.brick(TRIAL_BRICK)
        x, y, layer = self.step.at
        sx, sy = src.type.size(self.step.rot)
        brick = WorldBrick(
            src.id, src.type, "board", (x + sx / 2) * STUD_PITCH_MM, (y + sy / 2) * STUD_PITCH_MM,
            float(self.step.rot), layer, src.colour,
        )  # fmt: skip
        self.ec.sim.world.restage(template.plates, [brick], seed)
        self.brick = brick

    def _servo(self, perception: Perception) -> Servo:
        cell = replace(self.cell, perception=perception)
        return Servo(cell, self.motion, EventBus(), self.config.servo, "accuracy")

    def _look(self, servo: Servo, pose: Pose, *, tilt: bool = False) -> Look:
        self.motion.move(pose)
        return servo.look("accuracy", tilt=tilt)

    def run(
        self, xy_steps: int = XY_STEPS, yaw_steps: int = YAW_STEPS, tilt_steps: int = TILT_STEPS
    ) -> AccuracyReport:
        t0 = time.monotonic()
        report = AccuracyReport()
        aligned = target_pose(self.step.target.robot, self.peek_height)
        reflection = self.step.reflection
        if reflection is None:
            raise RuntimeError("the trial brick has no reflection target")
        tilt_view = target_pose(reflection.robot, self.peek_height).model_copy(
            update={"yaw_deg": TILT_VIEW_YAW_DEG}
        )
        self.motion.travel_to(aligned)
        base = self.cell.perception
        raw = self._servo(base)
        ref = self._look(raw, aligned)
        if ref.pair is None:
            raise RuntimeError(f"aligned frame: {ref.measurement.error}")
        (au, av), (bu, bv) = ((k.u, k.v) for k in ref.pair.knobs)
        yaw_ref = math.degrees(math.atan2(bv - av, bu - au))
        self.motion.move(tilt_view)
        ref_tilt = raw.look("accuracy", tilt=True)
        if ref_tilt.measurement.reflection is None:
            raise RuntimeError(f"reflection target: no reflection ({ref_tilt.measurement.error})")
        calibration = base.config.calibration.model_copy(
            update={
                "pair_midpoint_px": ref.pair.midpoint_px,
                "yaw_deg": yaw_ref,
                "reflection_px": ref_tilt.measurement.reflection,
            }
        )
        report.calibration = calibration.model_dump()
        calibrated = Perception(
            base.config.model_copy(update={"calibration": calibration}), base.segmenter
        )
        servo = self._servo(calibrated)
        self.motion.move(aligned)
        for dx, dy in _serpentine(protocol_steps(XY_STEP_MM, xy_steps)):
            pose = aligned.model_copy(update={"x_mm": aligned.x_mm + dx, "y_mm": aligned.y_mm + dy})
            look = self._look(servo, pose)
            report.samples.append(self._xy_sample(look, pose, dx, dy))
        for a in protocol_steps(YAW_STEP_DEG, yaw_steps):
            pose = aligned.model_copy(update={"yaw_deg": wrap_deg(aligned.yaw_deg + a)})
            look = self._look(servo, pose)
            s = Sample("yaw", jog_yaw_deg=a, error=look.measurement.error)
            if look.pair is not None:
                s = replace(s, measured=True, meas_yaw_deg=look.pair.yaw_deg,
                            err_yaw_deg=look.pair.yaw_deg - a)  # fmt: skip
            report.samples.append(s)
        self.motion.move(tilt_view)
        world = self.ec.sim.world
        try:
            for pitch in protocol_steps(TILT_STEP_DEG, tilt_steps):
                for roll in protocol_steps(TILT_STEP_DEG, tilt_steps):
                    with world.lock:
                        self.brick.pitch_deg, self.brick.roll_deg = pitch, roll
                    look = servo.look("accuracy", tilt=True)
                    s = Sample("tilt", pitch_deg=pitch, roll_deg=roll,
                               error=look.measurement.error)  # fmt: skip
                    if look.measurement.tilt_deg is not None:
                        mp, mr = brick_tilt_deg(look.measurement.tilt_deg)
                        s = replace(s, measured=True, meas_pitch_deg=mp, meas_roll_deg=mr,
                                    err_pitch_deg=mp - pitch, err_roll_deg=mr - roll,
                                    error=None)  # fmt: skip
                    report.samples.append(s)
        finally:
            with world.lock:
                self.brick.pitch_deg = self.brick.roll_deg = 0.0
        self.motion.clear()
        report.seconds = time.monotonic() - t0
        return report

    def _xy_sample(self, look: Look, pose: Pose, dx: float, dy: float) -> Sample:
        s = Sample("xy", jog_x_mm=dx, jog_y_mm=dy, error=look.measurement.error)
        if look.pair is None:
            return s
        cx, cy = image_to_robot(look.pair.offset_mm, pose.yaw_deg)
        # (cx, cy) is the correction back onto the pair: the pair sits at -jog from the tool
        return replace(s, measured=True, meas_x_mm=-cx, meas_y_mm=-cy, err_x_mm=cx + dx,
                       err_y_mm=cy + dy, error=None)  # fmt: skip


def run_accuracy(
    seed: int = 0,
    time_scale: float = TIME_SCALE,
    *,
    xy_steps: int = XY_STEPS,
    yaw_steps: int = YAW_STEPS,
    tilt_steps: int = TILT_STEPS,
    camera: CameraConfig | None = None,
) -> AccuracyReport:
    """The whole protocol on a simulated cell started and stopped here (steps per side can
    be reduced for quick checks; ``camera``: see ``ExperimentCell``). ``RuntimeError`` if
    the aligned reading shows no pair or no reflection (nothing to calibrate against)."""
    with ExperimentCell(time_scale, seed, camera) as ec:
        return AccuracyRun(ec, seed).run(xy_steps, yaw_steps, tilt_steps)


# --- output --------------------------------------------------------------------------------


def write_report(report: AccuracyReport, out: Path) -> tuple[Path, Path, Path]:
    rows = write_csv(out / "accuracy.csv", (asdict(s) for s in report.samples), ROW_COLUMNS)
    summary = write_csv(
        out / "accuracy-summary.csv", (asdict(a) for a in report.axes()), SUMMARY_COLUMNS
    )
    return rows, summary, plot_accuracy(report.axes(), out / "accuracy.png")


def plot_accuracy(axes: Sequence[AxisStats], path: Path) -> Path:
    """Std of the error per axis (mm: x, y; degrees: pitch, roll, yaw) beside the paper's
    EiF bars, the issue's targets as ticks; like the paper's figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by = {a.axis: a for a in axes}
    fig, panels = plt.subplots(1, 2, figsize=(9.0, 3.4))
    for ax, names, unit in ((panels[0], ("x", "y"), "mm"),
                            (panels[1], ("pitch", "roll", "yaw"), "degrees")):  # fmt: skip
        xs = range(len(names))
        sim = [by[n].std or 0.0 for n in names]
        paper = [by[n].paper for n in names]
        b1 = ax.bar([x - 0.2 for x in xs], sim, 0.4, label="EiF, simulated cell (drivers)",
                    color="tab:blue")  # fmt: skip
        b2 = ax.bar([x + 0.2 for x in xs], paper, 0.4, label="EiF, paper", color="tab:orange")
        ax.bar_label(b1, fmt="%.3f", fontsize=7)
        ax.bar_label(b2, fmt="%.3f", fontsize=7)
        for x, n in zip(xs, names, strict=True):
            ax.hlines(by[n].target, x - 0.45, x + 0.45, colors="k", linestyles="--", lw=1)
        ax.set_xticks(list(xs), [n.capitalize() if len(n) > 1 else n.upper() for n in names])
        ax.set_ylim(0, 1.4 * max(sim + paper + [by[n].target for n in names]))
        ax.set_ylabel(f"Std error in {unit}")
        ax.grid(axis="y", alpha=0.3)
    panels[0].legend(fontsize=7, loc="upper left")
    panels[1].plot([], [], "k--", lw=1, label="target")
    panels[1].legend(fontsize=7, loc="upper left")
    fig.suptitle("Measurement accuracy through the camera driver (simulated cell)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def format_table(report: AccuracyReport) -> str:
    lines = ["axis   unit      std     mean      max    failed  target  paper"]
    for a in report.axes():
        if a.std is None or a.mean is None or a.max_abs is None:
            dash = f"{'-':>7}"
            counts = f"{a.failed:3d}/{a.commanded:<3d}"
            lines.append(f"{a.axis:5} {a.unit:>5}  {dash}  {dash}  {dash}  {counts}  "
                         f"{a.target:6g}  {a.paper:5g}")  # fmt: skip
            continue
        lines.append(
            f"{a.axis:5} {a.unit:>5}  {a.std:7.4f}  {a.mean:+7.4f}  {a.max_abs:7.4f}  "
            f"{a.failed:3d}/{a.commanded:<3d}  {a.target:6g}  {a.paper:5g}"
        )
    return "\n".join(lines) + "\n"


def main_accuracy(
    out_dir: Path,
    out: TextIO,
    *,
    seed: int = 0,
    time_scale: float = TIME_SCALE,
    camera: CameraConfig | None = None,
) -> int:
    report = run_accuracy(seed, time_scale, camera=camera)
    paths = write_report(report, out_dir)
    out.write(format_table(report))
    out.write(f"{len(report.samples)} frames in {report.seconds:.0f} s\n")
    for p in paths:
        out.write(f"wrote {p}\n")
    return 0
