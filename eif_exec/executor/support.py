"""The support arm: a second arm with a plain pusher that holds the structure from below
while the tool presses a brick whose press would otherwise pull studs out
(``docs/stability.md``; the compiler puts the hold on the place step, ``Step.hold``).

For a place with a ``hold`` the executor, before the press, moves the support arm from its
``park`` pose around the board (outside it) to the step's ``hold_entry`` and in along the
free row or column to ``approach_mm`` under the hold point, then slowly up to the brick's
underside there (watched: a reaction over ``hold_force_n`` on the way, the pusher meeting
something, stops it); the press is watched as well as the tool's load cell (``guard``,
every poll of the press: the support arm connected, running, in no protective stop, where
it holds and reporting no more than ``hold_force_n``); after the press, the twist and the
lift the pusher goes down to the approach and back to ``park``.

A fault of either arm stops both: a support-arm fault mid-press raises from the press's
watch (``DeviceFault``, device ``support_arm``), which stops the main arm's press there;
the job then aborts every motion of both arms (``halt``), lifts the tool clear if its
controller answers and only then lowers the pusher (``retract``), so neither arm is left
pressing and the structure is never pressed unheld. A support arm that goes silent mid-hold
(no state for ``silence_s``: its controller frozen, its link cut) is such a fault too; it
is not aborted (its Dashboard may not answer, and the tool must be lifted first) but left to
its controller's own watch.

The controller-side line of defence: once up at the hold the pusher stands on a watching
program (``Arm.stand``, ``drivers.ur.script.HOLD_LINES`` with a move down), so should this
process die, hang or lose the link mid-hold, the support arm's controller lowers the pusher
``approach_mm`` off the brick on its own, ``retract_after_s`` after its watchdog lapsed:
the tool's own controller lifts the tool off first (the press program's backoff on the
same lapsed watchdog), so the structure is not pressed unheld then either
(``docs/faults.md``, "The support arm").

Poses: ``base`` is the support arm's base in the main arm's robot frame (x, y, z and yaw;
a planar mount), ``park`` in the support arm's own frame. The pusher points up (roll 180).
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Annotated

from pydantic import Field, field_validator

from drivers.base import Arm
from drivers.errors import DeviceError, DeviceFault
from eif_exec.core.errors import EifError
from eif_exec.core.geometry import STUD_PITCH_MM, Pose
from eif_exec.core.loading import StrictModel
from eif_exec.program import Program, RobotPose, Step

log = logging.getLogger(__name__)

Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
ROLE = "support_arm"
"""The support arm's role: what its errors name (``DeviceError.device``)."""


class SupportConfig(StrictModel):
    """Where the support arm stands and how it holds (the cell config's ``support_arm``
    section, beside its driver's ``arm``)."""

    base: Pose = Field(
        default_factory=Pose,
        description="the support arm's base in the main arm's robot frame (mm, deg; x, y, z "
        "and yaw: a planar mount)",
    )
    park: Pose = Field(
        default_factory=lambda: Pose(x_mm=300.0, z_mm=100.0, roll_deg=180.0),
        description="where the pusher waits between holds, in the support arm's frame: "
        "beside the board (it goes around the board, outside, to each hold's entry)",
    )
    reach_mm: Positive = Field(
        default=850.0,
        description="its reach from its base (a UR5e: 850 mm): a program with a hold farther "
        "is refused before motion",
    )
    hold_force_n: Positive = Field(
        default=40.0,
        description="the most the pusher may take: a reaction over it while holding (or on "
        "the way up) is a fault that stops both arms; at least the press force",
    )
    approach_mm: Positive = Field(
        default=5.0, description="the pusher comes up this far straight from under the hold"
    )
    speed_mm_s: Positive = Field(default=200.0, description="the moves to and from the approach")
    hold_speed_mm_s: Positive = Field(
        default=10.0, description="the last approach_mm up to the brick's underside and back"
    )
    accel_mm_s2: Positive = 800.0
    tolerance_mm: Positive = Field(
        default=0.5,
        description="the pusher farther than this from where it holds, during the press, is a "
        "fault",
    )
    silence_s: Positive = Field(
        default=0.1,
        description="wall seconds without a state from the support arm's controller, mid-hold, "
        "that stop the press (a frozen controller, a silent link): at most its watchdog period "
        "(a real cell's 0.1 s)",
    )
    retract_after_s: Positive = Field(
        default=1.0,
        description="controller seconds the pusher goes on holding once its watchdog went "
        "stale (this process dead, hung or cut off from it) before its controller lowers it "
        "approach_mm on its own: long enough for the tool to be lifted off first (by its own "
        "controller's watchdog, press_backoff_mm at the press speed, or by this process "
        "within silence_s and a lift)",
    )

    @field_validator("base")
    @classmethod
    def _planar(cls, base: Pose) -> Pose:
        if base.roll_deg or base.pitch_deg:
            raise ValueError("the support arm's base is a planar mount: roll_deg and pitch_deg 0")
        return base


