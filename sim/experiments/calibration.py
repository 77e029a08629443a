"""The paper's "Calibration Error Correction" experiment through the real drivers.

A trial is one 2x4 brick (``common.TRIAL_PLAN``; ``--brick 1x1``: a 1x1, the single-knob
series) handled by a ``Job`` running the compiled
program on the simulated cell, open loop (``ExecutorConfig(closed_loop=False)``, the
paper's baseline) or with the EiF servo. The calibration error is a plate's true pose
shifted ``magnitude`` mm in a random direction (seeded; the same directions for both loops,
so the two are compared on the same errors). As in the paper, pick and place are measured
separately:

* pick trials put the error on the stock plate and run ``peek, pick``;
* place trials put it on the board (where the peek measures it and the place applies it)
  and pick from an accurately calibrated stock, running ``peek, pick, place, inspect``,
  so that a pick failure cannot hide the place result.

Success is the ground truth of ``World.events``, not what the executor believes: the first
pick event of the brick is ``picked`` (else ``pick_failed``), the first place event is
``placed`` or ``loose`` (captured and seated on the grid; ``loose`` is counted apart), not
``place_failed``. A trial where the tested step never touched the brick (the servo refused:
no pair, or a pair too far off) is a failure. The executor's own verdict is recorded too
(the step's ``ok``, and for a place any defect the inspect found), with the servo
iterations of the peek and the pick (``StepFinished.iterations``).

One ``SimCell`` runs the whole sweep: between trials ``World.restage`` replaces its
plates, bricks and events in place (a fresh cell per trial would add its start-up, about
0.5 s, to a trial of about 1 s). Each trial picks with one attempt (the paper's protocol:
an attempt succeeds or not; the executor's retry would turn the open-loop rate p into
1 - (1 - p)^2) and a failed pick or place ends the job; loose or misplaced bricks are
reported and left (no re-press: the ground truth is judged on the first place).

At a high time scale the press's force poll can lag the sped-up arm: a press onto knobs
the chamfer did not capture may then pass the arm's force limit (a protective stop). Only
an uncaptured press can (a captured one tops out under the limit at the press's deepest
point), so such a trial is a failure in truth too; it is counted as one, its ``fault``
column says so, and the cell is recovered for the next trial (``recover``).
"""

from __future__ import annotations

import math
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Literal, TextIO, cast

import numpy as np

from drivers.ur.arm import UrArm
from eif_exec.events import DefectFound, DeviceFaulted, Event, EventBus, FrameEvent, StepFinished
from eif_exec.executor.config import DefectConfig, ExecutorConfig, ServoConfig
from eif_exec.executor.runner import Job
from eif_exec.program import Program
from perception.camera import CameraConfig
from sim.eif_look import LOOKS, random_look
from sim.experiments.common import (
    PAPER_CURVES,
    PAPER_MAGNITUDES_MM,
    TIME_SCALE,
    TRIAL_BRICK,
    ExperimentCell,
    median_or_none,
    paper_rate,
    write_csv,
)
from sim.populate import shifted, world_from_plan
from sim.world import Plate, World

Kind = Literal["pick", "place"]
Loop = Literal["open", "closed"]
KINDS: tuple[Kind, ...] = ("pick", "place")
LOOPS: tuple[Loop, ...] = ("open", "closed")
DEFAULT_TRIALS = 48
RECOVER_Z_MM = 60.0

TRIAL_DEFECTS = DefectConfig(
    pick_attempts=1,
    on_pick_failed="fail",
    on_place_failed="fail",
    on_loose="continue",
    on_misplaced="continue",
)
"""One attempt per trial; a failure ends the job; defects after a place are reported only."""

