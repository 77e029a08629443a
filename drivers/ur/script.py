"""URScript for the primary interface, and our ``Pose`` <-> UR's pose.

Units and frames. Our ``Pose``: mm and degrees, R = Rz(yaw) Ry(pitch) Rx(roll), the tool
pointing down at roll = pitch = 0. UR's pose ``p[x, y, z, rx, ry, rz]``: metres and a
rotation vector (axis * angle, radians) of the TCP frame, whose z axis is the tool axis; a
tool pointing down is a rotation of pi about x. Hence ``R_ur = R_rpy @ Rx(pi)`` and back
``R_rpy = R_ur @ Rx(pi)``; Rx(pi) negates the frame's y and z columns.

The programs the driver sends, and the only forms the simulated controller runs
(``parse_program``; anything else is refused with a runtime exception):

    def eif_move_17():
      write_output_integer_register(0, -17)
      movel(p[0.1000000000000000, ...], a=0.5000000000000000, v=0.1000000000000000)
      write_output_integer_register(0, 17)
    end

    def eif_stop_18():
      stopl(0.5000000000000000)
      write_output_integer_register(0, 18)
    end

and the guarded forms the driver sends (``guarded_move_program``, ``guarded_path_program``,
``press_program``):
a move or a press that starts only once the driver's watchdog register has changed within
the watchdog period and its epoch register holds the program's id, and then watches both
every control cycle while it moves: a move runs its ``movel`` in a thread that the
program's own thread kills (then ``stopl``) once the watchdog goes stale or the epoch is
revoked; a path is the same watched move with several ``movel``s in its mover thread, each
but the last with a blend radius ``r`` (metres: the arm leaves a waypoint's line once
within ``r`` of it and joins the next line ``r`` past it, without stopping); a press
descends with ``speedl`` one control cycle at a time until the force, the bottom, the
watchdog or the epoch stops it (``GUARD_LINES``, ``MOVE_LINES``, ``PATH_LINES``,
``PRESS_LINES``; ``docs/protocols/ur.md``, "Guarded programs").
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from enum import IntEnum

import numpy as np
import numpy.typing as npt

from eif_exec.core.geometry import Pose, rotation_rpy

Matrix = npt.NDArray[np.float64]
UrPose = tuple[float, float, float, float, float, float]

MM_PER_M = 1000.0
_FLIP = np.diag([1.0, -1.0, -1.0])  # Rx(pi)
_SMALL_ANGLE = 1e-8
_GIMBAL_COS = 0.1  # cos(pitch) below this (|pitch| > 84 deg): roll via roll -+ yaw
_NEAR_PI_COS = -0.5  # below this cosine the axis comes from the symmetric part
_DECIMALS = 16  # digits after the point for metres and radians: round-trips a float


def rotvec_to_matrix(rv: tuple[float, float, float] | Matrix) -> Matrix:
    """Rodrigues: the rotation matrix of a rotation vector (radians)."""
    v = np.asarray(rv, dtype=np.float64)
    theta = float(np.linalg.norm(v))
    if theta < _SMALL_ANGLE:
        k = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
        small: Matrix = np.eye(3) + k
        return small
    x, y, z = v / theta
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    r: Matrix = np.eye(3) + math.sin(theta) * k + (1.0 - math.cos(theta)) * (k @ k)
    return r


def matrix_to_rotvec(r: Matrix) -> tuple[float, float, float]:
    """The rotation vector (angle in [0, pi]) of a rotation matrix, accurate near pi."""
    skew = 0.5 * np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    cos = max(-1.0, min(1.0, 0.5 * (float(np.trace(r)) - 1.0)))
    sin = float(np.linalg.norm(skew))
    theta = math.atan2(sin, cos)
    if theta < _SMALL_ANGLE:
        return (float(skew[0]), float(skew[1]), float(skew[2]))
    if cos > _NEAR_PI_COS:
        axis = skew / sin
    else:
        # (R + R^T)/2 - cos I = (1 - cos) k k^T: the axis from its largest diagonal entry,
        # its sign from the (small but reliable) skew part.
        b = 0.5 * (r + r.T) - cos * np.eye(3)
        i = int(np.argmax(np.diag(b)))
        axis = b[:, i] / math.sqrt(max(b[i, i], 1e-300) * (1.0 - cos))
        axis /= np.linalg.norm(axis)
        if float(axis @ skew) < 0.0:
            axis = -axis
    return (float(axis[0] * theta), float(axis[1] * theta), float(axis[2] * theta))


def rpy_from_matrix(r: Matrix) -> tuple[float, float, float]:
    """Roll, pitch, yaw in degrees (R = Rz Ry Rx), roll and yaw in [-180, 180].

    Next to pitch = +-90 (the Euler singularity) roll and yaw are each ill-determined but
    roll -+ yaw is not: it is taken from R's well-conditioned entries, so the angles still
    rebuild R to rounding error (at pitch = +-90 exactly, with no yaw left in R, yaw is 0)."""
    cp = math.hypot(float(r[0, 0]), float(r[1, 0]))
    sp = -float(r[2, 0])
    pitch = math.atan2(sp, cp)  # well-conditioned near +-90, unlike asin
    if cp > _GIMBAL_COS:
        roll = math.atan2(float(r[2, 1]), float(r[2, 2]))
        yaw = math.atan2(float(r[1, 0]), float(r[0, 0]))
    else:
        yaw = math.atan2(float(r[1, 0]), float(r[0, 0])) if cp > 0.0 else 0.0
        r01, r02, r11, r12 = (float(r[i, j]) for i, j in ((0, 1), (0, 2), (1, 1), (1, 2)))
        if sp > 0:  # r01 - r12 = (1 + sp) sin(roll - yaw), r11 + r02 = (1 + sp) cos(...)
            roll = math.atan2(r01 - r12, r11 + r02) + yaw
        else:  # -(r01 + r12) = (1 - sp) sin(roll + yaw), r11 - r02 = (1 - sp) cos(...)
            roll = math.atan2(-(r01 + r12), r11 - r02) - yaw
        roll = math.atan2(math.sin(roll), math.cos(roll))
    return math.degrees(roll), math.degrees(pitch), math.degrees(yaw)


def pose_rotation_ur(pose: Pose) -> Matrix:
    """The UR TCP frame's rotation for ``pose`` (R_rpy @ Rx(pi))."""
    rotation: Matrix = np.array(rotation_rpy(pose.roll_deg, pose.pitch_deg, pose.yaw_deg)) @ _FLIP
    return rotation


