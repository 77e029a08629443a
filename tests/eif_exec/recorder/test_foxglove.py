"""The Foxglove message builders: image annotations, images, their calibration, the scene,
transforms, logs, each checked against Foxglove's own schema without writing a file."""

from __future__ import annotations

import base64
import json
import math
from typing import Any

import numpy as np
import pytest
from pydantic import ValidationError

from eif_exec.core.geometry import Pose
from eif_exec.recorder.foxglove import (
    STATE_COLORS,
    SceneBrick,
    brick_entity,
    camera_calibration,
    compressed_image,
    dumps,
    frame_transform,
    image_annotations,
    log_message,
    plate_entity,
    pose_transform,
    quaternion_rpy,
    scene_update,
    static_transforms,
)
from perception.camera import CameraConfig
from perception.report import MeasurementReport
from tests.eif_exec.recorder.foxglove_check import check, problems
from tests.eif_exec.recorder.test_recorder import T0, measurement


def validate(name: str, message: dict[str, Any]) -> None:
    check(name, message)


def test_annotations_draw_pair_reference_reflection_and_label() -> None:
    ann = image_annotations(T0, measurement(0))
    kinds = [(p["type"], len(p["points"])) for p in ann["points"]]
    # midpoint (POINTS), tool-centre crosshair (LINE_LIST), centre-to-midpoint line
    # (LINE_STRIP), reflection reference crosshair (LINE_LIST)
    assert kinds == [(1, 1), (4, 4), (3, 2), (4, 4)]
    assert ann["points"][0]["points"] == [{"x": 31.5, "y": 24.0}]
    cross = ann["points"][1]["points"]
    assert {(p["x"], p["y"]) for p in cross} == {
        (20.0, 24.0),
        (44.0, 24.0),
        (32.0, 12.0),
        (32.0, 36.0),
    }
    assert len(ann["circles"]) == 3  # two knobs + the reflection
    assert ann["circles"][2]["position"] == {"x": 30.0, "y": 20.0}
    assert "dx +0.000 mm" in ann["texts"][0]["text"]


def test_annotations_show_the_error_and_survive_a_malformed_measurement() -> None:
    ann = image_annotations(T0, MeasurementReport(image="f", error="no knob pair"))
    validate("foxglove.ImageAnnotations", ann)
    assert ann["texts"][0]["text"] == "no knob pair"
    assert ann["texts"][0]["text_color"]["r"] == 1.0
    # a malformed measurement cannot travel: the report refuses it where it is built
    bad = {
        "knobs": [{"u": "x", "v": 1, "r": 2}, None, {"u": float("nan"), "v": 1, "r": 1}],
        "pair_midpoint": [1.0],
        "reference_px": "centre",
        "reflection": [True, None],
    }
    with pytest.raises(ValidationError) as info:
        MeasurementReport.model_validate({"image": "f", **bad})
    assert {e["loc"][0] for e in info.value.errors()} == set(bad)
    for nothing in (None, MeasurementReport(image="f")):
        ann = image_annotations(T0, nothing)
        validate("foxglove.ImageAnnotations", ann)
        assert ann == {"circles": [], "points": [], "texts": []}


