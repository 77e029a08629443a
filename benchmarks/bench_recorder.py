"""Per-frame cost of recording a job: a 640x480 JPEG frame plus its annotations, into MCAP.

Feeds ``McapRecorder`` a stream of ``FrameEvent``s (distinct synthetic 640x480 JPEGs of
~30-60 kB, textured so that they compress like camera frames) with a full measurement,
and a step end every ``--frames-per-step`` frames (a chunk boundary, as in a job). Prints,
per chunk compression: the mean and p99 time per frame (everything: base64, JSON,
annotations, chunk compression, CRCs, the write and flush, amortised over the frames),
the file's MB per frame against the JPEG's own size, and the time the file's full read
(CRC-checked) takes per frame.

    .venv/bin/python benchmarks/bench_recorder.py [--frames 600] [--quality 85]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
from results import write_result

from eif_exec.compiler import compile_plan
from eif_exec.events import FrameEvent, StepFinished
from eif_exec.plan.expand import resolve
from eif_exec.plan.loader import parse_plan
from eif_exec.recorder import McapRecorder, read_recording
from perception.report import MeasurementReport

REPO = Path(__file__).resolve().parents[1]


def frames(n: int, quality: int) -> list[bytes]:
    """``n`` distinct 640x480 JPEGs: knobs on a noisy, blurred plate."""
    rng = np.random.default_rng(0)
    out = []
    for i in range(n):
        noise = rng.normal(110, 28, (480, 640, 3)).clip(0, 255).astype(np.uint8)
        img = cv2.GaussianBlur(noise, (7, 7), 0)
        for k, (u, v) in enumerate([(220, 240), (420, 240), (220, 60), (420, 420)]):
            cv2.circle(img, (u + i % 9, v + k), 70, (215, 215, 220), -1)
            cv2.circle(img, (u + i % 9 - 20, v - 20), 18, (250, 250, 250), -1)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
        assert ok
        out.append(bytes(buf))
    return out


def measurement(i: int) -> MeasurementReport:
    return MeasurementReport.model_validate(
        {
            "image": f"frame{i}",
            "knobs": [
                {"u": 220.0 + i % 9, "v": 240.0, "r": 70.0},
                {"u": 420.0 + i % 9, "v": 241.0, "r": 70.2},
                {"u": 220.0, "v": 62.0, "r": 69.5},
                {"u": 420.0, "v": 423.0, "r": 70.1},
            ],
            "pair_midpoint": [320.0 + i % 9, 240.5],
            "yaw_deg": 0.3,
            "offset_mm": [0.012, -0.03],
            "reflection": [300.0, 200.0],
            "tilt_deg": [0.1, 0.05],
            "error": None,
            "reference_px": [320.0, 240.0],
            "reflection_reference_px": [318.0, 205.0],
        }
    )


Compression = Literal["zstd", "lz4", "none"]


def run(jpegs: list[bytes], n: int, per_step: int, compression: Compression) -> dict[str, float]:
    program = compile_plan(
        resolve(parse_plan((REPO / "plans" / "tower.yaml").read_text(), "tower.yaml"))
    )
    step = next(s for s in program.steps if s.kind == "place")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.mcap"
        times = []
        t_ns = time.time_ns()
        with McapRecorder(path, program, {}, job_id="bench", compression=compression) as rec:
            events = [
                FrameEvent(
                    job_id="bench",
                    step_id=step.id,
                    t_ns=t_ns + i * 50_000_000,
                    jpeg=jpegs[i % len(jpegs)],
                    width=640,
                    height=480,
                    measurement=measurement(i),
                )
                for i in range(n)
            ]
            start_all = time.perf_counter()
            for i, frame in enumerate(events):
                start = time.perf_counter()
                rec(frame)
                if (i + 1) % per_step == 0:
                    rec(
                        StepFinished(
                            job_id="bench",
                            t_ns=frame.t_ns + 1,
                            step_id=step.id,
                            index=step.index,
                            step_kind="place",
                            brick=step.brick,
                            ok=True,
                            cursor=step.index + 1,
                        )
                    )
                times.append(time.perf_counter() - start)
            total = time.perf_counter() - start_all
        size = path.stat().st_size
        start = time.perf_counter()
        recording = read_recording(path)
        read_s = time.perf_counter() - start
        assert len(recording.topic("/eif/camera")) == n
    times.sort()
    return {
        "mean_ms": 1e3 * total / n,
        "median_ms": 1e3 * statistics.median(times),
        "p99_ms": 1e3 * times[int(0.99 * (n - 1))],
        "mb_per_frame": size / n / 1e6,
        "read_ms": 1e3 * read_s / n,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=600)
    parser.add_argument("--frames-per-step", type=int, default=8)
    parser.add_argument("--quality", type=int, default=85, help="JPEG quality")
    args = parser.parse_args()
    jpegs = frames(40, args.quality)
    jpeg_mb = statistics.mean(len(j) for j in jpegs) / 1e6
    print(
        f"{args.frames} frames 640x480, JPEG mean {jpeg_mb * 1e3:.1f} kB "
        f"(base64 {jpeg_mb * 4 / 3 * 1e3:.1f} kB), a step end every {args.frames_per_step}"
    )
    print(
        f"{'compression':>11}  {'mean ms/frame':>13}  {'median':>7}  {'p99':>7}  "
        f"{'MB/frame':>8}  {'vs JPEG':>7}  {'read ms/frame':>13}"
    )
    compressions: tuple[Compression, ...] = ("zstd", "lz4", "none")
    rows: list[dict[str, object]] = []
    for compression in compressions:
        r = run(jpegs, args.frames, args.frames_per_step, compression)
        print(
            f"{compression:>11}  {r['mean_ms']:>13.3f}  {r['median_ms']:>7.3f}  "
            f"{r['p99_ms']:>7.3f}  {r['mb_per_frame']:>8.4f}  "
            f"{r['mb_per_frame'] / jpeg_mb:>6.2f}x  {r['read_ms']:>13.3f}"
        )
        rows.append({
            "compression": compression, "mean ms/frame": round(r["mean_ms"], 3),
            "median ms": round(r["median_ms"], 3), "p99 ms": round(r["p99_ms"], 3),
            "MB/frame": round(r["mb_per_frame"], 4),
            "vs JPEG": round(r["mb_per_frame"] / jpeg_mb, 2),
            "read ms/frame": round(r["read_ms"], 3),
        })  # fmt: skip
    write_result(
        "recorder",
        {"frames": args.frames, "JPEG kB": round(jpeg_mb * 1e3, 1), "compressions": rows},
    )


if __name__ == "__main__":
    main()