TRIAL_COLUMNS = (
    "kind", "loop", "magnitude_mm", "trial", "direction_deg", "physics_seed", "success",
    "truth", "loose", "misalignment_mm", "executor_ok", "flagged", "defects", "job_state",
    "fault",
    "peek_iterations", "pick_iterations", "error", "wall_s",
)  # fmt: skip
SUMMARY_COLUMNS = (
    "kind", "loop", "magnitude_mm", "trials", "successes", "rate", "paper_rate", "loose",
    "verdict_agrees", "missed_failures", "false_alarms", "median_peek_iterations",
    "median_pick_iterations", "max_peek_iterations", "faults", "median_wall_s",
)  # fmt: skip


@dataclass(frozen=True)
class SweepConfig:
    """What to sweep (magnitudes in mm); ``seed`` fixes the directions and the physics."""

    magnitudes_mm: tuple[float, ...] = PAPER_MAGNITUDES_MM
    trials: int = DEFAULT_TRIALS
    kinds: tuple[Kind, ...] = KINDS
    loops: tuple[Loop, ...] = LOOPS
    seed: int = 0
    time_scale: float = TIME_SCALE
    camera: CameraConfig | None = None
    """The simulated camera and perception (``ExperimentCell``); None: the defaults."""
    brick: str = "2x4"
    """The trial's brick (``common.TRIAL_TYPES``): the paper's 2x4, or the 1x1 series."""
    z_error_mm: float = 0.0
    """The plate under test also this much off in z: higher in even trials, lower in odd
    ones (the camera nearer or farther at the peek, the press meeting the knobs sooner or
    later)."""
    random_looks: bool = False
    """Every trial's frames in another look (``sim.eif_look.random_look``, seeded by the
    trial): LED colour temperature and brightness, gloss, ambient."""
    look: str = "default"
    """Every trial's frames in this look of ``sim.eif_look.LOOKS`` (``other-cell``: a cell
    the shipped model does not know; its camera, nearer, is the ``--camera`` config's)."""
    servo: ServoConfig | None = None
    """The servo's settings (None: the executor's defaults)."""


@dataclass(frozen=True)
class TrialResult:
    """One trial (a row of the trials CSV). ``truth``: the world's event that decided it
    (``none``: the step never engaged the brick); ``misalignment_mm``: what the physics
    decided on; ``executor_ok``: the executor believed the tested step succeeded;
    ``flagged``: it reported a failure or a defect (a step not ok, a ``DefectFound``)."""

    kind: Kind
    loop: Loop
    magnitude_mm: float
    trial: int
    direction_deg: float
    physics_seed: int
    success: bool
    truth: str
    loose: bool
    misalignment_mm: float | None
    executor_ok: bool
    flagged: bool
    defects: str
    job_state: str
    fault: str | None
    """The device fault that ended the job (the step it hit), if any."""
    peek_iterations: int | None
    pick_iterations: int | None
    error: str | None
    wall_s: float


@dataclass(frozen=True)
class PointSummary:
    """One (kind, loop, magnitude) point: rates and the executor's verdicts."""

    kind: Kind
    loop: Loop
    magnitude_mm: float
    trials: int
    successes: int
    rate: float
    paper_rate: float | None
    loose: int
    verdict_agrees: int
    """Trials where the executor's belief (ok or not) matched the ground truth."""
    missed_failures: int
    """Failed in truth, believed fine by the executor."""
    false_alarms: int
    """Succeeded in truth (and not loose: a loose brick is rightly flagged), flagged by the
    executor."""
    median_peek_iterations: float | None
    median_pick_iterations: float | None
    max_peek_iterations: int | None
    faults: int
    """Trials a device fault ended (a protective stop; see ``fault`` in the trials)."""
    median_wall_s: float


@dataclass
class SweepReport:
    config: SweepConfig
    trials: list[TrialResult] = field(default_factory=list)
    seconds: float = 0.0

    def summary(self) -> list[PointSummary]:
        out = []
        for kind in self.config.kinds:
            for loop in self.config.loops:
                for m in self.config.magnitudes_mm:
                    rows = [
                        t
                        for t in self.trials
                        if t.kind == kind and t.loop == loop and t.magnitude_mm == m
                    ]
                    if rows:
                        out.append(summarise(kind, loop, m, rows))
        return out


