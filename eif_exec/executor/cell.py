"""A cell as the executor sees it: three connected devices, the perception that reads the
camera, where the plates are and how to move (assembled from a cell config by
``eif_exec.cell``)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import TracebackType
from typing import Self

from drivers.base import Arm, Camera, Check, Tool
from drivers.errors import NotReadyError
from eif_exec.core.geometry import Pose
from eif_exec.executor.config import ExecutorConfig
from eif_exec.executor.support import ROLE as SUPPORT_ROLE
from eif_exec.executor.support import SupportArm
from perception.pipeline import Perception


@dataclass
class Cell:
    """The devices of one cell; ``connect`` opens all three, and the support arm if the cell
    has one (and closes what it opened if one fails).

    ``board`` and ``stock`` are the plates' calibrated poses in the robot frame (mm, deg),
    which programs are compiled against; ``executor`` the cell's servo, motion and defect
    settings; ``device_types`` the backend names (``arm: ur``...) for status reports.
    """

    name: str
    arm: Arm
    tool: Tool
    camera: Camera
    perception: Perception = field(repr=False)
    board: Pose = field(default_factory=Pose)
    stock: Pose = field(default_factory=Pose)
    executor: ExecutorConfig = field(default_factory=ExecutorConfig)
    device_types: Mapping[str, str] = field(default_factory=dict)
    support: SupportArm | None = None
    """The support arm (``executor.support``), if the cell has one."""
    time_scale: float = 1.0
    """How much faster than the real arm its motion runs: a simulated cell's
    ``SimConfig.time_scale`` (the motion-limited bound is the real arm's), 1 for a real one."""

    def _devices(self) -> dict[str, Arm | Tool | Camera]:
        devices: dict[str, Arm | Tool | Camera] = {
            "arm": self.arm, "tool": self.tool, "camera": self.camera,
        }  # fmt: skip
        if self.support is not None:
            devices[SUPPORT_ROLE] = self.support.arm
        return devices

    def connect(self) -> None:
        opened: list[Arm | Tool | Camera] = []
        try:
            for device in self._devices().values():
                device.connect()
                opened.append(device)
        except BaseException:
            for device in reversed(opened):
                device.disconnect()
            raise

    def disconnect(self) -> None:
        for device in reversed(self._devices().values()):
            device.disconnect()

    def reconnect(self, role: str | None = None) -> None:
        """Close and open the device a ``DeviceError.device`` names (``arm``, ``tool``,
        ``camera``, ``support_arm``) or, for None or another name, every device of the cell;
        a device that still cannot connect raises its ``DeviceError``."""
        devices = self._devices()
        for device in [devices[role]] if role in devices else list(devices.values()):
            device.disconnect()
            device.connect()

    def preflight(self, *, set_payload: bool = True) -> list[tuple[str, Check]]:
        """Every device's pre-job checks (``Arm.preflight``), by device role."""
        checks = [("arm", c) for c in self.arm.preflight(set_payload=set_payload)]
        if self.support is not None:
            # the pusher's payload is not the tool's: its own config says (or not)
            checks += [(SUPPORT_ROLE, c) for c in self.support.arm.preflight(set_payload=False)]
        return checks

    def check_ready(self) -> None:
        """Run the pre-job checks; ``NotReadyError`` naming each failed one and what the
        operator must do about it. Moves nothing."""
        failed = [(role, c) for role, c in self.preflight() if not c.ok]
        if failed:
            role = failed[0][0]
            why = "; ".join(f"{c.name} ({c.detail}): {c.action}" for _, c in failed)
            raise NotReadyError(role, f"not ready for a job: {why}")

    def recover(self) -> list[str]:
        """The arm's recovery after a stop (``Arm.recover``); what was done. Moves nothing."""
        done = [f"arm: {what}" for what in self.arm.recover()]
        if self.support is not None:
            done += [f"{SUPPORT_ROLE}: {what}" for what in self.support.arm.recover()]
        return done

    @property
    def is_connected(self) -> bool:
        return all(d.is_connected for d in self._devices().values())

    def __enter__(self) -> Self:
        self.connect()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.disconnect()
