"""The values of the simulated controller's RTDE output variables: from the world and the
controller where the variable has a meaning here, a documented constant otherwise
(``docs/protocols/ur.md``, "RTDE output variables", lists which is which).

Joint angles come from ``sim.ur.kinematics`` (a UR5e at the world origin, the TCP at the
flange); a TCP pose out of the arm's reach leaves them at the last reachable solution (the
start: ``kinematics.SEEDS[0]``).
"""

from __future__ import annotations

from collections.abc import Mapping

from drivers.ur import rtde
from drivers.ur.script import pose_from_matrix, pose_to_ur
from drivers.ur.states import (
    ROBOT_STATUS_POWER_ON,
    ROBOT_STATUS_PROGRAM_RUNNING,
    SAFETY_BIT_NORMAL_MODE,
    SAFETY_BIT_PROTECTIVE_STOPPED,
    SAFETY_BIT_STOPPED_DUE_TO_SAFETY,
    RobotMode,
    RuntimeState,
    SafetyStatus,
)
from sim.ur import kinematics
from sim.ur.controller import STEP_S, Controller

JOINT_MODE_RUNNING = 253  # joint_mode of a joint under position control
JOINT_MODE_IDLE = 255  # powered, brakes engaged
JOINT_MODE_POWER_OFF = 239
TOOL_MODE_RUNNING = 253

# Variables with no counterpart in the simulation report a plausible idle robot's value
# (a cold 48 V cabinet, no payload, gravity straight down); any other is zero / False.
CONSTANTS: Mapping[str, rtde.Value] = {
    "actual_main_voltage": 48.0,
    "actual_robot_voltage": 48.0,
    "actual_joint_voltage": (48.0,) * 6,
    "joint_temperatures": (30.0,) * 6,
    "tool_temperature": 30.0,
    "actual_tool_accelerometer": (0.0, 0.0, -9.81),
    "target_gravity": (0.0, 0.0, -9.81),
    "euromap67_24V_voltage": 0.0,
    "time_scale_source": 0,
    "tcp_offset": (0.0,) * 6,
}
ZERO: Mapping[str, rtde.Value] = {
    "BOOL": False,
    "UINT8": 0,
    "UINT32": 0,
    "UINT64": 0,
    "INT32": 0,
    "DOUBLE": 0.0,
    "VECTOR3D": (0.0,) * 3,
    "VECTOR6D": (0.0,) * 6,
    "VECTOR6INT32": (0,) * 6,
    "VECTOR6UINT32": (0,) * 6,
}


JOINT_VARIABLES = frozenset({"actual_q", "target_q", "actual_qd", "target_qd"})


def ctl_pose(ctl: Controller) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """The TCP pose, the target pose (the end of the motion in progress) and the TCP
    speed, as UR poses (``ctl.lock`` held)."""
    tcp = pose_to_ur(ctl.world.tcp())
    target: tuple[float, ...] = tcp
    if ctl.segment is not None:
        target = pose_to_ur(pose_from_matrix(ctl.segment.p1, ctl.segment.r1))
    return tcp, target, ctl.speed


