"""Pose conversion (ours <-> UR's) and the URScript forms."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.ur.script import (
    Guard,
    MoveL,
    Press,
    Registers,
    ScriptError,
    StopL,
    WatchedMove,
    WriteIntRegister,
    guarded_move_program,
    matrix_to_rotvec,
    move_program,
    parse_program,
    pose_from_ur,
    pose_rotation_ur,
    pose_to_ur,
    press_program,
    rotvec_to_matrix,
    stop_program,
)
from eif_exec.core.geometry import Pose, wrap_deg

coords = st.floats(-1000, 1000, allow_nan=False)
angles = st.floats(-179.999, 179.999, allow_nan=False)
pitches = st.floats(-89.9, 89.9, allow_nan=False)
poses = st.builds(
    Pose, x_mm=coords, y_mm=coords, z_mm=coords, roll_deg=angles, pitch_deg=pitches, yaw_deg=angles
)
units = st.tuples(*[st.floats(-1, 1, allow_nan=False)] * 3).filter(
    lambda v: math.dist(v, (0, 0, 0)) > 1e-3
)


def angle_diff(a: float, b: float) -> float:
    return abs(wrap_deg(a - b))


@given(poses)
def test_pose_round_trip(pose: Pose) -> None:
    back = pose_from_ur(pose_to_ur(pose))
    assert math.isclose(back.x_mm, pose.x_mm, abs_tol=1e-9)
    assert math.isclose(back.y_mm, pose.y_mm, abs_tol=1e-9)
    assert math.isclose(back.z_mm, pose.z_mm, abs_tol=1e-9)
    assert angle_diff(back.roll_deg, pose.roll_deg) < 1e-6
    assert angle_diff(back.pitch_deg, pose.pitch_deg) < 1e-6
    assert angle_diff(back.yaw_deg, pose.yaw_deg) < 1e-6


@given(poses)
def test_ur_rotation_is_rpy_times_rx_pi(pose: Pose) -> None:
    ur = pose_to_ur(pose)
    expected = np.array(pose.rotation()) @ np.diag([1.0, -1.0, -1.0])
    assert np.allclose(rotvec_to_matrix(ur[3:]), expected, atol=1e-12)
    assert math.hypot(*ur[3:]) <= math.pi + 1e-12


@given(angles, st.floats(89.9, 90.0), st.sampled_from([-1.0, 1.0]), angles)
def test_rotation_survives_pitch_near_90(
    roll: float, pitch: float, sign: float, yaw: float
) -> None:
    pose = Pose(roll_deg=roll, pitch_deg=sign * pitch, yaw_deg=yaw)
    back = pose_from_ur(pose_to_ur(pose))
    assert np.allclose(np.array(back.rotation()), np.array(pose.rotation()), atol=1e-12)


def test_tool_down_is_pi_about_x() -> None:
    ur = pose_to_ur(Pose(z_mm=200.0))
    assert ur == pytest.approx((0.0, 0.0, 0.2, math.pi, 0.0, 0.0), abs=1e-12)
    ur = pose_to_ur(Pose(z_mm=200.0, yaw_deg=90.0))
    s = math.pi / math.sqrt(2)
    assert ur == pytest.approx((0.0, 0.0, 0.2, s, s, 0.0), abs=1e-12)


@given(units, st.floats(math.pi - 1e-6, math.pi), st.booleans())
def test_near_pi_rotation_vectors(
    axis: tuple[float, float, float], angle: float, flip: bool
) -> None:
    k = np.array(axis) / np.linalg.norm(axis)
    rv = k * angle * (-1 if flip else 1)
    r = rotvec_to_matrix(rv)
    back = matrix_to_rotvec(r)
    assert np.allclose(rotvec_to_matrix(back), r, atol=1e-12)
    assert math.hypot(*back) == pytest.approx(angle, abs=1e-9)
    # and through our pose: UR -> Pose -> UR keeps the rotation, also next to pitch +-90
    # (the Euler singularity, which an axis like (1, 0, 1) reaches)
    pose = pose_from_ur((0.1, 0.2, 0.3, *rv))
    assert np.allclose(pose_rotation_ur(pose), r, atol=1e-12)


@given(st.tuples(*[st.floats(-7, 7, allow_nan=False)] * 3))
def test_any_rotation_vector(rv: tuple[float, float, float]) -> None:
    r = rotvec_to_matrix(rv)
    assert np.allclose(rotvec_to_matrix(matrix_to_rotvec(r)), r, atol=1e-12)


def test_move_program_parses_back() -> None:
    target = pose_to_ur(Pose(x_mm=123.456789, y_mm=-2.0, z_mm=150.0, yaw_deg=33.3))
    text = move_program(17, target, 0.5, 0.1, 3)
    assert text.startswith("def eif_move_17():\n")
    assert "  movel(p[0.1234567890000000, -0.0020000000000000, 0.1500000000000000," in text
    program = parse_program(text)
    assert program.name == "eif_move_17"
    assert program.statements[0] == WriteIntRegister(3, -17)
    assert program.statements[2] == WriteIntRegister(3, 17)
    move = program.statements[1]
    assert isinstance(move, MoveL)
    assert move.target == pytest.approx(target, abs=1e-15)
    assert (move.accel_m_s2, move.speed_m_s) == (0.5, 0.1)
    assert parse_program(stop_program(18, 0.5, 0)).statements == (
        StopL(0.5),
        WriteIntRegister(0, 18),
    )


def test_bare_statement_and_spacing() -> None:
    program = parse_program("movel( p[ 0.1 ,0.2,0.3, 3.14, 0, 0 ] , a = 1.2, v=2.5e-1 )\n")
    assert program.statements == (MoveL((0.1, 0.2, 0.3, 3.14, 0.0, 0.0), 1.2, 0.25),)


@pytest.mark.parametrize(
    ("text", "line", "message"),
    [
        ('popup("hi")\n', 1, "unsupported statement"),
        ("def f():\n  movej([0,0,0,0,0,0])\nend\n", 2, "unsupported statement"),
        ("def f():\n  stopl(0.5)\n", 2, "expected 'end'"),
        ("def f():\n  write_output_integer_register(48, 1)\nend\n", 2, "out of range"),
        ("def f():\n  write_output_integer_register(0, 2147483648)\nend\n", 2, "out of range"),
        ("def f():\n  movel(p[0,0,0,0,0,0], a=0, v=1)\nend\n", 2, "a > 0"),
        ("def f():\n  def g():\n  end\nend\n", 2, "unsupported"),
        ("stopl(1)\nstopl(1)\n", 1, "expected 'def"),
        ("\n\n", 1, "empty"),
    ],
)
def test_unsupported_forms(text: str, line: int, message: str) -> None:
    with pytest.raises(ScriptError, match=message) as info:
        parse_program(text)
    assert info.value.line == line


REGS = Registers(done=0, result=1, watchdog=24, epoch=25, watchdog_s=0.1)


def test_press_program_parses_back() -> None:
    text = press_program(
        42, bottom_z_m=-0.0125, force_n=15.0, speed_m_s=0.008, accel_m_s2=0.8,
        backoff_m=0.002, regs=REGS,
    )  # fmt: skip
    assert text.startswith("def eif_press_42():\n")
    assert "    if force() >= 15.0000000000000000:\n" in text
    assert "      speedl([0, 0, -0.0080000000000000, 0, 0, 0], 0.8000000000000000," in text
    guard = Guard(watchdog=24, epoch=25, program_id=42, watchdog_s=0.1, result=1)
    program = parse_program(text)
    assert program.name == "eif_press_42"
    assert program.statements == (
        WriteIntRegister(0, -42),
        WriteIntRegister(1, 0),
        guard,
        Press(guard, 15.0, -0.0125, 0.008, 0.8, 0.002, done=0),
    )


def test_guarded_move_parses_back() -> None:
    target = pose_to_ur(Pose(x_mm=100.0, z_mm=150.0, yaw_deg=30.0))
    program = parse_program(guarded_move_program(7, target, 0.5, 0.1, REGS))
    guard = Guard(watchdog=24, epoch=25, program_id=7, watchdog_s=0.1, result=1)
    assert program.statements[:3] == (WriteIntRegister(0, -7), WriteIntRegister(1, 0), guard)
    watched = program.statements[3]
    assert isinstance(watched, WatchedMove)
    assert (watched.guard, watched.done) == (guard, 0)
    assert watched.move.target == pytest.approx(target, abs=1e-15)
    assert (watched.move.accel_m_s2, watched.move.speed_m_s) == (0.5, 0.1)
    assert len(program.statements) == 4


def test_the_guarded_move_watches_in_every_cycle_of_its_movel() -> None:
    """The ``movel`` runs in a thread the program's own loop kills (then ``stopl`` at the
    move's acceleration) on a stale watchdog or a revoked epoch, checked every cycle."""
    text = guarded_move_program(7, (0.1, 0.0, 0.2, 3.14, 0.0, 0.0), 0.5, 0.1, REGS)
    lines = [ln.strip() for ln in text.splitlines()]
    mover = lines.index("thread eif_mover():")
    assert lines[mover + 1].startswith("movel(p[0.1000000000000000,")
    loop = lines.index("while not eif_moved:")
    body = lines[loop : lines.index("write_output_integer_register(0, 7)")]
    assert "if eif_quiet >= floor(0.1000000000000000 / get_steptime()):" in body
    assert "elif read_input_integer_register(25) != 7:" in body
    kill = body.index("kill eif_mover_t")
    assert body[kill + 1 : kill + 4] == [
        "stopl(0.5000000000000000)", "write_output_integer_register(1, eif_why)", "halt",
    ]  # fmt: skip
    assert body[-2:] == ["sync()", "end"]


