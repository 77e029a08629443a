"""The simulated UR controller's TCP motion: straight-line segments with a trapezoidal
speed profile, in the controller's units (metres, radians, seconds of simulated time).

A segment moves the position along the line and the orientation along the shortest
rotation, both in proportion to one path parameter ``s`` in metres of length
``max(linear distance, rotation angle * ROTATION_RADIUS_M)`` (a pure re-orientation is
timed as if a point 0.1 m from the TCP moved at the movel speed). ``s`` follows a
trapezoid (accelerate at ``a``, cruise at ``v``, decelerate at ``a``; a triangle when the
segment is too short to reach ``v``); ``stopping`` turns a segment into a deceleration at
the ``stopl`` rate from its current speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from drivers.ur.script import Matrix, matrix_to_rotvec, rotvec_to_matrix

ROTATION_RADIUS_M = 0.1
Vec6 = tuple[float, float, float, float, float, float]
ZERO6: Vec6 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Profile:
    """``s(tau)``: from ``s0`` at speed ``v0``, accelerate/cruise/decelerate to ``s_end``.
    ``v_peak == 0`` makes it a pure deceleration from ``v0`` (``stopl``)."""

    s0: float
    s_end: float
    v0: float
    v_peak: float
    accel: float
    t_acc: float
    t_flat: float
    t_dec: float

    @property
    def duration(self) -> float:
        return self.t_acc + self.t_flat + self.t_dec

    @staticmethod
    def trapezoid(length: float, speed: float, accel: float) -> Profile:
        if accel * length < speed * speed:  # no room to reach the cruise speed
            speed = math.sqrt(accel * length)
            t_flat = 0.0
        else:
            t_flat = (length - speed * speed / accel) / speed
        t = speed / accel
        return Profile(0.0, length, 0.0, speed, accel, t, t_flat, t)

    @staticmethod
    def deceleration(s0: float, s_end: float, v0: float, decel: float) -> Profile:
        return Profile(s0, s_end, v0, 0.0, decel, 0.0, 0.0, v0 / decel)

    def sample(self, tau: float) -> tuple[float, float]:
        """Path position (m) and speed (m/s) at ``tau`` seconds after the start."""
        a, vp = self.accel, self.v_peak
        if tau >= self.duration:
            s, v = self._end(), 0.0
        elif self.v_peak == 0.0:  # deceleration from v0
            v = self.v0 - a * tau
            s = self.s0 + self.v0 * tau - 0.5 * a * tau * tau
        elif tau < self.t_acc:
            s, v = 0.5 * a * tau * tau, a * tau
        elif tau < self.t_acc + self.t_flat:
            s, v = 0.5 * a * self.t_acc**2 + vp * (tau - self.t_acc), vp
        else:
            rest = self.duration - tau
            s, v = self.s_end - 0.5 * a * rest * rest, a * rest
        return min(s, self.s_end), max(v, 0.0)

    def _end(self) -> float:
        if self.v_peak == 0.0:
            return min(self.s0 + self.v0 * self.v0 / (2 * self.accel), self.s_end)
        return self.s_end


@dataclass
class Segment:
    """One straight-line motion from ``p0, r0`` to ``p1, r1`` started at ``t0``."""

    p0: Matrix
    r0: Matrix
    p1: Matrix
    r1: Matrix
    w: Matrix  # rotation vector of r1 @ r0.T (base frame)
    length: float
    profile: Profile
    t0: float
    owner: object | None = None

    @staticmethod
    def move(
        p0: Matrix, r0: Matrix, p1: Matrix, r1: Matrix, speed: float, accel: float, t0: float
    ) -> Segment | None:
        """The movel segment, or ``None`` if the target is the start."""
        w = np.array(matrix_to_rotvec(r1 @ r0.T))
        length = max(float(np.linalg.norm(p1 - p0)), float(np.linalg.norm(w)) * ROTATION_RADIUS_M)
        if length <= 0.0:
            return None
        return Segment(p0, r0, p1, r1, w, length, Profile.trapezoid(length, speed, accel), t0)

    def sample(self, t: float) -> tuple[Matrix, Matrix, Vec6]:
        """Position (m), rotation and TCP speed (m/s, rad/s; base frame) at time ``t``."""
        s, v = self.profile.sample(t - self.t0)
        if s >= self.length:
            return self.p1, self.r1, ZERO6
        f = s / self.length
        pos = self.p0 + (self.p1 - self.p0) * f
        rot = rotvec_to_matrix(self.w * f) @ self.r0
        lin = (self.p1 - self.p0) * (v / self.length)
        ang = self.w * (v / self.length)
        speed: Vec6 = (
            float(lin[0]),
            float(lin[1]),
            float(lin[2]),
            float(ang[0]),
            float(ang[1]),
            float(ang[2]),
        )
        return pos, rot, speed

    def done(self, t: float) -> bool:
        return t - self.t0 >= self.profile.duration

    def stopping(self, t: float, decel: float, owner: object) -> Segment:
        """This segment from time ``t``: decelerating to rest at ``decel`` along its path."""
        s, v = self.profile.sample(t - self.t0)
        profile = Profile.deceleration(s, self.length, v, decel)
        seg = Segment(self.p0, self.r0, self.p1, self.r1, self.w, self.length, profile, t, owner)
        end = profile.sample(profile.duration)[0]
        if end < self.length:  # comes to rest before the target: the rest point is the end
            f = end / self.length
            seg.p1 = self.p0 + (self.p1 - self.p0) * f
            seg.r1 = rotvec_to_matrix(self.w * f) @ self.r0
            seg.length = end
            seg.w = self.w * f
        return seg
