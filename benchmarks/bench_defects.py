"""Defect detection against the simulator's truth over many placements.

Builds a 20-brick layer of 2x4 bricks repeatedly in the simulated cell, through the real
drivers, with the physics leaving a placed brick loose far more often than the paper's tool
does (``loose_base``), so that a few hundred placements hold enough loose bricks. At the
start of each brick's first inspect the true tilt is read from the world; the executor's
verdict is its ``loose`` defect (or none). Prints: loose bricks with a tilt of 1.5 deg or
more and how many were flagged, loose bricks under 1.5 deg, and seated bricks flagged (false
alarms).

    .venv/bin/python benchmarks/bench_defects.py [--jobs 10] [--loose 0.3]
"""

from __future__ import annotations

import argparse
import textwrap
import time

from results import write_result

from eif_exec.cell.devices import build_cell
from eif_exec.compiler import compile_plan
from eif_exec.events import DefectFound, Event, EventBus, FrameEvent, StepStarted
from eif_exec.executor.config import DefectConfig, ExecutorConfig
from eif_exec.executor.runner import Job
from eif_exec.plan.expand import resolve
from eif_exec.plan.loader import parse_plan
from sim.cell import SimCell
from sim.config import SimConfig
from sim.physics import PhysicsConfig
from sim.populate import world_from_plan
from sim.world import World

PLAN = textwrap.dedent(
    """
    version: 1
    name: layer
    board: {studs: [32, 32], pose: {x_mm: 300.0}}
    stock: {studs: [32, 32], pose: {y_mm: -300.0}}
    bricks:
      - repeat: 5
        offset: [6, 0, 0]
        items:
          - repeat: 4
            offset: [0, 7, 0]
            items: [{type: 2x4, at: [1, 1, 1]}]
    """
)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--jobs", type=int, default=12)
    p.add_argument("--loose", type=float, default=0.3, help="physics loose_base")
    p.add_argument("--calibration-error", type=float, default=1.0)
    args = p.parse_args()
    rp = resolve(parse_plan(PLAN, "layer.yaml"))
    program = compile_plan(rp)
    physics = PhysicsConfig(loose_base=args.loose, loose_edge=max(args.loose, 0.5))
    # detection is what is measured: record every defect and carry on
    config = ExecutorConfig(
        defects=DefectConfig(on_loose="continue", on_misplaced="continue", max_represses=0)
    )
    truth: dict[tuple[int, str], float] = {}
    flagged: set[tuple[int, str]] = set()
    t0 = time.perf_counter()
    for job in range(args.jobs):
        world = world_from_plan(
            rp, calibration_error_mm=args.calibration_error, seed=job, physics=physics
        )
        bus = EventBus()

        def listen(e: Event | FrameEvent, job: int = job, world: World = world) -> None:
            key = (job, getattr(e, "brick", ""))
            if isinstance(e, StepStarted) and e.step_kind == "inspect" and key not in truth:
                truth[key] = world.brick(e.brick).tilt_deg()
            if isinstance(e, DefectFound) and e.defect_kind == "loose":
                flagged.add(key)

        bus.subscribe(listen)
        with (
            SimCell(SimConfig(time_scale=50.0), world) as sim,
            build_cell(sim.cell_config()) as cell,
        ):
            cell.tool.set_led(True)
            result = Job(f"j{job}", program, cell, bus, config).run()
        print(f"job {job}: {result.state}, {len(truth)} placements so far", flush=True)
    big = [k for k, t in truth.items() if t >= 1.5]
    small = [k for k, t in truth.items() if 0 < t < 1.5]
    seated = [k for k, t in truth.items() if t == 0]
    print()
    print(f"{len(truth)} placements in {time.perf_counter() - t0:.0f} s")
    print(f"loose, tilt >= 1.5 deg: {len(big)}, flagged {sum(k in flagged for k in big)}")
    print(f"loose, tilt < 1.5 deg:  {len(small)}, flagged {sum(k in flagged for k in small)}")
    false = sum(k in flagged for k in seated)
    print(f"seated: {len(seated)}, flagged {false} ({100 * false / max(len(seated), 1):.2f} %)")
    big_flagged = sum(k in flagged for k in big)
    write_result(
        "defects",
        {
            "placements": len(truth),
            "loose >= 1.5 deg flagged": f"{big_flagged}/{len(big)}",
            "loose < 1.5 deg flagged": f"{sum(k in flagged for k in small)}/{len(small)}",
            "seated flagged": f"{false}/{len(seated)}",
            "seated flagged %": round(100 * false / max(len(seated), 1), 2),
        },
        targets={
            "loose >= 1.5 deg flagged": "all (issue 5)",
            "seated flagged %": "<= 1 % over >= 200 placements (issue 5)",
        },
    )


if __name__ == "__main__":
    main()
