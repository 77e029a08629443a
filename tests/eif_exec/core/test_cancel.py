"""``eif_exec.core.cancel``: a checkpoint raises once the flag is set or the CPU budget is
spent, only inside ``cancellable``, and the plan's expansion checks it."""

from __future__ import annotations

import pytest

from eif_exec.core.cancel import Cancel, CancelledError, cancellable, checkpoint
from eif_exec.plan.expand import resolve
from eif_exec.sources import load_source

PLAN = """\
version: 1
name: grid
board: {studs: [48, 48]}
bricks:
  - repeat: 20
    offset: [2, 0, 0]
    items:
      - {type: 1x1, at: [0, 0, 1]}
"""


def test_a_checkpoint_outside_cancellable_does_nothing() -> None:
    checkpoint()


def test_a_cancelled_flag_stops_at_the_next_checkpoint() -> None:
    cancel = Cancel()
    with cancellable(cancel):
        checkpoint()
        cancel.cancel("the client went away")
        with pytest.raises(CancelledError, match="the client went away"):
            checkpoint()
    checkpoint()  # outside: not this work's any more


def _spin() -> None:
    for _ in range(10**8):  # CPU work, a checkpoint each turn
        checkpoint()


def test_the_cpu_budget_is_spent_by_work_between_checkpoints() -> None:
    cancel = Cancel(cpu_budget_s=0.001, limit_name="max_plan_cpu_s")
    with cancellable(cancel), pytest.raises(CancelledError, match="setting max_plan_cpu_s"):
        _spin()


class _StopAfter(Cancel):
    """Cancelled at its ``n``-th check."""

    def __init__(self, n: int) -> None:
        super().__init__()
        self.n, self.checks = n, 0

    def check(self) -> None:
        self.checks += 1
        if self.checks >= self.n:
            self.cancel("stop")
        super().check()


def test_the_expansion_checks_once_a_brick() -> None:
    assert len(resolve(load_source(PLAN, "grid.yaml")).bricks) == 20
    cancel = _StopAfter(6)
    with cancellable(cancel), pytest.raises(CancelledError, match="stop"):
        resolve(load_source(PLAN, "grid.yaml"))  # stopped at its 5th brick
    assert cancel.checks == 6


def test_the_estimate_checks_once_a_step() -> None:
    """``/plans/validate``'s estimate (quadratic in the steps: minutes of CPU for a plan near
    ``max_bricks``) stops too."""
    from eif_exec.compiler import compile_plan
    from eif_exec.executor.config import MotionConfig
    from eif_exec.executor.estimate import estimate

    program = compile_plan(resolve(load_source(PLAN, "grid.yaml")), support_arm=False)
    cancel = _StopAfter(4)
    with cancellable(cancel), pytest.raises(CancelledError, match="stop"):
        estimate(program, MotionConfig(), 50.0)
    assert cancel.checks == 4
