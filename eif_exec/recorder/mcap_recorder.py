"""The job recorder: one MCAP file per job, which Foxglove opens and renders as is.

``McapRecorder`` subscribes to the job's events, turns each into its messages (built by
``eif_exec.recorder.foxglove``) and writes them: channels, chunks, flushes, metadata and
the program attachment.

Encoding: JSON messages with ``jsonschema`` schemas, written with the pure-Python ``mcap``
package, rather than the official ``foxglove-sdk`` (protobuf):

* weight: ``mcap`` is a small pure-Python wheel (its ``zstandard``/``lz4`` are already
  installed); ``foxglove-sdk`` is a 54 MB compiled Rust extension with a WebSocket server,
  data-platform clients and more that the executive does not use.
* durability: the recorder decides itself when a chunk ends (size, age, and at every step
  boundary, defect, fault and job state change) and flushes the file right after it, through
  ``mcap.writer.Writer.flush``; with the SDK's writer the chunking and flushing happen inside
  the Rust extension, out of our hands. That control is what makes a SIGKILLed job's file
  readable up to its last chunk (see below).
* size: base64 makes a JPEG 33 % larger in the JSON, but the chunk's zstd compression
  entropy-codes the 64-symbol alphabet back to within 1 % of the JPEG's size (measured by
  ``benchmarks/bench_recorder.py``), so the file is as small as protobuf's would be, for
  ~0.2 ms of compression per frame.
* testability: every message is plain JSON and is validated against its schema with
  ``jsonschema`` in the tests; protobuf would need a descriptor pool to decode first.

Channels (``docs/recording.md`` has the details), log times are the events' ``t_ns``:

=====================  ============================  =========================================
topic                  schema                        what
=====================  ============================  =========================================
/eif/camera            foxglove.CompressedImage      each ``FrameEvent``'s JPEG (eif_camera)
/eif/camera_info       foxglove.CameraCalibration    the camera's intrinsics (eif_camera), at
                                                     the start and with every frame
/eif/annotations       foxglove.ImageAnnotations     knobs, pair midpoint, tool centre,
                                                     reflection, error, at the frame's time
/eif/scene             foxglove.SceneUpdate          the plate and the bricks (board frame),
                                                     coloured by state
/eif/tf                foxglove.FrameTransform       robot_base -> board, stock, eif_tool;
                                                     eif_tool -> eif_camera
/eif/log               foxglove.Log                  log lines, job states, steps, defects,
                                                     device faults
/eif/step              eif.StepEvent                 StepStarted / StepFinished JSON
/eif/servo             eif.ServoIteration            servo iterations (plot x_mm, y_mm)
/eif/defect            eif.DefectFound               defects
/eif/defect/frame      foxglove.CompressedImage      the frame that showed a defect
/eif/calibration       eif.CalibrationUpdated        each plate's estimated pose error as
                                                     the peeks measure it (plot dx_mm, ...)
/eif/events            eif.Event                     every job event, in ``seq`` order
=====================  ============================  =========================================

Metadata record ``job``: plan, mode, versions (eif-exec, Python, mcap) and the caller's
``metadata`` (dict values as JSON text). Attachment ``program.json``: the compiled program.

Durability: messages go into a chunk in memory; the chunk is written (zstd, with its CRC
and message indexes) and the file flushed to the OS when it reaches ``chunk_size`` bytes,
when its first message is ``max_chunk_age_s`` old (checked at the next message), and at
every step end, defect, device fault and job state change. A SIGKILL therefore loses at
most the chunk in progress; the bytes on disk are always a valid MCAP prefix that
``eif_exec.recorder.read.read_partial`` reads up to the last whole chunk. ``close()``
writes the summary and footer, after which the normal (seeking, CRC-checked) reader works.
Flushing hands the data to the OS, which survives the process's death; ``fsync=True``
also syncs it to the disk (power loss), at a few ms per chunk.
"""

from __future__ import annotations

import json
import logging
import os
import platform
import sys
import threading
import time
from collections.abc import Callable
from importlib import metadata as importlib_metadata
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO, Literal

