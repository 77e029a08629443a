"""The fine-tune of ``eif-exec adapt`` (``perception.train.adapt``): the shipped weights
load back into the network exactly, and a tiny adapt from the CLI on rendered frames of
the other cell's look writes a model that perception takes, with its threshold and origin
in its metadata, and the report beside it. Needs torch (the train extra); skipped without.
"""

from __future__ import annotations

import io
import json
import re
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip(
    "torch", reason="the fine-tune needs torch: the train extra (make train-env)"
)

from eif_exec.app.cli import main  # noqa: E402
from perception.pipeline import Perception  # noqa: E402
from perception.quality import MIN_CONFIDENCE_KEY  # noqa: E402
from perception.segment.onnx_model import (  # noqa: E402
    OnnxKnobSegmenter,
    default_model_path,
    preprocess,
)
from perception.train.adapt import load_onnx_weights, sha256  # noqa: E402
from perception.train.model import KnobUNet  # noqa: E402
from sim.experiments.new_look import camera, write_recording  # noqa: E402


def test_the_shipped_weights_load_back_into_the_network(tmp_path: Path) -> None:
    write_recording(tmp_path, 1)
    image = np.asarray(
        __import__("cv2").imread(str(tmp_path / "images" / "0000.png")), dtype=np.uint8
    )
    model = KnobUNet()
    load_onnx_weights(model, default_model_path())
    model.eval()
    with torch.no_grad():
        ours = model(torch.from_numpy(preprocess(image))).numpy()[0]
    theirs = OnnxKnobSegmenter().logits(image)
    assert float(np.abs(ours - theirs).max()) < 1e-3


def _labelled_adapt(tmp_path: Path, out_model: Path) -> list[str]:
    """``adapt`` on a 4-frame rendered recording of the other cell's look, 2 source frames
    trained on, no rendered frames mixed in (the arguments; ``--steps`` left to add)."""
    rec = tmp_path / "rec"
    write_recording(rec, 4)
    return [
        "adapt", "--frames", str(rec / "images"), "--labels", str(rec / "labels"),
        "--config", str(rec / "camera.yaml"), "--out", str(out_model), "--train", "2",
        "--rendered", "0",
    ]  # fmt: skip


def test_a_tiny_adapt_from_the_cli_writes_a_model_perception_takes(tmp_path: Path) -> None:
    out_model = tmp_path / "cell.onnx"
    out = io.StringIO()
    args = [*_labelled_adapt(tmp_path, out_model), "--steps", "10"]
    assert main(args, out) == 0
    text = out.getvalue()
    assert (
        "2 source frames to train on (polygon labels), 1 held out to calibrate the "
        "threshold on, 1 frames to report on" in text
    )
    assert "[##########..........] 5/10" not in text  # every 10 steps
    assert "[####################] 10/10 loss" in text
    assert "before: pair found" in text
    assert "after:  pair found" in text
    segmenter = OnnxKnobSegmenter(out_model)
    meta = segmenter.metadata
    assert meta["eif.adapt_mode"] == "labels"
    assert meta["eif.adapted_from"] == sha256(default_model_path())
    assert meta["eif.train_sources"] == "0000,0003"
    threshold = float(meta[MIN_CONFIDENCE_KEY])
    config = camera()
    config = config.model_copy(
        update={"segmentation": config.segmentation.model_copy(update={"model": str(out_model)})}
    )
    assert Perception(config).min_confidence == threshold
    report = json.loads(out_model.with_suffix(".report.json").read_text())
    assert report["train_sources"] == ["0000", "0003"]
    assert report["calibrated_min_confidence"] == pytest.approx(threshold, abs=1e-4)
    assert report["calibration_frames"] == ["0002.png"]  # the held-out sources' second
    assert report["before"]["frames"] == report["after"]["frames"] == 1
    assert out_model.with_suffix(".report.png").stat().st_size > 1000
    assert report["opening_mask"] == str(out_model.with_suffix(".opening.png"))
    assert "tool opening measured from 4 frames" in text