@dataclass
class SupportArm:
    """The cell's support arm: its device and its config."""

    arm: Arm
    config: SupportConfig

    def to_support(self, p: RobotPose) -> Pose:
        """A point of the main arm's robot frame in the support arm's frame, with the pusher
        pointing up."""
        b = self.config.base
        dx, dy = p.x_mm - b.x_mm, p.y_mm - b.y_mm
        c, s = math.cos(math.radians(b.yaw_deg)), math.sin(math.radians(b.yaw_deg))
        return Pose(x_mm=c * dx + s * dy, y_mm=-s * dx + c * dy, z_mm=p.z_mm - b.z_mm,
                    roll_deg=180.0)  # fmt: skip

    def to_main(self, p: Pose) -> RobotPose:
        """A point of the support arm's frame in the main arm's robot frame."""
        b = self.config.base
        c, s = math.cos(math.radians(b.yaw_deg)), math.sin(math.radians(b.yaw_deg))
        return RobotPose(b.x_mm + c * p.x_mm - s * p.y_mm, b.y_mm + s * p.x_mm + c * p.y_mm,
                         b.z_mm + p.z_mm, 0.0, 0.0, 0.0)  # fmt: skip


def hold_problems(program: Program, support: SupportArm | None) -> list[str]:
    """Why ``program`` cannot run on a cell with ``support`` (None: no support arm): each
    place with a hold, the cell having no support arm, or the hold beyond its reach."""
    out = []
    for s in program.steps:
        if s.hold is None:
            continue
        if support is None:
            out.append(hold_problems_for(s))
            continue
        p = support.to_support(s.hold.robot)
        r = math.sqrt(p.x_mm**2 + p.y_mm**2 + p.z_mm**2)
        if r > support.config.reach_mm:
            out.append(
                f"{s.brick}: the support arm's hold (step {s.id}) is {r:.0f} mm from its base, "
                f"beyond its reach ({support.config.reach_mm:g} mm, support_arm.reach_mm)"
            )
    return out


