"""How long a program takes on a cell at best, and whether the arm reaches every pose of it.

``estimate`` walks a program's steps the way ``executor.steps`` moves (the same legs:
``motion.travel_legs``, ``press_start``, the twist, the lift to the view), as if every
servo converged at its first frame and perception took no time:

* ``seconds``: each leg a time-optimal trapezoid from rest to rest under its phase's limits
  (``Motion.limits``), the press its ``PRESS_START_MM`` at the press speed (the contact
  model seats a brick within them), the twist its tilt and back: what the executor's moves
  take with a stop at every waypoint (its moves by way of the travel height are blended
  paths on an arm that blends, ``Motion.path``: between this and the bound);
* ``bound_seconds``: the motion-limited lower bound: the same path, each run of legs
  between two required stops (a frame, a press, a twist: where the arm must be still)
  blended into one time-optimal profile under the legs' speed limits (a forward-backward
  pass over the path at the lower acceleration of the run), the press and twist dwell as
  above.

Neither counts waiting for a frame or for perception, nor the controller's round trips:
the measured time over the bound is what those and the stops at waypoints cost.

``reach`` checks every pose a program asks for (views, presses, the travel height above
them) against the cell's ``reach_mm`` from the arm's base (the robot frame's origin).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from eif_exec.core.cancel import checkpoint
from eif_exec.core.geometry import BRICK_HEIGHT_MM, KNOB_HEIGHT_MM, Pose, tilted_about_tool_y
from eif_exec.executor.config import MotionConfig
from eif_exec.executor.motion import (
    PRESS_START_MM,
    Leg,
    path_mm,
    press_start,
    profile_s,
    target_pose,
    travel_legs,
)
from eif_exec.executor.runner import safe_height_mm, structure_tops
from eif_exec.executor.timing import Phase
from eif_exec.program import Program, Step


@dataclass
class StepEstimate:
    step_id: str
    kind: str
    brick: str
    seconds: float
    bound_seconds: float
    phases: dict[str, float] = field(default_factory=dict)
    """``seconds`` by phase (``executor.timing``)."""


@dataclass
class Estimate:
    seconds: float
    bound_seconds: float
    bricks: int
    per_step: list[StepEstimate]

    @property
    def bound_per_brick_s(self) -> float:
        return self.bound_seconds / max(self.bricks, 1)

    def to_json(self, *, steps: bool = True) -> dict[str, object]:
        out: dict[str, object] = {
            "seconds": round(self.seconds, 3),
            "bound_seconds": round(self.bound_seconds, 3),
            "per_brick_s": round(self.seconds / max(self.bricks, 1), 3),
            "bound_per_brick_s": round(self.bound_per_brick_s, 3),
            "by_kind": by_kind(self.per_step),
        }
        if steps:
            out["per_step"] = [
                {
                    "step": s.step_id,
                    "kind": s.kind,
                    "brick": s.brick,
                    "seconds": round(s.seconds, 4),
                    "bound_seconds": round(s.bound_seconds, 4),
                    "phases": {k: round(v, 4) for k, v in s.phases.items()},
                }
                for s in self.per_step
            ]
        return out


def by_kind(steps: Sequence[StepEstimate]) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    for s in steps:
        k = out.setdefault(s.kind, {"seconds": 0.0, "bound_seconds": 0.0})
        k["seconds"] = round(k["seconds"] + s.seconds, 4)
        k["bound_seconds"] = round(k["bound_seconds"] + s.bound_seconds, 4)
    return out


def blended_s(start: Pose, legs: Sequence[tuple[Pose, float, float]]) -> float:
    """The time-optimal profile along the polyline from ``start`` through each leg's pose
    (from rest to rest), each leg under its own speed limit (mm/s) and the lowest of the
    legs' accelerations (mm/s2): no stop at the waypoints (a blend through each corner).

    Exact and linear in the legs (not in the path's length: a tall tower's travel is
    metres): a forward pass caps each waypoint's speed by what can be reached from rest,
    a backward one by what can still stop, each waypoint also under both its legs' limits;
    then each leg accelerates from its entry speed towards its limit, cruises, and slows to
    its exit speed, each part timed in closed form."""
    accel = min((a for _, _, a in legs), default=0.0)
    lengths: list[float] = []
    caps: list[float] = []
    here = start
    for pose, speed, _ in legs:
        length = path_mm(here, pose)
        if length > 0.0:
            lengths.append(length)
            caps.append(speed)
        here = pose
    n = len(lengths)
    if n == 0 or accel <= 0.0:
        return 0.0
    v = [0.0] * (n + 1)  # speeds at the waypoints, at rest at both ends
    for i in range(n):  # forward: accelerate from rest
        node_cap = min(caps[i], caps[i + 1]) if i + 1 < n else 0.0
        v[i + 1] = min(node_cap, math.sqrt(v[i] ** 2 + 2 * accel * lengths[i]))
    for i in range(n - 1, -1, -1):  # backward: decelerate to rest
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2 * accel * lengths[i]))
    total = 0.0
    for i in range(n):
        v0, v1, cap, length = v[i], v[i + 1], caps[i], lengths[i]
        peak = min(cap, math.sqrt(accel * length + (v0 * v0 + v1 * v1) / 2))
        ramps = (2 * peak * peak - v0 * v0 - v1 * v1) / (2 * accel)
        cruise = max(length - ramps, 0.0)
        total += (2 * peak - v0 - v1) / accel + (cruise / peak if peak > 0.0 else 0.0)
    return total


class _Walk:
    """The executor's moves over a program, timed as ``estimate`` says."""

    def __init__(self, program: Program, config: MotionConfig, peek_height_mm: float) -> None:
        self.cfg, self.peek = config, peek_height_mm
        self.safe_z = safe_height_mm(program, config.clearance_mm)
        self.floors = structure_tops(program)
        self.top = 0.0
        first = program.steps[0].target.robot if program.steps else None
        self.here = target_pose(first, self.safe_z - first.z_mm) if first is not None else Pose()
        self.seconds = 0.0
        self.bound = 0.0
        self.phases: dict[str, float] = {}
        self.run: list[tuple[Pose, float, float]] = []
        self.run_start = self.here

    def limits(self, phase: Phase) -> tuple[float, float]:
        cfg = self.cfg
        if phase == "travel":
            return cfg.travel_speed_mm_s, cfg.travel_accel_mm_s2
        if phase == "twist":
            return cfg.twist_speed_mm_s, cfg.accel_mm_s2
        return cfg.speed_mm_s, cfg.accel_mm_s2

    def leg(self, leg: Leg) -> None:
        speed, accel = self.limits(leg.phase)
        t = profile_s(path_mm(self.here, leg.pose), speed, accel)
        self.seconds += t
        self.phases[leg.phase] = self.phases.get(leg.phase, 0.0) + t
        if not self.run:
            self.run_start = self.here
        self.run.append((leg.pose, speed, accel))
        self.here = leg.pose

    def stop(self) -> None:
        """The arm must be still here (a frame, a press): the run of legs so far ends."""
        self.bound += blended_s(self.run_start, self.run)
        self.run = []

    def dwell(self, phase: Phase, seconds: float) -> None:
        self.stop()
        self.seconds += seconds
        self.bound += seconds
        self.phases[phase] = self.phases.get(phase, 0.0) + seconds

    def travel_z(self) -> float:
        """The running step's travel height (``StepRunner``: over the structure as it is)."""
        return min(self.safe_z, self.top + BRICK_HEIGHT_MM + self.cfg.clearance_mm)

    def travel(self, pose: Pose, floor: float | None) -> None:
        for leg in travel_legs(self.cfg, self.travel_z(), self.here, pose, floor):
            self.leg(leg)

    def press_twist_lift(self, view: Pose, step: Step, up_to: float | None = None) -> None:
        """Down from the view to the press, the press, the twist and the lift: back to the
        view, where the arm stops for the check, or (``up_to``: a pick's travel height)
        straight on up, the check taken on the way."""
        start = press_start(view, step.target.robot)
        self.leg(Leg(start, "approach"))
        self.stop()
        cfg = self.cfg
        self.dwell("press", profile_s(PRESS_START_MM, cfg.press_speed_mm_s, cfg.accel_mm_s2))
        seated = start.model_copy(update={"z_mm": start.z_mm - PRESS_START_MM})
        self.here = seated
        tilted = tilted_about_tool_y(seated, cfg.twist_deg)
        for pose in (tilted, seated):
            speed, accel = self.limits("twist")
            self.dwell("twist", profile_s(path_mm(self.here, pose), speed, accel))
            self.here = pose
        if up_to is not None and up_to > view.z_mm:
            self.leg(Leg(view.model_copy(update={"z_mm": up_to}), "lift"))
            return
        self.leg(Leg(view, "lift"))
        self.stop()  # the view's check

    def step(self, step: Step) -> None:
        self.top = self.floors[step.index]
        floor = self.top + self.cfg.hop_clearance_mm
        view = target_pose(step.target.robot, self.peek)
        if step.kind == "peek":
            self.travel(view, floor)
            self.stop()
        elif step.kind == "pick":
            self.travel(view, floor)
            self.stop()  # the servo's frame
            self.press_twist_lift(view, step, self.travel_z())
        elif step.kind == "place":
            self.travel(press_start(view, step.target.robot), None)
            self.here = press_start(view, step.target.robot)
            self.run_start = self.run_start if self.run else self.here
            self.press_twist_lift(view, step)
        else:  # inspect: the servo's frame, the reflection's
            self.travel(view, floor)
            self.stop()
            if step.inspect == "full" and step.reflection is not None:
                self.leg(Leg(target_pose(step.reflection.robot, self.peek), "inspect"))
                self.stop()