from mcap.writer import CompressionType, Writer

from eif_exec import __version__
from eif_exec.events import (
    CalibrationUpdated,
    DefectFound,
    DeviceFaulted,
    Event,
    FrameEvent,
    JobStateChanged,
    LogLine,
    ServoIteration,
    StepFinished,
    StepStarted,
)
from eif_exec.program import Program, RobotPose, Step, program_json
from eif_exec.recorder import schemas
from eif_exec.recorder.foxglove import (
    CAMERA_FRAME,
    TOOL_FRAME,
    BrickState,
    SceneBrick,
    camera_calibration,
    compressed_image,
    dumps,
    image_annotations,
    log_message,
    pose_transform,
    scene_update,
    static_transforms,
)
from eif_exec.recorder.read import Recording
from perception.camera import CameraConfig

log = logging.getLogger(__name__)

RECORDING_FORMAT = "2"
"""Bumped when channels or schemas change incompatibly (metadata ``recording_format``)."""

TOPIC_SCHEMAS: dict[str, str] = {
    "/eif/camera": "foxglove.CompressedImage",
    "/eif/camera_info": "foxglove.CameraCalibration",
    "/eif/annotations": "foxglove.ImageAnnotations",
    "/eif/scene": "foxglove.SceneUpdate",
    "/eif/tf": "foxglove.FrameTransform",
    "/eif/log": "foxglove.Log",
    "/eif/step": "eif.StepEvent",
    "/eif/servo": "eif.ServoIteration",
    "/eif/defect": "eif.DefectFound",
    "/eif/defect/frame": "foxglove.CompressedImage",
    "/eif/calibration": "eif.CalibrationUpdated",
    "/eif/events": "eif.Event",
}
"""Every channel of a recording and its schema name (all JSON)."""

_COPIED_TOPICS = frozenset(
    ("/eif/camera", "/eif/camera_info", "/eif/annotations", "/eif/defect/frame", "/eif/tf")
)
"""What ``carry_over`` copies as recorded (the rest is rebuilt from the events)."""

_LOG_LEVELS = {"debug": 1, "info": 2, "warning": 3, "error": 4}
_JOB_STATE_LEVELS = {"failed": 4, "interrupted": 3, "cancelled": 3}


def _version(dist: str) -> str:
    try:
        return importlib_metadata.version(dist)
    except importlib_metadata.PackageNotFoundError:
        return "unknown"