def test_a_tiny_adapt_from_pose_labels_trains_where_they_agree_with_the_base_model(
    tmp_path: Path,
) -> None:
    from tests.perception.test_adapt import pose_labels

    out_model = tmp_path / "cell.onnx"
    args = _labelled_adapt(tmp_path, out_model)
    rec = tmp_path / "rec"
    pose_labels(rec, tmp_path / "pose")
    args[args.index("--labels") + 1] = str(tmp_path / "pose")
    out = io.StringIO()
    assert main([*args, "--steps", "10"], out) == 0
    text = out.getvalue()
    assert "(pose labels)" in text
    share = re.search(r"pose labels: (\d+)% of their discs trained as knob \(where the base", text)
    assert share is not None
    report = json.loads(out_model.with_suffix(".report.json").read_text())
    assert report["label_format"] == "pose"
    assert 0.5 < report["pose_discs_agreed"] <= 1  # the shipped model sees most of each knob
    assert round(100 * report["pose_discs_agreed"]) == int(share.group(1))


def test_without_steps_adapt_keeps_the_training_length_that_reads_the_calibration_frames_best(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from eif_exec.app import adapt_cli

    monkeypatch.setattr(adapt_cli, "STEPS_TRIED", (2, 6))
    out_model = tmp_path / "cell.onnx"
    out = io.StringIO()
    args = _labelled_adapt(tmp_path, out_model)
    assert main(args, out) == 0
    text = out.getvalue()
    assert "2 steps, the calibration frames: pair found" in text
    assert "6 steps, the calibration frames: pair found" in text
    report = json.loads(out_model.with_suffix(".report.json").read_text())
    tried = report["steps_tried"]
    assert [t["steps"] for t in tried] == [2, 6]
    keys = [(-t["found"], t["median_px"] or float("inf")) for t in tried]
    best = tried[1] if adapt_cli._reads_better(keys[1], keys[0]) else tried[0]
    assert report["steps"] == best["steps"]
    assert f"kept the {best['steps']} steps' model" in text
    assert OnnxKnobSegmenter(out_model).metadata["eif.steps"] == str(best["steps"])
    assert not list(tmp_path.glob("*-steps.onnx"))  # the candidates were beside it, now gone
    # --steps: that one length, nothing chosen
    out = io.StringIO()
    assert main([*args, "--steps", "2"], out) == 0
    assert "calibration frames: pair found" not in out.getvalue()
    report = json.loads(out_model.with_suffix(".report.json").read_text())
    assert (report["steps"], report["steps_tried"]) == (2, [])


def test_a_tiny_adapt_without_labels_trains_on_the_readings_that_pass_its_checks(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """No labels: the frames of a folder without label files, labelled by the shipped
    model's readings that pass the geometry and agreement checks; reported on a labelled
    recording of other seeds (``--eval-frames``)."""
    import perception.pseudo_labels as pseudo_labels

    monkeypatch.setattr(pseudo_labels, "AGREEMENT_CHANGES", pseudo_labels.AGREEMENT_CHANGES[:2])
    unlabelled, rec = tmp_path / "unlabelled", tmp_path / "rec"
    write_recording(unlabelled, 16, seed=2)
    for label in (unlabelled / "labels").iterdir():
        label.unlink()
    write_recording(rec, 3)
    out_model = tmp_path / "cell.onnx"
    out = io.StringIO()
    args = [
        "adapt", "--frames", str(unlabelled / "images"), "--eval-frames", str(rec / "images"),
        "--eval-labels", str(rec / "labels"), "--config", str(rec / "camera.yaml"),
        "--out", str(out_model), "--steps", "5", "--rendered", "0",
    ]  # fmt: skip
    assert main(args, out) == 0
    text = out.getvalue()
    report = json.loads(out_model.with_suffix(".report.json").read_text())
    found = re.search(r"no labels: (\d+) of 16 frames kept", text)
    assert found is not None
    kept = int(found.group(1))
    assert 2 <= kept < 16  # some readings of the new look fail the checks
    assert len(report["train_frames"]) == kept - len(range(3, kept, 4))  # every 4th held out
    assert "(pseudo labels)" in text
    # the threshold: calibrated by the checks' agreement on every frame not trained on
    assert not set(report["calibration_frames"]) & set(report["train_frames"])
    assert len(report["calibration_frames"]) == 16 - len(report["train_frames"])
    assert f"{16 - len(report['train_frames'])} not trained on to calibrate" in text
    assert report["after"]["frames"] == report["before"]["frames"] == 3  # the labelled ones
    assert OnnxKnobSegmenter(out_model).metadata["eif.adapt_mode"] == "no labels"


def test_adapt_from_jogs_on_the_sim_trains_on_geometry_labels_calibrates_on_held_out_jogs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import eif_exec.app.adapt_cli as adapt_cli
    import perception.jog_labels as jog_labels

    # 13 jog frames at the peek height, not 75
    monkeypatch.setattr(jog_labels, "JOG_PLAN", jog_labels.JOG_PLAN[25:50:2])
    monkeypatch.setattr(adapt_cli, "EVAL_FRAMES", 3)
    out_model = tmp_path / "sim.onnx"
    out = io.StringIO()
    args = [
        "adapt", "--from-jogs", "--sim", "--out", str(out_model), "--steps", "10",
        "--rendered", "0",
    ]  # fmt: skip
    assert main(args, out) == 0
    text = out.getvalue()
    assert "jog protocol: 13 frames; the pair's pose solved over the" in text
    assert (
        "10 frames of 10 source frames to train on (geometry labels), 3 held out to "
        "calibrate the threshold on, 3 frames to report on" in text
    )
    assert OnnxKnobSegmenter(out_model).metadata["eif.adapt_mode"] == "robot-labels (sim)"
    report = json.loads(out_model.with_suffix(".report.json").read_text())
    assert report["after"]["frames"] == report["before"]["frames"]
    assert report["calibration_frames"] == ["jog-003", "jog-007", "jog-011"]
    assert not set(report["calibration_frames"]) & set(report["train_frames"])
    assert "false_accepts" in report["after"]
    assert (tmp_path / "sim.eval" / "labels").is_dir()


@pytest.mark.timeout(600)  # the arm's 13 jogs, a fine-tune and a calibration: minutes here
def test_adapt_from_jogs_on_a_cell_moves_its_arm_and_leaves_it_where_it_was_taught(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The same command as on a real cell, on the simulated cell through its drivers: the
    cell config's arm jogs, its camera records, the model is reported on held-out jogs."""
    import math

    import perception.jog_labels as jog_labels
    from eif_exec.cell.config import dump_cell_config
    from tests.eif_exec.app.test_adapt_jogs import _taught
    from tests.eif_exec.executor.conftest import rig

    monkeypatch.setattr(jog_labels, "JOG_PLAN", jog_labels.JOG_PLAN[25:50:2])
    with rig() as r:
        taught = _taught(r)
        r.cell.disconnect()  # the command connects the cell itself, as on a real one
        cell_yaml = tmp_path / "cell.yaml"
        dump_cell_config(r.sim.cell_config(), cell_yaml)
        out_model = tmp_path / "cell.onnx"
        out = io.StringIO()
        args = [
            "adapt", "--from-jogs", "--cell", str(cell_yaml), "--out", str(out_model),
            "--steps", "5", "--rendered", "0",
        ]  # fmt: skip
        assert main(args, out) == 0
        text = out.getvalue()
        assert "jogs: 13/13 frames" in text
        assert "7 frames of 7 source frames to train on (geometry labels), 3 held out" in text
        assert OnnxKnobSegmenter(out_model).metadata["eif.adapt_mode"] == "robot-labels"
        report = json.loads(out_model.with_suffix(".report.json").read_text())
        assert [f["name"] for f in report["after"]["frames_read"]] == [
            "jog-001", "jog-005", "jog-009",
        ]  # fmt: skip
        r.cell.connect()
        pose = r.cell.arm.tcp_pose()
        assert (
            math.dist((pose.x_mm, pose.y_mm, pose.z_mm), (taught.x_mm, taught.y_mm, taught.z_mm))
            < 0.05
        )


def test_bore_cuts_are_off_unless_asked_for_and_cut_a_knob_when_they_are(
    tmp_path: Path,
) -> None:
    from perception.adapt import load_cell_frames
    from perception.train.adapt import cached_opening, cell_samples, cut_by_the_bore
    from sim.eif_render import simulated_opening

    write_recording(tmp_path, 2)
    frames = load_cell_frames(tmp_path / "images", tmp_path / "labels", camera())
    cell = max(cell_samples(frames), key=lambda c: len(c.sample.masks))
    opening = cached_opening(simulated_opening(camera()))
    assert opening is not None
    assert opening.any()
    rng = np.random.default_rng(0)
    assert cut_by_the_bore(cell, opening, rng) is cell  # the default: none
    assert rng.random() == np.random.default_rng(0).random()  # and no draw for it
    cut = cut_by_the_bore(cell, opening, np.random.default_rng(0), share=1.0)
    assert cut is not cell
    assert not np.array_equal(cut.sample.image, cell.sample.image)
    knob = sum(int(m.sum()) for m in cut.sample.masks)
    assert knob < sum(int(m.sum()) for m in cell.sample.masks)  # a knob went under the tool
