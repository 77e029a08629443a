"""The visual servo loop: capture a fresh frame after the arm settles, measure the knob pair,
move by the measured offset (x, y, yaw), repeat until below the threshold or the cap.

Over a single knob (a step with ``knobs == 1``) the loop servos on the knob's centre; it
turns the tool only by a yaw measured from other knobs at that height in view, and without
them keeps the calibrated yaw (``ServoResult.yaw_knobs`` 0 says which).

Every frame goes out on the bus as a ``FrameEvent`` (for the recorder and the live view)
and every measurement as a ``ServoIteration``.
"""

from __future__ import annotations

import logging
import math
import time
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import cv2

from drivers.base import Frame
from eif_exec.core.errors import PerceptionError
from eif_exec.core.geometry import Pose, wrap_deg
from eif_exec.events import EventBus, FrameEvent, LogLine, ServoIteration
from eif_exec.executor.cell import Cell
from eif_exec.executor.config import ServoConfig
from eif_exec.executor.motion import Motion, image_to_robot
from eif_exec.executor.timing import Phase
from perception.knob_pose import KnobPose
from perception.pair import PairPose
from perception.pipeline import Measurement

log = logging.getLogger(__name__)

JPEG_QUALITY = 85


class ServoError(PerceptionError):
    """The servo loop could not see what it servos on (no knob pair in view).
    ``nearest_height_mm``: a pair was in view at that camera height, outside the range
    searched (``Measurement.nearest_height_mm``)."""

    def __init__(self, message: str, nearest_height_mm: float | None = None) -> None:
        super().__init__(message)
        self.nearest_height_mm = nearest_height_mm


UNKNOWN_LOOK = "perception does not know this cell's look: run eif-exec adapt"
"""What a job pauses with when the servo refuses every reading of a target in view."""


class UnknownLookError(ServoError):
    """The target was in view in every frame, but no reading of it was confident enough to
    move or press on: the model does not know this cell's look. The job pauses (the step
    runs again on resume) rather than press on a reading that may be wrong."""


