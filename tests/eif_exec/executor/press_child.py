"""An executor that presses and then waits to be killed: ``python -m
tests.eif_exec.executor.press_child CELL.yaml``. It connects to the cell the config
describes, compiles ``conftest.TWO``, goes over the first pick's brick and presses it with
``Motion.press`` (slowly, with a force limit the press does not reach before the test kills
it), printing ``pressing`` as the press starts."""

from __future__ import annotations

import sys
import textwrap

from eif_exec.cell.config import load_cell_config
from eif_exec.cell.devices import build_cell
from eif_exec.compiler import compile_plan
from eif_exec.executor.config import MotionConfig
from eif_exec.executor.motion import Motion, target_pose
from eif_exec.executor.runner import safe_height_mm
from eif_exec.plan.expand import resolve
from eif_exec.plan.loader import parse_plan
from tests.eif_exec.executor.conftest import TWO

PRESS = MotionConfig(press_speed_mm_s=0.5, press_force_n=100.0)


def main(config_path: str) -> None:
    program = compile_plan(resolve(parse_plan(textwrap.dedent(TWO), "plan.yaml")))
    step = next(s for s in program.steps if s.kind == "pick")
    with build_cell(load_cell_config(config_path)) as cell:
        motion = Motion(cell, PRESS, safe_height_mm(program, PRESS.clearance_mm))
        over = target_pose(step.target.robot, 10.0)
        motion.travel_to(over)

        print("pressing", flush=True)  # the press starts: the test kills us on contact
        motion.press(over, step.target.robot)
        print("pressed", flush=True)


if __name__ == "__main__":
    main(sys.argv[1])
