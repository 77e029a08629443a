"""What a job's video costs to make: ``eif_exec.recorder.timelapse.build_timelapse`` on a real
recording of a plan run in the simulated cell (``eif-exec run PLAN --sim --record FILE``, or
``--recording FILE`` to reuse one), timed once per ``--repeat``.

Prints and writes (``docs/results/timelapse.json``) the recording's camera frames and size,
the video's frames, size and length, the build's seconds (the median of the repeats) and
milliseconds per frame. The build is CPU-bound (VP8 encoding most of it): on a shared
machine its time scales with the load, which the result records.

    .venv/bin/python benchmarks/bench_timelapse.py [--plan plans/house.yaml] [--repeat 3]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

from results import write_result

from eif_exec.recorder import read_recording
from eif_exec.recorder.timelapse import build_timelapse

REPO = Path(__file__).resolve().parents[1]


def record(plan: Path, out: Path) -> None:
    """Run ``plan`` in the simulated cell, recorded to ``out``."""
    exe = REPO / ".venv" / "bin" / "eif-exec"
    subprocess.run(
        [str(exe), "run", str(plan), "--sim", "--record", str(out), "--time-scale", "50"],
        check=True,
        stdout=subprocess.DEVNULL,
        timeout=1800,
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plan", type=Path, default=REPO / "plans" / "house.yaml")
    ap.add_argument("--recording", type=Path, help="an existing recording (no run)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        recording = args.recording
        if recording is None:
            recording = Path(tmp) / "job.mcap"
            record(args.plan, recording)
        cameras = len(read_recording(recording).topic("/eif/camera"))
        times = []
        for i in range(args.repeat):
            out = Path(tmp) / f"video-{i}.webm"
            start = time.perf_counter()
            video = build_timelapse(recording, out)
            times.append(time.perf_counter() - start)
        seconds = statistics.median(times)
        figures = {
            "plan": args.plan.name if args.recording is None else recording.name,
            "recorded camera frames": cameras,
            "recording MB": round(recording.stat().st_size / 1e6, 2),
            "video frames": video.frames,
            "video MB": round(video.path.stat().st_size / 1e6, 2),
            "video s": round(video.frames / video.fps, 1),
            "build s (median)": round(seconds, 2),
            "build ms/frame": round(1000 * seconds / video.frames, 1),
        }
    for k, v in figures.items():
        print(f"{k:>24}: {v}")
    path = write_result("timelapse", figures)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