@pytest.mark.parametrize(
    ("old", "new"),
    [
        ("      kill eif_mover_t\n", ""),  # no kill: the movel would run on
        ("    sync()\n  end\n  write", "  end\n  write"),  # no sync: not once a cycle
        ("elif read_input_integer_register(25) != 7:", "elif False:"),  # no epoch check
    ],
)
def test_only_the_exact_watched_move_runs(old: str, new: str) -> None:
    text = guarded_move_program(7, (0.1, 0.0, 0.2, 3.14, 0.0, 0.0), 0.5, 0.1, REGS)
    assert old in text
    with pytest.raises(ScriptError, match="unsupported statement"):
        parse_program(text.replace(old, new, 1))


@pytest.mark.parametrize(
    ("old", "new"),
    [
        ("force() >= 15.0", "force() > 15.0"),  # another comparison
        (
            "read_input_integer_register(25) != 42:\n    write",
            "read_input_integer_register(25) != 43:\n    write",
        ),
        ("  zero_ftsensor()\n", ""),  # a line missing
        ("  stopl(0.8000000000000000)\n", "  stopl(0.8000000000000000)\n  popup(1)\n"),
    ],
)
def test_only_the_exact_press_form_runs(old: str, new: str) -> None:
    text = press_program(
        42, bottom_z_m=0.1, force_n=15.0, speed_m_s=0.008, accel_m_s2=0.8, backoff_m=0.002,
        regs=REGS,
    )  # fmt: skip
    assert old in text
    with pytest.raises(ScriptError, match="unsupported statement"):
        parse_program(text.replace(old, new, 1))