class SupportSequencer:
    """Drives the support arm through each held press of one job."""

    def __init__(self, support: SupportArm | None) -> None:
        self.support = support
        self._holding: Pose | None = None
        self.board: tuple[Pose, tuple[int, int]] | None = None
        """The program's board (its pose in the main arm's frame, its studs): the pusher
        goes around it, outside, to a hold's entry (``Job`` sets it)."""
        self._path: list[Pose] = []
        """The way in of the hold under way (support frame), from over the park to under
        the hold: the way out is its reverse."""
        self.held: list[Step] = []
        """The program's steps with a hold (``Job`` sets them): a pusher a fault left under
        one of them goes out the way that step's hold came in (``_from_where_it_is``)."""

    @contextlib.contextmanager
    def holding(self, step: Step) -> Iterator[None]:
        """Hold under ``step.hold`` for what runs inside (the press, twist and lift), then
        release; nothing for a step without a hold. On an error inside, the support arm
        stays where it holds, standing still (the job's ``halt``/``retract`` lower it once
        the tool is clear): it is never lowered under a tool that may still press."""
        if step.hold is None:
            yield
            return
        if self.support is None:
            raise EifError(hold_problems_for(step))
        self._from_where_it_is(step)
        contact = self.support.to_support(step.hold.robot)
        self._path = self._way_in(step, contact)
        self._hold(contact)
        # an error inside leaves the pusher standing where it holds, still, on its watching
        # program (``_hold``): the job's ``halt`` stops it, or leaves a silent one to its
        # controller's watch, and ``retract`` lowers it once the tool is clear
        yield
        self._holding = None
        self._release(contact)

    def guard(self) -> None:
        """Called every poll of the tool's press: a ``DeviceFault`` (``support_arm``) unless
        the support arm is holding as it should (connected, still, where it holds, its
        reaction within ``hold_force_n``), which stops the press."""
        if self._holding is None or self.support is None:
            return
        arm, cfg = self.support.arm, self.support.config
        arm.heartbeat()
        age = arm.state_age_s()  # what follows reads its last state: is it current?
        if age is not None and age > cfg.silence_s:
            raise DeviceFault(
                ROLE, f"the support arm's controller has been silent for {age:.2f} s mid-hold "
                f"(over support_arm.silence_s, {cfg.silence_s:g} s): frozen, or its link cut",
            )  # fmt: skip
        arm.check_state()  # a protective stop, not running, the connection lost
        here = arm.tcp_pose()
        off = math.dist(
            (here.x_mm, here.y_mm, here.z_mm),
            (self._holding.x_mm, self._holding.y_mm, self._holding.z_mm),
        )
        if off > cfg.tolerance_mm:
            raise DeviceFault(ROLE, f"the support arm moved {off:.2f} mm off its hold")
        force = arm.tcp_force_n()
        if force is not None and force > cfg.hold_force_n:
            raise DeviceFault(
                ROLE, f"the support arm takes {force:.1f} N, over its {cfg.hold_force_n:g} N "
                "(support_arm.hold_force_n)",
            )  # fmt: skip

    def _from_where_it_is(self, step: Step) -> None:
        """Before a hold's way in (which starts over the park): a pusher not at its park
        (a fault mid-hold left it under that hold, stopped or lowered by its own watch: a
        resumed job) goes down to the approach and out the way that hold came in, the
        latest held step up to ``step`` whose hold it is under (the structure has not grown
        since that step's press: its way was free then). Anywhere else: a ``DeviceFault``
        saying to park it; nothing moves."""
        assert self.support is not None
        cfg, support = self.support.config, self.support
        here, park = support.arm.tcp_pose(), cfg.park
        if _dist(here, park) < PARKED_MM:
            return
        tol = cfg.tolerance_mm
        for s in reversed([h for h in self.held if h.index <= step.index]):
            assert s.hold is not None
            contact = support.to_support(s.hold.robot)
            under = math.dist((here.x_mm, here.y_mm), (contact.x_mm, contact.y_mm)) <= tol
            if under and contact.z_mm - cfg.approach_mm - tol <= here.z_mm <= contact.z_mm + tol:
                log.warning("the support arm is under %s's hold, not parked: out its way in",
                            s.id)  # fmt: skip
                self._path = self._way_in(s, contact)
                down = here.model_copy(update={"z_mm": contact.z_mm - cfg.approach_mm})
                self._move(down, cfg.hold_speed_mm_s)
                self._way_out()
                return
        raise DeviceFault(
            ROLE, f"the support arm is not at its park (it is {_dist(here, park):.1f} mm from "
            "it, under no hold of this program): move it to its park clear of the structure "
            "(on its pendant), then resume",
        )  # fmt: skip

    def _move(self, pose: Pose, speed: float) -> None:
        assert self.support is not None
        cfg = self.support.config
        self.support.arm.move_linear(pose, speed_mm_s=speed, accel_mm_s2=cfg.accel_mm_s2)

    def _hold(self, contact: Pose) -> None:
        """Straight to the approach under ``contact``, then up to it, watched (the cell's
        pre-job checks, ``Cell.check_ready``, have checked the support arm too)."""
        assert self.support is not None
        cfg, arm = self.support.config, self.support.arm
        for pose in self._path:
            self._move(pose, cfg.speed_mm_s)
        arm.move_linear(contact, speed_mm_s=cfg.hold_speed_mm_s, accel_mm_s2=cfg.accel_mm_s2,
                        wait=False)  # fmt: skip
        try:
            while arm.is_moving():
                force = arm.tcp_force_n()
                if force is not None and force > cfg.hold_force_n:
                    arm.stop()
                    raise DeviceFault(
                        ROLE, f"the support arm met {force:.1f} N on its way up to the hold "
                        f"(over support_arm.hold_force_n, {cfg.hold_force_n:g} N): something "
                        "is in the way",
                    )  # fmt: skip
                time.sleep(0.002)
            arm.wait_motion()
            # it holds on the controller's watch: lowered by it should this process go
            arm.stand(away_mm=-cfg.approach_mm, after_s=cfg.retract_after_s,
                      speed_mm_s=cfg.hold_speed_mm_s, accel_mm_s2=cfg.accel_mm_s2)  # fmt: skip
        except BaseException:
            with contextlib.suppress(EifError):
                arm.stop()
            raise
        self._holding = contact

    def _release(self, contact: Pose) -> None:
        assert self.support is not None
        cfg = self.support.config
        self._move(contact.model_copy(update={"z_mm": contact.z_mm - cfg.approach_mm}),
                   cfg.hold_speed_mm_s)  # fmt: skip
        self._way_out()

    def _way_out(self) -> None:
        """From under the hold back the way it came in, and down to the park."""
        assert self.support is not None
        cfg = self.support.config
        for pose in reversed(self._path[:-1]):
            self._move(pose, cfg.speed_mm_s)
        self._move(cfg.park, cfg.speed_mm_s)
        self._path = []

    def _way_in(self, step: Step, contact: Pose) -> list[Pose]:
        """The way from the park to ``approach_mm`` under ``contact``, at that height: up (or
        down) over the park, around the board outside its edges (``route``) to the step's
        ``hold_entry`` beyond its edge, and in under the hold (a row or column of studs
        the compiler found free). Without an entry or a board: straight to the approach."""
        assert self.support is not None
        cfg, support = self.support.config, self.support
        approach = contact.model_copy(update={"z_mm": contact.z_mm - cfg.approach_mm})
        if step.hold_entry is None or self.board is None or step.hold is None:
            return [approach]
        pose, (studs_x, studs_y) = self.board
        z = step.hold.z_mm - cfg.approach_mm  # board frame
        park = support.to_main(cfg.park)
        p = _to_board(pose, park)
        e = (step.hold_entry.x_mm, step.hold_entry.y_mm)
        size = (studs_x * STUD_PITCH_MM, studs_y * STUD_PITCH_MM)
        via = route(p, e, size, margin_mm=e_margin(e, size))
        if via is None:
            raise DeviceFault(ROLE, "the support arm's park is over the board: it cannot go "
                              "around the structure to a hold (support_arm.park)")  # fmt: skip
        over_park = cfg.park.model_copy(update={"z_mm": approach.z_mm})
        ways = [support.to_support(_to_robot(pose, x, y, z)) for x, y in [*via, e]]
        return [over_park, *ways, approach]

    def halt(self) -> None:
        """After a failure of either arm: stop the support arm and revoke its motions; but a
        support arm silent while it holds (no state for ``silence_s``) is left standing on
        its watching program, which its controller ends by lowering the pusher once this
        process stops feeding it (its Dashboard's stop could block the tool's lift, and a
        revoke would end that watch). Never raises."""
        holding, self._holding = self._holding, None
        if self.support is None:
            return
        if holding is not None and self._silent():
            log.warning("the support arm's controller is silent mid-hold: left to its own "
                        "watch, which lowers the pusher once its watchdog lapses")  # fmt: skip
            return
        if not self.support.arm.abort():
            log.warning("the support arm's controller did not confirm the stop after a failure")

    def _silent(self) -> bool:
        """Connected, but no state from the support arm's controller for ``silence_s``."""
        assert self.support is not None
        arm = self.support.arm
        try:
            age = arm.state_age_s()
        except DeviceError:
            return False  # the connection lost: abort has nothing to wait for
        return age is not None and age > self.support.config.silence_s

    def retract(self) -> None:
        """Once the tool is clear (or cannot move): lower the pusher to its approach and
        park, if its controller answers; one silent for ``silence_s`` is left to its own
        watch (``halt``), whatever its Dashboard says. Never raises."""
        support = self.support
        if support is None or not support.arm.is_connected or self._silent():
            return
        if not support.arm.responsive():
            return
        cfg = support.config
        try:
            here = support.arm.tcp_pose()
            if _dist(here, cfg.park) < PARKED_MM:
                return
            if self._path:  # down from the hold, then the way it came in, reversed
                self._move(here.model_copy(update={"z_mm": here.z_mm - cfg.approach_mm}),
                           cfg.hold_speed_mm_s)  # fmt: skip
                self._way_out()
            else:
                self._move(cfg.park, cfg.speed_mm_s)
        except (EifError, DeviceError):
            log.warning("could not lower the support arm after a failure", exc_info=True)
            support.arm.abort()


