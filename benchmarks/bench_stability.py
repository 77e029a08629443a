"""The stability analysis: its time on a 258-brick plan, and its support decisions against the
lab's (``sup_robot_id`` in the shared tasks ``bridge``, ``bridge_top`` and ``stairs``).

Time: ``eif-exec stability PLAN --json`` on the running-bond block of
``bench_compile.generated_plan(258)`` (15 layers; its odd layers overhang the even ones by
two studs at one edge, 49 presses that need a linear program), in-process through the
command's ``main`` from the file on disk (parse, checks, every step analysed, the JSON
printed), best of ``--repeat``; and once as a subprocess (with Python's and scipy's start).

Agreement: a task's supported steps are those the lab's planner gave a ``sup_robot_id``;
found = supported steps a rule flags (its press needs a hold), flagged = the others it
flags. bridge_top is analysed on the pillars its env file places under it (``--env-base``),
as the lab's planner analyses its steps (APEX-MR ``checkStability``: the task's bricks so
far and every env brick in place). ``rules``: decision rules whose constants come from our
tool and from StableLego's and the lab planner's code, none chosen on the labels (ours; ours
with bridge_top on the plate, ``--ground``, as the builds run it; StableLego's per-point
capacity and contact points at our press and at the lab planner's), per task.

For our model also: per step, the clutch force its press needs (the analysis's ``max_load``
times the capacity: the decisions at capacity C are "needed > C"; with the knob pair the
compiler presses, which is another than the plan's default where that one needs a hold and
another does not; also given with the default always), swept over the capacity at the
configured press force (15 N): the interval of capacities that would score best on these
tasks and, with each task left out in turn, the capacity the other two would choose and
its decisions on the one left out (there is no held-out task). The capacity is not chosen
from these: it is reported to show how well the labels determine it.

The import gives each brick the knob pair the lab's tool pressed (its ``press_side``,
``eif_exec.importers.lab.press_grasp``) where a pair of ours lies on those knobs; the model
is also given pressing at the centre of the very knobs the lab's tool engaged (``lab's own
press points``), also where our tool cannot press there (the end knob of a 1xN, the long
face of a 2-wide brick): the model against the lab's decisions at the lab's press.

    .venv/bin/python benchmarks/bench_stability.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import io
import itertools
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import numpy as np
from bench_compile import generated_plan
from results import write_result

from eif_exec.app.cli import main as cli
from eif_exec.importers.lab import lab_pressed_studs
from eif_exec.plan import stability as st
from eif_exec.plan.expand import PlacedBrick, ResolvedPlan
from eif_exec.plan.stability import (
    LAB_PRESS_FORCE_N,
    POINT_CAPACITY_N,
    STUD_CAPACITY_N,
    StabilityModel,
    analyse_plan,
)
from eif_exec.sources import load_file

REPO = Path(__file__).resolve().parents[1]
LAB = REPO.parent / "shared" / "datasets" / "lab-tasks" / "assembly_tasks"
TASKS: dict[str, dict[str, bool]] = {"bridge": {}, "bridge_top": {"env_base": True}, "stairs": {}}
"""The tasks with support decisions and their import options: bridge_top on the pillars its
env file places under it (``--env-base``), as the lab's planner analyses it (APEX-MR
``checkStability``: the task's bricks so far and every env brick at its place)."""

RULES: dict[str, tuple[StabilityModel, dict[str, dict[str, bool]]]] = {
    "ours: 6.5 N a stud, pushes at the contact face's corners, 15 N press": (
        StabilityModel(), TASKS),
    "ours, bridge_top on the plate (--ground, its pillars left out)": (
        StabilityModel(), {**TASKS, "bridge_top": {"ground": True}}),
    "StableLego's contact points, 0.98 N a point, 15 N press": (
        StabilityModel(point_capacity_n=POINT_CAPACITY_N), TASKS),
    "StableLego's, at the lab planner's press (2.2 kg: 21.6 N)": (
        StabilityModel(point_capacity_n=POINT_CAPACITY_N, press_force_n=LAB_PRESS_FORCE_N),
        TASKS),
}  # fmt: skip
"""Decision rules whose constants come from our tool and StableLego's and the lab planner's
code (``docs/stability.md``), none chosen on the labels; their agreement, per task."""


