"""The MCAP job recorder: channels, schemas, messages, scene states, metadata.

Helpers here (``synthetic_job``, ``record_job``, ``jpeg``) are shared with the durability
tests.
"""

from __future__ import annotations

import base64
import itertools
import json
import math
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import jsonschema
import numpy as np
import pytest

from eif_exec.core.geometry import BRICK_HEIGHT_MM, STUD_PITCH_MM
from eif_exec.events import (
    CalibrationUpdated,
    DefectFound,
    DeviceFaulted,
    Event,
    EventBus,
    FrameEvent,
    JobStateChanged,
    LogLine,
    Offset,
    ServoIteration,
    StepFinished,
    StepStarted,
)
from eif_exec.executor.motion import image_to_robot
from eif_exec.program import Program
from eif_exec.recorder import (
    TOPIC_SCHEMAS,
    McapRecorder,
    Recording,
    read_partial,
    read_recording,
)
from eif_exec.recorder.foxglove import STATE_COLORS, quaternion_rpy
from eif_exec.recorder.schemas import SCHEMAS
from perception.camera import CameraConfig
from perception.report import MeasurementReport
from tests.conftest import PLANS, compile_text
from tests.eif_exec.recorder.foxglove_check import check_recording

JOB = "job-1"
T0 = 1_750_000_000_000_000_000
GREY, GREEN, RED = (STATE_COLORS[s] for s in ("pending", "placed", "defective"))
CAMERA = CameraConfig.model_validate(
    {"intrinsics": {"width": 64, "height": 48, "fx": 83.0, "fy": 84.0, "cx": 31.5, "cy": 24.5}}
)
"""The camera of the synthetic job's 64x48 frames."""


def tower() -> Program:
    return compile_text((PLANS / "tower.yaml").read_text(encoding="utf-8"), "tower.yaml")