@dataclass(frozen=True)
class Look:
    """One frame and what perception made of it."""

    frame: Frame
    measurement: Measurement
    pair: PairPose | None
    blocked: bool = False
    """The view is blocked: a brick in the tool (a dark frame)."""

    @property
    def target(self) -> PairPose | KnobPose | None:
        """What the servo aligns on: the pair, or the single knob (``look(knobs=1)``)."""
        return self.measurement.target

    @cached_property
    def jpeg(self) -> bytes:
        """The frame as JPEG, encoded once and only when asked (a recording, a defect)."""
        ok, buf = cv2.imencode(".jpg", self.frame.image, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        return buf.tobytes() if ok else b""


@dataclass(frozen=True)
class ServoResult:
    pose: Pose
    """Where the servo left the tool (aligned if ``converged``)."""
    iterations: int
    converged: bool
    last: Look
    residual_mm: float
    residual_yaw_deg: float
    yaw_knobs: int | None = None
    """Over a single knob: how many knobs at its height the last yaw came from (0: none in
    view, the calibrated yaw stood); None over a pair."""


def bracketed_yaw(last: tuple[float, float] | None, now: tuple[float, float]) -> float:
    """The tool's next yaw from ``now`` (its yaw, the yaw error read there): turned by the
    reading, or, when the reading changed sign since ``last`` (both read over the pair),
    where the line through the two readings crosses zero (regula falsi: between the two
    yaws, so never farther than the last turn). A reading that overstates the error (a
    pair read at twice its turn) would otherwise swing the tool from side to side to the
    last iteration, and the peek would record the last swing's yaw."""
    yaw, reading = now
    if last is not None and last[1] * reading < 0.0:
        (y1, r1), span = last, wrap_deg(yaw - last[0])
        return wrap_deg(y1 + span * r1 / (r1 - reading))
    return wrap_deg(yaw - reading)


class Servo:
    def __init__(
        self,
        cell: Cell,
        motion: Motion,
        bus: EventBus,
        config: ServoConfig,
        job_id: str,
        *,
        publish_frames: bool = True,
    ) -> None:
        self.cell, self.motion, self.bus = cell, motion, bus
        self.config, self.job_id = config, job_id
        self.publish_frames = publish_frames
        """Publish every frame as a FrameEvent (else a frame is encoded only when asked)."""
        self._publisher: ThreadPoolExecutor | None = None
        self._pending: list[Future[Any]] = []

    def look(
        self,
        step_id: str | None,
        *,
        tilt: bool = False,
        knobs: int = 2,
        spacing: int = 1,
        measure: bool = True,
        timed: bool = True,
        publish: bool = True,
    ) -> Look:
        """A frame taken after the arm came to rest, measured for a pair (``knobs`` 2,
        ``spacing`` studs apart) or a single knob (1), and published as a FrameEvent when
        ``publish_frames`` (encoded and sent on the publisher thread, off the step's path).
        ``measure`` False (a check of the view only: is it blocked?): the frame is measured
        for its FrameEvent on the publisher thread, while the arm moves on, and the Look's
        measurement says only whether the view is blocked. ``timed`` False: not on the
        step's clock (a look on another thread: ``Motion.lift_while``). ``publish`` False:
        no FrameEvent (the caller publishes it: ``look_measured_later``)."""
        clock = self.motion.clock

        def phase(name: Phase) -> AbstractContextManager[None]:
            return clock.phase(name) if timed else nullcontext()

        settled = time.time_ns()
        with phase("frames"):
            frame = self.cell.camera.capture_after(settled)
        with phase("perception"):
            grey = float(cv2.cvtColor(frame.image, cv2.COLOR_BGR2GRAY).mean())
            blocked = grey < self.config.blocked_below_gray
            if blocked:
                m = Measurement(
                    image=step_id or "frame", error=f"view blocked (mean grey {grey:.0f})"
                )
            elif not measure:
                m = Measurement(image=step_id or "frame", error="not measured (a view check)")
            else:
                self.flush()  # perception measures one frame at a time
                m = self._measure(frame, step_id, tilt, knobs, spacing)
        look = Look(frame, m, m.pair, blocked)
        if self.publish_frames and publish:
            later = not blocked and not measure
            self._publish(look, step_id, (tilt, knobs, spacing) if later else None)
        return look

    def look_measured_later(
        self, step_id: str | None, *, knobs: int = 2, spacing: int = 1
    ) -> tuple[Look, Future[Look]]:
        """A frame taken after the arm came to rest, as ``look``, checked on the step's path
        only for whether the view is blocked; its measurement (a pair, or a single knob) is
        made on the publisher thread, in the order of the looks, while the step goes on
        (the place's check of its release: measured for the inspect's first servo frame
        while the arm goes on to the reflection target). The look as taken, and the
        measured one to come (the blocked look itself, at once, if the view is blocked);
        the FrameEvent carries the measurement."""
        look = self.look(step_id, measure=False, publish=False)
        if look.blocked:
            if self.publish_frames:
                self._publish(look, step_id, None)
            done: Future[Look] = Future()
            done.set_result(look)
            return look, done

        def measured() -> Look:
            m = self._measure(look.frame, step_id, False, knobs, spacing)
            full = Look(look.frame, m, m.pair, False)
            if self.publish_frames:
                self._send(full, step_id, None)
            return full

        later = self._pool().submit(measured)
        self._pending.append(later)  # a look's own measuring waits for it (``flush``)
        return look, later

    def _measure(
        self, frame: Frame, step_id: str | None, tilt: bool, knobs: int, spacing: int
    ) -> Measurement:
        m = self.cell.perception.measure(
            frame.image,
            step_id or "frame",
            tilt=tilt,
            max_yaw_deg=self.config.max_pair_yaw_deg,
            spacing_tolerance=self.config.pair_spacing_tolerance,
            pitch_range=self.config.pitch_range,
            refit_beyond=self.config.refit_beyond,
            knobs=knobs,
            spacing=spacing,
        )
        if m.target is None and m.error is None:
            m.error = "no knob pair in view" if knobs == 2 else "no knob in view"
        return m

    def _publish(
        self, look: Look, step_id: str | None, measure: tuple[bool, int, int] | None
    ) -> None:
        """Encode ``look`` and publish it as a FrameEvent on the publisher thread (in the
        order of the looks); ``measure``: measure it there first (tilt, knobs, spacing)."""

        def send() -> None:
            self._send(look, step_id, measure)

        self._pending.append(self._pool().submit(send))

    def _send(self, look: Look, step_id: str | None, measure: tuple[bool, int, int] | None) -> None:
        """Publish ``look`` as a FrameEvent (on the publisher thread), measured first when
        ``measure`` says how (tilt, knobs, spacing)."""
        m = look.measurement
        if measure is not None:
            m = self._measure(look.frame, step_id, *measure)
        h, w = look.frame.image.shape[:2]
        self.bus.publish(FrameEvent(
            job_id=self.job_id, step_id=step_id, t_ns=look.frame.t_ns, jpeg=look.jpeg,
            width=w, height=h, measurement=m.report(self.cell.perception.config),
        ))  # fmt: skip

    def _pool(self) -> ThreadPoolExecutor:
        """The publisher thread (one: the frames are published, and measured there, in the
        order of the looks; perception measures one frame at a time)."""
        if self._publisher is None:
            self._publisher = ThreadPoolExecutor(1, thread_name_prefix=f"frames-{self.job_id}")
        return self._publisher

    def flush(self) -> None:
        """Wait until every frame looked at so far is published (a publish that failed is
        logged: a frame lost to the recording does not stop the build)."""
        pending, self._pending = self._pending, []
        for future in pending:
            try:
                future.result()
            except Exception:
                log.exception("publishing a frame failed")

    def close(self) -> None:
        """Publish what is pending and stop the publisher thread."""
        self.flush()
        if self._publisher is not None:
            self._publisher.shutdown(wait=True)
            self._publisher = None

    def _confident(self, look: Look) -> bool:
        """Whether ``look`` read its target confidently enough to move on."""
        if look.target is None:
            return False
        q = look.measurement.quality
        threshold = max(self.config.min_confidence, self.cell.perception.min_confidence)
        return q is None or q.confidence >= threshold

    def confident_look(self, step_id: str, *, knobs: int = 2, spacing: int = 1) -> Look:
        """A look from where the tool is whose reading is confident (``accepted_look``
        without cautious moves)."""
        look, _ = self.accepted_look(step_id, None, knobs=knobs, spacing=spacing)
        return look

    def accepted_look(
        self,
        step_id: str,
        at: Pose | None,
        origin: Pose | None = None,
        *,
        knobs: int = 2,
        spacing: int = 1,
    ) -> tuple[Look, Pose | None]:
        """A look whose reading is at least ``min_confidence`` (a pair's ``quality``; a
        single knob's reading has none) and the camera config's threshold
        (``Perception.min_confidence``: what ``accepted`` says), and the pose it was taken
        from. The tool is at ``at``: a refused reading of the target (one within
        ``max_step_mm``) is not moved on in full, but the tool moves ``cautious_fraction``
        of the way towards it, at most ``cautious_step_mm`` and never beyond ``max_step_mm``
        from ``origin`` (where the servo started), and looks again, up to
        ``cautious_moves`` times (``at`` None: no moves, every frame from here). A reading
        nearer the centre of the view is often one the model knows (the other-cell look:
        a pair 2.4 mm off read at 0.3-0.6 with the adapted model, within 0.4 mm at 0.85).
        Nothing is pressed on a refused reading: the servo moves on only the accepted one.
        ``ServoError`` when the target is not in view (before any reading of it),
        ``UnknownLookError`` when none of ``confident_frames`` frames, and the cautious
        moves' ones, reads it confidently."""
        cfg = self.config
        threshold = max(cfg.min_confidence, self.cell.perception.min_confidence)
        origin = origin or at
        moves = cfg.cautious_moves if at is not None else 0
        frames, moved, best, seen = cfg.confident_frames + moves, 0, 0.0, False
        for _ in range(frames):
            look = self.look(step_id, knobs=knobs, spacing=spacing)
            m = look.measurement
            reading = look.target or m.nearer_pair
            if look.target is not None:
                seen = True
                confidence = 1.0 if m.quality is None else m.quality.confidence
                if confidence >= threshold:
                    return look, at
                best = max(best, confidence)
                why = f"refused (confidence {confidence:.2f}, below {threshold:g})"
            else:  # a pitch misread, or a pair too near to be the one looked for
                why = f"read nearer than the heights searched ({m.nearest_height_mm or 0:.1f} mm)"
            step = None
            if reading is not None and moved < moves and at is not None and origin is not None:
                step = self._cautious(at, origin, reading.offset_mm)
            if step is None:
                if not seen:  # not in view (or only too near), no move: as without moves
                    raise ServoError(f"{step_id}: {m.error}", m.nearest_height_mm)
                continue  # another frame from here
            assert reading is not None
            assert at is not None
            moved += 1
            self.bus.publish(LogLine(job_id=self.job_id, level="info", message=(
                f"{step_id}: a pair {math.hypot(*reading.offset_mm):.2f} mm off {why}: "
                f"moving {math.dist((at.x_mm, at.y_mm), (step.x_mm, step.y_mm)):.2f} mm "
                f"towards it to look again ({moved} of {moves})"
            )))  # fmt: skip
            at = step
            self.motion.move(at)
        if not seen:  # only pairs too near in view: not a look it does not know
            raise ServoError(f"{step_id}: {m.error}", m.nearest_height_mm)
        q = m.quality
        parts = "" if q is None else ", ".join(f"{k} {v:g}" for k, v in q.parts().items())
        views = f" from {moved + 1} views" if moved else ""
        raise UnknownLookError(
            f"{step_id}: {UNKNOWN_LOOK} (no confident reading of the knob pair in "
            f"{frames} frames{views}: best confidence {best:.2f}, below "
            f"{threshold:g}; last: {parts})"
        )

    def _cautious(self, at: Pose, origin: Pose, offset_mm: tuple[float, float]) -> Pose | None:
        """Where a cautious move on a refused reading (``offset_mm`` seen from ``at``) takes
        the tool: ``cautious_fraction`` of the way, at most ``cautious_step_mm``, cut short
        at ``max_step_mm`` from ``origin``; None when the reading is beyond ``max_step_mm``
        (not the target the program means) or the move would be too short to matter."""
        cfg = self.config
        dist = math.hypot(*offset_mm)
        if dist > cfg.max_step_mm or dist <= cfg.threshold_mm:
            return None
        dx, dy = image_to_robot(offset_mm, at.yaw_deg)
        scale = min(cfg.cautious_fraction, cfg.cautious_step_mm / dist)
        x, y = at.x_mm + scale * dx, at.y_mm + scale * dy
        ox, oy = x - origin.x_mm, y - origin.y_mm
        ax, ay = at.x_mm - origin.x_mm, at.y_mm - origin.y_mm
        if math.hypot(ax, ay) >= cfg.max_step_mm:  # the budget is spent
            return None
        if math.hypot(ox, oy) > cfg.max_step_mm:  # cut short on the budget's circle
            sx, sy = x - at.x_mm, y - at.y_mm
            # |a + t s| = max_step: the root in [0, 1]
            a2, b, c = sx * sx + sy * sy, ax * sx + ay * sy, ax * ax + ay * ay
            t = (-b + math.sqrt(max(0.0, b * b - a2 * (c - cfg.max_step_mm**2)))) / a2
            x, y = at.x_mm + t * sx, at.y_mm + t * sy
        if math.dist((x, y), (at.x_mm, at.y_mm)) < cfg.threshold_mm:
            return None
        return at.model_copy(update={"x_mm": x, "y_mm": y})

    def converged_at(self, step_id: str, start: Pose, first: Look, *, turn: bool = True
                     ) -> ServoResult | None:  # fmt: skip
        """The servo's result from ``start`` if its first iteration converges on ``first``
        (a look taken there at rest, read confidently within the thresholds: ``run`` would
        stop there without moving), its ``ServoIteration`` published; None when ``run``
        would move (or look again)."""
        cfg, target = self.config, first.target
        if target is None or not self._confident(first):
            return None
        ou, ov = target.offset_mm
        dist, yaw = math.hypot(ou, ov), (target.yaw_deg or 0.0) if turn else 0.0
        if dist > cfg.threshold_mm or abs(yaw) > cfg.yaw_threshold_deg:
            return None
        yaw_knobs = len(target.neighbours) if isinstance(target, KnobPose) else None
        self.bus.publish(ServoIteration(
            job_id=self.job_id, step_id=step_id, iteration=1, x_mm=ou, y_mm=ov, yaw_deg=yaw,
            frame_t_ns=first.frame.t_ns,
        ))  # fmt: skip
        return ServoResult(start, 1, True, first, dist, yaw, yaw_knobs)

    def run(
        self,
        step_id: str,
        start: Pose,
        *,
        knobs: int = 2,
        turn: bool = True,
        spacing: int = 1,
        first: Look | None = None,
    ) -> ServoResult:
        """Servo from ``start`` on a pair (``knobs`` 2) or a single knob (1); ``ServoError``
        if it is not in view at some iteration, or no reading of it is confident. ``turn``
        False: position only, the yaw is measured and recorded but the tool is not turned
        (a 1x1 sits at any yaw). ``spacing``: a pair's knobs are that many studs apart.
        ``first``: a look already taken at ``start`` since the arm came to rest there (the
        place's check of its release, measured for this servo: the same knobs), used as
        the first iteration's when it read its target confidently."""
        pose = start
        cfg = self.config
        yaw_knobs: int | None = None
        last_yaw: tuple[float, float] | None = None  # (the tool's yaw, the reading there)
        for i in range(1, cfg.max_iterations + 1):
            self.motion.move(pose)
            if i == 1 and first is not None and self._confident(first):
                look = first
            else:
                look, at = self.accepted_look(step_id, pose, start, knobs=knobs, spacing=spacing)
                pose = at or pose  # where a cautious move left the tool
            target = look.target
            assert target is not None
            ou, ov = target.offset_mm
            dist, yaw = math.hypot(ou, ov), (target.yaw_deg or 0.0) if turn else 0.0
            if isinstance(target, KnobPose):
                yaw_knobs = len(target.neighbours)
            self.bus.publish(ServoIteration(
                job_id=self.job_id, step_id=step_id, iteration=i, x_mm=ou, y_mm=ov, yaw_deg=yaw,
                frame_t_ns=look.frame.t_ns,
            ))  # fmt: skip
            if dist <= cfg.threshold_mm and abs(yaw) <= cfg.yaw_threshold_deg:
                return ServoResult(pose, i, True, look, dist, yaw, yaw_knobs)
            if dist > cfg.max_step_mm:
                raise ServoError(
                    f"{step_id}: the {'knob pair' if knobs == 2 else 'knob'} is {dist:.2f} mm "
                    f"off, more than "
                    f"{cfg.max_step_mm:g} mm: not the pair the program means"
                )
            dx, dy = image_to_robot((ou, ov), pose.yaw_deg)
            # only readings over the pair are bracketed: one off to the side carries a yaw
            # bias of its own, and bracketing with it moved the places (0.04 -> 0.08 mm)
            centred = dist <= cfg.threshold_mm
            next_yaw = bracketed_yaw(last_yaw if centred else None, (pose.yaw_deg, yaw))
            last_yaw = (pose.yaw_deg, yaw) if centred else None
            pose = pose.model_copy(update={
                "x_mm": pose.x_mm + dx, "y_mm": pose.y_mm + dy, "yaw_deg": next_yaw,
            })  # fmt: skip
        return ServoResult(pose, cfg.max_iterations, False, look, dist, yaw, yaw_knobs)