class McapRecorder:
    """Records one job to an MCAP file; an ``EventBus`` subscriber and a context manager.

    ``path`` is created (truncated if it exists) and written from the start, so while the
    job runs the file on disk is a readable prefix (``read.read_partial``); ``close()`` (or
    leaving the ``with`` block) completes it. ``program`` gives the scene (bricks, plate,
    frames) and the tool poses of the steps; ``metadata`` goes into the ``job`` metadata
    record (string values as they are, dict values as JSON), over the recorder's own keys
    (plan, mode, versions). ``camera`` is the cell's camera config (``Cell.perception.config``):
    its intrinsics go on ``/eif/camera_info`` at the start and with every frame, so that
    Foxglove can project the frames and draw the camera in 3D; None (a recording of events
    without a known camera) leaves that channel empty.

    ``job_id`` filters the bus: events of other jobs are ignored; when None, the job of the
    first event is recorded. Calls are serialised by one lock, so any thread may publish.
    After ``close()`` events are ignored. A write error (``OSError``, e.g. disk full) is
    raised from the call that hit it, which the bus logs; the recorder then stops recording
    (``error`` says why) rather than raise on every later event.

    ``chunk_size`` (bytes, uncompressed) and ``max_chunk_age_s`` bound what a SIGKILL can
    lose; ``compression`` is "zstd" (default; wins back base64's 33 %), "lz4" or "none".
    ``full_scene_max_bricks``: up to this many bricks every scene update carries the whole
    scene (so that Foxglove shows the right scene after a seek); above it only the changed
    brick (the full scene is still written at the start and at ``close()``). ``clock``
    (ns since the epoch) stamps what is written before the first event: the metadata's
    ``started_ns``, the first scene and transforms. ``OSError`` when ``path`` cannot be
    created.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        program: Program,
        metadata: dict[str, str | dict[str, Any]] | None = None,
        *,
        camera: CameraConfig | None = None,
        job_id: str | None = None,
        chunk_size: int = 256 * 1024,
        max_chunk_age_s: float = 1.0,
        compression: Literal["zstd", "lz4", "none"] = "zstd",
        fsync: bool = False,
        attach_program: bool = True,
        full_scene_max_bricks: int = 256,
        clock: Callable[[], int] = time.time_ns,
    ) -> None:
        if chunk_size <= 0:
            raise ValueError(f"chunk_size must be positive, not {chunk_size}")
        self.path = Path(path)
        self.program = program
        self.camera = camera
        self.job_id = job_id
        self.error: str | None = None
        self.message_count = 0
        self._chunk_size = chunk_size
        self._max_age_ns = int(max_chunk_age_s * 1e9)
        self._fsync = fsync
        self._full_scene_max = full_scene_max_bricks
        self._lock = threading.Lock()
        self._closed = False
        self._pending = 0
        self._pending_since = 0
        self._last_t_ns = 0
        self._steps: dict[str, Step] = {s.id: s for s in program.steps}
        initial: BrickState = "placed" if program.mode == "disassemble" else "pending"
        self._bricks: dict[str, SceneBrick] = {}
        for s in program.steps:
            if s.brick not in self._bricks:
                self._bricks[s.brick] = SceneBrick(s.brick, s.brick_type, s.at, s.rot, initial)
        self._file: BinaryIO = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        try:
            self._writer = Writer(
                self._file,
                chunk_size=sys.maxsize,  # chunks are ended here, in _maybe_flush
                compression={
                    "zstd": CompressionType.ZSTD,
                    "lz4": CompressionType.LZ4,
                    "none": CompressionType.NONE,
                }[compression],
                enable_data_crcs=True,
            )
            self._writer.start(profile="", library=f"eif-exec {__version__} (mcap-python)")
            self._channels = self._register_channels()
            t0 = clock()
            self._writer.add_metadata("job", self._job_metadata(metadata or {}, t0))
            if attach_program:
                self._writer.add_attachment(
                    create_time=t0,
                    log_time=t0,
                    name="program.json",
                    media_type="application/json",
                    data=program_json(program).encode(),
                )
            self._write_static_tf(t0)
            self._write_calibration(t0)
            self._write_scene(t0, None)
            self._flush()
        except BaseException:
            self._file.close()
            raise

    # --- public API ----------------------------------------------------------------------

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def __call__(self, event: Event | FrameEvent) -> None:
        """Record one event (the ``EventBus`` subscriber interface)."""
        with self._lock:
            if self._closed or self.error is not None:
                return
            if self.job_id is None:
                self.job_id = event.job_id
            elif event.job_id != self.job_id:
                return
            try:
                self._record(event)
            except OSError as exc:
                self.error = f"{type(exc).__name__}: {exc}"
                log.error("recording %s stopped: %s", self.path, self.error)
                raise

    def carry_over(self, earlier: Recording) -> None:
        """Continue a job's recording after an interruption: what ``earlier`` (the killed
        run's file, read with ``read_any``) holds, then this run's events.

        Camera frames, their calibration and annotations and the transforms are copied as
        recorded; the job events are recorded again (which rebuilds the step, servo, defect,
        log and scene messages, and the bricks' states). So the job stays one file.
        """
        with self._lock:
            if self._closed or self.error is not None:
                return
            for m in earlier.messages:
                if m.topic in _COPIED_TOPICS and m.topic in self._channels:
                    self._write(m.topic, m.log_time_ns, m.data, m.sequence)
            for event in earlier.events():
                if self.job_id is None or event.job_id == self.job_id:
                    self._record(event)
            self._flush()

    def flush(self) -> None:
        """End the chunk in progress and flush the file (no-op when closed)."""
        with self._lock:
            if not self._closed and self.error is None:
                self._flush()

    def close(self) -> None:
        """Write the final scene, the summary and the footer, and close the file.
        Idempotent; after a write error it only closes the file."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                if self.error is None:
                    t = max(self._last_t_ns, 0)
                    self._write_scene(t, None)
                    self._writer.finish()  # type: ignore[no-untyped-call]
                    self._file.flush()
                    if self._fsync:
                        os.fsync(self._file.fileno())
            finally:
                self._file.close()

    # --- setup ---------------------------------------------------------------------------

    def _register_channels(self) -> dict[str, int]:
        schema_ids: dict[str, int] = {}
        channels: dict[str, int] = {}
        for topic, name in TOPIC_SCHEMAS.items():
            if name not in schema_ids:
                schema_ids[name] = self._writer.register_schema(
                    name=name, encoding=schemas.SCHEMA_ENCODING, data=schemas.schema_bytes(name)
                )
            channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding=schemas.MESSAGE_ENCODING, schema_id=schema_ids[name]
            )
        return channels

    def _job_metadata(self, extra: dict[str, str | dict[str, Any]], t0: int) -> dict[str, str]:
        p = self.program
        data: dict[str, str] = {
            "plan": p.plan,
            "mode": p.mode,
            "order": p.order,
            "bricks": str(p.bricks),
            "steps": str(len(p.steps)),
            "board_studs": f"{p.board_studs[0]}x{p.board_studs[1]}",
            "program_version": str(p.version),
            "eif_exec_version": __version__,
            "python_version": platform.python_version(),
            "mcap_version": _version("mcap"),
            "recording_format": RECORDING_FORMAT,
            "started_ns": str(t0),
        }
        if self.job_id is not None:
            data["job_id"] = self.job_id
        for key, value in extra.items():
            data[key] = value if isinstance(value, str) else json.dumps(value, sort_keys=True)
        return data

    # --- writing -------------------------------------------------------------------------

    def _write(self, topic: str, t_ns: int, data: bytes, sequence: int = 0) -> None:
        if self._pending == 0:
            self._pending_since = t_ns
        self._writer.add_message(
            channel_id=self._channels[topic],
            log_time=t_ns,
            publish_time=t_ns,
            data=data,
            sequence=sequence,
        )
        self._last_t_ns = max(self._last_t_ns, t_ns)
        self.message_count += 1
        self._pending += len(data) + 31  # + the message record's header

    def _maybe_flush(self, t_ns: int) -> None:
        """End the chunk when it is full or old (after an event's messages, which thus
        stay in one chunk)."""
        if self._pending >= self._chunk_size or t_ns - self._pending_since >= self._max_age_ns:
            self._flush()

    def _flush(self) -> None:
        self._writer.flush()  # type: ignore[no-untyped-call]  # ends the chunk, writes its indexes, flushes the stream
        if self._fsync:
            os.fsync(self._file.fileno())
        self._pending = 0

    def _record(self, event: Event | FrameEvent) -> None:
        if isinstance(event, FrameEvent):
            self._write(
                "/eif/camera", event.t_ns, compressed_image(event.t_ns, event.jpeg, CAMERA_FRAME)
            )
            self._write_calibration(event.t_ns)
            annotations = image_annotations(event.t_ns, event.measurement)
            self._write("/eif/annotations", event.t_ns, dumps(annotations))
            self._maybe_flush(event.t_ns)
            return
        t = event.t_ns
        body = event.model_dump_json(exclude_none=True).encode()
        self._write("/eif/events", t, body, event.seq)
        boundary = True
        if isinstance(event, StepStarted):
            self._write("/eif/step", t, body, event.seq)
            step = self._steps.get(event.step_id)
            if step is not None:
                self._write_tool_tf(t, step.target.robot)
            self._log(t, 1, "step", f"{event.step_id}: started ({event.step_kind})")
            boundary = False
        elif isinstance(event, StepFinished):
            self._write("/eif/step", t, body, event.seq)
            self._on_step_finished(event)
            outcome = "ok" if event.ok else f"failed: {event.error or 'no reason given'}"
            self._log(
                t,
                2 if event.ok else 3,
                "step",
                f"{event.step_id}: {outcome} ({event.iterations} iterations, "
                f"{event.duration_s:.2f} s)",
            )
        elif isinstance(event, ServoIteration):
            self._write("/eif/servo", t, body, event.seq)
            boundary = False
        elif isinstance(event, CalibrationUpdated):
            self._write("/eif/calibration", t, body, event.seq)
            boundary = False
        elif isinstance(event, DefectFound):
            self._write("/eif/defect", t, body, event.seq)
            if event.frame_jpeg:
                self._write(
                    "/eif/defect/frame",
                    t,
                    compressed_image(t, event.frame_jpeg, CAMERA_FRAME),
                    event.seq,
                )
            self._log(
                t,
                3,
                "defect",
                f"{event.defect_kind} defect on {event.brick} at {event.step_id} "
                f"({event.action}): {event.message}",
            )
            self._set_state(t, event.brick, "defective")
        elif isinstance(event, DeviceFaulted):
            where = f" at {event.step_id}" if event.step_id else ""
            self._log(t, 4, event.device, f"{event.error}{where}: {event.message}")
        elif isinstance(event, LogLine):
            self._log(t, _LOG_LEVELS.get(event.level, 0), "executor", event.message)
            boundary = False
        elif isinstance(event, JobStateChanged):
            text = f"job {event.state}"
            if event.previous is not None:
                text += f" (was {event.previous})"
            if event.reason:
                text += f": {event.reason}"
            self._log(t, _JOB_STATE_LEVELS.get(event.state, 2), "job", text)
        if boundary:
            self._flush()
        else:
            self._maybe_flush(t)

    def _log(self, t_ns: int, level: int, name: str, message: str) -> None:
        self._write("/eif/log", t_ns, dumps(log_message(t_ns, level, name, message)))

    # --- scene and frames ----------------------------------------------------------------

    def _on_step_finished(self, event: StepFinished) -> None:
        step = self._steps.get(event.step_id)
        on_board = step is not None and step.target.frame == "board"
        if (event.step_kind == "place" and on_board) or event.step_kind == "inspect":
            self._set_state(event.t_ns, event.brick, "placed" if event.ok else "defective")
        elif event.step_kind == "pick" and on_board and event.ok:
            self._set_state(event.t_ns, event.brick, "removed")  # disassembly

    def _set_state(self, t_ns: int, brick_id: str, state: BrickState) -> None:
        brick = self._bricks.get(brick_id)
        if brick is None or brick.state == state:
            return
        brick.state = state
        self._write_static_tf(t_ns)
        self._write_scene(t_ns, brick)

    def _write_scene(self, t_ns: int, changed: SceneBrick | None) -> None:
        if changed is not None and len(self._bricks) > self._full_scene_max:
            update = scene_update(t_ns, [changed], None)
        else:
            update = scene_update(t_ns, self._bricks.values(), self.program.board_studs)
        self._write("/eif/scene", t_ns, dumps(update))

    def _write_static_tf(self, t_ns: int) -> None:
        for msg in static_transforms(t_ns, self.program.board_pose, self.program.stock_pose):
            self._write("/eif/tf", t_ns, dumps(msg))

    def _write_calibration(self, t_ns: int) -> None:
        # with every frame rather than once: the panels use the latest calibration before
        # the image they show, which after a seek, in a partial file or in a carried-over
        # recording is then always there; zstd makes the repeats nearly free
        if self.camera is not None:
            msg = camera_calibration(t_ns, self.camera, CAMERA_FRAME)
            self._write("/eif/camera_info", t_ns, dumps(msg))

    def _write_tool_tf(self, t_ns: int, target: RobotPose) -> None:
        self._write("/eif/tf", t_ns, dumps(pose_transform(t_ns, TOOL_FRAME, target)))