def jpeg(i: int, size: tuple[int, int] = (64, 48)) -> bytes:
    """A small synthetic frame, different for every ``i``: two bright knobs on grey."""
    w, h = size
    img = np.full((h, w, 3), 90, np.uint8)
    cv2.circle(img, (w // 3 + i % 7, h // 2), h // 6, (230, 230, 230), -1)
    cv2.circle(img, (2 * w // 3 + i % 7, h // 2), h // 6, (230, 230, 230), -1)
    cv2.putText(img, str(i), (2, h - 4), cv2.FONT_HERSHEY_PLAIN, 0.8, (0, 0, 255))
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])
    assert ok
    return bytes(buf)


def measurement(i: int) -> MeasurementReport:
    """The report of a frame with a knob pair, with the tool centre."""
    return MeasurementReport.model_validate(
        {
            "image": f"frame{i}",
            "knobs": [{"u": 21.0 + i, "v": 24.0, "r": 8.0}, {"u": 42.0 + i, "v": 24.0, "r": 8.1}],
            "pair_midpoint": [31.5 + i, 24.0],
            "yaw_deg": 0.5,
            "offset_mm": [0.01 * i, -0.02],
            "reflection": [30.0, 20.0],
            "tilt_deg": [0.1, 0.2],
            "timings_ms": {"segment": 1.0},
            "error": None,
            "reference_px": [32.0, 24.0],
            "reflection_reference_px": [31.0, 21.0],
        }
    )


DEFECT_BRICK = "b3"


def synthetic_job(program: Program, frames_per_servo: int = 2) -> Iterator[Event | FrameEvent]:
    """A whole job's events in order (unnumbered; an ``EventBus`` numbers them): every step
    started and finished, servo loops with frames on peek/place/inspect, a calibration
    estimate after each peek, a loose defect at
    ``DEFECT_BRICK``'s inspection, a device fault and log lines, running -> completed."""
    t = T0
    n = 0

    def tick() -> int:
        nonlocal t
        t += 1_000_000
        return t

    yield JobStateChanged(job_id=JOB, t_ns=tick(), state="running", previous="queued")
    yield LogLine(job_id=JOB, t_ns=tick(), level="debug", message="homing done")
    for cursor, step in enumerate(program.steps, start=1):
        yield StepStarted(
            job_id=JOB,
            t_ns=tick(),
            step_id=step.id,
            index=step.index,
            step_kind=step.kind,
            brick=step.brick,
        )
        if step.kind != "pick":
            for it in range(frames_per_servo):
                ft = tick()
                n += 1
                yield FrameEvent(
                    job_id=JOB,
                    step_id=step.id,
                    t_ns=ft,
                    jpeg=jpeg(n),
                    width=64,
                    height=48,
                    measurement=measurement(n),
                )
                yield ServoIteration(
                    job_id=JOB,
                    t_ns=tick(),
                    step_id=step.id,
                    iteration=it,
                    x_mm=0.1 / (it + 1),
                    y_mm=-0.05,
                    yaw_deg=0.2,
                    frame_t_ns=ft,
                )
        defect = step.kind == "inspect" and step.brick == DEFECT_BRICK
        if defect:
            yield DefectFound(
                job_id=JOB,
                t_ns=tick(),
                defect_id="d1",
                defect_kind="loose",
                brick=step.brick,
                step_id=step.id,
                values={"tilt_deg": 2.5},
                action="continue",
                message="tilted 2.5 deg",
                frame_jpeg=jpeg(999),
            )
            yield DeviceFaulted(
                job_id=JOB,
                t_ns=tick(),
                device="tool",
                error="ModbusTimeout",
                message="no reply in 0.2 s",
                step_id=step.id,
            )
        yield StepFinished(
            job_id=JOB,
            t_ns=tick(),
            step_id=step.id,
            index=step.index,
            step_kind=step.kind,
            brick=step.brick,
            ok=not defect,
            iterations=0 if step.kind == "pick" else frames_per_servo,
            duration_s=1.5,
            offset=Offset(x_mm=0.1) if step.kind == "peek" else None,
            site=step.site if step.kind == "peek" else None,
            measured={"tilt_deg": 2.5} if defect else {},
            error="loose" if defect else None,
            cursor=cursor,
        )
        if step.kind == "peek":
            yield CalibrationUpdated(
                job_id=JOB, t_ns=tick(), plate="board", step_id=step.id, verdict="accepted",
                dx_mm=0.1, dy_mm=0.0, yaw_deg=0.01, sd_x_mm=0.02, sd_y_mm=0.02,
                sd_yaw_deg=0.3, dz_mm=-0.1, peeks=cursor,
            )  # fmt: skip
    yield LogLine(job_id=JOB, t_ns=tick(), level="warning", message="done, one defect")
    yield JobStateChanged(job_id=JOB, t_ns=tick(), state="completed", previous="running")


def record_job(path: Path, program: Program, **kwargs: Any) -> list[Event | FrameEvent]:
    """Record ``synthetic_job`` through an ``EventBus`` (with ``CAMERA`` unless ``camera``
    is given); returns the numbered events."""
    kwargs.setdefault("camera", CAMERA)
    bus = EventBus()
    published: list[Event | FrameEvent] = []
    with McapRecorder(path, program, {"cell": "sim", "options": {"speed": 0.5}}, **kwargs) as rec:
        unsubscribe = bus.subscribe(rec)
        for event in synthetic_job(program):
            published.append(bus.publish(event))
        unsubscribe()
    return published


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Event | FrameEvent]]:
    path = tmp_path_factory.mktemp("rec") / "job.mcap"
    return path, record_job(path, tower())


@pytest.fixture(scope="module")
def recording(recorded: tuple[Path, list[Event | FrameEvent]]) -> Recording:
    return read_recording(recorded[0], verify_data_crc=True)


def test_every_channel_is_present_with_its_jsonschema(recording: Recording) -> None:
    assert recording.complete
    assert recording.channels == {t: ("json", s) for t, s in TOPIC_SCHEMAS.items()}
    for name in TOPIC_SCHEMAS.values():
        encoding, data = recording.schemas[name]
        assert encoding == "jsonschema"
        assert json.loads(data) == SCHEMAS[name]
    topics = {m.topic for m in recording.messages}
    assert topics == set(TOPIC_SCHEMAS)