PARKED_MM = 1.0
"""The pusher this close to its park is parked (a jog on its pendant may leave it near)."""


def _dist(a: Pose, b: Pose) -> float:
    return math.dist((a.x_mm, a.y_mm, a.z_mm), (b.x_mm, b.y_mm, b.z_mm))


def _to_board(board: Pose, p: RobotPose) -> tuple[float, float]:
    """A main-frame point's board x, y (mm)."""
    r = board.rotation()
    d = (p.x_mm - board.x_mm, p.y_mm - board.y_mm, p.z_mm - board.z_mm)
    return (sum(r[i][0] * d[i] for i in range(3)), sum(r[i][1] * d[i] for i in range(3)))


def _to_robot(board: Pose, x: float, y: float, z: float) -> RobotPose:
    """A board-frame point in the main arm's robot frame."""
    r = board.rotation()
    v = [r[i][0] * x + r[i][1] * y + r[i][2] * z for i in range(3)]
    return RobotPose(v[0] + board.x_mm, v[1] + board.y_mm, v[2] + board.z_mm, 0.0, 0.0, 0.0)


def e_margin(entry: tuple[float, float], size: tuple[float, float]) -> float:
    """How far outside the board the entry lies (the corners the pusher goes around lie as
    far out)."""
    x, y = entry
    return max(-x, -y, x - size[0], y - size[1], 1.0)


