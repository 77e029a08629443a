"""What the peeks teach about the plates: an online estimate of each plate's pose error.

Every converged servo measures where a plate's knobs really are: the correction at a known
site (its nominal point in the robot frame, through the cell's calibration) is a sample of
the plate's calibration error. A plate whose true pose is its calibrated pose turned by
``yaw`` about the plate's origin and shifted by ``(dx, dy)`` moves a nominal point ``p`` by

    o(p) = (dx, dy) + (R(yaw) - I) (p - origin)

and a pair's measured yaw offset is ``yaw`` itself. ``PlateEstimator`` fits ``(dx, dy, yaw)``
to its samples by weighted least squares (Gauss-Newton: the model is exact, not linearised)
with a broad prior, so one sample already gives a usable shift and the yaw comes in as the
sites spread; the covariance gives the uncertainty. ``(dx, dy, yaw)`` is the correction of
the plate's calibrated pose: ``x + dx, y + dy, yaw + yaw`` (what ``eif-exec calibrate``
writes back). The knob height a pair peek measures gives ``dz`` (the camera nearer: the
plate higher), reported but not applied: it carries the height's bias (``pair_height_mm``,
about +1.3 %).

A sample far from the prediction (``disagree_mm``, and several standard deviations) is left
out as an outlier (a peek that locked onto the wrong pair); when the next one disagrees too
and agrees with it, the plate has moved (bumped): the estimate restarts from those two. Both
are reported (``Verdict``), never applied silently.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field, fields
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from eif_exec.core.geometry import wrap_deg
from eif_exec.events import CalibrationUpdated, Event, Offset
from eif_exec.executor.config import CalibrationConfig

Verdict = Literal["accepted", "outlier", "restarted"]
F64 = NDArray[np.float64]


@dataclass(frozen=True)
class Sample:
    """One converged servo on a plate: the site's nominal point (robot xy, mm), where the
    knobs were found relative to it (robot frame), the yaw offset if it was measured (a
    pair), and the plate's height error if the knob height was (``dz_mm``: up)."""

    step_id: str
    x_mm: float
    y_mm: float
    dx_mm: float
    dy_mm: float
    yaw_deg: float | None = None
    dz_mm: float | None = None
    sd_mm: float | None = None
    """This sample's position noise (default: the config's ``position_sd_mm``)."""


@dataclass(frozen=True)
class PlateEstimate:
    """A plate's estimated pose error with its standard deviations (mm, deg)."""

    plate: str
    dx_mm: float
    dy_mm: float
    yaw_deg: float
    sd_x_mm: float
    sd_y_mm: float
    sd_yaw_deg: float
    peeks: int
    dz_mm: float | None = None
    sd_z_mm: float | None = None
    outliers: int = 0
    restarts: int = 0

    def as_dict(self) -> dict[str, float | int | None]:
        return {
            "dx_mm": round(self.dx_mm, 4),
            "dy_mm": round(self.dy_mm, 4),
            "yaw_deg": round(self.yaw_deg, 4),
            "sd_x_mm": round(self.sd_x_mm, 4),
            "sd_y_mm": round(self.sd_y_mm, 4),
            "sd_yaw_deg": round(self.sd_yaw_deg, 4),
            "dz_mm": None if self.dz_mm is None else round(self.dz_mm, 3),
            "sd_z_mm": None if self.sd_z_mm is None else round(self.sd_z_mm, 3),
            "peeks": self.peeks,
            "outliers": self.outliers,
            "restarts": self.restarts,
        }


@dataclass
class _Fit:
    q: F64
    """(dx mm, dy mm, yaw rad)."""
    cov: F64


def _rot(theta: float) -> F64:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


