"""What one running app holds (built by the lifespan, reached through ``deps``)."""

from __future__ import annotations

import contextlib
import threading
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

from api.fleet import JobDesk
from api.hub import EventHub
from api.metrics import Metrics
from api.settings import Settings
from eif_exec.core.geometry import Pose
from eif_exec.events import Event, FrameEvent
from eif_exec.executor.cellservice import CellService, LiveFrame
from eif_exec.executor.link import CellStatus
from eif_exec.sources import PlanLibrary
from eif_exec.store.base import JobStore

if TYPE_CHECKING:
    from api.notify import Notifier
    from sim.cell import SimCell


class CellFace(Protocol):
    """What the cell routes ask of the app's cell (``link.ServiceCell`` in this process,
    ``embedded.WorkerCell`` in the worker process)."""

    @property
    def name(self) -> str: ...

    def status(self) -> CellStatus: ...

    def capture(self) -> LiveFrame: ...

    def jog(self, dx_mm: float = 0.0, dy_mm: float = 0.0, dyaw_deg: float = 0.0) -> Pose: ...

    def recover(self) -> list[str]: ...

    def plates(self) -> tuple[Pose, Pose]: ...

    def set_plates(self, poses: dict[str, Pose]) -> None: ...


@dataclass
class ServiceState:
    """The store, the job desk (and the local cell's service), the metrics and the closing
    flag of one app."""

    settings: Settings
    store: JobStore
    service: JobDesk
    """The job requests: the local cell's ``CellService``, or a ``FleetDesk`` (no cell)."""
    local: CellService | None
    """The cell service this process runs (``--one-process``; ``None``: the cell runs in a
    worker process, or this is an API of workers elsewhere)."""
    cell: CellFace | None
    """The cell of this app, here or in its worker process (``None``: a fleet's API)."""
    metrics: Metrics
    library: PlanLibrary
    hub: EventHub
    """The job events, handed to the loop once each, for the SSE streams."""
    sim: SimCell | None = None
    notifier: Notifier | None = None
    """The webhooks' and Apprise targets' deliveries (``None``: none set)."""
    closing: threading.Event = field(default_factory=threading.Event)
    resources: contextlib.ExitStack = field(default_factory=contextlib.ExitStack)
    """What ``close_state`` undoes after the service stops: the cell, the simulated cell,
    the store (in reverse order of opening)."""

    def on_event(self, event: Event | FrameEvent) -> None:
        """The service listener: the metrics (the worker's or the link's thread)."""
        self.metrics.on_event(event)
