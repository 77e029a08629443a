"""Validation + compilation time for generated plans of 1k, 10k and 100k bricks.

Each plan is a block of 2x4 bricks in running bond, written as YAML text, so the figures
cover the whole path a user's file takes: parse (libyaml), schema, flatten, structural
checks, stock layout and step generation. Prints one row per size and the growth factor
from one size to the next (10.0 would be exactly linear).

    .venv/bin/python benchmarks/bench_compile.py [--sizes 1000,10000,100000] [--repeat 3] [--gc]
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable
from typing import TypeVar

from results import write_result

from eif_exec.compiler import compile_plan
from eif_exec.core import gcpause
from eif_exec.plan.expand import resolve
from eif_exec.plan.loader import parse_plan

T = TypeVar("T")


def generated_plan(bricks: int) -> str:
    """A running-bond block of about ``bricks`` 2x4 bricks, as plan YAML."""
    side = max(4, math.isqrt(bricks * 8 // 10))  # ~10 layers
    cols, rows = side // 2, side // 4
    lines = [
        "version: 1",
        f"name: generated-{bricks}",
        f"board: {{studs: [{cols * 2}, {rows * 4}]}}",
        "stock: {studs: [4096, 4096], gap: 0}",
        "bricks:",
    ]
    n = layer = 0
    while n < bricks:
        layer += 1
        shift = 2 if layer % 2 == 0 else 0
        for r in range(rows - (1 if shift else 0)):
            for c in range(cols):
                if n == bricks:
                    break
                lines.append(f"  - {{type: 2x4, at: [{c * 2}, {r * 4 + shift}, {layer}]}}")
                n += 1
    return "\n".join(lines) + "\n"


def timed(fn: Callable[[], T], repeat: int) -> tuple[float, T]:
    best = math.inf
    result: T | None = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - t0)
    assert result is not None
    return best, result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1000,10000,100000")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument(
        "--gc", action="store_true", help="leave the cyclic GC running (no pause), to compare"
    )
    args = ap.parse_args()
    gcpause.PAUSE = not args.gc
    sizes = [int(s) for s in args.sizes.split(",")]
    print(f"{'bricks':>8} {'parse+schema':>13} {'flatten':>8} {'compile':>8} {'total s':>8} "
          f"{'us/brick':>9} {'growth':>7}")  # fmt: skip
    last: tuple[int, float] | None = None
    rows: list[dict[str, object]] = []
    for n in sizes:
        text = generated_plan(n)
        repeat = args.repeat if n <= 10_000 else 1
        t_parse, loaded = timed(lambda: parse_plan(text, "generated.yaml"), repeat)  # noqa: B023
        t_flat, rp = timed(lambda: resolve(loaded), repeat)  # noqa: B023
        t_comp, program = timed(lambda: compile_plan(rp), repeat)  # noqa: B023
        assert program.bricks == n
        total = t_parse + t_flat + t_comp
        growth = f"{total / last[1] / (n / last[0]) * 10:7.1f}" if last else f"{'-':>7}"
        print(f"{n:>8} {t_parse:>13.3f} {t_flat:>8.3f} {t_comp:>8.3f} {total:>8.3f} "
              f"{total / n * 1e6:>9.1f} {growth}")  # fmt: skip
        rows.append({
            "bricks": n, "parse+schema s": round(t_parse, 3), "flatten s": round(t_flat, 3),
            "compile s": round(t_comp, 3), "total s": round(total, 3),
            "us/brick": round(total / n * 1e6, 1), "growth": growth.strip(),
        })  # fmt: skip
        last = (n, total)
    figures: dict[str, object] = {"sizes": rows}
    targets = {}
    ten_k = [r for r in rows if r["bricks"] == 10_000]
    if ten_k:
        figures["10k bricks: total s"] = ten_k[0]["total s"]
        targets["10k bricks: total s"] = "under 1 s"
    write_result("compile", figures, targets=targets)


if __name__ == "__main__":
    main()
