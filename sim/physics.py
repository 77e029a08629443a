"""Pick and place physics: whether the tool's chamfer captures a misaligned brick.

The EiF tool's knob interface is chamfered, so it centres itself onto a knob pair that is
a little off, and snaps a held brick onto a site that is a little off; beyond that it lands
on the knobs and the pick or place fails. The paper measured the open-loop success rate
against the calibration error (``eye-in-finger.tex``, "Calibration Error Correction"; 12
trials per magnitude): we take those two curves as the probability of capture at a given
misalignment, so that open loop reproduces them by construction and a closed loop that
removes the misalignment succeeds. Between the measured points the probability is linear.

Misalignment is lateral (mm, between the tool's axis and the knob pair's midpoint) plus
the yaw error's displacement of the pair's knobs (``YAW_LEVER_MM`` from the midpoint).
A placed brick is sometimes left loose, more often near the edge of the capture range;
pressing it again can seat it. ``sim.contact`` applies all this to the tool's contact with
the bricks.

A single knob (a 1x1 brick, which has no pair) centres itself less: one round knob in the
tool's cavity meets the chamfer on one side only, and the light brick slides rather than
being pulled square, so the capture range is the pair's scaled by ``KNOB_CAPTURE_SCALE``
(the pair's curves at misalignments times 0.8: half capture at about 0.82 mm against
1.03 mm for a pick). Any yaw is fine: the knob is round and a 1x1 seats on one knob at any
angle, so its misalignment is the lateral distance alone, a 1x1 keeps the yaw it had in the
tool, and it goes down at that yaw. Its knob takes half the insertion force of a pair.
"""

from __future__ import annotations

import itertools
import math
from typing import Annotated

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from eif_exec.core.geometry import STUD_PITCH_MM
from eif_exec.plan.stability import STUD_CAPACITY_N

Curve = tuple[tuple[float, float], ...]

PAPER_PICK_CURVE: Curve = (
    (0.0, 1.0),
    (0.4, 1.0),
    (0.8, 0.83),
    (1.2, 0.16),
    (1.6, 0.06),
    (2.0, 0.0),
)
"""Open-loop pickup success rate against calibration error (mm), the paper's figure."""

PAPER_PLACE_CURVE: Curve = (
    (0.0, 1.0),
    (0.4, 1.0),
    (0.8, 0.83),
    (1.2, 0.5),
    (1.6, 0.05),
    (2.0, 0.0),
)
"""Open-loop place success rate against calibration error (mm), the paper's figure."""

KNOB_CAPTURE_SCALE = 0.8
"""A single knob's capture curves are the pair's with the misalignment scaled by this."""


def scaled_curve(curve: Curve, scale: float) -> Curve:
    """``curve`` with every misalignment multiplied by ``scale``."""
    return tuple((round(x * scale, 6), p) for x, p in curve)


YAW_LEVER_MM = STUD_PITCH_MM / 2
"""A knob's distance from its pair's midpoint: a yaw error moves it by this times the angle."""

Probability = Annotated[float, Field(ge=0, le=1)]


class PhysicsConfig(BaseModel):
    """Tunable physics of the simulated cell (defaults: the paper's tool)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    pick_curve: Curve = PAPER_PICK_CURVE
    place_curve: Curve = PAPER_PLACE_CURVE
    knob_pick_curve: Curve = Field(
        default=scaled_curve(PAPER_PICK_CURVE, KNOB_CAPTURE_SCALE),
        description="capture of a single knob (a 1x1) at a pick, against lateral misalignment",
    )
    knob_place_curve: Curve = Field(
        default=scaled_curve(PAPER_PLACE_CURVE, KNOB_CAPTURE_SCALE),
        description="capture of a held 1x1 on its site's knob, against lateral misalignment",
    )
    loose_base: Probability = Field(
        default=0.03, description="chance a well-aligned placed brick is left loose"
    )
    loose_edge: Probability = Field(
        default=0.5, description="chance at the edge of the capture range (success 50 %)"
    )
    loose_tilt_deg: tuple[float, float] = (1.0, 4.0)
    misplaced_tilt_deg: tuple[float, float] = (4.0, 8.0)
    reseat: Probability = Field(default=0.7, description="chance that pressing again seats it")
    reseat_force_n: Annotated[float, Field(gt=0)] = 10.0
    stiffness_n_per_mm: Annotated[float, Field(gt=0)] = 40.0
    insertion_force_n: Annotated[float, Field(ge=0)] = 4.0
    knob_insertion_force_n: Annotated[float, Field(ge=0)] = Field(
        default=2.0, description="the insertion force of a single knob (half a pair's)"
    )
    twist_deg: Annotated[float, Field(gt=0, le=45)] = Field(
        default=8.0, description="tool tilt, pressed, that twists a brick free or releases it"
    )
    repeatability_mm: Annotated[float, Field(ge=0)] = Field(
        default=0.02, description="the arm's own position noise at each contact (1 sigma)"
    )
    stud_capacity_n: Annotated[float, Field(gt=0)] | None = Field(
        default=STUD_CAPACITY_N,
        description="a stud's clutch capacity: a press that loads a joint beyond it breaks "
        "the joint (eif_exec.plan.stability); None: joints never break",
    )

    @field_validator("pick_curve", "place_curve", "knob_pick_curve", "knob_place_curve")
    @classmethod
    def _monotone(cls, curve: Curve) -> Curve:
        xs = [x for x, _ in curve]
        if len(curve) < 2 or xs != sorted(xs) or len(set(xs)) != len(xs):
            raise ValueError("a curve needs two or more points in increasing misalignment")
        if any(not 0 <= p <= 1 for _, p in curve):
            raise ValueError("success rates are between 0 and 1")
        return curve


def capture_probability(curve: Curve, misalignment_mm: float) -> float:
    """Success probability at ``misalignment_mm`` (linear between points, flat outside)."""
    xs = np.array([x for x, _ in curve])
    ps = np.array([p for _, p in curve])
    return float(np.interp(misalignment_mm, xs, ps))


def effective_misalignment_mm(lateral_mm: float, yaw_error_deg: float) -> float:
    """Lateral misalignment plus how far the yaw error moves the pair's knobs."""
    return lateral_mm + YAW_LEVER_MM * abs(math.sin(math.radians(yaw_error_deg)))


def edge_of_capture_mm(curve: Curve) -> float:
    """The misalignment at which capture succeeds half the time."""
    for (x0, p0), (x1, p1) in itertools.pairwise(curve):
        if p0 >= 0.5 >= p1 and p0 != p1:
            return x0 + (p0 - 0.5) / (p0 - p1) * (x1 - x0)
    return curve[-1][0]


def loose_probability(
    config: PhysicsConfig, misalignment_mm: float, curve: Curve | None = None
) -> float:
    """Chance that a brick placed at ``misalignment_mm`` is left loose: from ``loose_base``
    when aligned, growing quadratically to ``loose_edge`` at the edge of capture (of
    ``curve``; default the pair's place curve)."""
    edge = edge_of_capture_mm(config.place_curve if curve is None else curve)
    frac = min(misalignment_mm / edge, 1.0) if edge > 0 else 1.0
    return config.loose_base + (config.loose_edge - config.loose_base) * frac * frac
