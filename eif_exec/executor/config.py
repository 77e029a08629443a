"""How the executor moves, servos, presses and judges defects (the ``executor`` section of a
cell config, or the defaults: the paper's tool on a UR arm).

Units: mm, mm/s, degrees, newtons, seconds.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from eif_exec.core.loading import StrictModel
from eif_exec.plan.stability import StabilityModel

Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
Policy = Literal["pause", "repress", "continue", "fail"]


class ServoConfig(StrictModel):
    """The visual servo loop of peek, pick and inspect: measure, move by the offset, repeat."""

    # Done below these. The chamfer captures every misalignment up to 0.4 mm (the paper's
    # open-loop curve), and a 0.6 deg yaw error moves a knob by 0.04 mm: the thresholds sit
    # above the measurement noise (x, y std ~0.02-0.03 mm, yaw ~0.3 deg with the shipped
    # model) so that the loop stops instead of chasing noise.
    threshold_mm: Positive = Field(default=0.08, description="done below this offset")
    yaw_threshold_deg: Positive = Field(default=0.6, description="done below this yaw error")
    max_iterations: Annotated[int, Field(ge=1, le=20)] = Field(
        default=5, description="measurements per servo before it gives up"
    )
    max_step_mm: Positive = Field(
        default=4.0, description="a measured offset larger than half a stud is not trusted"
    )
    max_pair_yaw_deg: Positive = Field(
        default=40.0, description="a pair turned more than this is the neighbouring pair"
    )
    pair_spacing_tolerance: Annotated[float, Field(gt=0, lt=0.5)] = Field(
        default=0.12,
        description="the servo views from a known height: two knobs count as a pair only "
        "within this fraction of one stud (a lower knob beyond the brick looks ~22 % short)",
    )
    pitch_range: Annotated[float, Field(ge=0, lt=0.25)] = Field(
        default=0.2,
        description="no pair one stud apart at the peek height: take one whose stud pitch is "
        "within this fraction of it (the camera 21-31 mm above the knobs at 25 mm), measured "
        "at its own height; kept below the ~28 % short of the knobs a brick lower",
    )
    refit_beyond: Annotated[float, Field(ge=0, le=0.25)] = Field(
        default=0.03,
        description="a pair measured this fraction off the peek height is fitted again at its "
        "measured height (the peek height's radius, fitted there, biases the centres and flips "
        "with the side facing the tool centre: a servo 1.5 mm off in z cycled around the pair)",
    )
    min_confidence: Annotated[float, Field(ge=0, le=1)] = Field(
        default=0.15,
        description="a reading less confident than this (perception.quality) is not moved "
        "on: another frame is taken",
    )
    confident_frames: Annotated[int, Field(ge=1, le=10)] = Field(
        default=3,
        description="frames tried for a confident reading before the servo stops, besides "
        "the cautious moves' (cautious_moves)",
    )
    cautious_moves: Annotated[int, Field(ge=0, le=10)] = Field(
        default=3,
        description="a refused reading (less confident than the threshold) of a target in "
        "view is not moved on in full: the tool moves part of the way towards it "
        "(cautious_fraction, at most cautious_step_mm, never farther than max_step_mm from "
        "where the servo started) and looks again, at most this many times; nothing is "
        "pressed on a refused reading; 0: another frame from the same pose, as before",
    )
    cautious_fraction: Annotated[float, Field(gt=0, le=1)] = Field(
        default=0.5, description="the share of a refused reading's offset a cautious move takes"
    )
    cautious_step_mm: Positive = Field(
        default=1.5,
        description="a cautious move's longest step (a refused reading may be wrong: a "
        "fraction of the 4 mm error budget, max_step_mm)",
    )
    blocked_below_gray: Annotated[float, Field(ge=0, le=255)] = Field(
        default=60.0,
        description="a frame darker than this (mean grey level) is the inside of a held "
        "brick: the view is blocked and nothing in it is measured",
    )


class MotionConfig(StrictModel):
    """How fast the arm may move (UR5e-class defaults): fast travel at the travel height,
    slow watched moves near the structure and the stock (every move down to them, the
    servo's corrections, the lift off them), the press and the twist. The same limits give
    the motion-limited bound of a program (``executor.estimate``)."""

    speed_mm_s: Positive = Field(
        default=250.0,
        description="the approach speed: every move near the structure or the stock (down to "
        "it, the servo's corrections, up off it)",
    )
    accel_mm_s2: Positive = Field(default=2500.0, description="the approach's acceleration")
    travel_speed_mm_s: Positive = Field(
        default=1000.0,
        description="the speed of the moves at the travel height (a UR5e's typical TCP speed, "
        "under its default 1.5 m/s tool speed limit)",
    )
    travel_accel_mm_s2: Positive = Field(
        default=2500.0, description="the acceleration of the moves at the travel height"
    )
    hop_mm: Annotated[float, Field(ge=0, allow_inf_nan=False)] = Field(
        default=40.0,
        description="an empty tool moves this far or less between two views straight (at the "
        "higher view, if that is hop_clearance_mm over every brick placed) instead of by way "
        "of the travel height; 0: always by way of the travel height",
    )
    hop_clearance_mm: Positive = Field(
        default=10.0,
        description="a hop's height above the highest brick placed (the empty tool's tip)",
    )
    blend_mm: Annotated[float, Field(ge=0, allow_inf_nan=False)] = Field(
        default=12.5,
        description="the blend radius of the corners of a move by way of the travel height "
        "(up to it, across, down: one controller program that does not stop at the corners), "
        "at most half of clearance_mm (a corner cut by r dips at most r under the travel "
        "height) and of the lines it joins; 0: stop at every corner",
    )
    twist_speed_mm_s: Positive = Field(
        default=200.0,
        description="the twist's tilt and back (a re-orientation is timed as a point 0.1 m "
        "from the TCP moving at this speed: 200 mm/s, about 115 deg/s)",
    )
    reach_mm: Positive = Field(
        default=850.0,
        description="the arm's reach from its base (the robot frame's origin; a UR5e: 850 mm): "
        "a program with a pose farther is refused before motion",
    )
    clearance_mm: Positive = Field(
        default=25.0, description="travel height above the highest target plus a brick"
    )
    press_speed_mm_s: Positive = 8.0
    press_force_n: Positive = Field(default=15.0, description="stop pressing at this force")
    press_force_single_n: Positive = Field(
        default=10.0,
        description="stop pressing at this force when the tool engages a single knob (a 1x1): "
        "one knob's interference fit takes about half a pair's force to seat, and 10 N still "
        "seats a loose brick pressed again",
    )
    press_overshoot_mm: Positive = Field(
        default=2.5, description="how far below seated the press may go before it gives up"
    )
    twist_deg: Positive = Field(default=10.0, description="tool tilt that frees or releases")
    force_poll_s: Positive = 0.002


class DefectConfig(StrictModel):
    """Defect rules after a place, and what to do about each kind."""

    loose_tilt_deg: Positive = Field(default=1.0, description="tilt over this: a loose brick")
    misplaced_mm: Positive = Field(default=0.6, description="position error over this: misplaced")
    not_seated_mm: Positive = Field(
        default=1.0,
        description="the brick's knob tops measured this much nearer the camera than the "
        "site's knobs at its peek (perception.pair.pair_height_mm): not seated, loose",
    )
    on_loose: Policy = "repress"
    on_misplaced: Policy = "pause"
    on_pick_failed: Policy = "pause"
    on_place_failed: Policy = "pause"
    on_stock_empty: Policy = Field(
        default="pause",
        description="a pick whose stock slot or station is empty (a pick_failed defect whose "
        "message says which slot to refill; resume looks again)",
    )
    max_represses: Annotated[int, Field(ge=0, le=5)] = 2
    pick_attempts: Annotated[int, Field(ge=1, le=5)] = Field(
        default=2, description="tries at a pick before it counts as failed"
    )


class CalibrationConfig(StrictModel):
    """Learning each plate's pose error from the peeks (``executor.calibration``)."""

    learn: bool = Field(
        default=True,
        description="start each servo on a plate from the pose its earlier peeks measured "
        "(off: every servo starts from the calibrated pose)",
    )
    position_sd_mm: Positive = Field(
        default=0.03, description="a converged servo's position noise (weights the fit)"
    )
    yaw_sd_deg: Positive = Field(default=0.3, description="a pair's yaw noise")
    stock_pick_sd_mm: Positive = Field(
        default=0.1,
        description="a stock brick's pick as a sample of the stock plate: its position noise "
        "(a brick seated on the plate's knobs, within their play)",
    )
    prior_mm: Positive = Field(default=5.0, description="the prior's spread of the shift")
    prior_yaw_deg: Positive = Field(default=2.0, description="the prior's spread of the yaw")
    disagree_mm: Positive = Field(
        default=0.5,
        description="a peek farther than this (and disagree_sd standard deviations) from "
        "the estimate disagrees: left out, and two in a row that agree restart it",
    )
    disagree_sd: Positive = 4.0


class ExecutorConfig(StrictModel):
    servo: ServoConfig = Field(default_factory=ServoConfig)
    calibration: CalibrationConfig = Field(default_factory=CalibrationConfig)
    motion: MotionConfig = Field(default_factory=MotionConfig)
    defects: DefectConfig = Field(default_factory=DefectConfig)
    closed_loop: bool = Field(
        default=True, description="servo on the camera (False: open loop, the paper's baseline)"
    )
    record_frames: bool = Field(
        default=True,
        description="publish every camera frame (the recording, the live view); off, a frame "
        "is encoded only for a defect",
    )
    confirm_stock: bool = Field(
        default=False,
        description="a job waits before its first step, paused, until the operator confirms "
        "its stock sheet (which brick goes in which slot: POST /api/v1/jobs/{id}/stock-sheet/"
        "confirm, the dashboard's Confirm stock loaded); an interrupted job waits again before "
        "it goes on",
    )


def stability_model(motion: MotionConfig) -> StabilityModel:
    """The stability analysis's constants with this cell's press forces (the compiler
    analyses every press at the force the cell presses with)."""
    return StabilityModel(
        press_force_n=motion.press_force_n, press_force_single_n=motion.press_force_single_n
    )
