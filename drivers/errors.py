"""The device error family: every failure of an arm, tool or camera is a ``DeviceError``.

Callers catch ``DeviceError`` to stop a job cleanly; the subclasses say what went wrong so
that a policy (retry, pause, fail) can tell a dropped cable from a fault the device
reports itself.
"""

from __future__ import annotations

from eif_exec.core.errors import EifError


class DeviceError(EifError):
    """A device did not do what was asked. ``device`` names it (``arm``, ``tool``, ...)."""

    def __init__(self, device: str, message: str) -> None:
        self.device = device
        super().__init__(f"{device}: {message}")


class DeviceNotConnectedError(DeviceError):
    """A call on a device that is not connected, or whose connection was lost or refused."""


class DeviceTimeoutError(DeviceError):
    """The device did not answer (or finish) within the call's timeout."""


class ProtocolError(DeviceError):
    """The device answered with something the protocol does not allow: malformed,
    truncated or unexpected frames, or an exception response it should not give."""


class DeviceFault(DeviceError):  # noqa: N818 (the name STYLE.md gives the family)
    """The device reports a fault of its own (a Modbus exception, a tool fault code, an
    arm safety state). ``code`` is the device's own code where it has one."""

    def __init__(self, device: str, message: str, code: int | None = None) -> None:
        self.code = code
        super().__init__(device, message)


class NotReadyError(DeviceFault):
    """A pre-job check failed (``Arm.preflight``): the device is not in a state a job may
    move it in; the message says what the operator must do. Nothing was moved."""


class ProtectiveStopError(DeviceFault):
    """The arm's controller stopped it (protective or emergency stop) during a call."""


class ToolFault(DeviceFault):
    """The EiF tool's status word reports a fault; ``code`` is its fault register."""
