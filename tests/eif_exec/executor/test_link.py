"""Errors across the link of the embedded API and its worker: pickled in transit, each of
ours arrives as its own class with its attributes (their ``__init__`` signatures differ
from their ``args``, so plain pickling fails), anything else as a ``RuntimeError``."""

from __future__ import annotations

import pickle

import pytest

from drivers.errors import ProtectiveStopError
from eif_exec.core.errors import PlanError
from eif_exec.executor.cellservice import CellBusyError
from eif_exec.executor.link import dump_error, load_error
from eif_exec.store.base import IllegalTransitionError, JobNotFoundError, NotQueuedError


def _across(exc: BaseException) -> Exception:
    return load_error(*pickle.loads(pickle.dumps(dump_error(exc))))


@pytest.mark.parametrize(
    "exc",
    [
        IllegalTransitionError("j1", "completed", "paused"),
        NotQueuedError("j1", "running"),
        JobNotFoundError("j1"),
        CellBusyError("job j1 is running: jog refused"),
        PlanError.at("query.cell", 0, 0, "no cell 'x' here"),
        ProtectiveStopError("arm", "protective stop", code=3),
    ],
)
def test_our_errors_cross_as_their_own_class(exc: Exception) -> None:
    got = _across(exc)
    assert type(got) is type(exc)
    assert str(got) == str(exc)
    assert vars(got) == vars(exc)


def test_plain_pickling_would_fail() -> None:
    with pytest.raises(TypeError):
        pickle.loads(pickle.dumps(IllegalTransitionError("j1", "completed", "paused")))


def test_an_error_of_another_kind_arrives_as_a_runtime_error() -> None:
    got = _across(KeyError("x"))
    assert type(got) is RuntimeError
    assert "KeyError" in str(got)
