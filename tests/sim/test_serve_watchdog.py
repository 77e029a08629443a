"""``eif-exec sim serve --watchdog-s``: the cell config asks for the real cell's watchdog
period (in the client's wall seconds, so ``time_scale`` times as many controller seconds)
when the simulator runs in a process of its own; the in-process default stays 2 s."""

from __future__ import annotations

import pytest

from eif_exec.app.cli import _parser
from sim.cell import SimCell
from sim.serve import config_from_args


@pytest.mark.parametrize(
    ("extra", "watchdog_s", "liveness_s"),
    [([], 2.0 * 5, 2.0), (["--watchdog-s", "0.1"], 0.1 * 5, 1.0)],
)
def test_the_watchdog_the_cell_config_asks_for(
    extra: list[str], watchdog_s: float, liveness_s: float
) -> None:
    args = _parser().parse_args(["sim", "serve", "--time-scale", "5", *extra])
    with SimCell(config_from_args(args)) as sim:
        arm = sim.cell_config().arm
    assert arm.watchdog_s == pytest.approx(watchdog_s)
    assert arm.liveness_s == pytest.approx(liveness_s)
