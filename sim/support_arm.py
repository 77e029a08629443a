"""The simulated support arm's pusher: what its simulated UR controller moves.

The controller (``sim.ur``, a second instance on its own ports) moves a TCP through
``tcp()``/``set_tcp()`` and reads ``force_n()``: ``SupportPusher`` is that body for the
support arm. Its TCP is in the support arm's own base frame (``base``: that frame in the
main arm's robot frame, where the world's plates are). Where the pusher's tip touches the
underside of a seated brick of the board (within ``CONTACT_MM`` of it, under one of the
brick's studs) it holds there: ``World.support`` is set, and the contact model analyses
every press with the pusher pushing up there (``sim.contact``); anywhere else it is
``None``.

The reaction it reads: pushed up into a brick's underside, ``STIFFNESS_N_MM`` a millimetre
beyond contact; holding, under a press above, at most the press itself (the load cell's
reading: the whole press, an upper bound of its share). A tip that goes into a brick (from
below or the side) pushes as hard as it is deep, so the controller's force limit stops the
arm (a protective stop). The pusher is its tip: its rod and the arms are not checked.
"""

from __future__ import annotations

import math

from eif_exec.core.geometry import BRICK_HEIGHT_MM, STUD_PITCH_MM, Pose
from sim.world import SupportHold, World

CONTACT_MM = 0.3
"""The tip this close to a brick's underside (below or above it) touches it."""
STIFFNESS_N_MM = 100.0
"""The reaction of a pusher pushed up beyond contact, per millimetre (a brick on its
studs, the arm's own compliance)."""


class SupportPusher:
    """The body the support arm's simulated controller moves (see the module doc)."""

    def __init__(self, world: World, base: Pose, park: Pose | None = None) -> None:
        self.world = world
        self.base = base
        self._tcp = park or Pose(x_mm=300.0, z_mm=100.0, roll_deg=180.0)
        self._push_n = 0.0

    def tcp(self) -> Pose:
        with self.world.lock:
            return self._tcp

    def force_n(self) -> float:
        with self.world.lock:
            if self.world.support is None:
                return self._push_n
            return self._push_n + self.world.force_n()

    def set_tcp(self, pose: Pose) -> None:
        with self.world.lock:
            self._tcp = pose
            self.world.support, self._push_n = self._contact(pose)

    def robot_point(self, pose: Pose) -> tuple[float, float, float]:
        """The tip of ``pose`` (support frame) in the main arm's robot frame."""
        b = self.base
        c, s = math.cos(math.radians(b.yaw_deg)), math.sin(math.radians(b.yaw_deg))
        return (b.x_mm + c * pose.x_mm - s * pose.y_mm, b.y_mm + s * pose.x_mm + c * pose.y_mm,
                b.z_mm + pose.z_mm)  # fmt: skip

    def _contact(self, pose: Pose) -> tuple[SupportHold | None, float]:
        """The hold the tip at ``pose`` makes (None: touching nothing) and its push (N)."""
        x, y, z = self.robot_point(pose)
        plate = self.world.plates.get("board")
        if plate is None:
            return None, 0.0
        lx, ly, lz, _ = plate.to_local(Pose(x_mm=x, y_mm=y, z_mm=z))
        cell = (math.floor(lx / STUD_PITCH_MM), math.floor(ly / STUD_PITCH_MM))
        best: tuple[float, SupportHold] | None = None
        for b in self.world.bricks_on("board"):
            if not b.seated or cell not in b.cells():
                continue
            beyond = lz - (b.layer - 1) * BRICK_HEIGHT_MM  # above the underside: pushing
            if -CONTACT_MM <= beyond < BRICK_HEIGHT_MM and (best is None or beyond < best[0]):
                best = (beyond, SupportHold("board", lx, ly, b.layer))
        if best is None:
            return None, 0.0
        beyond, hold = best
        return hold, max(0.0, beyond - CONTACT_MM) * STIFFNESS_N_MM