def summarise(
    kind: Kind, loop: Loop, magnitude_mm: float, rows: Sequence[TrialResult]
) -> PointSummary:
    peeks = [t.peek_iterations for t in rows if t.peek_iterations]
    picks = [t.pick_iterations for t in rows if t.pick_iterations]
    return PointSummary(
        kind=kind,
        loop=loop,
        magnitude_mm=magnitude_mm,
        trials=len(rows),
        successes=sum(t.success for t in rows),
        rate=sum(t.success for t in rows) / len(rows),
        paper_rate=paper_rate(kind, loop, magnitude_mm),
        loose=sum(t.loose for t in rows),
        verdict_agrees=sum(t.executor_ok == t.success for t in rows),
        missed_failures=sum(t.executor_ok and not t.success for t in rows),
        false_alarms=sum(t.success and t.flagged and not t.loose for t in rows),
        median_peek_iterations=median_or_none([float(p) for p in peeks]),
        median_pick_iterations=median_or_none([float(p) for p in picks]),
        max_peek_iterations=max(peeks) if peeks else None,
        faults=sum(t.fault is not None for t in rows),
        median_wall_s=statistics.median(t.wall_s for t in rows),
    )


def trial_seeds(seed: int, kind: Kind, magnitude_index: int, trial: int) -> tuple[float, int]:
    """The trial's error direction (degrees) and physics seed: reproducible from ``seed``,
    the same for both loops."""
    rng = np.random.default_rng([seed, KINDS.index(kind), magnitude_index, trial])
    return float(rng.uniform(0.0, 360.0)), int(rng.integers(0, 2**31))


def sub_program(program: Program, kinds: Sequence[str]) -> Program:
    """``program`` with only the steps of ``kinds``, renumbered."""
    steps = [s for s in program.steps if s.kind in kinds]
    return replace(program, steps=tuple(replace(s, index=i) for i, s in enumerate(steps)))


class CalibrationSweep:
    """Trials on one running experiment cell (see the module docstring)."""

    def __init__(
        self,
        cell: ExperimentCell,
        z_error_mm: float = 0.0,
        random_looks: bool = False,
        servo: ServoConfig | None = None,
    ) -> None:
        self.z_error_mm = z_error_mm
        self.random_looks = random_looks
        self.servo = servo or ServoConfig()
        if cell.program is None or cell.cell is None:
            raise RuntimeError("enter the experiment cell first")
        self.ec = cell
        self.programs: dict[Kind, Program] = {
            "pick": sub_program(cell.program, ("peek", "pick")),
            "place": sub_program(cell.program, ("peek", "pick", "place", "inspect")),
        }

    def stage(
        self, kind: Kind, magnitude_mm: float, direction_deg: float, seed: int, z_mm: float = 0.0
    ) -> None:
        """Reset the world: the brick in stock, the error (``z_mm`` up too) on the plate
        under test."""
        template = world_from_plan(self.ec.plan, seed=seed)
        tested = "stock" if kind == "pick" else "board"
        plates = {
            name: Plate(
                p.name,
                p.studs,
                p.nominal,
                shifted(p.nominal, magnitude_mm, direction_deg, z_mm)
                if name == tested
                else p.nominal,
                p.colour,
            )
            for name, p in template.plates.items()
        }
        self.ec.sim.world.restage(plates, template.bricks, seed)
        if self.random_looks:  # another LED, gloss and ambient every trial
            self.ec.sim.world.look = random_look(np.random.default_rng(seed))

    def trial(self, kind: Kind, loop: Loop, magnitude_mm: float, index: int, seed: int,
              magnitude_index: int) -> TrialResult:  # fmt: skip
        direction, physics_seed = trial_seeds(seed, kind, magnitude_index, index)
        z = self.z_error_mm if index % 2 == 0 else -self.z_error_mm
        self.stage(kind, magnitude_mm, direction, physics_seed, z)
        assert self.ec.cell is not None
        events: list[Event] = []

        def listen(e: Event | FrameEvent) -> None:
            if not isinstance(e, FrameEvent):
                events.append(e)

        bus = EventBus()
        bus.subscribe(listen)
        config = ExecutorConfig(
            closed_loop=loop == "closed", defects=TRIAL_DEFECTS, servo=self.servo
        )
        job_id = f"{kind}-{loop}-{magnitude_mm:g}-{index}"
        t0 = time.monotonic()
        result = Job(
            job_id, self.programs[kind], self.ec.cell, bus, config, pause_on_pause_policy=False
        ).run()
        wall = time.monotonic() - t0
        trial = judge(
            kind, loop, magnitude_mm, index, direction, physics_seed, self.ec.sim.world,
            events, result.state, result.error, wall,
        )  # fmt: skip
        if trial.fault is not None:
            self.recover()
        return trial

    def recover(self) -> None:
        """After a device fault (a protective stop: a press that went on into knobs it had
        not captured, past the force limit, because the force poll could not keep up with
        the time scale): take the bricks away, so that nothing pushes back on the tool
        when the arm is unlocked, unlock it and lift it clear. The next trial restages."""
        arm = self.ec.cell.arm if self.ec.cell is not None else None
        world = self.ec.sim.world
        world.restage(world.plates, [], world.seed)
        if isinstance(arm, UrArm):
            arm.unlock_protective_stop()
            arm.ensure_ready()
            here = arm.tcp_pose()
            arm.move_linear(here.model_copy(update={"z_mm": max(here.z_mm, RECOVER_Z_MM)}))


