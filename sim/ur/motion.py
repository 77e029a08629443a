"""The simulated UR controller's TCP motion: straight-line segments with a trapezoidal
speed profile, and paths of them blended at their waypoints (``BlendedPath``), in the
controller's units (metres, radians, seconds of simulated time).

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
from dataclasses import dataclass, replace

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

    def speed_at(self, t: float) -> float:
        """The path speed (m/s) at time ``t``."""
        return self.profile.sample(t - self.t0)[1]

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


PATH_STEP_M = 5e-4
"""The path's speed profile is planned on a grid of this many metres of path."""


@dataclass(frozen=True)
class _Piece:
    """A stretch of a path: a line (``centre`` None) from ``p0`` to ``p1``, or an arc of
    radius ``rho`` about ``centre`` from ``p0`` (along ``e1`` from the centre) turning by
    ``angle`` towards ``e2``; the orientation turns by ``w`` from ``r0`` in proportion to the
    piece's parameter. ``length`` is its path length (as ``Segment``: the position's
    length, or the turn at ``ROTATION_RADIUS_M`` if longer), ``s0`` where it starts."""

    s0: float
    length: float
    p0: Matrix
    p1: Matrix
    r0: Matrix
    w: Matrix
    speed: float
    accel: float
    centre: Matrix | None = None
    e1: Matrix | None = None
    e2: Matrix | None = None
    rho: float = 0.0
    angle: float = 0.0
    rest_at_start: bool = False  # the corner before it is not blended (r = 0): a stop

    def at(self, f: float) -> tuple[Matrix, Matrix, Matrix]:
        """Position, rotation and d(position)/d(f) at fraction ``f`` of the piece."""
        rot = rotvec_to_matrix(self.w * f) @ self.r0
        if self.centre is None:
            return self.p0 + (self.p1 - self.p0) * f, rot, self.p1 - self.p0
        assert self.e1 is not None
        assert self.e2 is not None
        th = self.angle * f
        c, s = math.cos(th), math.sin(th)
        pos = self.centre + self.rho * (c * self.e1 + s * self.e2)
        d = self.rho * self.angle * (-s * self.e1 + c * self.e2)
        return pos, rot, d

    def position_length(self) -> float:
        if self.centre is None:
            return float(np.linalg.norm(self.p1 - self.p0))
        return self.rho * self.angle


def _line(s0: float, p0: Matrix, r0: Matrix, p1: Matrix, r1: Matrix, v: float, a: float) -> _Piece:
    w = np.array(matrix_to_rotvec(r1 @ r0.T))
    length = max(float(np.linalg.norm(p1 - p0)), float(np.linalg.norm(w)) * ROTATION_RADIUS_M)
    return _Piece(s0, length, p0, p1, r0, w, v, a)


def _rot_between(line: _Piece, f: float) -> Matrix:
    return rotvec_to_matrix(line.w * f) @ line.r0