def test_every_message_validates_against_the_schema_in_the_file(recording: Recording) -> None:
    validators = {
        name: jsonschema.Draft202012Validator(json.loads(data))
        for name, (_, data) in recording.schemas.items()
    }
    for name, validator in validators.items():
        validator.check_schema(validator.schema)
        assert json.loads(recording.schemas[name][1])["title"] == name
    for m in recording.messages:
        assert m.schema == TOPIC_SCHEMAS[m.topic]
        validators[m.schema].validate(m.json())


def test_every_foxglove_message_validates_against_foxglove_own_schemas(
    recording: Recording,
) -> None:
    checked = check_recording(recording)
    foxglove_topics = {t for t, s in TOPIC_SCHEMAS.items() if s.startswith("foxglove.")}
    assert set(checked) == foxglove_topics
    assert checked["/eif/annotations"] == checked["/eif/camera"] > 0
    texts = [t for m in recording.topic("/eif/annotations") for t in m.json()["texts"]]
    assert len(texts) == checked["/eif/annotations"]  # the offset line of every frame
    assert all(t["text"].startswith("dx ") for t in texts)


def test_the_camera_calibration_comes_with_every_frame_on_its_frame(
    recording: Recording,
) -> None:
    images = recording.topic("/eif/camera")
    calibrations = recording.topic("/eif/camera_info")
    assert len(calibrations) == len(images) + 1  # one at the start, then one per frame
    assert [c.log_time_ns for c in calibrations[1:]] == [i.log_time_ns for i in images]
    intr = CAMERA.intrinsics
    for c, image in zip(calibrations[1:], images, strict=True):
        msg = c.json()
        assert msg["frame_id"] == image.json()["frame_id"] == "eif_camera"
        assert msg["timestamp"] == image.json()["timestamp"]
        assert (msg["width"], msg["height"]) == (intr.width, intr.height) == (64, 48)
        assert msg["distortion_model"] == "plumb_bob"
        assert msg["D"] == [0.0] * 5
        assert msg["K"] == [83.0, 0.0, 31.5, 0.0, 84.0, 24.5, 0.0, 0.0, 1.0]
        assert msg["P"] == [83.0, 0.0, 31.5, 0.0, 0.0, 84.0, 24.5, 0.0, 0.0, 0.0, 1.0, 0.0]


def _rotation(q: dict[str, float]) -> np.ndarray:
    x, y, z, w = q["x"], q["y"], q["z"], q["w"]
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def test_the_recorded_frames_project_robot_points_as_the_executor_reads_images(
    recording: Recording,
) -> None:
    """Foxglove's projection (tf robot_base -> eif_tool -> eif_camera, then P) puts a point
    where the executor's reading of an image offset (``image_to_robot``) says it is."""
    tfs = [m.json() for m in recording.topic("/eif/tf")]
    camera_tf = next(t for t in tfs if t["child_frame_id"] == "eif_camera")
    tool_tfs = [t for t in tfs if t["child_frame_id"] == "eif_tool"]
    p = np.array(recording.topic("/eif/camera_info")[0].json()["P"]).reshape(3, 4)
    r_cam = _rotation(camera_tf["rotation"])
    assert tool_tfs
    depth_m = 0.025  # a point this far below the camera (on the tool axis at the TCP)
    for tool in tool_tfs[:8]:
        r_tool = _rotation(tool["rotation"])
        tcp = np.array([tool["translation"][a] for a in "xyz"])
        yaw = math.degrees(math.atan2(r_tool[1, 0], r_tool[0, 0]))
        for offset_mm in [(1.0, 0.0), (0.0, 1.0), (0.7, -0.4)]:
            dx, dy = image_to_robot(offset_mm, yaw)
            point = tcp + np.array([dx / 1e3, dy / 1e3, -depth_m])
            in_camera = r_cam.T @ (r_tool.T @ (point - tcp))
            u, v, w = p @ np.append(in_camera, 1.0)
            expected = [
                p[0, 2] + p[0, 0] * offset_mm[0] / 1e3 / depth_m,
                p[1, 2] + p[1, 1] * offset_mm[1] / 1e3 / depth_m,
            ]
            assert [u / w, v / w] == pytest.approx(expected, abs=1e-6)


