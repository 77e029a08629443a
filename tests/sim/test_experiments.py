"""The paper's experiments through the drivers, on a handful of trials (the full sweep and
protocol are `eif-exec experiment ...`, never run here)."""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Any

import cv2
import pytest

from eif_exec.app.cli import main
from perception.camera import CameraConfig, KnobFit
from perception.evaluate import AXES
from sim.contact import WorldEvent
from sim.experiments import accuracy, calibration
from sim.experiments.calibration import SweepConfig, run_sweep
from sim.experiments.common import PAPER_CURVES, ExperimentCell, paper_rate, trial_plan
from sim.populate import world_from_plan


@pytest.fixture(scope="module")
def sweep() -> calibration.SweepReport:
    """Three trials at 2.0 mm, both kinds, both loops."""
    return run_sweep(SweepConfig(magnitudes_mm=(2.0,), trials=3, seed=1))


def test_closed_loop_corrects_a_2mm_calibration_error(sweep: calibration.SweepReport) -> None:
    closed = [t for t in sweep.trials if t.loop == "closed"]
    assert len(closed) == 6
    for t in closed:
        assert t.success, t
        assert t.executor_ok, t
        assert t.peek_iterations is not None
        assert 1 <= t.peek_iterations <= 5


def test_open_loop_fails_at_2mm_and_the_executor_flags_it(
    sweep: calibration.SweepReport,
) -> None:
    opened = [t for t in sweep.trials if t.loop == "open"]
    assert len(opened) == 6
    for t in opened:
        assert not t.success, t
        assert t.truth in ("pick_failed", "place_failed", "none"), t
        assert t.misalignment_mm is None or t.misalignment_mm > 1.5
    # a failed pick always shows (the brick stays in view)
    assert all(t.flagged for t in opened if t.kind == "pick")


def test_directions_are_seeded_and_shared_by_both_loops(
    sweep: calibration.SweepReport,
) -> None:
    by = {(t.kind, t.loop, t.trial): t.direction_deg for t in sweep.trials}
    for kind in ("pick", "place"):
        for i in range(3):
            assert by[(kind, "open", i)] == by[(kind, "closed", i)]
    assert len({by[("pick", "open", i)] for i in range(3)}) == 3
    assert calibration.trial_seeds(1, "pick", 0, 2) == calibration.trial_seeds(1, "pick", 0, 2)


