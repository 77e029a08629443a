"""Recording overhead: the same job in the simulated cell with and without its MCAP file.

Runs the tower (6 bricks) through the real drivers, alternating unrecorded and recorded runs
(every frame, its annotations, the scene, the events), in one process, and prints the mean
cycle time of each, their ratio and the recording's size per brick.

    .venv/bin/python benchmarks/bench_record_job.py [--pairs 2]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from results import write_result

from eif_exec.cell.devices import build_cell
from eif_exec.compiler import compile_plan
from eif_exec.events import EventBus
from eif_exec.executor.runner import Job
from eif_exec.plan.expand import resolve
from eif_exec.plan.loader import load_plan_file
from eif_exec.recorder import McapRecorder
from sim.cell import SimCell
from sim.config import SimConfig
from sim.populate import world_from_plan

REPO = Path(__file__).resolve().parents[1]


def run(record: Path | None, seed: int) -> float:
    rp = resolve(load_plan_file(REPO / "plans" / "tower.yaml"))
    program = compile_plan(rp)
    world = world_from_plan(rp, calibration_error_mm=1.0, seed=seed)
    bus = EventBus()
    with (
        SimCell(SimConfig(time_scale=50.0), world) as sim,
        build_cell(sim.cell_config()) as cell,
    ):
        cell.tool.set_led(True)
        recorder = McapRecorder(record, program, job_id="bench") if record else None
        if recorder is not None:
            bus.subscribe(recorder)
        t0 = time.perf_counter()
        state = Job("bench", program, cell, bus).run().state
        elapsed = time.perf_counter() - t0
        if recorder is not None:
            recorder.close()
    assert state == "completed", state
    return elapsed


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--pairs", type=int, default=2)
    args = p.parse_args()
    plain: list[float] = []
    recorded: list[float] = []
    sizes: list[int] = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.pairs):
            plain.append(run(None, i))
            path = Path(tmp) / f"job{i}.mcap"
            recorded.append(run(path, i))
            sizes.append(path.stat().st_size)
    a, b = statistics.mean(plain), statistics.mean(recorded)
    print(f"unrecorded: {a:.2f} s per job ({', '.join(f'{t:.2f}' for t in plain)})")
    print(f"recorded:   {b:.2f} s per job ({', '.join(f'{t:.2f}' for t in recorded)})")
    print(f"ratio recorded / unrecorded: {b / a:.3f}")
    print(f"recording: {statistics.mean(sizes) / 1e6:.2f} MB per job, "
          f"{statistics.mean(sizes) / 6 / 1e6:.3f} MB per brick")  # fmt: skip
    write_result(
        "record_job",
        {
            "pairs": args.pairs,
            "unrecorded s/job": round(a, 2),
            "recorded s/job": round(b, 2),
            "recorded / unrecorded": round(b / a, 3),
            "MB per brick": round(statistics.mean(sizes) / 6 / 1e6, 3),
        },
    )


if __name__ == "__main__":
    main()
