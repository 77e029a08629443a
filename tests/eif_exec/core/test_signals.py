"""SIGINT/SIGTERM as a stop request whose handler takes no lock (``eif_exec.core.signals``)."""

from __future__ import annotations

import os
import signal
import threading

import pytest

from eif_exec.core.signals import StopSignals


@pytest.mark.timeout(10)
def test_the_handler_returns_while_the_main_thread_holds_the_events_lock() -> None:
    """The worker's hang: the handler ran while the main thread held the stop event's lock
    (its ``wait`` re-taking it as the link's end of file set the event); ``Event.set`` in
    the handler then waited for ever. The handler now only records the signal."""
    stop = threading.Event()
    signals = StopSignals()
    lock: threading.Condition = stop._cond  # type: ignore[attr-defined]
    with lock:  # as inside Event.wait, re-taking its lock
        signals._on_signal(signal.SIGTERM, None)  # Event.set() here would never return
    assert signals.received == [signal.SIGTERM]
    assert not stop.is_set()
    assert signals.wait(stop) is True
    assert stop.is_set()


@pytest.mark.timeout(10)
def test_a_real_signal_stops_the_wait_and_the_old_handler_comes_back() -> None:
    before = signal.getsignal(signal.SIGTERM)
    stop = threading.Event()
    with StopSignals().install() as signals:
        assert signals.wait(stop, 0.05) is False  # nothing yet: the timeout
        os.kill(os.getpid(), signal.SIGTERM)
        assert signals.wait(stop) is True
    assert stop.is_set()
    assert signal.getsignal(signal.SIGTERM) is before


def test_another_thread_setting_the_event_ends_the_wait() -> None:
    stop = threading.Event()
    threading.Timer(0.05, stop.set).start()
    assert StopSignals().wait(stop, 5.0) is True
