"""``FencedArm``: a fleet worker's arm, which sends no motion once its cell's lease is lost.

A worker whose lease on its cell is lost (or about to be: it could not renew it in time)
must not drive the arm any more, since the lease may pass to another worker. ``lose``
stops the arm through the controller's stop path (``Arm.abort``: the motion stopped and
every motion sent revoked) and from then on every ``move_linear``, ``move_path`` and
``press`` raises ``LeaseLostDeviceError`` (a ``DeviceError`` the executor does not
retry), so a step in progress ends rather than sending its next motion. ``regain`` lets
motion through again (the worker holds the lease once more). Everything else is the arm's
own.
"""

from __future__ import annotations

import logging
import threading
from typing import Any, cast

from drivers.base import Arm
from drivers.errors import DeviceError

log = logging.getLogger(__name__)


class LeaseLostDeviceError(DeviceError):
    """A motion refused: the worker has lost its cell's lease."""


class FencedArm:
    def __init__(self, arm: Arm) -> None:
        self._arm = arm
        self._lock = threading.Lock()
        self.lost: str | None = None
        """Why no motion is sent (``None``: it is)."""

    @property
    def inner(self) -> Arm:
        return self._arm

    def lose(self, reason: str) -> bool:
        """Refuse motion from now on and stop the arm; whether the controller confirmed."""
        with self._lock:
            self.lost = reason
        confirmed = self._arm.abort()
        log.error("arm stopped (%s): %s", "confirmed" if confirmed else "NOT confirmed", reason)
        return confirmed

    def regain(self) -> None:
        with self._lock:
            self.lost = None

    def _check(self) -> None:
        lost = self.lost
        if lost is not None:
            raise LeaseLostDeviceError("arm", f"no motion: {lost}")

    def move_linear(self, *args: Any, **kwargs: Any) -> Any:
        self._check()
        return self._arm.move_linear(*args, **kwargs)

    def move_path(self, *args: Any, **kwargs: Any) -> Any:
        self._check()
        return self._arm.move_path(*args, **kwargs)

    def press(self, *args: Any, **kwargs: Any) -> Any:
        self._check()
        return self._arm.press(*args, **kwargs)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._arm, name)


def fenced(arm: Arm) -> tuple[Arm, FencedArm]:
    """The arm to give the executor, and its fence."""
    fence = arm if isinstance(arm, FencedArm) else FencedArm(arm)
    return cast(Arm, fence), fence