def judge(
    kind: Kind,
    loop: Loop,
    magnitude_mm: float,
    index: int,
    direction: float,
    physics_seed: int,
    world: World,
    events: Sequence[Event],
    job_state: str,
    job_error: str | None,
    wall_s: float,
) -> TrialResult:
    """A trial's result from the world's ground truth and the job's events."""
    with world.lock:
        world_events = [e for e in world.events if e.brick == TRIAL_BRICK]
    wanted = ("picked", "pick_failed") if kind == "pick" else ("placed", "loose", "place_failed")
    decided = next((e for e in world_events if e.kind in wanted), None)
    picked = any(e.kind == "picked" for e in world_events)
    if decided is not None:
        truth = decided.kind
    elif kind == "place" and not picked:
        truth = "not_picked"
    else:
        truth = "none"
    success = truth in ("picked",) if kind == "pick" else truth in ("placed", "loose")
    finished = {e.step_kind: e for e in events if isinstance(e, StepFinished)}
    defects = [e.defect_kind for e in events if isinstance(e, DefectFound)]
    step = finished.get(kind)
    executor_ok = step is not None and step.ok
    if kind == "place":
        inspect = finished.get("inspect")
        executor_ok = executor_ok and inspect is not None and inspect.ok and not defects
    flagged = (
        bool(defects)
        or any(not e.ok for e in finished.values())
        or job_state in ("failed", "interrupted")
    )
    peek, pick = finished.get("peek"), finished.get("pick")
    return TrialResult(
        kind=kind,
        loop=loop,
        magnitude_mm=magnitude_mm,
        trial=index,
        direction_deg=round(direction, 3),
        physics_seed=physics_seed,
        success=success,
        truth=truth,
        loose=truth == "loose",
        misalignment_mm=None if decided is None or math.isinf(decided.misalignment_mm)
        else round(decided.misalignment_mm, 4),
        executor_ok=executor_ok,
        flagged=flagged,
        defects=";".join(defects),
        job_state=job_state,
        fault=next(
            (f"{e.device}:{e.error}@{e.step_id}" for e in events if isinstance(e, DeviceFaulted)),
            None,
        ),
        peek_iterations=peek.iterations if peek is not None and loop == "closed" else None,
        pick_iterations=pick.iterations if pick is not None and loop == "closed" else None,
        error=job_error,
        wall_s=round(wall_s, 3),
    )  # fmt: skip