def pose_to_ur(pose: Pose) -> UrPose:
    """Our pose (mm, deg) as UR's ``[x, y, z, rx, ry, rz]`` (m, rotation vector in rad)."""
    rx, ry, rz = matrix_to_rotvec(pose_rotation_ur(pose))
    return (pose.x_mm / MM_PER_M, pose.y_mm / MM_PER_M, pose.z_mm / MM_PER_M, rx, ry, rz)


def pose_from_matrix(position_m: tuple[float, float, float] | Matrix, r_ur: Matrix) -> Pose:
    """Our pose from a UR position (m) and TCP rotation matrix."""
    roll, pitch, yaw = rpy_from_matrix(r_ur @ _FLIP)
    x, y, z = (float(c) * MM_PER_M for c in position_m)
    return Pose(x_mm=x, y_mm=y, z_mm=z, roll_deg=roll, pitch_deg=pitch, yaw_deg=yaw)


def pose_from_ur(ur: tuple[float, ...]) -> Pose:
    """UR's ``[x, y, z, rx, ry, rz]`` (m, rad) as our pose (mm, deg)."""
    if len(ur) != 6 or not all(math.isfinite(c) for c in ur):
        raise ValueError(f"not a finite UR pose: {ur!r}")
    return pose_from_matrix(ur[:3], rotvec_to_matrix(ur[3:]))


def _num(value: float) -> str:
    return f"{value:.{_DECIMALS}f}"


def move_program(
    move_id: int, target: UrPose, accel_m_s2: float, speed_m_s: float, register: int
) -> str:
    """The program for one linear move: mark the start (register = -id), ``movel``, mark
    completion (register = id)."""
    coords = ", ".join(_num(c) for c in target)
    return (
        f"def eif_move_{move_id}():\n"
        f"  write_output_integer_register({register}, {-move_id})\n"
        f"  movel(p[{coords}], a={_num(accel_m_s2)}, v={_num(speed_m_s)})\n"
        f"  write_output_integer_register({register}, {move_id})\n"
        "end\n"
    )


MAX_PAYLOAD_KG = 5.0  # a UR5e's rated payload