def _load(name: str, options: dict[str, bool]) -> ResolvedPlan:
    return load_file(
        str(LAB / f"{name}.json"),
        ground=options.get("ground", False),
        env_base=options.get("env_base", False),
    )


def needed(
    name: str, options: dict[str, bool], regrasp: bool = True, inset: float = 0.0
) -> list[tuple[str, float, bool]]:
    """Per step: brick, the clutch force its press needs (N), whether the lab held it;
    ``regrasp``: with the knob pair the compiler chooses where the plan's default needs a
    hold (as compile does), else always the plan's default pair; ``inset``: the model's
    ``push_inset_studs`` (StableLego's contact points: 0.25)."""
    rp = _load(name, options)
    model = StabilityModel(push_inset_studs=inset)
    rows = analyse_plan(rp, model, regrasp=regrasp)
    held = {b.id: (b.meta or {}).get("sup_robot_id", 0) not in (0, None) for b in rp.bricks}
    return [(r.brick, (r.max_load or 0.0) * model.stud_capacity_n, held[r.brick]) for r in rows]


def decisions(
    name: str, options: dict[str, bool], model: StabilityModel
) -> list[tuple[str, bool, bool]]:
    """Per step: brick, whether ``model`` says its press needs a hold (or it falls), whether
    the lab held it (the pair the compiler presses, as compile does)."""
    rp = _load(name, options)
    held = {b.id: (b.meta or {}).get("sup_robot_id", 0) not in (0, None) for b in rp.bricks}
    rows = analyse_plan(rp, model, regrasp=True)
    return [(r.brick, r.needs_support or not r.stable, held[r.brick]) for r in rows]