def run_sweep(config: SweepConfig, progress: Callable[[str], None] | None = None) -> SweepReport:
    """Run every trial of ``config`` on one simulated cell (started and stopped here)."""
    report = SweepReport(config)
    t0 = time.monotonic()
    with ExperimentCell(config.time_scale, config.seed, config.camera, config.brick) as ec:
        sweep = CalibrationSweep(ec, config.z_error_mm, config.random_looks, config.servo)
        if config.look != "default":
            ec.sim.world.look = LOOKS[config.look]
        for kind in config.kinds:
            for loop in config.loops:
                for mi, m in enumerate(config.magnitudes_mm):
                    rows = [
                        sweep.trial(kind, loop, m, i, config.seed, mi) for i in range(config.trials)
                    ]
                    report.trials.extend(rows)
                    if progress is not None:
                        s = summarise(kind, loop, m, rows)
                        progress(
                            f"{kind:5} {loop:6} {m:4.1f} mm  {s.successes:3d}/{s.trials:<3d} "
                            f"faults {s.faults} "
                            f"({time.monotonic() - t0:6.0f} s)"
                        )
    report.seconds = time.monotonic() - t0
    return report


# --- output --------------------------------------------------------------------------------


def write_report(report: SweepReport, out: Path) -> tuple[Path, Path, Path]:
    """The trials CSV, the summary CSV and the figure under ``out``."""
    trials = write_csv(
        out / "calibration-sweep-trials.csv", (asdict(t) for t in report.trials), TRIAL_COLUMNS
    )
    summary = write_csv(
        out / "calibration-sweep.csv", (asdict(s) for s in report.summary()), SUMMARY_COLUMNS
    )
    figure = plot_sweep(report.summary(), out / "calibration-sweep.png")
    return trials, summary, figure


def read_trials(path: Path) -> list[TrialResult]:
    """The trials of a trials CSV written by ``write_report`` (to re-summarise or re-plot
    a sweep without running it again)."""
    import csv

    def opt(v: str) -> str | None:
        return v if v != "" else None

    out: list[TrialResult] = []
    with open(path, newline="", encoding="utf-8") as fh:
        for r in csv.DictReader(fh):
            out.append(
                TrialResult(
                    kind=cast(Kind, r["kind"]), loop=cast(Loop, r["loop"]),
                    magnitude_mm=float(r["magnitude_mm"]), trial=int(r["trial"]),
                    direction_deg=float(r["direction_deg"]),
                    physics_seed=int(r["physics_seed"]), success=r["success"] == "1",
                    truth=r["truth"], loose=r["loose"] == "1",
                    misalignment_mm=float(r["misalignment_mm"]) if r["misalignment_mm"] else None,
                    executor_ok=r["executor_ok"] == "1", flagged=r["flagged"] == "1",
                    defects=r["defects"], job_state=r["job_state"], fault=opt(r["fault"]),
                    peek_iterations=int(r["peek_iterations"]) if r["peek_iterations"] else None,
                    pick_iterations=int(r["pick_iterations"]) if r["pick_iterations"] else None,
                    error=opt(r["error"]), wall_s=float(r["wall_s"]),
                )
            )  # fmt: skip
    return out