def _crosses(a: tuple[float, float], b: tuple[float, float], size: tuple[float, float]) -> bool:
    """Whether the segment ``a``-``b`` passes over the board's rectangle (0..w, 0..h)."""
    t0, t1 = 0.0, 1.0
    dx, dy = b[0] - a[0], b[1] - a[1]
    for p, q in ((-dx, a[0]), (dx, size[0] - a[0]), (-dy, a[1]), (dy, size[1] - a[1])):
        if p == 0:
            if q < 0:
                return False
            continue
        t = q / p
        if p < 0:
            t0 = max(t0, t)
        else:
            t1 = min(t1, t)
        if t0 > t1:
            return False
    return t1 - t0 > 1e-9


def route(
    start: tuple[float, float],
    end: tuple[float, float],
    size: tuple[float, float],
    margin_mm: float,
) -> list[tuple[float, float]] | None:
    """The shortest way from ``start`` to ``end`` (board frame, both outside the board)
    that does not pass over the board: straight, or by one or two of its corners
    ``margin_mm`` outside it; None if there is none (``start`` over the board)."""
    w, h, m = size[0], size[1], margin_mm
    corners = [(-m, -m), (w + m, -m), (w + m, h + m), (-m, h + m)]
    best: tuple[float, list[tuple[float, float]]] | None = None
    ways = [[], *([c] for c in corners), *([c, d] for c in corners for d in corners if c != d)]
    for via in ways:
        pts = [start, *via, end]
        if any(_crosses(pts[k], pts[k + 1], size) for k in range(len(pts) - 1)):
            continue
        length = sum(math.dist(pts[k], pts[k + 1]) for k in range(len(pts) - 1))
        if best is None or length < best[0]:
            best = (length, via)
    return None if best is None else best[1]


def hold_problems_for(step: Step) -> str:
    return (
        f"{step.brick}: its press needs the support arm's hold (step {step.id}) and this cell "
        "has no support arm (support_arm in its cell config)"
    )