def test_camera_frames_round_trip_with_annotations_at_the_same_time(
    recorded: tuple[Path, list[Event | FrameEvent]], recording: Recording
) -> None:
    frames = [e for e in recorded[1] if isinstance(e, FrameEvent)]
    images = recording.topic("/eif/camera")
    annotations = recording.topic("/eif/annotations")
    assert len(images) == len(annotations) == len(frames) > 0
    for frame, image, ann in zip(frames, images, annotations, strict=True):
        msg = image.json()
        assert base64.b64decode(msg["data"], validate=True) == frame.jpeg
        assert msg["format"] == "jpeg"
        assert msg["frame_id"] == "eif_camera"
        stamp = {"sec": frame.t_ns // 10**9, "nsec": frame.t_ns % 10**9}
        assert msg["timestamp"] == stamp
        assert image.log_time_ns == ann.log_time_ns == frame.t_ns
        a = ann.json()
        assert frame.measurement is not None
        knobs = frame.measurement.knobs
        assert [(c["position"]["x"], c["position"]["y"], c["diameter"]) for c in a["circles"]][
            :2
        ] == [(k.u, k.v, 2 * k.r) for k in knobs]
        assert all(c["timestamp"] == stamp for c in a["circles"])
    decoded = cv2.imdecode(
        np.frombuffer(base64.b64decode(images[0].json()["data"]), np.uint8), cv2.IMREAD_COLOR
    )
    assert decoded is not None
    assert decoded.shape == (48, 64, 3)


def _scene_states(recording: Recording) -> list[dict[str, tuple[float, ...]]]:
    """Per scene update: entity id -> cube colour (r, g, b, a)."""
    out = []
    for m in recording.topic("/eif/scene"):
        msg = m.json()
        out.append({e["id"]: tuple(e["cubes"][0]["color"].values()) for e in msg["entities"]})
    return out


def test_scene_colours_follow_the_brick_states(recording: Recording) -> None:
    program = tower()
    bricks = sorted({s.brick for s in program.steps})
    states = _scene_states(recording)
    assert set(states[0]) == {"plate", *bricks}
    assert all(states[0][b] == GREY for b in bricks)
    # each brick: placed (green), then inspected ok (no change); b3's inspection: red
    assert len(states) == 1 + len(bricks) + 1 + 1  # start, placements, defect, close
    final = states[-1]
    assert final == states[-2]
    for b in bricks:
        assert final[b] == (RED if b == DEFECT_BRICK else GREEN)
    changes = []
    for before, after in itertools.pairwise(states[:-1]):
        (changed,) = [b for b in after if after[b] != before[b]]
        changes.append((changed, after[changed]))
    expected = []
    for step in program.steps:
        if step.kind == "place":
            expected.append((step.brick, GREEN))
        elif step.kind == "inspect" and step.brick == DEFECT_BRICK:
            expected.append((step.brick, RED))
    assert changes == expected


def test_scene_cubes_are_in_the_board_frame_in_metres(recording: Recording) -> None:
    program = tower()
    msg = recording.topic("/eif/scene")[0].json()
    by_id = {e["id"]: e for e in msg["entities"]}
    assert msg["deletions"] == []
    for step in program.steps:
        if step.kind != "place":
            continue
        e = by_id[step.brick]
        assert e["frame_id"] == "board"
        cube = e["cubes"][0]
        x, y, layer = step.at
        nx, ny = (2, 4) if step.rot == 0 else (4, 2)
        assert cube["pose"]["position"] == pytest.approx(
            {
                "x": (x + nx / 2) * STUD_PITCH_MM / 1e3,
                "y": (y + ny / 2) * STUD_PITCH_MM / 1e3,
                "z": (layer - 0.5) * BRICK_HEIGHT_MM / 1e3,
            }
        )
        assert cube["size"]["x"] == pytest.approx((nx * 8.0 - 0.2) / 1e3)
        assert cube["size"]["y"] == pytest.approx((ny * 8.0 - 0.2) / 1e3)
        assert cube["size"]["z"] == pytest.approx((9.6 - 0.2) / 1e3)
        assert {"key": "type", "value": "2x4"} in e["metadata"]
    plate = by_id["plate"]["cubes"][0]
    assert plate["size"]["x"] == pytest.approx(16 * 8.0 / 1e3)
    assert plate["pose"]["position"]["z"] < 0


def test_transforms_give_the_board_stock_and_tool_poses(recording: Recording) -> None:
    program = tower()
    tfs = [m.json() for m in recording.topic("/eif/tf")]
    first = {t["child_frame_id"]: t for t in tfs[:3]}
    assert first["board"]["parent_frame_id"] == "robot_base"
    assert first["stock"]["translation"] == pytest.approx(
        {"x": 0.0, "y": program.stock_pose.y_mm / 1e3, "z": 0.0}
    )
    assert first["eif_camera"]["parent_frame_id"] == "eif_tool"
    tools = [t for t in tfs if t["child_frame_id"] == "eif_tool"]
    assert len(tools) == len(program.steps)
    for t, step in zip(tools, program.steps, strict=True):
        r = step.target.robot
        assert t["translation"] == pytest.approx(
            {"x": r.x_mm / 1e3, "y": r.y_mm / 1e3, "z": r.z_mm / 1e3}
        )
        assert t["rotation"] == pytest.approx(quaternion_rpy(0, 0, r.yaw_deg))


def test_logs_map_levels_and_cover_states_faults_and_defects(recording: Recording) -> None:
    logs = [m.json() for m in recording.topic("/eif/log")]
    by_text = {entry["message"]: entry for entry in logs}
    assert by_text["homing done"]["level"] == 1
    assert by_text["done, one defect"]["level"] == 3
    assert by_text["job running (was queued)"]["level"] == 2
    assert by_text["job completed (was running)"]["level"] == 2
    fault = next(e for e in logs if e["name"] == "tool")
    assert fault["level"] == 4
    assert "ModbusTimeout" in fault["message"]
    defect = next(e for e in logs if e["name"] == "defect")
    assert defect["level"] == 3
    assert DEFECT_BRICK in defect["message"]


def test_events_round_trip_in_seq_order(
    recorded: tuple[Path, list[Event | FrameEvent]], recording: Recording
) -> None:
    published = [e for e in recorded[1] if not isinstance(e, FrameEvent)]
    events = recording.events()
    # DefectFound.frame_jpeg is not in the JSON (it is on /eif/defect/frame)
    assert events == [
        e.model_copy(update={"frame_jpeg": None}) if isinstance(e, DefectFound) else e
        for e in published
    ]
    assert [e.seq for e in events] == list(range(1, len(published) + 1))
    steps = [m.json() for m in recording.topic("/eif/step")]
    assert {s["kind"] for s in steps} == {"step_started", "step_finished"}
    assert all(m.sequence > 0 for m in recording.topic("/eif/step"))
    (defect,) = recording.topic("/eif/defect")
    assert defect.json()["defect_id"] == "d1"
    assert "frame_jpeg" not in defect.json()
    (frame,) = recording.topic("/eif/defect/frame")
    assert base64.b64decode(frame.json()["data"]) == jpeg(999)
    servo = recording.topic("/eif/servo")
    assert len(servo) == len([e for e in published if isinstance(e, ServoIteration)])


def test_job_metadata_and_program_attachment(recording: Recording) -> None:
    job = recording.metadata["job"]
    assert job["plan"] == "tower"
    assert job["mode"] == "assemble"
    assert job["cell"] == "sim"
    assert json.loads(job["options"]) == {"speed": 0.5}
    for key in ("eif_exec_version", "python_version", "mcap_version", "recording_format"):
        assert job[key]
    program = json.loads(recording.attachments["program.json"])
    assert program["plan"] == "tower"
    assert len(program["steps"]) == len(tower().steps)


def test_the_streaming_reader_agrees_with_the_seeking_reader(
    recorded: tuple[Path, list[Event | FrameEvent]], recording: Recording
) -> None:
    partial = read_partial(recorded[0])
    assert partial.complete
    assert partial.stopped is None
    assert partial.messages == recording.messages
    assert partial.metadata == recording.metadata
    assert partial.channels == recording.channels


def test_disassembly_bricks_start_placed_and_are_deleted_when_picked(tmp_path: Path) -> None:
    program = compile_text(
        (PLANS / "disassemble_tower.yaml").read_text(encoding="utf-8"), "disassemble.yaml"
    )
    path = tmp_path / "dis.mcap"
    with McapRecorder(path, program, {}) as rec:
        for i, step in enumerate(program.steps[:8]):  # two bricks: peek, peek-slot, pick, place
            common = {"job_id": JOB, "step_id": step.id, "index": i, "step_kind": step.kind}
            rec(StepStarted(t_ns=T0 + 2 * i, brick=step.brick, **common))
            rec(
                StepFinished(t_ns=T0 + 2 * i + 1, brick=step.brick, ok=True, cursor=i + 1, **common)
            )
    updates = [m.json() for m in read_recording(path).topic("/eif/scene")]
    assert all(e["cubes"][0]["color"]["g"] == GREEN[1] for e in updates[0]["entities"][1:])
    removed = [step.brick for step in program.steps[:8] if step.kind == "pick"]
    assert len(updates) == 1 + 2 + 1
    assert [d["id"] for d in updates[2]["deletions"]] == removed
    assert not {e["id"] for e in updates[-1]["entities"]} & set(removed)


def test_large_programs_publish_only_the_changed_brick(tmp_path: Path) -> None:
    program = tower()
    path = tmp_path / "big.mcap"
    with McapRecorder(path, program, {}, full_scene_max_bricks=2) as rec:
        place = next(s for s in program.steps if s.kind == "place")
        rec(
            StepFinished(
                job_id=JOB,
                t_ns=T0,
                step_id=place.id,
                index=place.index,
                step_kind="place",
                brick=place.brick,
                ok=True,
                cursor=place.index + 1,
            )
        )
    updates = [m.json() for m in read_recording(path).topic("/eif/scene")]
    assert [len(u["entities"]) for u in updates] == [7, 1, 7]
    assert updates[1]["entities"][0]["id"] == place.brick


def test_other_jobs_are_ignored_and_a_closed_recorder_ignores_events(tmp_path: Path) -> None:
    path = tmp_path / "one.mcap"
    rec = McapRecorder(path, tower(), {}, job_id=JOB)
    rec(LogLine(job_id="other", t_ns=T0, message="not ours"))
    rec(LogLine(job_id=JOB, t_ns=T0, message="ours"))
    rec.close()
    rec.close()
    rec(LogLine(job_id=JOB, t_ns=T0, message="late"))
    assert rec.closed
    logs = [m.json()["message"] for m in read_recording(path).topic("/eif/log")]
    assert logs == ["ours"]
    assert read_recording(path).metadata["job"]["job_id"] == JOB


def test_concurrent_publishers_are_serialised(tmp_path: Path) -> None:
    path = tmp_path / "threads.mcap"
    per_thread = 40
    with McapRecorder(path, tower(), {}, chunk_size=20_000) as rec:

        def publish(k: int) -> None:
            for i in range(per_thread):
                t = T0 + k * 1000 + i
                rec(LogLine(job_id=JOB, t_ns=t, message=f"{k}:{i}"))
                rec(FrameEvent(job_id=JOB, step_id=None, t_ns=t, jpeg=jpeg(i), width=64, height=48))

        threads = [threading.Thread(target=publish, args=(k,)) for k in range(4)]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
    recording = read_recording(path, verify_data_crc=True)
    messages = [m.json()["message"] for m in recording.topic("/eif/log")]
    assert sorted(messages) == sorted(f"{k}:{i}" for k in range(4) for i in range(per_thread))
    assert len(recording.topic("/eif/camera")) == 4 * per_thread


def test_uncompressed_and_lz4_recordings_read_back(tmp_path: Path) -> None:
    for compression in ("none", "lz4"):
        path = tmp_path / f"{compression}.mcap"
        events = record_job(path, tower(), compression=compression)
        assert len(read_recording(path).topic("/eif/events")) == len(
            [e for e in events if not isinstance(e, FrameEvent)]
        )
