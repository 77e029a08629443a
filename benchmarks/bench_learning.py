"""The learned calibration against the issue's targets: the house plan with 3.0 mm and
0.5 deg of injected plate error (and 3.0 mm, no yaw, where building without learning
completes), learning on and off alternately, seeds 0..N-1.

    .venv/bin/python benchmarks/bench_learning.py [--seeds 2] [--time-scale 50]

Prints the series table (``sim.experiments.learning``) and the targets: the board estimate
within 0.05 mm and 0.05 deg of the injected error after the 5th brick, a median of at most
1 servo iteration per peek with learning, and the cycle time per brick at least 20 % lower
than without (the runs alternate, so a busy machine slows both alike).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

from results import write_result

from sim.experiments.learning import DEFAULT_PLAN, LearningRun, format_table, run_series


def targets(runs: list[LearningRun]) -> list[str]:
    lines = []
    for yaw in sorted({r.yaw_deg for r in runs}, reverse=True):
        on = [r for r in runs if r.learn and r.yaw_deg == yaw]
        off = [r for r in runs if not r.learn and r.yaw_deg == yaw]
        check = [(r.est_error_mm_at_check, r.est_error_deg_at_check) for r in on]
        worst_mm = max((c[0] for c in check if c[0] is not None), default=float("nan"))
        worst_deg = max((c[1] for c in check if c[1] is not None), default=float("nan"))
        peeks = [r.median_iterations_per_peek for r in on if r.median_iterations_per_peek]
        ratio = statistics.median(
            a.cycle_s_per_brick / b.cycle_s_per_brick for a, b in zip(on, off, strict=True)
        )
        lines += [
            f"3.0 mm, {yaw:g} deg: built {sum(r.built for r in on)}/{len(on)} learning, "
            f"{sum(r.built for r in off)}/{len(off)} without",
            f"  estimate after brick 5, worst of {len(on)} seeds: {worst_mm:.3f} mm "
            f"(target 0.05), {worst_deg:.3f} deg (target 0.05)",
            f"  median servo iterations per peek: {max(peeks, default=float('nan')):g} "
            f"learning (target <= 1), "
            f"{statistics.median(r.median_iterations_per_peek or 0 for r in off):g} without",
            f"  cycle time per brick, learning / without: {ratio:.2f} (target <= 0.80)"
            + (" (the runs without learning failed: per brick placed)" if not all(
                r.built for r in off) else ""),
        ]  # fmt: skip
    return lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--time-scale", type=float, default=50.0)
    args = ap.parse_args()
    t0 = time.monotonic()
    runs: list[LearningRun] = []
    for yaw in (0.5, 0.0):
        runs += run_series(
            DEFAULT_PLAN, (3.0,), yaw, args.seeds, time_scale=args.time_scale,
            progress=lambda line: print(line, file=sys.stderr, flush=True),
        )  # fmt: skip
    print(format_table(runs))
    print("\n".join(targets(runs)))
    print(f"{len(runs)} runs in {time.monotonic() - t0:.0f} s")
    figures: dict[str, object] = {}
    goals: dict[str, str] = {}
    for yaw in sorted({r.yaw_deg for r in runs}, reverse=True):
        on = [r for r in runs if r.learn and r.yaw_deg == yaw]
        off = [r for r in runs if not r.learn and r.yaw_deg == yaw]
        at = f"3.0 mm, {yaw:g} deg"
        mm = [r.est_error_mm_at_check for r in on if r.est_error_mm_at_check is not None]
        deg = [r.est_error_deg_at_check for r in on if r.est_error_deg_at_check is not None]
        peeks = [r.median_iterations_per_peek for r in on if r.median_iterations_per_peek]
        figures |= {
            f"{at}: built, learning": f"{sum(r.built for r in on)}/{len(on)}",
            f"{at}: built, without": f"{sum(r.built for r in off)}/{len(off)}",
            f"{at}: estimate mm after brick 5 (worst seed)": round(max(mm), 3) if mm else None,
            f"{at}: estimate deg after brick 5 (worst seed)": round(max(deg), 3) if deg else None,
            f"{at}: median servo iterations per peek, learning": max(peeks, default=None),
            f"{at}: s per brick, learning / without": round(
                statistics.median(
                    a.cycle_s_per_brick / b.cycle_s_per_brick for a, b in zip(on, off, strict=True)
                ),
                2,
            ),
        }
        goals |= {
            f"{at}: estimate mm after brick 5 (worst seed)": "<= 0.05 (issue 18)",
            f"{at}: estimate deg after brick 5 (worst seed)": "<= 0.05 (issue 18)",
            f"{at}: median servo iterations per peek, learning": "<= 1 (issue 18)",
            f"{at}: s per brick, learning / without": "<= 0.80 (issue 18)",
        }
    columns = ("magnitude_mm", "yaw_deg", "seed", "learn", "state", "bricks_placed", "bricks",
               "median_iterations_per_peek", "cycle_s_per_brick", "est_error_mm_at_check",
               "est_error_deg_at_check")  # fmt: skip
    figures["runs"] = [
        {c: round(v, 4) if isinstance(v := getattr(r, c), float) else v for c in columns}
        for r in runs
    ]
    write_result("learning", figures, targets=goals)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