def payload_program(
    program_id: int, mass_kg: float, cog_m: tuple[float, float, float], register: int
) -> str:
    """The program that sets the payload (``set_target_payload``, PolyScope 5.10+), then
    marks completion; the driver reads it back over RTDE (``payload``)."""
    cog = ", ".join(_num(c) for c in cog_m)
    return (
        f"def eif_payload_{program_id}():\n"
        f"  set_target_payload({_num(mass_kg)}, [{cog}])\n"
        f"  write_output_integer_register({register}, {program_id})\n"
        "end\n"
    )


def stop_program(stop_id: int, decel_m_s2: float, register: int) -> str:
    """The program that decelerates the TCP to rest, then marks completion."""
    return (
        f"def eif_stop_{stop_id}():\n"
        f"  stopl({_num(decel_m_s2)})\n"
        f"  write_output_integer_register({register}, {stop_id})\n"
        "end\n"
    )


class StopReason(IntEnum):
    """What a guarded program writes to the result register (0 before it stops)."""

    FORCE = 1  # the press reached its force limit
    BOTTOM = 2  # the press reached its lowest point without that force
    WATCHDOG = 3  # the driver's watchdog register went stale (the client is gone)
    REVOKED = 4  # the epoch register no longer holds this program's id (the client aborted)


@dataclass(frozen=True)
class Registers:
    """The registers of the guarded forms: ``done`` and ``result`` (output integer
    registers: the handshake and the stop reason), ``watchdog`` and ``epoch`` (input integer
    registers the driver writes over RTDE), and the watchdog period in controller seconds."""

    done: int
    result: int
    watchdog: int
    epoch: int
    watchdog_s: float


# The guard every guarded program starts with: mark it taken, then wait (control cycle by
# cycle) for the watchdog register to change; stale for the watchdog period, or the epoch
# register not this program's id: say why and end without moving. A program a frozen
# controller starts late, after the driver gave up on it, therefore does not move.
GUARD_LINES = (
    "  write_output_integer_register({done}, -{id})",
    "  write_output_integer_register({result}, 0)",
    "  eif_wd = read_input_integer_register({wd})",
    "  eif_quiet = 0",
    "  while read_input_integer_register({wd}) == eif_wd:",
    "    eif_quiet = eif_quiet + 1",
    "    if eif_quiet >= floor({period} / get_steptime()):",
    "      write_output_integer_register({result}, 3)",
    "      halt",
    "    end",
    "    sync()",
    "  end",
    "  if read_input_integer_register({epoch}) != {id}:",
    "    write_output_integer_register({result}, 4)",
    "    halt",
    "  end",
)
_WATCH = (  # one control cycle of watching the watchdog register
    "    if read_input_integer_register({wd}) == eif_wd:",
    "      eif_quiet = eif_quiet + 1",
    "    else:",
    "      eif_wd = read_input_integer_register({wd})",
    "      eif_quiet = 0",
    "    end",
)
MOVE_LINES = (
    "  thread eif_mover():",
    "    movel(p[{x}, {y}, {z}, {rx}, {ry}, {rz}], a={accel}, v={speed})",
    "    eif_moved = True",
    "  end",
    *GUARD_LINES,
    "  eif_moved = False",
    "  eif_why = 0",
    "  eif_mover_t = run eif_mover()",
    "  while not eif_moved:",
    *_WATCH,
    "    if eif_quiet >= floor({period} / get_steptime()):",
    "      eif_why = 3",
    "    elif read_input_integer_register({epoch}) != {id}:",
    "      eif_why = 4",
    "    end",
    "    if eif_why != 0:",
    "      kill eif_mover_t",
    "      stopl({accel})",
    "      write_output_integer_register({result}, eif_why)",
    "      halt",
    "    end",
    "    sync()",
    "  end",
    "  write_output_integer_register({done}, {id})",
)
"""The guarded linear move: after the guard, the ``movel`` runs in a thread
(``eif_mover``) while the program's own thread watches, every control cycle, the watchdog
and the epoch; stale for the period (3) or revoked (4): ``kill`` the mover, ``stopl`` at
the move's acceleration, the reason to the result register and ``halt`` (the done register
stays -id). This is the pattern of UR's own ``external_control.urscript`` (``kill
thread_move`` then ``stopl``/``stopj``): a ``movel`` cannot be interrupted from its own
thread, and only one thread moves the arm at a time. The thread assigns ``eif_moved``, a
variable of the program's scope, so it is the program's global (URScript's scoping rules:
a free variable is looked up in the globals first)."""
PATH_MOVEL = "    movel(p[{x}, {y}, {z}, {rx}, {ry}, {rz}], a={accel}, v={speed}, r={blend})"
PATH_LINES = (
    "  thread eif_mover():",
    "{path}",
    *MOVE_LINES[2:],
)
"""The guarded path: ``MOVE_LINES`` with the mover thread running one ``PATH_MOVEL`` per
waypoint (``{path}``), each but the last blended into the next (``r`` > 0, metres; the
last ``r=0``: the path ends at rest on its last waypoint), the stop after a kill at
``{accel}``. This is what ``external_control.urscript``'s trajectory thread does with a
trajectory's Cartesian points (``movel(p[...], t=..., r=blend_radius)``, the last point's
radius 0) in a thread its main thread kills. A blend must not overlap its neighbours (``r``
at most half of each line it joins: a controller skips a waypoint whose blend overlaps
another's), which ``guarded_path_program`` cannot check (the first line starts wherever the
TCP is): the caller keeps to it."""
_BACKOFF = (
    "movel(pose_add(get_actual_tcp_pose(), p[0, 0, {backoff}, 0, 0, 0]), a={accel}, v={speed})"
)