def _path_program(blends: tuple[float, ...]) -> str:
    from drivers.ur.script import Waypoint, guarded_path_program

    regs = Registers(done=0, result=1, watchdog=0, epoch=1, watchdog_s=0.1)
    points = [
        Waypoint((0.1 * (i + 1), 0.2, 0.3, math.pi, 0.0, 0.0), 2.5, 0.25 + i, r)
        for i, r in enumerate(blends)
    ]
    return guarded_path_program(9, points, 2.5, regs)


def test_a_guarded_path_parses_to_its_moves_and_blends() -> None:
    from drivers.ur.script import WatchedPath

    program = parse_program(_path_program((0.0125, 0.0125, 0.0)))
    path = program.statements[-1]
    assert isinstance(path, WatchedPath)
    assert [m.blend_m for m in path.moves] == [0.0125, 0.0125, 0.0]
    assert [m.speed_m_s for m in path.moves] == [0.25, 1.25, 2.25]
    assert path.stop_accel_m_s2 == 2.5
    assert path.guard.program_id == 9
    assert "movel(p[" in _path_program((0.0,))
    assert ", r=0.0000000000000000)" in _path_program((0.0,))


def test_a_path_must_end_at_rest_and_keep_its_form() -> None:
    with pytest.raises(ValueError, match="last waypoint"):
        _path_program((0.01, 0.01))
    text = _path_program((0.01, 0.0))
    ended_blending = text.replace("r=0.0000000000000000)", "r=0.0100000000000000)")
    with pytest.raises(ScriptError):
        parse_program(ended_blending)  # the last movel blends into nothing: refused
    watch_gone = text.replace("      kill eif_mover_t\n", "")
    with pytest.raises(ScriptError):
        parse_program(watch_gone)
    with pytest.raises(ScriptError):  # a bare movel never blends
        parse_program("movel(p[0.1, 0.2, 0.3, 3.14, 0, 0], a=1.2, v=0.25, r=0.01)")


def test_a_hold_that_moves_down_parses_back_and_a_still_one_is_refused() -> None:
    """A support arm's pusher stands on the watching hold with a negative backoff (down,
    ``UrArm.stand``); a hold that would not move off at all is not a form the driver
    sends."""
    from drivers.ur.script import Hold, hold_program

    text = hold_program(7, accel_m_s2=0.8, speed_m_s=0.01, backoff_m=-0.005, regs=REGS)
    assert "pose_add(get_actual_tcp_pose(), p[0, 0, -0.0050000000000000, 0, 0, 0])" in text
    *_, hold = parse_program(text).statements
    assert hold == Hold(24, 25, 7, 0.1, 1, -0.005, 0.8, 0.01)
    with pytest.raises(ValueError, match="backoff"):
        hold_program(7, accel_m_s2=0.8, speed_m_s=0.01, backoff_m=0.0, regs=REGS)
    still = text.replace("-0.0050000000000000", "0.0000000000000000")
    with pytest.raises(ScriptError):
        parse_program(still)
