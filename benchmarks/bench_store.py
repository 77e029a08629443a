"""The SQLite job store: events persisted per second, and the latency of the reads the API
makes (defect queries, event paging, metrics totals).

The stream is what an executor publishes per brick (peek, pick, place, inspect: a start
and a finish each, three servo iterations per peek and pick, a log line) and a defect with
a 30 kB frame every tenth brick, persisted one event per transaction as the ``EventBus``
does, with ``synchronous=NORMAL`` (the default) and ``FULL``. The store lives in a
temporary folder (on /tmp: the figure for FULL depends on the disk's fsync).

    .venv/bin/python benchmarks/bench_store.py [--bricks 500] [--defects 20000]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

from results import write_result

from eif_exec.compiler import compile_plan
from eif_exec.events import (
    DefectFound,
    DefectKind,
    Event,
    EventBus,
    JobStateChanged,
    LogLine,
    Offset,
    ServoIteration,
    StepFinished,
    StepStarted,
)
from eif_exec.plan.expand import resolve
from eif_exec.plan.loader import load_plan_file
from eif_exec.program import Program, StepKind
from eif_exec.store import SqliteStore
from eif_exec.store.sqlite import Durability

PLAN = Path(__file__).resolve().parents[1] / "plans" / "tower.yaml"
FRAME = b"\xff\xd8" + bytes(30_000) + b"\xff\xd9"
KINDS: tuple[StepKind, ...] = ("peek", "pick", "place", "inspect")


def brick_events(job_id: str, bricks: int, defect_every: int = 10) -> Iterator[Event]:
    """The events of ``bricks`` bricks (unnumbered: the bus numbers them)."""
    yield JobStateChanged(job_id=job_id, state="running")
    for b in range(bricks):
        brick, site = f"b{b}", f"{b}:0,0:0"
        for k, kind in enumerate(KINDS):
            index, step_id = 4 * b + k, f"{brick}/{kind}"
            yield StepStarted(
                job_id=job_id, step_id=step_id, index=index, step_kind=kind, brick=brick
            )
            servo = 3 if kind in ("peek", "pick") else 0
            for i in range(servo):
                yield ServoIteration(
                    job_id=job_id, step_id=step_id, iteration=i, x_mm=0.1, y_mm=0.1,
                    yaw_deg=0.1, frame_t_ns=0,
                )  # fmt: skip
            if kind == "inspect" and b % defect_every == defect_every - 1:
                yield DefectFound(
                    job_id=job_id, defect_id=f"{job_id}-{b}", defect_kind="loose",
                    brick=brick, step_id=step_id, values={"tilt_deg": 3.0}, action="continue",
                    frame_jpeg=FRAME,
                )  # fmt: skip
            yield StepFinished(
                job_id=job_id, step_id=step_id, index=index, step_kind=kind, brick=brick,
                ok=True, iterations=servo, duration_s=1.0,
                site=site if kind == "peek" else None,
                site_offset=Offset(x_mm=0.2) if kind == "peek" else None, cursor=index + 1,
            )  # fmt: skip
        yield LogLine(job_id=job_id, message=f"{brick} placed")


def persist_rate(
    folder: Path, program: Program, bricks: int, durability: Durability
) -> dict[str, object]:
    with SqliteStore(folder / f"{durability}.sqlite", durability=durability) as store:
        job = store.create_job(program=program, source_text="", source_format="yaml")
        events = list(brick_events(job.id, bricks))
        # numbered up front: time the store, not the bus
        numbered = [e.model_copy(update={"seq": k}) for k, e in enumerate(events, 1)]
        times = []
        t0 = time.perf_counter()
        for event in numbered:
            t = time.perf_counter()
            store.persist(event)
            times.append(time.perf_counter() - t)
        total = time.perf_counter() - t0
        times.sort()
        p99 = times[int(len(times) * 0.99)]
        print(
            f"persist {durability:>6}: {len(numbered):>6} events in {total:6.2f} s ="
            f" {len(numbered) / total:8.0f} events/s; median {statistics.median(times) * 1e6:6.0f}"
            f" us, p99 {p99 * 1e6:6.0f} us; {len(numbered) / bricks:.0f} events/brick"
        )
        return {
            "synchronous": durability.upper(),
            "events": len(numbered),
            "events/s": round(len(numbered) / total),
            "median us": round(statistics.median(times) * 1e6),
            "p99 us": round(p99 * 1e6),
        }


def median_ms(fn: Callable[[], object], n: int = 50) -> float:
    times = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1000 * statistics.median(times)


def read_latency(folder: Path, program: Program, defects: int) -> list[dict[str, object]]:
    """A store of 200 jobs of 50 bricks each (5 defects with frames in each stream), plus
    defects without frames up to ``defects``, spread over four plans and all kinds."""
    jobs, plans = 200, ("tower", "wall", "house", "gate")
    kinds: tuple[DefectKind, ...] = ("loose", "misplaced", "pick_failed", "place_failed")
    extra = max(0, defects // jobs - 5)
    with SqliteStore(folder / "defects.sqlite") as store:
        t0 = time.perf_counter()
        ids = []
        for j in range(jobs):
            job = store.create_job(
                program=program, source_text="", source_format="yaml", plan_name=plans[j % 4]
            )
            ids.append(job.id)
            bus = EventBus()
            bus.persist = store.persist
            for event in brick_events(job.id, 50):
                bus.publish(event)
            for d in range(extra):
                bus.publish(
                    DefectFound(
                        job_id=job.id, defect_id=f"{job.id}-x{d}", defect_kind=kinds[d % 4],
                        brick="b0", step_id="b0/inspect", values={"dx_mm": 0.9},
                        action="continue",
                    )
                )  # fmt: skip
        fill = time.perf_counter() - t0
        totals = store.totals()
        print(
            f"filled {totals.jobs} jobs, {totals.events} events, {totals.defects} defects"
            f" in {fill:.1f} s"
        )
        t_mid = store.defects(limit=1, offset=totals.defects // 2)[0].t_ns
        queries: dict[str, Callable[[], object]] = {
            "defects() newest 100": lambda: store.defects(),
            "defects(kind=loose)": lambda: store.defects(kind="loose"),
            "defects(plan=wall)": lambda: store.defects(plan="wall"),
            "defects(plan, since, until)": lambda: store.defects(
                plan="wall", since_ns=t_mid, until_ns=t_mid + 10**9
            ),
            "defects(job_id)": lambda: store.defects(job_id=ids[100]),
            "defects() 100 at offset 5000": lambda: store.defects(offset=5000),
            "defect_frame(id) 30 kB": lambda: store.defect_frame(f"{ids[7]}-9"),
            "events(job, after_seq, 200)": lambda: store.events(ids[50], after_seq=500, limit=200),
            "get_job": lambda: store.get_job(ids[3]),
            "list_jobs() 50": lambda: store.list_jobs(),
            "totals()": lambda: store.totals(),
            "count_jobs_by_state()": lambda: store.count_jobs_by_state(),
        }
        rows: list[dict[str, object]] = []
        for name, fn in queries.items():
            took = median_ms(fn)
            print(f"  {name:<34} {took:8.3f} ms")
            rows.append({"read": name, "median ms": round(took, 3)})
        return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bricks", type=int, default=500, help="bricks in the persist run")
    ap.add_argument("--defects", type=int, default=20_000, help="defects in the read store")
    args = ap.parse_args()
    program = compile_plan(resolve(load_plan_file(PLAN)))
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        persist = [
            persist_rate(folder, program, args.bricks, "normal"),
            persist_rate(folder, program, args.bricks, "full"),
        ]
        reads = read_latency(folder, program, args.defects)
    write_result(
        "store",
        {"persist": persist, "reads": reads, "defects in the read store": args.defects},
    )


if __name__ == "__main__":
    main()