_WATCHING = (
    *_WATCH,
    "    if eif_quiet >= floor({period} / get_steptime()):",
    "      write_output_integer_register({result}, 3)",
    "      " + _BACKOFF,
    "      eif_why = 3",
    "    elif read_input_integer_register({epoch}) != {id}:",
    "      eif_why = 4",
    "    end",
    "    sync()",
    "  end",
)
"""The body of a press's and a hold's watching loop, every control cycle: stale for the
period, the reason 3 and a lift by ``backoff``; a revoked epoch, 4 (no motion)."""


PRESS_LINES = (
    *GUARD_LINES,
    "  zero_ftsensor()",
    "  eif_why = 0",
    "  while eif_why == 0:",
    *_WATCH,
    "    if force() >= {force}:",
    "      eif_why = 1",
    "    elif get_actual_tcp_pose()[2] <= {bottom}:",
    "      eif_why = 2",
    "    elif eif_quiet >= floor({period} / get_steptime()):",
    "      eif_why = 3",
    "    elif read_input_integer_register({epoch}) != {id}:",
    "      eif_why = 4",
    "    else:",
    "      speedl([0, 0, -{speed}, 0, 0, 0], {accel}, get_steptime())",
    "    end",
    "  end",
    "  stopl({accel})",
    "  write_output_integer_register({result}, eif_why)",
    "  if eif_why == 3:",
    "    " + _BACKOFF,
    "  end",
    "  write_output_integer_register({done}, {id})",
    "  while eif_why < 3:",
    *_WATCHING,
)
"""The press: after the guard, tare the F/T sensor (the press starts clear of contact) and
descend straight down (base -z) with ``speedl`` one control cycle at a time, checking every
cycle, in this order, the TCP force (``force()``: the norm of the F/T sensor's force), the
TCP height, the watchdog and the epoch. Then ``stopl``, the reason to the result register, a
lift by ``backoff`` on a watchdog stop, and the done register. It then holds where it stopped
until the next program replaces it, still watching: a watchdog gone stale lifts by
``backoff`` (the client is gone and cannot), a revoked epoch ends it without moving."""


HOLD_LINES = (
    "  write_output_integer_register({done}, -{id})",
    "  stopl({accel})",
    "  write_output_integer_register({done}, {id})",
    "  eif_wd = read_input_integer_register({wd})",
    "  eif_quiet = 0",
    "  eif_fresh = False",
    "  eif_why = 0",
    "  while eif_why == 0:",
    "    if read_input_integer_register({wd}) == eif_wd:",
    "      eif_quiet = eif_quiet + 1",
    "    else:",
    "      eif_wd = read_input_integer_register({wd})",
    "      eif_quiet = 0",
    "      eif_fresh = True",
    "    end",
    "    if eif_quiet >= floor({period} / get_steptime()):",
    "      write_output_integer_register({result}, 3)",
    "      " + _BACKOFF,
    "      eif_why = 3",
    "    elif eif_fresh and read_input_integer_register({epoch}) != {id}:",
    "      eif_why = 4",
    "    end",
    "    sync()",
    "  end",
)
"""The stop the driver sends in place of a press (its client stopped it first: the tool's
load cell read the force before the controller's sensor did): ``stopl``, done = id, then
the press's watching hold, so a tool left engaged is still lifted off (``backoff``) once
the watchdog goes stale; a revoked epoch ends it without moving, once the watchdog has
changed since it started (``eif_fresh``): it has no guard to wait for that, and the epoch
the driver wrote just before sending it travels on the RTDE connection, the program on
another, so it may start before its epoch arrives; the watchdog's next change comes after
the epoch on that connection (a hold that took the old epoch for a revoke ended at once and
left the pusher standing unwatched, which a loaded machine did). The same program, with a
negative ``backoff`` (down) and a longer period, is how a support arm's pusher holds still
under a brick (``UrArm.stand``): should its client stop feeding the watchdog, its
controller lowers the pusher off the brick on its own."""