def estimate(program: Program, config: MotionConfig, peek_height_mm: float) -> Estimate:
    """The program's time on a cell with these motion limits (see the module doc)."""
    walk = _Walk(program, config, peek_height_mm)
    per_step: list[StepEstimate] = []
    for step in program.steps:
        checkpoint()  # the API's check of a plan stops when its client goes
        s0, b0 = walk.seconds, walk.bound
        walk.phases = {}
        walk.step(step)
        walk.stop()
        per_step.append(StepEstimate(
            step.id, step.kind, step.brick, walk.seconds - s0, walk.bound - b0, walk.phases,
        ))  # fmt: skip
    return Estimate(walk.seconds, walk.bound, program.bricks, per_step)


@dataclass(frozen=True)
class ReachProblem:
    step: str
    brick: str
    kind: str
    distance_mm: float
    reach_mm: float
    message: str


def reach(program: Program, config: MotionConfig, peek_height_mm: float) -> list[ReachProblem]:
    """Every step whose view, press or the travel height above it lies beyond the arm's
    ``reach_mm`` from its base (the robot frame's origin), one problem per step."""
    safe_z = safe_height_mm(program, config.clearance_mm)
    problems = []
    reach2 = config.reach_mm**2
    for s in program.steps:
        checkpoint()  # the API's check of a plan stops when its client goes
        t = s.target.robot
        # the view is ``target_pose(t, peek_height_mm)``: straight above the target
        x2y2 = t.x_mm**2 + t.y_mm**2
        zs = (t.z_mm - KNOB_HEIGHT_MM, t.z_mm + peek_height_mm, safe_z)
        if x2y2 + max(z * z for z in zs) <= reach2:
            continue
        points = [(t.x_mm, t.y_mm, z) for z in zs]
        far = max(math.dist((0.0, 0.0, 0.0), p) for p in points)
        if far > config.reach_mm:
            problems.append(ReachProblem(
                s.id, s.brick, s.kind, round(far, 1), config.reach_mm,
                f"{s.id}: the {s.target.frame} target at robot ({t.x_mm:.0f}, {t.y_mm:.0f}, "
                f"{t.z_mm:.0f}) mm is {far:.0f} mm from the arm's base, beyond its reach of "
                f"{config.reach_mm:g} mm (executor.motion.reach_mm): move the "
                f"{'stock' if s.target.frame == 'stock' else 'board'} plate or the brick",
            ))  # fmt: skip
    return problems