class BlendedPath:
    """A path through waypoints (``movel``s with blend radii), as a controller runs one:
    straight lines, each corner with a blend radius ``r`` rounded by the circular arc
    tangent to both lines ``r`` from the corner (``r`` cut down to half of the shorter line
    it joins: blends never overlap), the orientation turning along each line in proportion
    to its progress and across an arc from where it left one line to where it joins the
    next. The speed along the path is the time-optimal one under the limits: each line at
    most its ``movel``'s ``v`` (an arc the lower of its two), the acceleration's norm at most
    ``a`` (an arc's the lower of its two: along the path and across it, ``v^2 / rho``),
    from rest at the start to rest at the end (a forward and a backward pass over a grid of
    ``PATH_STEP_M``). The interface is ``Segment``'s (``sample``, ``done``, ``stopping``,
    ``p1``/``r1`` the end, ``owner``)."""

    def __init__(
        self,
        pieces: list[_Piece],
        s_grid: Matrix,
        t_grid: Matrix,
        v_grid: Matrix,
        t0: float,
        owner: object | None = None,
    ) -> None:
        self.pieces = pieces
        self.s_grid, self.t_grid, self.v_grid = s_grid, t_grid, v_grid
        self.t0 = t0
        self.owner = owner
        self.length = float(s_grid[-1])
        self.p1, self.r1, _ = self._at(self.length)
        self.duration = float(t_grid[-1])
        self.radii: list[float] = []
        """The blend radius used at each inner waypoint (m), after the overlap cut."""
        self._passed_s = float(s_grid[0])

    @staticmethod
    def through(
        p0: Matrix,
        r0: Matrix,
        waypoints: list[tuple[Matrix, Matrix, float, float, float]],
        t0: float,
    ) -> BlendedPath | None:
        """The path from ``p0, r0`` through ``waypoints`` (position, rotation, v, a, r; the
        last r ignored), or ``None`` if it goes nowhere."""
        pts = [(p0, r0)] + [(p, r) for p, r, _, _, _ in waypoints]
        lines: list[tuple[Matrix, Matrix, Matrix, Matrix, float, float, float]] = []
        for (pa, ra), (p, r, v, a, blend) in zip(pts, waypoints, strict=False):
            here = _line(0.0, pa, ra, p, r, v, a)
            if here.length > 0.0:
                lines.append((pa, ra, p, r, v, a, blend))
        if not lines:
            return None
        n = len(lines)
        seg_len = [float(np.linalg.norm(q1 - q0)) for q0, _, q1, _, _, _, _ in lines]
        radii: list[float] = []
        for i in range(n - 1):
            rad = min(lines[i][6], 0.5 * seg_len[i], 0.5 * seg_len[i + 1])
            radii.append(max(rad, 0.0))
        pieces: list[_Piece] = []
        s = 0.0
        start_p, start_r = lines[0][0], lines[0][1]
        blended = True  # the corner before this line was blended (the start: from rest)
        for i, (q0, rq0, q1, rq1, v, a, _) in enumerate(lines):
            d = q1 - q0
            u = d / seg_len[i] if seg_len[i] > 0 else np.zeros(3)
            line_full = _line(0.0, q0, rq0, q1, rq1, v, a)
            f_end = 1.0
            blend_here = i < n - 1 and radii[i] > 0.0 and seg_len[i] > 0 and seg_len[i + 1] > 0
            if blend_here:
                f_end = 1.0 - radii[i] / seg_len[i]
            end_p = q0 + d * f_end
            end_r = _rot_between(line_full, f_end)
            piece = _line(s, start_p, start_r, end_p, end_r, v, a)
            if not blended:
                piece = replace(piece, rest_at_start=True)
            if piece.length > 0.0:
                pieces.append(piece)
                s += piece.length
            start_p, start_r = end_p, end_r
            blended = blend_here
            if not blend_here:
                start_p, start_r = q1, rq1
                continue
            q2, rq2, v2, a2 = lines[i + 1][2], lines[i + 1][3], lines[i + 1][4], lines[i + 1][5]
            u2 = (q2 - q1) / seg_len[i + 1]
            cos_dev = max(-1.0, min(1.0, float(u @ u2)))
            dev = math.acos(cos_dev)
            nxt = _line(0.0, q1, rq1, q2, rq2, v2, a2)
            f2 = radii[i] / seg_len[i + 1]
            out_p, out_r = q1 + (q2 - q1) * f2, _rot_between(nxt, f2)
            vv, aa = min(v, v2), min(a, a2)
            if dev < 1e-9:  # straight on: a line to the next
                piece = _line(s, start_p, start_r, out_p, out_r, vv, aa)
            else:
                rho = radii[i] / math.tan(dev / 2.0)
                normal = u2 - u * cos_dev  # towards the inside of the turn, across u
                normal /= np.linalg.norm(normal)
                centre = start_p + normal * rho
                e1 = (start_p - centre) / rho
                w = np.array(matrix_to_rotvec(out_r @ start_r.T))
                arc = rho * dev
                length = max(arc, float(np.linalg.norm(w)) * ROTATION_RADIUS_M)
                piece = _Piece(s, length, start_p, out_p, start_r, w, vv, aa, centre, e1, u,
                               rho, dev)  # fmt: skip
            if piece.length > 0.0:
                pieces.append(piece)
                s += piece.length
            start_p, start_r = out_p, out_r
        if not pieces:
            return None
        path = BlendedPath._planned(pieces, t0)
        path.radii = radii
        return path

    @staticmethod
    def _planned(pieces: list[_Piece], t0: float) -> BlendedPath:
        grid: list[float] = []
        cap: list[float] = []
        acc: list[float] = []
        curv: list[float] = []  # across-path acceleration per (path speed)^2
        for pc in pieces:
            k = max(1, math.ceil(pc.length / PATH_STEP_M))
            lin = pc.position_length() / pc.length
            bend = 0.0 if pc.centre is None else lin * lin / pc.rho
            for j in range(k):
                grid.append(pc.s0 + pc.length * j / k)
                cap.append(0.0 if j == 0 and pc.rest_at_start else pc.speed)
                acc.append(pc.accel)
                curv.append(bend)
        grid.append(pieces[-1].s0 + pieces[-1].length)
        cap.append(0.0)
        acc.append(pieces[-1].accel)
        curv.append(0.0)
        m = len(grid)
        vcap = [
            min(c, math.sqrt(a / k)) if k > 0 else c for c, a, k in zip(cap, acc, curv, strict=True)
        ]  # a rest (0) where a line starts at a corner not blended
        vcap[0] = vcap[-1] = 0.0
        v = vcap[:]
        for i in range(m - 1):  # forward: what can be reached
            ds = grid[i + 1] - grid[i]
            at2 = acc[i] ** 2 - (curv[i] * v[i] ** 2) ** 2
            at = math.sqrt(at2) if at2 > 0 else 0.0
            v[i + 1] = min(v[i + 1], math.sqrt(v[i] ** 2 + 2 * at * ds))
        for i in range(m - 1, 0, -1):  # backward: what can still stop
            ds = grid[i] - grid[i - 1]
            at2 = acc[i - 1] ** 2 - (curv[i - 1] * v[i] ** 2) ** 2
            at = math.sqrt(at2) if at2 > 0 else 0.0
            v[i - 1] = min(v[i - 1], math.sqrt(v[i] ** 2 + 2 * at * ds))
        t = [0.0] * m
        for i in range(m - 1):
            ds = grid[i + 1] - grid[i]
            mean = 0.5 * (v[i] + v[i + 1])
            if mean <= 0.0:  # a stand-still at a grid point between two: the slowest start
                mean = math.sqrt(2 * acc[i] * ds) / 2
            t[i + 1] = t[i] + ds / mean
        return BlendedPath(pieces, np.array(grid), np.array(t), np.array(v), t0)

    def _piece(self, s: float) -> tuple[_Piece, float]:
        lo, hi = 0, len(self.pieces) - 1
        while lo < hi:
            mid = (lo + hi + 1) // 2
            if self.pieces[mid].s0 <= s:
                lo = mid
            else:
                hi = mid - 1
        pc = self.pieces[lo]
        return pc, min(1.0, max(0.0, (s - pc.s0) / pc.length))

    def _at(self, s: float) -> tuple[Matrix, Matrix, _Piece]:
        pc, f = self._piece(s)
        pos, rot, _ = pc.at(f)
        return pos, rot, pc

    def progress(self, t: float) -> tuple[float, float]:
        """Path position (m) and speed (m/s) at time ``t``."""
        tau = t - self.t0
        if tau <= 0.0:
            return float(self.s_grid[0]), float(self.v_grid[0])
        if tau >= self.duration:
            return self.length, 0.0
        i = int(np.searchsorted(self.t_grid, tau, side="right")) - 1
        i = min(max(i, 0), len(self.t_grid) - 2)
        t_a, t_b = float(self.t_grid[i]), float(self.t_grid[i + 1])
        v_a, v_b = float(self.v_grid[i]), float(self.v_grid[i + 1])
        h = t_b - t_a
        x = tau - t_a
        accel = (v_b - v_a) / h if h > 0 else 0.0  # constant along each grid step
        return float(self.s_grid[i]) + v_a * x + 0.5 * accel * x * x, v_a + accel * x

    def sample(self, t: float) -> tuple[Matrix, Matrix, Vec6]:
        s, v = self.progress(t)
        if s >= self.length:
            return self.p1, self.r1, ZERO6
        pc, f = self._piece(s)
        pos, rot, d = pc.at(f)
        lin = d * (v / pc.length)
        ang = pc.w * (v / pc.length)
        speed: Vec6 = (float(lin[0]), float(lin[1]), float(lin[2]),
                       float(ang[0]), float(ang[1]), float(ang[2]))  # fmt: skip
        return pos, rot, speed

    def rests_passed(self, t: float) -> list[tuple[Matrix, Matrix]]:
        """The points the path comes to rest at on its way (each inner waypoint not
        blended: a line that starts from rest) that it has reached by time ``t`` since the
        last call, in order (position, rotation). A controller's samples fall wherever its
        cycles do; the world must still see the arm at each of these, as it sees a move's
        end (a twist's tilt: the tool at rest, tilted, before it turns back)."""
        s = self.progress(t)[0]
        out = [
            (pc.p0, pc.r0) for pc in self.pieces if pc.rest_at_start and self._passed_s < pc.s0 <= s
        ]
        self._passed_s = max(self._passed_s, s)
        return out

    def speed_at(self, t: float) -> float:
        return self.progress(t)[1]

    def done(self, t: float) -> bool:
        return t - self.t0 >= self.duration

    def stopping(self, t: float, decel: float, owner: object) -> BlendedPath:
        """This path from time ``t``: decelerating to rest at ``decel`` along it."""
        s, v = self.progress(t)
        if v <= 0.0:
            grid = np.array([s, s])
            out = BlendedPath(self.pieces, grid, np.array([0.0, 0.0]), np.zeros(2), t, owner)
        else:
            dur = v / decel
            end = min(s + v * v / (2 * decel), self.length)
            k = max(2, math.ceil((end - s) / PATH_STEP_M) + 1)
            taus = np.linspace(0.0, dur, k)
            ss = np.minimum(s + v * taus - 0.5 * decel * taus * taus, end)
            vs = np.maximum(v - decel * taus, 0.0)
            out = BlendedPath(self.pieces, ss, taus, vs, t, owner)
        out.length = float(out.s_grid[-1])
        out.p1, out.r1, _ = self._at(out.length)
        out.radii = self.radii
        return out