def _program(name: str, lines: tuple[str, ...], values: dict[str, str]) -> str:
    body = "".join(line.format(**values) + "\n" for line in lines)
    return f"def {name}():\n{body}end\n"


def _guard_values(program_id: int, regs: Registers) -> dict[str, str]:
    if not regs.watchdog_s > 0:
        raise ValueError("the watchdog period must be positive")
    return {
        "id": str(program_id),
        "done": str(regs.done),
        "result": str(regs.result),
        "wd": str(regs.watchdog),
        "epoch": str(regs.epoch),
        "period": _num(regs.watchdog_s),
    }


def guarded_move_program(
    move_id: int, target: UrPose, accel_m_s2: float, speed_m_s: float, regs: Registers
) -> str:
    """The guarded linear move (``MOVE_LINES``): the guard, then ``movel`` in a thread
    watched every control cycle, done = id."""
    coords = dict(zip(("x", "y", "z", "rx", "ry", "rz"), (_num(c) for c in target), strict=True))
    values = {**_guard_values(move_id, regs), **coords}
    values.update(accel=_num(accel_m_s2), speed=_num(speed_m_s))
    return _program(f"eif_move_{move_id}", MOVE_LINES, values)


@dataclass(frozen=True)
class Waypoint:
    """One ``movel`` of a path: to ``target`` at ``accel_m_s2``/``speed_m_s``, blended into
    the next by ``blend_m`` (metres; 0: stop there)."""

    target: UrPose
    accel_m_s2: float
    speed_m_s: float
    blend_m: float = 0.0


def guarded_path_program(
    move_id: int, waypoints: list[Waypoint], stop_accel_m_s2: float, regs: Registers
) -> str:
    """The guarded path (``PATH_LINES``): the guard, then the waypoints' ``movel``s in one
    mover thread watched every control cycle (a stale watchdog or a revoked epoch: killed,
    ``stopl`` at ``stop_accel_m_s2``), done = id once the last is reached. The last
    waypoint's blend must be 0 (the path ends at rest)."""
    if not waypoints:
        raise ValueError("a path needs a waypoint")
    if waypoints[-1].blend_m != 0.0:
        raise ValueError("the last waypoint of a path must not blend (r=0)")
    lines = []
    for w in waypoints:
        if not (w.accel_m_s2 > 0 and w.speed_m_s > 0 and w.blend_m >= 0):
            raise ValueError("a waypoint needs a > 0, v > 0 and r >= 0")
        coords = dict(zip(("x", "y", "z", "rx", "ry", "rz"), (_num(c) for c in w.target),
                          strict=True))  # fmt: skip
        lines.append(PATH_MOVEL.format(**coords, accel=_num(w.accel_m_s2),
                                       speed=_num(w.speed_m_s), blend=_num(w.blend_m)))  # fmt: skip
    if not stop_accel_m_s2 > 0:
        raise ValueError("the stop's deceleration must be positive")
    values = {**_guard_values(move_id, regs), "accel": _num(stop_accel_m_s2)}
    values["path"] = "\n".join(lines)
    return _program(f"eif_move_{move_id}", PATH_LINES, values)


def press_program(
    press_id: int,
    *,
    bottom_z_m: float,
    force_n: float,
    speed_m_s: float,
    accel_m_s2: float,
    backoff_m: float,
    regs: Registers,
) -> str:
    """The press (``PRESS_LINES``): straight down from where the TCP is, at ``speed_m_s``
    (accelerating at ``accel_m_s2``), until ``force()`` reaches ``force_n`` (newtons) or the
    TCP's z reaches ``bottom_z_m`` (base frame, metres), the watchdog goes stale or the epoch
    is revoked; then as the ``PRESS_LINES`` docstring says."""
    if not (force_n > 0 and speed_m_s > 0 and accel_m_s2 > 0 and backoff_m > 0):
        raise ValueError("force, speed, acceleration and backoff must be positive")
    values = _guard_values(press_id, regs)
    values.update(
        force=_num(force_n),
        bottom=_num(bottom_z_m),
        speed=_num(speed_m_s),
        accel=_num(accel_m_s2),
        backoff=_num(backoff_m),
    )
    return _program(f"eif_press_{press_id}", PRESS_LINES, values)