@contextmanager
def lab_press_points() -> Iterator[None]:
    """The analysis pressing a brick with a ``press_side`` at the centre of the knobs the
    lab's tool engaged (``lab_pressed_studs``; the shared library's shapes all have base
    rot 0, so its ori is ``rot // 90``), whatever pair the plan gives."""
    real = st.press_point

    def point(b: PlacedBrick, pair: int | None) -> tuple[float, float]:
        meta = b.meta or {}
        side, offset = meta.get("press_side"), meta.get("press_offset")
        if side not in (1, 2, 3, 4) or b.type.pair_count == 0:
            return real(b, pair)
        h, w = b.type.size(0)
        studs = lab_pressed_studs(h, w, b.rot // 90, int(side), offset)  # type: ignore[arg-type]
        if not studs:
            return real(b, pair)
        return (
            b.x + sum(x for x, _ in studs) / len(studs) + 0.5,
            b.y + sum(y for _, y in studs) / len(studs) + 0.5,
        )

    st.press_point = point
    try:
        yield
    finally:
        st.press_point = real


def score(steps: list[tuple[str, float, bool]], capacity: float) -> tuple[int, int, int, int]:
    """(supported found, supported, others flagged, others) at ``capacity``."""
    sup = [f for _, f, h in steps if h]
    other = [f for _, f, h in steps if not h]
    return (sum(f > capacity for f in sup), len(sup), sum(f > capacity for f in other), len(other))


def rate(a: int, b: int) -> float:
    return a / b if b else 0.0


def choose(steps: list[tuple[str, float, bool]]) -> tuple[float, float, float]:
    """The capacity with the best found-minus-flagged rate: (middle, low, high) of the widest
    interval scoring it (an open end: twice or half the last force), forces to 0.1 N."""
    # forces within 0.05 N are one: a split between them would fit the bricks' weights
    forces = sorted({round(f, 1) for _, f, _ in steps if f > 0.05})
    edges = [forces[0] / 2, *forces, forces[-1] * 2]
    best: tuple[float, float, float, float] | None = None  # score, width, low, high
    for lo, hi in itertools.pairwise(edges):
        found, sup, flagged, other = score(steps, (lo + hi) / 2)
        s = rate(found, sup) - rate(flagged, other)
        if best is None or (s, hi - lo) > best[:2]:
            best = (s, hi - lo, lo, hi)
    assert best is not None
    return ((best[2] + best[3]) / 2, best[2], best[3])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args()
    figures: dict[str, object] = {}
    targets: dict[str, str] = {}

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "block258.yaml"
        path.write_text(generated_plan(258), encoding="utf-8")
        best = float("inf")
        out = io.StringIO()
        for _ in range(args.repeat):
            out = io.StringIO()
            t0 = time.perf_counter()
            cli(["stability", str(path), "--json"], out)
            best = min(best, time.perf_counter() - t0)
        lines = out.getvalue().splitlines()
        assert len(lines) == 258, len(lines)
        t0 = time.perf_counter()
        r = subprocess.run(
            [sys.executable, "-m", "eif_exec", "stability", str(path), "--json"],
            capture_output=True, text=True, cwd=REPO, check=False,
        )  # fmt: skip
        wall = time.perf_counter() - t0
        assert len(r.stdout.splitlines()) == 258, r.stderr[-500:]
    programs = _programs(generated_plan(258))
    t0 = time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "eif_exec", "schema"], capture_output=True, cwd=REPO, check=True
    )
    start = time.perf_counter() - t0
    print(f"258 bricks, every step: {best:.3f} s in-process (best of {args.repeat}), "
          f"{wall:.2f} s as a command (eif-exec schema, its start alone: {start:.2f} s); "
          f"{programs} linear programs")  # fmt: skip
    figures["258 bricks: every step s"] = round(best, 3)
    targets["258 bricks: every step s"] = "under 2 s (issue 29)"
    figures["258 bricks: as a command s"] = round(wall, 2)
    figures["eif-exec start (schema) s"] = round(start, 2)
    figures["258 bricks: linear programs"] = programs

    if not LAB.is_dir():
        print("no shared lab tasks: agreement not measured")
        write_result("stability", figures, targets=targets)
        return
    per_task = {name: needed(name, options) for name, options in TASKS.items()}
    pooled = [s for steps in per_task.values() for s in steps]
    cap, lo, hi = choose(pooled)
    rows: list[dict[str, object]] = []
    for name, steps in per_task.items():
        found, sup, flagged, other = score(steps, STUD_CAPACITY_N)
        out_cap, _, _ = choose([s for n, ss in per_task.items() if n != name for s in ss])
        f2, s2, g2, o2 = score(steps, out_cap)
        misses = [b for b, f, h in steps if h and f <= STUD_CAPACITY_N]
        extra = [b for b, f, h in steps if not h and f > STUD_CAPACITY_N]
        rows.append({
            "task": name, "supported": sup, "found": found, "others": other,
            "flagged": flagged, "missed": " ".join(misses) or "-",
            "flagged bricks": " ".join(extra) or "-",
            "left out: capacity N": round(out_cap, 2), "left out: found": f"{f2}/{s2}",
            "left out: flagged": f"{g2}/{o2}",
        })  # fmt: skip
        print(*rows[-1].values(), sep="  ")
    found, sup, flagged, other = score(pooled, STUD_CAPACITY_N)
    print(f"capacity {STUD_CAPACITY_N} N (chosen on these tasks: {cap:.2f}, interval "
          f"{lo:.2f}..{hi:.2f} N): found {found}/{sup}, flagged {flagged}/{other}")  # fmt: skip
    figures["stud capacity N"] = STUD_CAPACITY_N
    figures["chosen interval N"] = f"{lo:.2f} to {hi:.2f}"
    figures["supported steps found %"] = round(100 * rate(found, sup), 1)
    figures["other steps flagged %"] = round(100 * rate(flagged, other), 1)
    chosen = "the 6.5 N were chosen on these tasks, before bridge_top stood on its pillars"
    targets["supported steps found %"] = f">= 90 (issue 29; {chosen})"
    targets["other steps flagged %"] = f"<= 10 (issue 29; {chosen})"
    fixed = [s for name, options in TASKS.items() for s in needed(name, options, regrasp=False)]
    f3, s3, g3, o3 = score(fixed, STUD_CAPACITY_N)
    print(f"always the plan's grasp (no regrasp): found {f3}/{s3}, flagged {g3}/{o3}")
    figures["no regrasp: supported steps found %"] = round(100 * rate(f3, s3), 1)
    figures["no regrasp: other steps flagged %"] = round(100 * rate(g3, o3), 1)
    with lab_press_points():
        at_lab = {name: needed(name, options, regrasp=False) for name, options in TASKS.items()}
    lab_pooled = [s for steps in at_lab.values() for s in steps]
    f6, s6, g6, o6 = score(lab_pooled, STUD_CAPACITY_N)
    lab_cap, lab_lo, lab_hi = choose(lab_pooled)
    lab_out = [score(steps, choose([s for n, ss in at_lab.items() if n != name for s in ss])[0])
               for name, steps in at_lab.items()]  # fmt: skip
    f7, s7 = sum(h[0] for h in lab_out), sum(h[1] for h in lab_out)
    g7, o7 = sum(h[2] for h in lab_out), sum(h[3] for h in lab_out)
    lab_missed = [b for _, ss in at_lab.items() for b, f, h in ss if h and f <= STUD_CAPACITY_N]
    print(f"at the lab's own press points: found {f6}/{s6}, flagged {g6}/{o6} at "
          f"{STUD_CAPACITY_N} N (missed: {' '.join(lab_missed)}); capacity chosen there "
          f"{lab_cap:.2f} N ({lab_lo:.2f}..{lab_hi:.2f}); each task left out: found "
          f"{f7}/{s7}, flagged {g7}/{o7}")  # fmt: skip
    figures["lab's own press points: found %"] = round(100 * rate(f6, s6), 1)
    figures["lab's own press points: flagged %"] = round(100 * rate(g6, o6), 1)
    figures["lab's own press points: chosen interval N"] = f"{lab_lo:.2f} to {lab_hi:.2f}"
    figures["lab's own press points, left out: found %"] = round(100 * rate(f7, s7), 1)
    figures["lab's own press points, left out: flagged %"] = round(100 * rate(g7, o7), 1)
    rule_rows: list[dict[str, object]] = []
    for rule, (model, options) in RULES.items():
        pooled_found = pooled_sup = pooled_flagged = pooled_other = 0
        for name, opts in options.items():
            ruled = decisions(name, opts, model)
            missed = [b for b, flag, h in ruled if h and not flag]
            extra = [b for b, flag, h in ruled if flag and not h]
            sup = sum(h for _, _, h in ruled)
            rule_rows.append({
                "rule": rule, "task": name, "found": f"{sup - len(missed)}/{sup}",
                "flagged": f"{len(extra)}/{len(ruled) - sup}",
                "missed": " ".join(missed) or "-", "flagged bricks": " ".join(extra) or "-",
            })  # fmt: skip
            pooled_found += sup - len(missed)
            pooled_sup += sup
            pooled_flagged += len(extra)
            pooled_other += len(ruled) - sup
            print(*rule_rows[-1].values(), sep="  ")
        rule_rows.append({
            "rule": rule, "task": "all three", "found": f"{pooled_found}/{pooled_sup}",
            "flagged": f"{pooled_flagged}/{pooled_other}", "missed": "", "flagged bricks": "",
        })  # fmt: skip
    figures["rules"] = rule_rows
    figures["tasks"] = rows
    write_result("stability", figures, targets=targets)


def _programs(text: str) -> int:
    """How many linear programs the analysis of ``text`` solves."""
    from eif_exec.plan import stability as st
    from eif_exec.plan.expand import resolve
    from eif_exec.plan.loader import parse_plan

    counted = 0
    real, local = st._solve, st._solve_press_local

    def counting(
        s: st._System,
        n: int,
        press: tuple[int, float, float, float] | None,
        holds: Sequence[tuple[int, float, float]] = (),
    ) -> st._Solution:
        nonlocal counted
        counted += 1
        return real(s, n, press, holds)

    def counting_local(
        s: st._System, n: int, keep: np.ndarray, press: tuple[int, float, float, float]
    ) -> st._Solution:
        nonlocal counted
        counted += 1
        return local(s, n, keep, press)

    st._solve, st._solve_press_local = counting, counting_local
    try:
        st.analyse_plan(resolve(parse_plan(text, "block258.yaml")))
    finally:
        st._solve, st._solve_press_local = real, local
    return counted


if __name__ == "__main__":
    main()
