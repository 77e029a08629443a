"""An executor that moves and then waits to be killed: ``python -m
tests.eif_exec.executor.press_child CELL.yaml [press|travel|twist|path]``. It connects to the
cell the config describes, compiles ``conftest.TWO`` and goes over the first pick's brick;
then, by mode:

* ``press`` (the default): presses that brick with ``Motion.press`` (slowly, with a force
  limit the press does not reach before the test kills it), printing ``pressing`` as the
  press starts;
* ``travel``: lifts to the travel height, prints ``travelling`` and travels slowly
  (20 mm/s) 300 mm along y;
* ``twist``: presses the brick (at the usual force), prints ``twisting`` and twists slowly
  (2 mm/s of path: the 10 degree tilt takes about 9 s);
* ``path``: prints ``pathing`` and travels slowly (20 mm/s) to 300 mm along y by way of the
  travel height, one blended path (``Motion.path``: up, across, down).

The test kills (SIGKILL) or stops (SIGSTOP) it mid-motion."""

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
# the moves under test decelerate (stopl) at their own acceleration: 0.8 m/s2, as slow as a
# loaded host's control cycles resolve
TRAVEL = MotionConfig(speed_mm_s=20.0, accel_mm_s2=800.0)
TWIST = MotionConfig(twist_speed_mm_s=2.0, accel_mm_s2=800.0)
PATH = MotionConfig(speed_mm_s=20.0, accel_mm_s2=800.0, travel_speed_mm_s=20.0,
                    travel_accel_mm_s2=800.0)  # fmt: skip
MODES = {"press": PRESS, "travel": TRAVEL, "twist": TWIST, "path": PATH}
SAYS = {"press": "pressing", "travel": "travelling", "twist": "twisting", "path": "pathing"}


def main(config_path: str, mode: str = "press") -> None:
    program = compile_plan(resolve(parse_plan(textwrap.dedent(TWO), "plan.yaml")))
    step = next(s for s in program.steps if s.kind == "pick")
    config = MODES[mode]
    with build_cell(load_cell_config(config_path)) as cell:
        motion = Motion(cell, config, safe_height_mm(program, config.clearance_mm))
        over = target_pose(step.target.robot, 10.0)
        motion.travel_to(over)
        if mode == "travel":
            motion.clear()  # up to the travel height, then 300 mm along y at it
            here = cell.arm.tcp_pose()
            print("travelling", flush=True)
            motion.move(here.model_copy(update={"y_mm": here.y_mm + 300.0}))
        elif mode == "path":
            print("pathing", flush=True)
            motion.travel_to(over.model_copy(update={"y_mm": over.y_mm + 300.0}))
        elif mode == "twist":
            motion.press(over, step.target.robot)
            print("twisting", flush=True)
            motion.twist()
        else:
            print("pressing", flush=True)  # the press starts: the test kills us on contact
            motion.press(over, step.target.robot)
        print("done", flush=True)


if __name__ == "__main__":
    main(*sys.argv[1:3])