def hold_program(
    hold_id: int, *, accel_m_s2: float, speed_m_s: float, backoff_m: float, regs: Registers
) -> str:
    """The stop that keeps watching (``HOLD_LINES``), for a press the client stops (and, with
    ``backoff_m`` negative, a pusher's hold from below: ``UrArm.stand``). ``backoff_m``: the
    move along base z once the watchdog goes stale (up: +, down: -)."""
    if not (speed_m_s > 0 and accel_m_s2 > 0 and backoff_m != 0 and math.isfinite(backoff_m)):
        raise ValueError("speed and acceleration must be positive, the backoff not zero")
    values = _guard_values(hold_id, regs)
    values.update(accel=_num(accel_m_s2), speed=_num(speed_m_s), backoff=_num(backoff_m))
    return _program(f"eif_hold_{hold_id}", HOLD_LINES, values)


# --- the simulated controller's reading of these forms --------------------------------

INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1
OUTPUT_INT_REGISTERS = range(48)

_F = r"(-?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?)"
_SEP = r"\s*,\s*"
_DEF = re.compile(r"def\s+([A-Za-z_]\w*)\s*\(\s*\)\s*:")
_MOVEL = re.compile(
    r"movel\(\s*p\[\s*"
    + _SEP.join([_F] * 6)
    + r"\s*\]"
    + _SEP
    + r"a\s*=\s*"
    + _F
    + _SEP
    + r"v\s*=\s*"
    + _F
    + r"\s*\)"
)
_WRITE = re.compile(r"write_output_integer_register\(\s*(\d+)" + _SEP + r"(-?\d+)\s*\)")
_STOPL = re.compile(r"stopl\(\s*" + _F + r"\s*\)")
_PAYLOAD = re.compile(
    r"set_target_payload\(\s*" + _F + _SEP + r"\[\s*" + _SEP.join([_F] * 3) + r"\s*\]\s*\)"
)


@dataclass(frozen=True)
class MoveL:
    target: UrPose
    accel_m_s2: float
    speed_m_s: float
    blend_m: float = 0.0  # r: only a path's moves blend (``WatchedPath``)


@dataclass(frozen=True)
class WriteIntRegister:
    register: int
    value: int


@dataclass(frozen=True)
class StopL:
    decel_m_s2: float


@dataclass(frozen=True)
class SetPayload:
    """``set_target_payload(m, [cx, cy, cz])``: the payload's mass (kg) and centre of
    gravity (m, tool flange frame)."""

    mass_kg: float
    cog_m: tuple[float, float, float]


@dataclass(frozen=True)
class Guard:
    """The guard (``GUARD_LINES``): wait for a change of input register ``watchdog`` for up
    to ``watchdog_s`` (controller seconds, counted in control cycles), then require input
    register ``epoch`` == ``program_id``; otherwise write the reason to output register
    ``result`` and halt the program."""

    watchdog: int
    epoch: int
    program_id: int
    watchdog_s: float
    result: int


@dataclass(frozen=True)
class Press:
    """The press loop and hold of ``PRESS_LINES`` (everything after the guard)."""

    guard: Guard
    force_n: float
    bottom_z_m: float
    speed_m_s: float
    accel_m_s2: float
    backoff_m: float
    done: int


@dataclass(frozen=True)
class WatchedMove:
    """The guarded move after its guard (``MOVE_LINES``): ``move`` in the mover thread,
    the watchdog and the epoch of ``guard`` watched every control cycle (stale or revoked:
    the mover killed, ``stopl`` at the move's acceleration, the reason to ``guard.result``,
    ``halt``); done register ``done`` = the id once the move ends."""

    guard: Guard
    move: MoveL
    done: int


@dataclass(frozen=True)
class WatchedPath:
    """The guarded path after its guard (``PATH_LINES``): ``moves`` in the mover thread,
    each blended into the next by its ``blend_m`` (the last's 0), watched as a
    ``WatchedMove`` is (stale or revoked: killed, ``stopl`` at ``stop_accel_m_s2``)."""

    guard: Guard
    moves: tuple[MoveL, ...]
    stop_accel_m_s2: float
    done: int


