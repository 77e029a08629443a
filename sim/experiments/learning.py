"""The learned-calibration series: whole builds against calibration error, learning on and
off (``executor.calibration.learn``).

A run builds one plan (default: the house) in a fresh simulated cell whose plates are
shifted ``magnitude`` mm in a seeded direction and turned ``yaw`` degrees about their
origins, through the real drivers. Learning on, each servo on a plate starts where the
plate's estimate puts its target; off, where the calibration does (today's behaviour). Per
run: whether it built (the job completed and the world holds every brick captured where the
plan puts it; loose ones, which the physics leaves at random, counted apart), the servo
iterations per peek, the wall-clock cycle time per brick (runs alternate on and off, so a
busy machine slows both alike), and the board estimate's error against the injected one
after the ``check_brick``-th brick's peek and at the end.
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TextIO

import numpy as np

from eif_exec.cell.open import open_cell
from eif_exec.compiler import compile_plan
from eif_exec.events import CalibrationUpdated, Event, EventBus, FrameEvent, StepFinished
from eif_exec.executor.runner import Job
from eif_exec.plan.expand import ResolvedPlan, resolve
from eif_exec.plan.loader import load_plan_file
from perception.camera import CameraConfig
from sim.cell import SimCell
from sim.config import SimConfig
from sim.experiments.common import TIME_SCALE, median_or_none, write_csv
from sim.populate import world_from_plan
from sim.world import World

DEFAULT_PLAN = Path(__file__).resolve().parents[2] / "plans" / "house.yaml"
CHECK_BRICK = 5


@dataclass(frozen=True)
class LearningRun:
    plan: str
    magnitude_mm: float
    yaw_deg: float
    seed: int
    learn: bool
    state: str
    built: bool
    bricks: int
    bricks_placed: int
    loose: int
    peeks: int
    median_iterations_per_peek: float | None
    mean_iterations_per_peek: float | None
    servo_iterations: int
    cycle_s_per_brick: float
    est_error_mm_at_check: float | None
    est_error_deg_at_check: float | None
    est_error_mm: float | None
    est_error_deg: float | None
    outliers: int
    restarts: int
    error: str | None


COLUMNS = tuple(LearningRun.__dataclass_fields__)


def placed_bricks(rp: ResolvedPlan, world: World) -> set[str]:
    """The plan's bricks that sit where it puts them in the true world: on the board, on
    their layer and studs, captured by the knobs below (a loose one too: the physics leaves
    a few loose at random however well aligned, ``PhysicsConfig.loose_base``; they are
    counted apart, as the calibration sweep does)."""
    out = set()
    for b in rp.bricks:
        wb = world.brick(b.id)
        if (
            wb.plate == "board" and wb.seated and wb.layer == b.layer
            and sorted(wb.cells()) == sorted(b.type.footprint(b.x, b.y, b.rot))
        ):  # fmt: skip
            out.add(b.id)
    return out


def injected(magnitude_mm: float, direction_deg: float) -> tuple[float, float]:
    a = math.radians(direction_deg)
    return magnitude_mm * math.cos(a), magnitude_mm * math.sin(a)


def run_one(
    plan_path: Path,
    magnitude_mm: float,
    yaw_deg: float,
    seed: int,
    learn: bool,
    time_scale: float = TIME_SCALE,
    check_brick: int = CHECK_BRICK,
    camera: CameraConfig | None = None,
) -> LearningRun:
    rp = resolve(load_plan_file(plan_path))
    direction = float(np.random.default_rng(seed).uniform(0.0, 360.0))
    world = world_from_plan(
        rp, calibration_error_mm=magnitude_mm, error_direction_deg=direction,
        calibration_yaw_deg=yaw_deg, seed=seed,
    )  # fmt: skip
    sim = SimCell(
        SimConfig(time_scale=time_scale, seed=seed, camera=camera or CameraConfig()), world
    )
    events: list[Event] = []

    def listen(e: Event | FrameEvent) -> None:
        if not isinstance(e, FrameEvent):
            events.append(e)

    with open_cell(sim) as opened:
        cell = opened.cell
        program = compile_plan(rp, cell.board, cell.stock)
        cell.tool.set_led(True, 100)
        config = cell.executor.model_copy(
            update={"calibration": cell.executor.calibration.model_copy(update={"learn": learn})}
        )
        bus = EventBus()
        bus.subscribe(listen)
        # the first frame pays for loading the model: not part of the cycle time
        cell.perception.measure(cell.camera.capture().image, "warm-up")
        t0 = time.monotonic()
        result = Job("learning", program, cell, bus, config, pause_on_pause_policy=False).run()
        wall = time.monotonic() - t0
        placed = placed_bricks(rp, sim.world)
    finished = [e for e in events if isinstance(e, StepFinished)]
    peeks = [e.iterations for e in finished if e.step_kind == "peek" and e.iterations > 0]
    tx, ty = injected(magnitude_mm, direction)

    def error_after(n_peeks: int | None) -> tuple[float | None, float | None]:
        """The board estimate's error after its ``n_peeks``-th board peek (None: last)."""
        board = [e for e in events if isinstance(e, CalibrationUpdated) and e.plate == "board"]
        board = [e for e in board if e.step_id.endswith("/peek")] if n_peeks else board
        if not board or (n_peeks is not None and len(board) < n_peeks):
            return None, None
        e = board[-1] if n_peeks is None else board[n_peeks - 1]
        return math.hypot(e.dx_mm - tx, e.dy_mm - ty), abs(e.yaw_deg - yaw_deg)

    at_check, at_end = error_after(check_brick), error_after(None)
    last = [e for e in events if isinstance(e, CalibrationUpdated) and e.plate == "board"]
    return LearningRun(
        plan=rp.name, magnitude_mm=magnitude_mm, yaw_deg=yaw_deg, seed=seed, learn=learn,
        state=result.state, built=result.state == "completed" and len(placed) == len(rp.bricks),
        bricks=len(rp.bricks), bricks_placed=len(placed),
        loose=sum(1 for b in rp.bricks if sim.world.brick(b.id).loose), peeks=len(peeks),
        median_iterations_per_peek=median_or_none(peeks),
        mean_iterations_per_peek=statistics.fmean(peeks) if peeks else None,
        servo_iterations=sum(e.iterations for e in finished),
        cycle_s_per_brick=wall / max(len(placed), 1),
        est_error_mm_at_check=at_check[0], est_error_deg_at_check=at_check[1],
        est_error_mm=at_end[0], est_error_deg=at_end[1],
        outliers=last[-1].outliers if last else 0, restarts=last[-1].restarts if last else 0,
        error=result.error,
    )  # fmt: skip