def plot_sweep(points: Sequence[PointSummary], path: Path) -> Path:
    """Success rate against calibration error, a panel per kind (pick, place), open loop and
    EiF, with the paper's curves dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = [k for k in KINDS if any(p.kind == k for p in points)] or list(KINDS)
    fig, axes = plt.subplots(len(kinds), 1, figsize=(7.0, 3.0 * len(kinds)), squeeze=False)
    colours = {"open": "tab:red", "closed": "tab:blue"}
    names = {"open": "Open loop", "closed": "Eye-in-Finger"}
    for ax, kind in zip(axes[:, 0], kinds, strict=True):
        for loop in LOOPS:
            ref = PAPER_CURVES[(kind, loop)]
            ax.plot([m for m, _ in ref], [r for _, r in ref], "--", color=colours[loop],
                    alpha=0.6, label=f"{names[loop]} (paper)")  # fmt: skip
            mine = sorted(
                (p for p in points if p.kind == kind and p.loop == loop),
                key=lambda p: p.magnitude_mm,
            )
            if mine:
                n = mine[0].trials
                ax.plot([p.magnitude_mm for p in mine], [p.rate for p in mine], "o-",
                        color=colours[loop], label=f"{names[loop]} (sim, {n} trials)")  # fmt: skip
        ax.set_xlim(0, 3.2)
        ax.set_ylim(0, 1.1)
        ax.set_xticks(PAPER_MAGNITUDES_MM)
        ax.set_xlabel("Calibration error (mm)")
        ax.set_ylabel(f"{kind.capitalize()} success rate")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower left")
    fig.suptitle("Calibration error correction through the drivers (simulated cell)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def format_table(points: Sequence[PointSummary]) -> str:
    """The summary as a table: one line per magnitude, the kinds and loops as columns."""
    keys = sorted({(p.kind, p.loop) for p in points}, key=lambda k: (KINDS.index(k[0]),
                  LOOPS.index(k[1])))  # fmt: skip
    by = {(p.kind, p.loop, p.magnitude_mm): p for p in points}
    mags = sorted({p.magnitude_mm for p in points})
    head = ["mm"] + [f"{k} {lp}" for k, lp in keys] + ["peek it", "pick it", "missed"]
    lines = ["  ".join(f"{h:>14}" if i else f"{h:>4}" for i, h in enumerate(head))]
    for m in mags:
        cells = [f"{m:4.1f}"]
        for k, lp in keys:
            p = by.get((k, lp, m))
            paper = "" if p is None or p.paper_rate is None else f" ({p.paper_rate:.2f})"
            cells.append(f"{'-' if p is None else f'{p.rate:.2f}'}{paper}".rjust(14))
        closed = [by[(k, "closed", m)] for k in KINDS if (k, "closed", m) in by]
        peek = [p.median_peek_iterations for p in closed if p.kind == "place"]
        pick = [p.median_pick_iterations for p in closed if p.kind == "pick"]
        cells.append(f"{peek[0] if peek and peek[0] is not None else '-'}".rjust(14))
        cells.append(f"{pick[0] if pick and pick[0] is not None else '-'}".rjust(14))
        missed = sum(by[(k, lp, m)].missed_failures for k, lp in keys if (k, lp, m) in by)
        cells.append(f"{missed}".rjust(14))
        lines.append("  ".join(cells))
    lines.append("rate (paper's rate); peek it: median servo iterations per peek (closed "
                 "place trials, the error on the board); pick it: per pick (closed pick "
                 "trials); missed: failures the executor did not flag")  # fmt: skip
    return "\n".join(lines) + "\n"


def parse_list(text: str, allowed: Sequence[str]) -> tuple[str, ...]:
    items = tuple(s.strip() for s in text.split(",") if s.strip())
    bad = [s for s in items if s not in allowed]
    if bad or not items:
        raise ValueError(f"expected a comma list of {', '.join(allowed)}, got {text!r}")
    return items


def main_sweep(config: SweepConfig, out_dir: Path, out: TextIO) -> int:
    report = run_sweep(config, progress=lambda line: print(line, file=sys.stderr, flush=True))
    paths = write_report(report, out_dir)
    out.write(format_table(report.summary()))
    out.write(f"{len(report.trials)} trials in {report.seconds:.0f} s\n")
    for p in paths:
        out.write(f"wrote {p}\n")
    return 0
