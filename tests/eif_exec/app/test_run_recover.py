"""``eif-exec run --resume`` after a protective stop mid-job, on a simulated controller
through the real drivers: the first run ends interrupted with the reason; the resume
recovers as UR requires (waits out the 5 s, unlocks) and completes the job from its
interrupted step, no finished step twice."""

from __future__ import annotations

import io
import json
import threading
import time
from pathlib import Path

import pytest

from eif_exec.app.cli import main
from eif_exec.cell.config import dump_cell_config
from eif_exec.events import StepFinished
from eif_exec.store.sqlite import SqliteStore
from sim.cell import SimCell
from sim.config import SimConfig
from tests.conftest import PLANS

HANG_S = 120.0  # only keeps a hang from running on


def test_a_protective_stop_mid_job_and_run_resume_recover_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    plan = PLANS / "tower.yaml"
    data, cell_file = tmp_path / "data", tmp_path / "cell.yaml"
    with SimCell(SimConfig(plan=str(plan), time_scale=25.0)) as sim:
        dump_cell_config(sim.cell_config(), cell_file)
        stopped = threading.Event()

        def stop_after_the_first_press() -> None:
            deadline = time.monotonic() + HANG_S
            while not sim.world.presses and time.monotonic() < deadline:
                time.sleep(0.005)
            sim.ur.protective_stop()
            stopped.set()

        watcher = threading.Thread(target=stop_after_the_first_press, daemon=True)
        watcher.start()
        out = io.StringIO()
        args = ["--cell", str(cell_file), "--data", str(data), "--no-record", "--json"]
        status = main(["run", str(plan), *args], out)
        watcher.join(HANG_S)
        assert stopped.is_set()
        summary = json.loads(out.getvalue().strip().splitlines()[-1])
        assert status == 3, summary
        assert summary["state"] == "interrupted"
        job_id = summary["job_id"]
        with SqliteStore(data / "eif.sqlite") as store:
            assert "protective stop" in (store.get_job(job_id).reason or "")
        capsys.readouterr()
        out = io.StringIO()
        status = main(["run", "--resume", job_id, *args], out)
        err = capsys.readouterr().err
        assert "eif-exec run: arm: protective stop unlocked" in err
        summary = json.loads(out.getvalue().strip().splitlines()[-1])
        assert status == 0, (summary, err)
        assert summary["state"] == "completed"
        with SqliteStore(data / "eif.sqlite") as store:
            finished = [
                e.step_id for e in store.events(job_id) if isinstance(e, StepFinished) and e.ok
            ]
        assert len(finished) == len(set(finished)), "a step finished twice"
