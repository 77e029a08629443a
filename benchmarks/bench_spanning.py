"""A bridge over two single-knob supports two studs apart (``plans/bridge_two_studs.yaml``),
built in the simulated cell with calibration error, peeked three ways: the shipped camera
(a single-knob peek at each support, combined), a wide camera (``docs/examples/
camera-wide.yaml``) with the same two peeks (the program compiled for the shipped view),
and the wide camera's one spanning-pair peek.

Each build has ``--calibration-error`` mm in a seeded direction and the board turned
``--board-yaw`` degrees from its calibration. Per way: the bridge's peeks and their servo
iterations and seconds; how far the correction its place applied (from the peeks) is from
the true one at the place target (the board's true pose against its calibration: position
mm, yaw deg), which is what the chamfer must absorb; the inspect's position error; and the
builds whose bricks all sit seated on their studs (the world's truth). Mean (max) over the
seeds.

    .venv/bin/python benchmarks/bench_spanning.py [--seeds 4] [--calibration-error 1.5]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
from pathlib import Path

from results import write_result

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from eif_exec.cell.devices import build_cell  # noqa: E402
from eif_exec.compiler import compile_plan  # noqa: E402
from eif_exec.core.geometry import wrap_deg  # noqa: E402
from eif_exec.core.view import SHIPPED_VIEW, PeekView  # noqa: E402
from eif_exec.events import EventBus, StepFinished  # noqa: E402
from eif_exec.executor.runner import Job  # noqa: E402
from eif_exec.plan.expand import resolve  # noqa: E402
from eif_exec.plan.loader import load_plan_file  # noqa: E402
from perception.camera import CameraConfig, load_camera_config  # noqa: E402
from sim.cell import SimCell  # noqa: E402
from sim.config import SimConfig  # noqa: E402
from sim.populate import world_from_plan  # noqa: E402

PLAN = REPO / "plans" / "bridge_two_studs.yaml"
WIDE = REPO / "docs" / "examples" / "camera-wide.yaml"
BRIDGE = "span"


def build(
    camera: CameraConfig, view: PeekView, seed: int, error_mm: float, board_yaw: float
) -> dict[str, float]:
    rp = resolve(load_plan_file(str(PLAN)))
    turned = rp.board.pose.model_copy(update={"yaw_deg": rp.board.pose.yaw_deg + board_yaw})
    world = world_from_plan(rp, calibration_error_mm=error_mm, seed=seed, board_pose=turned)
    program = compile_plan(rp, view=view)  # for the calibrated (unturned) board
    bus = EventBus()
    done: list[StepFinished] = []
    bus.subscribe(lambda e: done.append(e) if isinstance(e, StepFinished) else None)
    with (
        SimCell(SimConfig(time_scale=50.0, seed=seed, camera=camera), world) as sim,
        build_cell(sim.cell_config()) as cell,
    ):
        cell.tool.set_led(True)
        result = Job(f"span-{seed}", program, cell, bus).run()
    if result.state != "completed":
        raise SystemExit(f"seed {seed}: the build {result.state}: {result}")
    peeks = [e for e in done if e.brick == BRIDGE and e.step_kind == "peek"]
    place = next(e for e in done if e.step_id == f"{BRIDGE}/place")
    step = next(s for s in program.steps if s.id == f"{BRIDGE}/place")
    at = (step.target.x_mm, step.target.y_mm, step.target.z_mm)
    board = world.plates["board"]
    (tx, ty, _), (nx, ny, _) = board.true.apply(at), rp.board.pose.apply(at)
    inspect = next(e for e in done if e.step_id == f"{BRIDGE}/inspect")
    right = all(
        (w := world.brick(x.id)).seated and not w.loose and w.layer == x.layer
        and sorted(w.cells()) == sorted(x.type.footprint(x.x, x.y, x.rot))
        for x in rp.bricks
    )  # fmt: skip
    assert place.offset is not None
    return {
        "peeks": len(peeks),
        "iterations": sum(e.iterations for e in peeks),
        "peek_s": sum(e.duration_s for e in peeks),
        "correction_mm": math.hypot(place.offset.x_mm - (tx - nx), place.offset.y_mm - (ty - ny)),
        "correction_deg": abs(
            wrap_deg(place.offset.yaw_deg - (board.true.yaw_deg - rp.board.pose.yaw_deg))
        ),
        "inspect_mm": inspect.measured["position_error_mm"],
        "right": float(right),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=4)
    p.add_argument("--calibration-error", type=float, default=1.5)
    p.add_argument("--board-yaw", type=float, default=0.5, help="deg")
    args = p.parse_args()
    wide = load_camera_config(WIDE)
    ways = {
        "shipped camera, a peek at each support": (CameraConfig(), SHIPPED_VIEW),
        "wide camera, a peek at each support": (wide, SHIPPED_VIEW),
        "wide camera, one spanning-pair peek": (wide, wide.peek_view()),
    }
    print(
        f"{PLAN.name}: {args.seeds} seeds, {args.calibration_error} mm calibration error, "
        f"board turned {args.board_yaw} deg; mean (max) over the seeds"
    )
    header = ("way", "peeks", "servo iter.", "peek s", "correction err. mm", "deg",
              "inspect mm", "built right")  # fmt: skip
    print(" | ".join(header))
    rows: list[dict[str, object]] = []
    for name, (camera, view) in ways.items():
        runs = [
            build(camera, view, seed, args.calibration_error, args.board_yaw)
            for seed in range(args.seeds)
        ]

        def col(key: str, digits: int, runs: list[dict[str, float]] = runs) -> str:
            values = [r[key] for r in runs]
            return f"{statistics.mean(values):.{digits}f} ({max(values):.{digits}f})"

        print(
            " | ".join((name, col("peeks", 0), col("iterations", 1), col("peek_s", 2),
                        col("correction_mm", 3), col("correction_deg", 3), col("inspect_mm", 3),
                        f"{sum(r['right'] for r in runs):.0f}/{len(runs)}"))
        )  # fmt: skip
        sys.stdout.flush()
        cells = (col("peeks", 0), col("iterations", 1), col("peek_s", 2), col("correction_mm", 3),
                 col("correction_deg", 3), col("inspect_mm", 3),
                 f"{sum(r['right'] for r in runs):.0f}/{len(runs)}")  # fmt: skip
        rows.append(dict(zip(header, (name, *cells), strict=True)))
    write_result("spanning", {"seeds": args.seeds, "ways (mean (max) over the seeds)": rows})


if __name__ == "__main__":
    main()