@dataclass(frozen=True)
class Hold:
    """The watching hold of ``HOLD_LINES`` (after its ``stopl`` and done = id): stale for
    ``watchdog_s``: result = 3 and a move by ``backoff_m`` along base z (a lift; negative:
    down, a pusher's); epoch != ``program_id`` once the watchdog has changed since it
    started: end."""

    watchdog: int
    epoch: int
    program_id: int
    watchdog_s: float
    result: int
    backoff_m: float
    accel_m_s2: float
    speed_m_s: float


Statement = (
    MoveL | WriteIntRegister | StopL | Guard | Press | WatchedMove | WatchedPath | Hold | SetPayload
)


@dataclass(frozen=True)
class Program:
    name: str
    statements: tuple[Statement, ...]


class ScriptError(ValueError):
    """A program outside the supported forms; ``line``/``column`` are 1-based."""

    def __init__(self, line: int, column: int, message: str) -> None:
        self.line, self.column = line, column
        super().__init__(f"line {line}, column {column}: {message}")


def parse_statement(text: str, line: int) -> Statement:
    """One statement of the supported forms; ``ScriptError`` otherwise."""
    body = text.strip()
    column = len(text) - len(text.lstrip()) + 1
    if m := _MOVEL.fullmatch(body):
        c = tuple(float(g) for g in m.groups())
        if c[6] <= 0 or c[7] <= 0:
            raise ScriptError(line, column, "movel needs a > 0 and v > 0")
        return MoveL((c[0], c[1], c[2], c[3], c[4], c[5]), c[6], c[7])
    if m := _WRITE.fullmatch(body):
        reg, value = int(m.group(1)), int(m.group(2))
        if reg not in OUTPUT_INT_REGISTERS or not INT32_MIN <= value <= INT32_MAX:
            raise ScriptError(line, column, "register index or value out of range")
        return WriteIntRegister(reg, value)
    if m := _STOPL.fullmatch(body):
        decel = float(m.group(1))
        if decel <= 0:
            raise ScriptError(line, column, "stopl needs a > 0")
        return StopL(decel)
    if m := _PAYLOAD.fullmatch(body):
        mass, cx, cy, cz = (float(g) for g in m.groups())
        if not 0.0 <= mass <= MAX_PAYLOAD_KG:
            raise ScriptError(line, column, f"payload mass {mass:g} kg out of 0..{MAX_PAYLOAD_KG}")
        return SetPayload(mass, (cx, cy, cz))
    word = body.split("(")[0] or body
    raise ScriptError(line, column, f"unsupported statement: {word[:40]!r}")


def parse_program(text: str) -> Program:
    """A ``def name(): ... end`` block of supported statements, or one bare statement.
    Blank lines are ignored. ``ScriptError`` for anything else."""
    lines = [(i + 1, ln) for i, ln in enumerate(text.splitlines()) if ln.strip()]
    if not lines:
        raise ScriptError(1, 1, "empty program")
    first_no, first = lines[0]
    m = _DEF.fullmatch(first.strip())
    if m is None:
        if len(lines) != 1:
            raise ScriptError(first_no, 1, "expected 'def name():'")
        return Program("<statement>", (parse_statement(first, first_no),))
    last_no, last = lines[-1]
    if last.strip() != "end" or len(lines) < 2:
        raise ScriptError(last_no, 1, "expected 'end'")
    body_lines = [ln for _, ln in lines[1:-1]]
    guarded = _parse_guarded(body_lines)
    if guarded is not None:
        return Program(m.group(1), guarded)
    body = tuple(parse_statement(ln, no) for no, ln in lines[1:-1])
    return Program(m.group(1), body)


def _line_pattern(template: str) -> tuple[re.Pattern[str], list[str]]:
    parts = re.split(r"\{(\w+)\}", template.strip())
    regex = "".join(_F if i % 2 else re.escape(part) for i, part in enumerate(parts))
    return re.compile(regex), parts[1::2]


_MOVE_PATTERNS = [_line_pattern(t) for t in MOVE_LINES]
_PRESS_PATTERNS = [_line_pattern(t) for t in PRESS_LINES]
_HOLD_PATTERNS = [_line_pattern(t) for t in HOLD_LINES]
_PATH_MOVEL_PATTERN = _line_pattern(PATH_MOVEL)
_PATH_TAIL_PATTERNS = [_line_pattern(t) for t in PATH_LINES[2:]]
MAX_PATH_MOVES = 16