def test_quaternion_matches_the_pose_rotation() -> None:
    from eif_exec.core.geometry import rotation_rpy

    for rpy in [(0, 0, 90), (10, -20, 30), (180, 0, 0), (-45, 60, -120)]:
        q = quaternion_rpy(*rpy)
        x, y, z, w = q["x"], q["y"], q["z"], q["w"]
        m = [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
        assert np.allclose(m, rotation_rpy(*rpy))


def test_compressed_image_is_the_json_of_the_schema() -> None:
    data = b"\xff\xd8 not quite a jpeg \xff\xd9"
    msg = json.loads(compressed_image(T0 + 5, data, 'cam "1"'))
    validate("foxglove.CompressedImage", msg)
    assert msg["timestamp"] == {"sec": T0 // 10**9, "nsec": 5}
    assert msg["frame_id"] == 'cam "1"'
    assert base64.b64decode(msg["data"], validate=True) == data
    assert msg["format"] == "jpeg"
    assert json.loads(compressed_image(-1, b"", "c"))["timestamp"] == {"sec": 0, "nsec": 0}


def test_scene_update_draws_the_plate_and_bricks_and_deletes_removed_ones() -> None:
    bricks = [
        SceneBrick("a", "2x4", (0, 0, 1), 0, "placed"),
        SceneBrick("b", "2x4", (4, 0, 1), 90, "defective"),
        SceneBrick("c", "2x4", (8, 0, 1), 0, "removed"),
    ]
    whole = scene_update(T0, bricks, (16, 8))
    validate("foxglove.SceneUpdate", whole)
    assert [e["id"] for e in whole["entities"]] == ["plate", "a", "b"]
    assert [d["id"] for d in whole["deletions"]] == ["c"]
    colours = {e["id"]: tuple(e["cubes"][0]["color"].values()) for e in whole["entities"]}
    assert colours["a"] == STATE_COLORS["placed"]
    assert colours["b"] == STATE_COLORS["defective"]
    change = scene_update(T0, bricks[1:2], None)
    validate("foxglove.SceneUpdate", change)
    assert [e["id"] for e in change["entities"]] == ["b"]
    assert change["deletions"] == []


def test_scene_entities_are_cubes_in_the_board_frame_in_metres() -> None:
    turned = brick_entity(T0, SceneBrick("b", "2x4", (4, 2, 2), 90, "pending"))
    cube = turned["cubes"][0]
    assert turned["frame_id"] == "board"
    assert cube["size"] == pytest.approx({"x": 0.0318, "y": 0.0158, "z": 0.0094})
    assert cube["pose"]["position"] == pytest.approx({"x": 0.048, "y": 0.024, "z": 0.0144})
    assert {"key": "state", "value": "pending"} in turned["metadata"]
    plate = plate_entity(T0, (16, 8))
    assert plate["id"] == "plate"
    assert plate["cubes"][0]["size"]["x"] == pytest.approx(0.128)
    assert plate["cubes"][0]["pose"]["position"]["z"] < 0
    with pytest.raises(KeyError):
        brick_entity(T0, SceneBrick("c", "2x4", (0, 0, 1), 0, "removed"))


def test_transforms_are_in_metres_with_the_pose_rotation() -> None:
    board = Pose(x_mm=400.0, y_mm=-100.0, z_mm=20.0, yaw_deg=30.0)
    stock = Pose(x_mm=0.0, y_mm=300.0, z_mm=0.0)
    tfs = static_transforms(T0, board, stock)
    for t in tfs:
        validate("foxglove.FrameTransform", t)
    assert [(t["parent_frame_id"], t["child_frame_id"]) for t in tfs] == [
        ("robot_base", "board"),
        ("robot_base", "stock"),
        ("eif_tool", "eif_camera"),
    ]
    assert tfs[0]["translation"] == pytest.approx({"x": 0.4, "y": -0.1, "z": 0.02})
    assert tfs[0]["rotation"] == pytest.approx(quaternion_rpy(0, 0, 30))
    # the optical frame: +x = tool -y, +y = tool -x, +z = tool -z (see test_recorder's
    # projection test for what that means for an image)
    half = math.sqrt(0.5)
    assert tfs[2]["rotation"] == pytest.approx({"x": half, "y": -half, "z": 0.0, "w": 0.0})
    assert pose_transform(T0, "eif_tool", board) == {**tfs[0], "child_frame_id": "eif_tool"}
    t = frame_transform(T0, "a", "b", (1.0, 2.0, 3.0), quaternion_rpy(0, 0, 0))
    assert t["translation"] == pytest.approx({"x": 0.001, "y": 0.002, "z": 0.003})


def test_log_message_validates_and_dumps_refuses_nan() -> None:
    msg = log_message(T0, 3, "tool", "no reply")
    validate("foxglove.Log", msg)
    assert json.loads(dumps(msg)) == msg
    with pytest.raises(ValueError, match="Out of range float"):
        dumps({"x": math.nan})


def test_annotations_of_a_full_measurement_validate() -> None:
    validate("foxglove.ImageAnnotations", image_annotations(T0, measurement(3)))


def test_camera_calibration_is_the_intrinsics_perception_uses() -> None:
    camera = CameraConfig()  # 640x480, f 830, principal point at the image centre
    msg = camera_calibration(T0, camera, "eif_camera")
    validate("foxglove.CameraCalibration", msg)
    assert (msg["width"], msg["height"], msg["frame_id"]) == (640, 480, "eif_camera")
    k = np.array(msg["K"]).reshape(3, 3)
    p = np.array(msg["P"]).reshape(3, 4)
    assert k.tolist() == [[830.0, 0.0, 320.0], [0.0, 830.0, 240.0], [0.0, 0.0, 1.0]]
    assert np.array_equal(p[:, :3], k)
    assert not p[:, 3].any()
    assert np.array_equal(np.array(msg["R"]).reshape(3, 3), np.eye(3))
    assert (msg["distortion_model"], msg["D"]) == ("plumb_bob", [0.0] * 5)
    # a knob top 1 mm right of the axis, peek height below: where perception expects it
    u, v, w = p @ [1.0, 0.0, camera.peek_height_mm, 1.0]
    assert (u / w - 320.0) * camera.mm_per_px()[0] == pytest.approx(1.0)
    assert v / w == 240.0


def test_the_check_refuses_what_foxglove_would_ignore_or_misread() -> None:
    ann = image_annotations(T0, measurement(1))
    assert problems("foxglove.ImageAnnotations", ann) == []
    renamed = {"circles": ann["circles"], "points": ann["points"], "labels": ann["texts"]}
    found = problems("foxglove.ImageAnnotations", renamed)
    assert any("'texts' is a required property" in p for p in found)
    assert any("'labels' was unexpected" in p for p in found)
    image = json.loads(compressed_image(T0, b"jpeg", "eif_camera"))
    assert problems("foxglove.CompressedImage", {**image, "data": "not base64!"})
    tf = static_transforms(T0, Pose(), Pose())[0]
    assert problems("foxglove.FrameTransform", {**tf, "rotation": {**tf["rotation"], "w": 2.0}})
    bright = {**ann["circles"][0], "outline_color": {"r": 1.5, "g": 0.0, "b": 0.0, "a": 1.0}}
    assert problems("foxglove.ImageAnnotations", {**ann, "circles": [bright]})
