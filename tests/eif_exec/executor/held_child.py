"""An executor that runs a held job and waits to be killed: ``python -m
tests.eif_exec.executor.held_child CELL.yaml``. It connects to the cell the config describes
(with its support arm), compiles ``test_overhang_press.OVERHANG`` for it (top's press held
from below) and runs the job with a slow press (``test_support_faults.SLOW``), printing
``running`` as it starts; the test kills it (SIGKILL) once the held press touches."""

from __future__ import annotations

import sys
import textwrap

from eif_exec.cell.config import load_cell_config
from eif_exec.cell.devices import build_cell
from eif_exec.compiler import compile_plan
from eif_exec.events import EventBus
from eif_exec.executor.runner import Job
from eif_exec.plan.expand import resolve
from eif_exec.plan.loader import parse_plan
from tests.eif_exec.executor.test_overhang_press import OVERHANG
from tests.eif_exec.executor.test_support_faults import SLOW


def main(config_path: str) -> None:
    program = compile_plan(resolve(parse_plan(textwrap.dedent(OVERHANG), "plan.yaml")),
                           support_arm=True)  # fmt: skip
    with build_cell(load_cell_config(config_path)) as cell:
        cell.tool.set_led(True)  # the camera's light, as a job's start leaves it
        print("running", flush=True)
        result = Job("child", program, cell, EventBus(), SLOW).run()
        print(f"done {result.state}", flush=True)


if __name__ == "__main__":
    main(sys.argv[1])