def test_sweep_csv_and_figure(sweep: calibration.SweepReport, tmp_path: Path) -> None:
    trials, summary, figure = calibration.write_report(sweep, tmp_path)
    with open(trials, newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 12
    assert tuple(rows[0]) == calibration.TRIAL_COLUMNS
    with open(summary, newline="", encoding="utf-8") as fh:
        points = list(csv.DictReader(fh))
    assert tuple(points[0]) == calibration.SUMMARY_COLUMNS
    rates = {(p["kind"], p["loop"]): float(p["rate"]) for p in points}
    assert rates == {("pick", "open"): 0.0, ("pick", "closed"): 1.0,
                     ("place", "open"): 0.0, ("place", "closed"): 1.0}  # fmt: skip
    image = cv2.imread(str(figure))
    assert image is not None
    assert image.shape[0] > 200
    assert image.shape[1] > 200
    table = calibration.format_table(sweep.summary())
    assert "2.0" in table


def test_paper_reference_curves() -> None:
    assert paper_rate("pick", "closed", 3.2) == pytest.approx(0.47)
    assert paper_rate("place", "closed", 2.4) == pytest.approx(0.89)
    assert paper_rate("pick", "open", 0.8) == pytest.approx(0.83)
    assert paper_rate("place", "open", 3.2) == 0.0
    assert all(len(c) == 9 for c in PAPER_CURVES.values())


def test_restage_replaces_the_world_in_place() -> None:
    world = world_from_plan(trial_plan(), calibration_error_mm=1.0, seed=3)
    fresh = world_from_plan(trial_plan(), seed=4)
    world.hold(world.bricks[0])
    world.events.append(WorldEvent("picked", "b1", 0.0))
    world.restage(fresh.plates, fresh.bricks, seed=4)
    assert world.held is None
    assert world.events == []
    assert world.plates["board"].true == fresh.plates["board"].nominal
    assert world.top_at("stock", world.bricks[0].cells()[0]) is world.bricks[0]


def test_accuracy_on_a_reduced_grid(tmp_path: Path) -> None:
    report = accuracy.run_accuracy(seed=2, xy_steps=1, yaw_steps=1, tilt_steps=1)
    stats = {a.axis: a for a in report.axes()}
    assert stats["x"].commanded == stats["y"].commanded == 9
    assert stats["yaw"].commanded == 3
    assert stats["pitch"].commanded == 9
    for axis, bound in (("x", 0.15), ("y", 0.15), ("yaw", 1.0), ("pitch", 0.5), ("roll", 0.5)):
        a = stats[axis]
        assert a.failed <= a.commanded // 2, a
        assert a.max_abs is not None
        assert a.max_abs < bound, a
    rows, summary, figure = accuracy.write_report(report, tmp_path)
    with open(rows, newline="", encoding="utf-8") as fh:
        assert tuple(next(csv.reader(fh))) == accuracy.ROW_COLUMNS
    with open(summary, newline="", encoding="utf-8") as fh:
        assert [r["axis"] for r in csv.DictReader(fh)] == list(AXES)
    assert cv2.imread(str(figure)) is not None


def test_cli_rejects_bad_lists() -> None:
    out = io.StringIO()
    assert main(["experiment", "calibration-sweep", "--kinds", "pick,bogus"], out) == 2
    assert main(["experiment", "calibration-sweep", "--trials", "0"], out) == 2


def test_cli_runs_a_tiny_sweep(tmp_path: Path) -> None:
    out = io.StringIO()
    status = main(
        ["experiment", "calibration-sweep", "--trials", "1", "--magnitudes", "0",
         "--kinds", "pick", "--loops", "open", "--out", str(tmp_path)],
        out,
    )  # fmt: skip
    assert status == 0
    text = out.getvalue()
    assert "calibration-sweep.csv" in text
    assert "calibration-sweep.png" in text
    assert (tmp_path / "calibration-sweep-trials.csv").is_file()


def test_closed_loop_holds_in_random_looks_with_a_z_error(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every trial in another LED, gloss and ambient, the plate 1.5 mm off in z: the
    closed loop still picks and places; the looks differ from trial to trial."""
    looks = []
    original = calibration.CalibrationSweep.stage

    def stage(self: calibration.CalibrationSweep, *args: Any, **kw: Any) -> None:
        original(self, *args, **kw)
        looks.append(self.ec.sim.world.look)

    monkeypatch.setattr(calibration.CalibrationSweep, "stage", stage)
    config = SweepConfig(
        magnitudes_mm=(2.4,), trials=2, loops=("closed",), seed=3, z_error_mm=1.5,
        random_looks=True,
    )  # fmt: skip
    report = run_sweep(config)
    assert len(report.trials) == 4
    assert all(t.success and t.executor_ok for t in report.trials), report.trials
    assert None not in looks
    assert len(set(looks)) == len(looks)


def test_trials_csv_reads_back(sweep: calibration.SweepReport, tmp_path: Path) -> None:
    trials, _, _ = calibration.write_report(sweep, tmp_path)
    back = calibration.read_trials(trials)
    assert [(t.kind, t.loop, t.trial, t.success, t.truth) for t in back] == [
        (t.kind, t.loop, t.trial, t.success, t.truth) for t in sweep.trials
    ]


def test_the_camera_config_reaches_the_cell_perception() -> None:
    camera = CameraConfig(peek_height_mm=25.0, knob_fit=KnobFit(same_side_pairs=True))
    with ExperimentCell(camera=camera) as ec:
        assert ec.cell is not None
        assert ec.cell.perception.config == camera
        assert ec.sim.config.camera == camera


def test_cli_camera_config_errors_name_the_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "camera.yaml"
    bad.write_text("knob_fit: {same_side: true}\n", encoding="utf-8")
    status = main(["experiment", "accuracy", "--camera", str(bad), "--out", str(tmp_path)])
    assert status == 1
    err = capsys.readouterr().err
    assert f"{bad}:1:" in err
    assert "same_side" in err
    missing = tmp_path / "model.yaml"
    missing.write_text(f"segmentation: {{model: {tmp_path / 'none.onnx'}}}\n", encoding="utf-8")
    status = main(["experiment", "accuracy", "--camera", str(missing), "--out", str(tmp_path)])
    assert status == 1
    assert "none.onnx" in capsys.readouterr().err
    assert not (tmp_path / "accuracy.csv").exists()


def test_the_sweeps_look_reaches_the_simulated_camera(monkeypatch: pytest.MonkeyPatch) -> None:
    from sim.eif_look import OTHER_CELL_LOOK

    looks = []
    original = calibration.CalibrationSweep.trial

    def trial(self: calibration.CalibrationSweep, *args: Any, **kw: Any) -> Any:
        looks.append(self.ec.sim.world.look)
        return original(self, *args, **kw)

    monkeypatch.setattr(calibration.CalibrationSweep, "trial", trial)
    config = SweepConfig(
        magnitudes_mm=(0.0,), trials=1, kinds=("pick",), loops=("open",), look="other-cell"
    )
    report = run_sweep(config)
    assert len(report.trials) == 1
    assert looks == [OTHER_CELL_LOOK]


def test_the_sweeps_servo_settings_reach_the_job(monkeypatch: pytest.MonkeyPatch) -> None:
    from eif_exec.executor.config import ServoConfig
    from eif_exec.executor.runner import Job

    servos = []
    original = Job.__init__

    def init(self: Any, *args: Any, **kw: Any) -> None:
        original(self, *args, **kw)
        servos.append(self.config.servo)

    monkeypatch.setattr(Job, "__init__", init)
    servo = ServoConfig(cautious_moves=0)
    config = SweepConfig(
        magnitudes_mm=(0.0,), trials=1, kinds=("pick",), loops=("closed",), servo=servo
    )
    assert len(run_sweep(config).trials) == 1
    assert servos == [servo]
    run_sweep(SweepConfig(magnitudes_mm=(0.0,), trials=1, kinds=("pick",), loops=("closed",)))
    assert servos[1] == ServoConfig()  # the executor's defaults