@dataclass
class PlateEstimator:
    """The running estimate of one plate (``origin``: its calibrated origin, robot xy)."""

    plate: str
    origin: tuple[float, float]
    config: CalibrationConfig
    samples: list[Sample] = field(default_factory=list)
    pending: list[Sample] = field(default_factory=list)
    outliers: int = 0
    restarts: int = 0
    _fit: _Fit | None = None

    # -- the fit -------------------------------------------------------------------------

    def _solve(self, samples: Iterable[Sample]) -> _Fit:
        cfg = self.config
        samples = list(samples)
        prior = np.diag([cfg.prior_mm**-2, cfg.prior_mm**-2, math.radians(cfg.prior_yaw_deg) ** -2])
        q = np.zeros(3)
        for _ in range(4):  # Gauss-Newton; the model is nearly linear: converges in 2
            h = prior.copy()
            g = -prior @ q
            rot = _rot(q[2])
            drot = np.array([[-math.sin(q[2]), -math.cos(q[2])], [math.cos(q[2]), -math.sin(q[2])]])
            for s in samples:
                v = np.array([s.x_mm - self.origin[0], s.y_mm - self.origin[1]])
                pred = q[:2] + (rot - np.eye(2)) @ v
                r = np.array([s.dx_mm, s.dy_mm]) - pred
                jac = np.column_stack([np.eye(2), drot @ v])
                w = (s.sd_mm or cfg.position_sd_mm) ** -2
                h += w * jac.T @ jac
                g += w * jac.T @ r
                if s.yaw_deg is not None:
                    wy = math.radians(cfg.yaw_sd_deg) ** -2
                    h[2, 2] += wy
                    g[2] += wy * (math.radians(s.yaw_deg) - q[2])
            step = np.linalg.solve(h, g)
            q = q + step
            if float(np.abs(step).max()) < 1e-9:
                break
        return _Fit(q, np.linalg.inv(h))

    def _predict(self, fit: _Fit, x_mm: float, y_mm: float) -> tuple[F64, F64]:
        """The predicted offset at a nominal point and its 2x2 covariance."""
        v = np.array([x_mm - self.origin[0], y_mm - self.origin[1]])
        q = fit.q
        drot = np.array([[-math.sin(q[2]), -math.cos(q[2])], [math.cos(q[2]), -math.sin(q[2])]])
        jac = np.column_stack([np.eye(2), drot @ v])
        return q[:2] + (_rot(q[2]) - np.eye(2)) @ v, jac @ fit.cov @ jac.T

    def _disagrees(self, fit: _Fit | None, s: Sample) -> float | None:
        """How far ``s`` is from ``fit``'s prediction (mm) if it disagrees, else None."""
        if fit is None:
            return None
        pred, cov = self._predict(fit, s.x_mm, s.y_mm)
        miss = float(np.hypot(s.dx_mm - pred[0], s.dy_mm - pred[1]))
        sd = math.sqrt(float(np.trace(cov)) + 2 * (s.sd_mm or self.config.position_sd_mm) ** 2)
        limit = max(self.config.disagree_mm, self.config.disagree_sd * sd)
        return miss if miss > limit else None

    # -- the stream ----------------------------------------------------------------------

    def add(self, s: Sample) -> tuple[Verdict, float]:
        """Take one sample; what became of it and how far it was from the prediction."""
        miss = self._disagrees(self._fit, s)
        if miss is None:
            self.samples.append(s)
            self.pending.clear()  # a disagreeing sample before this one was an outlier
            self._fit = self._solve(self.samples)
            return "accepted", 0.0
        if self.pending and self._disagrees(self._solve(self.pending), s) is None:
            # two in a row disagree with the estimate and agree with each other: moved
            self.samples = [*self.pending, s]
            self.pending.clear()
            self.restarts += 1
            self._fit = self._solve(self.samples)
            return "restarted", miss
        self.pending = [s]
        self.outliers += 1
        return "outlier", miss

    def offset_at(self, x_mm: float, y_mm: float) -> Offset | None:
        """The correction the estimate predicts at a nominal robot point (None: no sample
        yet)."""
        if self._fit is None:
            return None
        pred, _ = self._predict(self._fit, x_mm, y_mm)
        return Offset(
            x_mm=float(pred[0]), y_mm=float(pred[1]), yaw_deg=math.degrees(float(self._fit.q[2]))
        )

    @property
    def estimate(self) -> PlateEstimate | None:
        fit = self._fit
        if fit is None:
            return None
        sd = np.sqrt(np.diag(fit.cov))
        heights = [s.dz_mm for s in self.samples if s.dz_mm is not None]
        dz = float(np.median(heights)) if heights else None
        sd_z = (
            float(np.std(heights, ddof=1) / math.sqrt(len(heights))) if len(heights) > 1 else None
        )
        return PlateEstimate(
            plate=self.plate,
            dx_mm=float(fit.q[0]),
            dy_mm=float(fit.q[1]),
            yaw_deg=wrap_deg(math.degrees(float(fit.q[2]))),
            sd_x_mm=float(sd[0]),
            sd_y_mm=float(sd[1]),
            sd_yaw_deg=math.degrees(float(sd[2])),
            peeks=len(self.samples),
            dz_mm=dz,
            sd_z_mm=sd_z,
            outliers=self.outliers,
            restarts=self.restarts,
        )


def job_calibration(events: Iterable[Event]) -> dict[str, dict[str, float | int | None]]:
    """Each plate's last estimate in a job's event stream, as the job's summary and the API
    report it (``CalibrationUpdated`` fields; plates without a sample are left out)."""
    last: dict[str, CalibrationUpdated] = {}
    for ev in events:
        if isinstance(ev, CalibrationUpdated):
            last[ev.plate] = ev
    names = [f.name for f in fields(PlateEstimate)]
    return {
        plate: PlateEstimate(**{n: getattr(ev, n) for n in names}).as_dict()
        for plate, ev in sorted(last.items())
    }