def _match_lines(
    lines: list[str], patterns: list[tuple[re.Pattern[str], list[str]]]
) -> dict[str, float] | None:
    """The placeholders' values if ``lines`` are exactly the template (indentation aside),
    each placeholder one value wherever it appears; None otherwise."""
    if len(lines) != len(patterns):
        return None
    values: dict[str, float] = {}
    for line, (pattern, names) in zip(lines, patterns, strict=True):
        m = pattern.fullmatch(line.strip())
        if m is None:
            return None
        for name, text in zip(names, m.groups(), strict=True):
            if values.setdefault(name, float(text)) != float(text):
                return None
    return values


def _parse_path(lines: list[str]) -> tuple[Statement, ...] | None:
    """The statements of a guarded path's body (``PATH_LINES``), or None if it is not one:
    1 to ``MAX_PATH_MOVES`` ``movel``s with a > 0, v > 0, r >= 0 and the last r = 0."""
    if not lines or lines[0].strip() != PATH_LINES[0].strip():
        return None
    moves: list[MoveL] = []
    pattern, names = _PATH_MOVEL_PATTERN
    for line in lines[1 : 1 + MAX_PATH_MOVES + 1]:
        m = pattern.fullmatch(line.strip())
        if m is None:
            break
        v = dict(zip(names, (float(g) for g in m.groups()), strict=True))
        if not (v["accel"] > 0 and v["speed"] > 0 and v["blend"] >= 0):
            return None
        target = (v["x"], v["y"], v["z"], v["rx"], v["ry"], v["rz"])
        moves.append(MoveL(target, v["accel"], v["speed"], v["blend"]))
    if not 1 <= len(moves) <= MAX_PATH_MOVES or moves[-1].blend_m != 0.0:
        return None
    tail = _match_lines(lines[1 + len(moves) :], _PATH_TAIL_PATTERNS)
    if tail is None:
        return None
    ints = ("id", "done", "result", "wd", "epoch")
    if any(not tail[k].is_integer() for k in ints):
        return None
    pid, done, result, wd, epoch = (int(tail[k]) for k in ints)
    regs_ok = all(r in OUTPUT_INT_REGISTERS for r in (done, result, wd, epoch))
    if not (regs_ok and 0 < pid <= INT32_MAX and tail["period"] > 0 and tail["accel"] > 0):
        return None
    guard = Guard(wd, epoch, pid, tail["period"], result)
    head = (WriteIntRegister(done, -pid), WriteIntRegister(result, 0), guard)
    return (*head, WatchedPath(guard, tuple(moves), tail["accel"], done))


def _parse_guarded(lines: list[str]) -> tuple[Statement, ...] | None:
    """The statements of a guarded move, path or press body, or None if it is none."""
    path = _parse_path(lines)
    if path is not None:
        return path
    for patterns in (_MOVE_PATTERNS, _PRESS_PATTERNS, _HOLD_PATTERNS):
        v = _match_lines(lines, patterns)
        if v is None:
            continue
        ints = ("id", "done", "result", "wd", "epoch")
        if any(not v[k].is_integer() for k in ints):
            return None
        pid, done, result, wd, epoch = (int(v[k]) for k in ints)
        regs_ok = all(r in OUTPUT_INT_REGISTERS for r in (done, result, wd, epoch))
        if not (regs_ok and 0 < pid <= INT32_MAX and v["period"] > 0 and v["accel"] > 0):
            return None
        if not v["speed"] > 0:
            return None
        if patterns is _HOLD_PATTERNS:
            if v["backoff"] == 0:
                return None
            hold = Hold(wd, epoch, pid, v["period"], result, v["backoff"], v["accel"], v["speed"])
            stop = StopL(v["accel"])
            return (WriteIntRegister(done, -pid), stop, WriteIntRegister(done, pid), hold)
        guard = Guard(wd, epoch, pid, v["period"], result)
        head = (WriteIntRegister(done, -pid), WriteIntRegister(result, 0), guard)
        if patterns is _MOVE_PATTERNS:
            target = (v["x"], v["y"], v["z"], v["rx"], v["ry"], v["rz"])
            move = MoveL(target, v["accel"], v["speed"])
            return (*head, WatchedMove(guard, move, done))
        if not (v["force"] > 0 and v["backoff"] > 0):
            return None
        press = Press(guard, v["force"], v["bottom"], v["speed"], v["accel"], v["backoff"], done)
        return (*head, press)
    return None