def run_series(
    plan_path: Path,
    magnitudes: Sequence[float],
    yaw_deg: float,
    seeds: int,
    learns: Sequence[bool] = (True, False),
    time_scale: float = TIME_SCALE,
    progress: Callable[[str], None] | None = None,
    camera: CameraConfig | None = None,
) -> list[LearningRun]:
    runs = []
    for magnitude in magnitudes:
        for seed in range(seeds):
            # alternating, the order flipped each seed: a busy machine slows both alike
            for learn in learns if seed % 2 == 0 else tuple(reversed(learns)):
                r = run_one(plan_path, magnitude, yaw_deg, seed, learn, time_scale, camera=camera)
                runs.append(r)
                if progress:
                    on = "on" if learn else "off"
                    progress(
                        f"{magnitude:g} mm {yaw_deg:g} deg seed {seed} learn {on}: {r.state}, "
                        f"{r.bricks_placed}/{r.bricks} placed ({r.loose} loose), median "
                        f"{r.median_iterations_per_peek} it./peek, "
                        f"{r.cycle_s_per_brick:.2f} s/brick"
                    )
    return runs


def format_table(runs: Sequence[LearningRun]) -> str:
    head = (
        "| error | learning | built | median it./peek | mean it./peek | s per brick | "
        f"estimate off after brick {CHECK_BRICK} (mm, deg) | at the end (mm, deg) |"
    )
    lines = [head, "|" + " --- |" * 8]
    keys = sorted(
        {(r.magnitude_mm, r.yaw_deg, r.learn) for r in runs}, key=lambda k: (k[0], not k[2])
    )
    for m, yaw, learn in keys:
        group = [r for r in runs if (r.magnitude_mm, r.yaw_deg, r.learn) == (m, yaw, learn)]
        built = sum(r.built for r in group)

        def med(values: list[float | None], digits: int) -> str:
            vs = [v for v in values if v is not None]
            return f"{statistics.median(vs):.{digits}f}" if vs else "-"

        lines.append(
            f"| {m:g} mm, {yaw:g} deg | {'on' if learn else 'off'} | {built}/{len(group)} | "
            f"{med([r.median_iterations_per_peek for r in group], 1)} | "
            f"{med([r.mean_iterations_per_peek for r in group], 2)} | "
            f"{med([r.cycle_s_per_brick for r in group], 2)} | "
            f"{med([r.est_error_mm_at_check for r in group], 3)}, "
            f"{med([r.est_error_deg_at_check for r in group], 3)} | "
            f"{med([r.est_error_mm for r in group], 3)}, "
            f"{med([r.est_error_deg for r in group], 3)} |"
        )
    return "\n".join(lines) + "\n"


def main_learning(
    plan_path: Path,
    magnitudes: Sequence[float],
    yaw_deg: float,
    seeds: int,
    learns: Sequence[bool],
    time_scale: float,
    out_dir: Path,
    out: TextIO,
    progress: Callable[[str], None] | None = None,
    camera: CameraConfig | None = None,
) -> int:
    t0 = time.monotonic()
    runs = run_series(plan_path, magnitudes, yaw_deg, seeds, learns, time_scale, progress, camera)
    path = write_csv(out_dir / "calibration_learning.csv", (asdict(r) for r in runs), COLUMNS)
    out.write(format_table(runs))
    out.write(f"{len(runs)} runs in {time.monotonic() - t0:.0f} s\nwrote {path}\n")
    return 0
