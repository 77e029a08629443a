"""A real job's recording, checked against Foxglove's own schemas: a two-brick build with
calibration error on the cell of fakes, run and recorded by ``run_stored_job``."""

from __future__ import annotations

import base64
from pathlib import Path

import cv2
import numpy as np

from eif_exec.events import FrameEvent
from eif_exec.executor.service import run_stored_job
from eif_exec.recorder import TOPIC_SCHEMAS, read_recording
from eif_exec.store.sqlite import SqliteStore
from tests.eif_exec.executor.bench import bench
from tests.eif_exec.executor.conftest import TWO
from tests.eif_exec.recorder.foxglove_check import check_recording


def test_a_jobs_recording_validates_message_by_message_with_the_cells_calibration(
    tmp_path: Path,
) -> None:
    b = bench(TWO, error_mm=1.0, seed=2)
    frames: list[FrameEvent] = []
    with SqliteStore(tmp_path / "eif.sqlite") as store:
        job = store.create_job(program=b.program, source_text=b.text, source_format="yaml",
                               cell=b.cell.name)  # fmt: skip
        record = run_stored_job(
            store,
            job.id,
            b.cell,
            recording=tmp_path / "job.mcap",
            listeners=(lambda e: frames.append(e) if isinstance(e, FrameEvent) else None,),
        )
    assert record.state == "completed"
    recording = read_recording(tmp_path / "job.mcap", verify_data_crc=True)

    checked = check_recording(recording)
    assert set(checked) == {t for t, s in TOPIC_SCHEMAS.items() if s.startswith("foxglove.")} - {
        "/eif/defect/frame"  # no defect in this job
    }
    assert checked["/eif/camera"] == checked["/eif/annotations"] == len(frames) > 0
    assert checked["/eif/camera_info"] == len(frames) + 1

    # the calibration is the cell's camera, on the images' frame, at the images' size
    intr = b.cell.perception.config.intrinsics
    image = recording.topic("/eif/camera")[0].json()
    pixels = cv2.imdecode(np.frombuffer(base64.b64decode(image["data"]), np.uint8), 1)
    assert pixels is not None
    for m in recording.topic("/eif/camera_info"):
        calibration = m.json()
        assert calibration["frame_id"] == image["frame_id"]
        assert (calibration["width"], calibration["height"]) == (intr.width, intr.height)
        assert pixels.shape[:2] == (intr.height, intr.width)
        assert calibration["K"][0] == intr.fx
        assert (calibration["K"][2], calibration["K"][5]) == intr.centre
    # every frame's measurement is drawn, its offset line included
    texts = [a.json()["texts"] for a in recording.topic("/eif/annotations")]
    assert all(len(t) == 1 for t in texts)