class OutputValues:
    """Reads ``controller`` into RTDE output values; remembers the last joint solution
    (shared by every RTDE client, so they all see the same joints)."""

    def __init__(self, controller: Controller) -> None:
        self.controller = controller
        self._q: kinematics.Joints = kinematics.SEEDS[0]
        self._q_pose: tuple[float, ...] | None = None  # the pose ``_q`` was solved for
        self._target_q: kinematics.Joints = kinematics.SEEDS[0]
        self._target_pose: tuple[float, ...] | None = None

    def _joints(self, pose: tuple[float, ...], target: bool) -> kinematics.Joints:
        last, solved_for = (
            (self._target_q, self._target_pose) if target else (self._q, self._q_pose)
        )
        if pose == solved_for:
            return last
        near = None if solved_for is None else last
        q = kinematics.inverse(pose, near) or last
        if target:
            self._target_q, self._target_pose = q, pose
        else:
            self._q, self._q_pose = q, pose
        return q

    def values(self, names: tuple[str, ...]) -> dict[str, rtde.Value]:
        """The current value of each named output variable (one consistent snapshot of the
        controller). Poses in metres and rotation vectors, ``timestamp`` in sim seconds."""
        ctl = self.controller
        with ctl.lock:
            tcp, target, speed = ctl_pose(ctl)
            known = self._known(ctl, tcp, target)
        if JOINT_VARIABLES.intersection(names):  # the solver runs outside the lock
            q = self._joints(tcp, target=False)
            qd = kinematics.joint_speeds(q, speed)
            known.update(
                actual_q=q, target_q=self._joints(target, target=True), actual_qd=qd, target_qd=qd
            )
        with ctl.lock:
            out: dict[str, rtde.Value] = {}
            for name in names:
                if name in known:
                    out[name] = known[name]
                elif name.startswith("output_int_register_"):
                    out[name] = ctl.int_registers[int(name.rsplit("_", 1)[1])]
                elif name in CONSTANTS:
                    out[name] = CONSTANTS[name]
                else:
                    vtype = rtde.output_variable_type(name)
                    out[name] = ZERO[vtype] if vtype is not None else False
            return out

    def _known(
        self, ctl: Controller, tcp: tuple[float, ...], target: tuple[float, ...]
    ) -> dict[str, rtde.Value]:
        """The variables the simulation gives a meaning but the joints (``ctl.lock`` held)."""
        playing = ctl.runtime == RuntimeState.PLAYING
        powered = ctl.mode in (RobotMode.IDLE, RobotMode.RUNNING)
        normal = ctl.safety == SafetyStatus.NORMAL
        safety_bits = SAFETY_BIT_NORMAL_MODE if normal else 0
        if ctl.safety == SafetyStatus.PROTECTIVE_STOP:
            safety_bits |= SAFETY_BIT_PROTECTIVE_STOPPED | SAFETY_BIT_STOPPED_DUE_TO_SAFETY
        if ctl.mode == RobotMode.RUNNING:
            joint_mode = JOINT_MODE_RUNNING
        elif powered:
            joint_mode = JOINT_MODE_IDLE
        else:
            joint_mode = JOINT_MODE_POWER_OFF
        force = ctl.tcp_force_n()
        sim_t = ctl.sim_time()
        dout = ctl.digital_outputs
        return {
            "timestamp": sim_t,
            "control_step": int(sim_t / STEP_S),
            "actual_TCP_pose": tcp,
            "actual_TCP_speed": ctl.speed,
            "target_TCP_speed": ctl.speed,
            # the F/T sensor: the contact force pushing the tool up (base +z), tared
            "actual_TCP_force": (0.0, 0.0, force, 0.0, 0.0, 0.0),
            "ft_raw_wrench": (0.0, 0.0, ctl.world.force_n(), 0.0, 0.0, 0.0),
            "tcp_force_scalar": force,
            "target_TCP_pose": target,
            "joint_mode": (joint_mode,) * 6,
            "tool_mode": TOOL_MODE_RUNNING if powered else 0,
            "robot_mode": int(ctl.mode),
            "safety_mode": int(ctl.safety),
            "safety_status": int(ctl.safety),
            "runtime_state": int(ctl.runtime),
            "robot_status_bits": (ROBOT_STATUS_POWER_ON if powered else 0)
            | (ROBOT_STATUS_PROGRAM_RUNNING if playing else 0),
            "safety_status_bits": safety_bits,
            "speed_scaling": ctl.speed_fraction,  # the slider, applied to motion
            "target_speed_fraction": ctl.speed_fraction,
            "payload": ctl.payload_kg,  # what set_target_payload set
            "payload_cog": ctl.payload_cog_m,
            "actual_digital_output_bits": dout,
            "actual_configurable_digital_output_bits": dout >> 8 & 0xFF,
            "tool_digital_output": dout >> 16 & 0x3,
            "standard_analog_output0": ctl.analog_outputs[0],
            "standard_analog_output1": ctl.analog_outputs[1],
        }
