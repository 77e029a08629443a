"""``UrServer``: the simulated UR controller on its TCP ports (Dashboard, primary and
secondary interfaces, realtime, RTDE), moving the TCP of a ``sim.world.World``. The subset,
exactly: ``docs/protocols/ur.md``.

It runs as asyncio tasks on the loop that called ``start`` (tests host it on a
``drivers.asyncloop.LoopThread``): the listeners, one handler per connection, the motion
tick, the primary/secondary state broadcast and the RTDE streams. Simulated time runs
``time_scale`` times faster than the wall clock (motion, the power-on and brake-release
delays, the 5 s before a protective stop may be unlocked, RTDE ``timestamp``); RTDE streams
at its requested wall-clock rate. The state is the ``Controller``'s, guarded by its lock,
so ``protective_stop``, ``freeze``, ``drop_connections`` and the state properties may be
called from any thread.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Awaitable, Callable
from dataclasses import replace
from pathlib import Path

from drivers.asyncloop import drain_pending_accepts
from drivers.ur import rtde
from drivers.ur.states import RobotMode, RuntimeState, SafetyStatus
from sim.ur.controller import Body, Controller, HoldRecord, MoveRecord, PressRecord
from sim.ur.dashboard import DashboardServer
from sim.ur.rtde import RtdeServer
from sim.ur.rtde_values import OutputValues
from sim.ur.secondary import STATE_PERIOD_S, SecondaryServer

TICK_S = 0.002  # wall-clock period of the motion loop
HANDLER_EXIT_S = 1.0  # how long stop() waits for connection handlers to end

Handler = Callable[[asyncio.StreamReader, asyncio.StreamWriter], Awaitable[None]]
SERVICES = ("dashboard", "primary", "secondary", "rtde", "realtime")
"""The controller's services, as PolyScope's Settings > Security > Services names them
(realtime: the realtime interface, 30003)."""


class UrServer:
    """The simulated controller. ``robot_mode`` is the mode it starts in (POWER_OFF, as a
    controller just booted; RUNNING to skip ``power on``/``brake release``);
    ``force_limit_n`` the load above which it protective-stops; ``rtde_frequency_hz`` the
    highest RTDE output rate a client may ask for; ``state_period_s`` the period of the
    primary/secondary robot state package (10 Hz on a controller); ``programs_dir`` where
    the dashboard's ``load`` finds programs (PolyScope's ``/programs``; None: none)."""

    def __init__(
        self,
        world: Body,
        *,
        time_scale: float = 1.0,
        rtde_frequency_hz: float = 125.0,
        force_limit_n: float = 150.0,
        robot_mode: RobotMode = RobotMode.POWER_OFF,
        state_period_s: float = STATE_PERIOD_S,
        programs_dir: Path | None = None,
    ) -> None:
        if time_scale <= 0 or rtde_frequency_hz <= 0:
            raise ValueError("time_scale and rtde_frequency_hz must be positive")
        self.controller = Controller(
            world,
            time_scale=time_scale,
            force_limit_n=force_limit_n,
            robot_mode=robot_mode,
            programs_dir=programs_dir,
        )
        values = OutputValues(self.controller)  # one joint solution for every client
        self.dashboard = DashboardServer(self.controller)
        self.secondary = SecondaryServer(self.controller, values, period_s=state_period_s)
        self.rtde = RtdeServer(
            self.controller, values, max_frequency_hz=rtde_frequency_hz, spawn=self._spawn
        )
        self._loop: asyncio.AbstractEventLoop | None = None
        self._servers: list[asyncio.Server] = []
        self._tasks: set[asyncio.Task[None]] = set()  # the motion loop, RTDE senders
        self._handlers: set[asyncio.Task[None]] = set()  # one per client connection
        self._writers: set[asyncio.StreamWriter] = set()
        self._listeners: dict[str, asyncio.Server] = {}  # by service, while enabled
        self._bound: dict[str, tuple[str, int, Handler]] = {}
        self._service_writers: dict[str, set[asyncio.StreamWriter]] = {n: set() for n in SERVICES}
        self.disabled_services: set[str] = set()

    # --- lifecycle ---------------------------------------------------------------------

    async def start(
        self,
        host: str = "127.0.0.1",
        dashboard_port: int = 0,
        secondary_port: int = 0,
        rtde_port: int = 0,
        realtime_port: int = 0,
        primary_port: int = 0,
    ) -> dict[str, int]:
        """Listen on the five ports (0 = ephemeral); returns the ports actually bound. The
        primary (30001) and secondary (30002) ports send the version message and the
        state, and take URScript; runtime exceptions go to primary clients only, as on a
        controller; the realtime port (30003) takes URScript and streams no realtime
        state."""
        self._loop = asyncio.get_running_loop()
        ports = {}
        for name, port, handler in (
            ("dashboard", dashboard_port, self.dashboard.handle),
            ("secondary", secondary_port, self.secondary.handle_secondary),
            ("rtde", rtde_port, self.rtde.handle),
            ("realtime", realtime_port, self.secondary.handle_realtime),
            ("primary", primary_port, self.secondary.handle_primary),
        ):
            tracked = self._tracked(handler, name)
            server = await asyncio.start_server(tracked, host, port)
            self._servers.append(server)
            self._listeners[name] = server
            ports[name] = server.sockets[0].getsockname()[1]
            self._bound[name] = (host, ports[name], tracked)
        self._spawn(self._tick_loop())
        self._spawn(self.secondary.broadcast())
        return ports

    async def stop(self) -> None:
        """Close the listeners and every connection, cancel every task. Idempotent."""
        await drain_pending_accepts(s for server in self._servers for s in server.sockets)
        for server in self._servers:
            server.close()
        for writer in list(self._writers):
            writer.transport.abort()
        tasks = list(self._tasks)
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        # Connection handlers end on their own once their transport is aborted (cancelling
        # them makes asyncio's stream callback log the CancelledError).
        handlers = list(self._handlers)
        if handlers:
            _, pending = await asyncio.wait(handlers, timeout=HANDLER_EXIT_S)
            for task in pending:
                task.cancel()
            await asyncio.gather(*handlers, return_exceptions=True)
        for server in self._servers:
            await server.wait_closed()
        self._servers.clear()

    def drop_connections(self) -> None:
        """Abort every client connection (the listeners stay). Thread-safe."""
        if self._loop is not None:
            self._loop.call_soon_threadsafe(self._abort_connections)

    def _abort_connections(self) -> None:
        for writer in list(self._writers):
            writer.transport.abort()

    def _spawn(self, coro: Awaitable[None]) -> asyncio.Task[None]:
        task: asyncio.Task[None] = asyncio.ensure_future(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)
        return task

    async def set_service_enabled(self, service: str, enabled: bool) -> None:
        """PolyScope's Settings > Security > Services (run on the server's loop): a
        disabled service stops listening (a client's connect is refused) and its open
        connections are dropped; enabled again, it listens on the same port."""
        if service not in SERVICES:
            raise ValueError(f"unknown service {service!r}: one of {', '.join(SERVICES)}")
        if not enabled and service not in self.disabled_services:
            self.disabled_services.add(service)
            server = self._listeners.pop(service, None)
            if server is not None:
                server.close()
            for writer in list(self._service_writers[service]):
                writer.transport.abort()
            if server is not None:  # (from 3.12 this waits for its connections: dropped first)
                await server.wait_closed()
            self.controller.add_log(f"Service disabled: {service}")
        elif enabled and service in self.disabled_services:
            host, port, tracked = self._bound[service]
            server = await asyncio.start_server(tracked, host, port)
            self._servers.append(server)
            self._listeners[service] = server
            self.disabled_services.discard(service)
            self.controller.add_log(f"Service enabled: {service}")

    def _tracked(self, handler: Handler, service: str) -> Handler:
        async def run(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            task = asyncio.current_task()
            assert task is not None
            self._handlers.add(task)
            self._writers.add(writer)
            self._service_writers[service].add(writer)
            try:
                await handler(reader, writer)
            except (ConnectionError, asyncio.IncompleteReadError, ValueError):
                pass  # the peer went away, or sent a line over the stream limit
            finally:
                self._service_writers[service].discard(writer)
                self._writers.discard(writer)
                writer.close()
                with contextlib.suppress(Exception, asyncio.CancelledError):
                    await writer.wait_closed()
                self._handlers.discard(task)

        return run

    async def _tick_loop(self) -> None:
        while True:
            self.controller.step()
            await asyncio.sleep(TICK_S)

    # --- state (thread-safe) -------------------------------------------------------------

    @property
    def world(self) -> Body:
        return self.controller.world

    @property
    def time_scale(self) -> float:
        return self.controller.time_scale

    @property
    def force_limit_n(self) -> float:
        return self.controller.force_limit_n

    @force_limit_n.setter
    def force_limit_n(self, value: float) -> None:
        self.controller.force_limit_n = value

    @property
    def max_frequency_hz(self) -> float:
        return self.rtde.max_frequency_hz

    @property
    def inputs(self) -> dict[str, rtde.Value]:
        """The input registers RTDE clients wrote, by variable name."""
        return self.controller.inputs

    @property
    def messages(self) -> list[rtde.TextMessage]:
        """The text messages clients sent on RTDE."""
        return self.rtde.messages

    @property
    def rejected(self) -> list[str]:
        """Why each refused program was refused."""
        return self.secondary.rejected

    def sim_time(self) -> float:
        """Simulated seconds since the server was created."""
        return self.controller.sim_time()

    @property
    def robot_mode(self) -> RobotMode:
        with self.controller.lock:
            return self.controller.mode

    @property
    def safety_status(self) -> SafetyStatus:
        with self.controller.lock:
            return self.controller.safety

    @property
    def runtime_state(self) -> RuntimeState:
        with self.controller.lock:
            return self.controller.runtime

    def output_int_register(self, index: int) -> int:
        with self.controller.lock:
            return self.controller.int_registers[index]

    def protective_stop(self, reason: str = "protective stop") -> None:
        """Raise a protective stop now (thread-safe): motion halts, the program is aborted,
        safety status PROTECTIVE_STOP until ``unlock protective stop``."""
        self.controller.protective_stop()

    def freeze(self, seconds: float) -> None:
        """Freeze the controller for ``seconds`` of wall time (thread-safe): it processes
        nothing (Dashboard, secondary and RTDE input wait in their sockets), streams no RTDE
        and does not move; its clock stands still, and on thawing it takes up what queued."""
        self.controller.freeze(seconds)

    def thaw(self) -> None:
        """End a freeze now (a test's freeze "until told", not a race with its length)."""
        self.controller.thaw()

    @property
    def frozen(self) -> bool:
        return self.controller.frozen

    @property
    def presses(self) -> list[PressRecord]:
        """What the controller saw of each press program, in order."""
        with self.controller.lock:
            return [replace(r) for r in self.controller.presses]  # snapshots

    @property
    def moves(self) -> list[MoveRecord]:
        """What the controller saw of each guarded move, in order."""
        with self.controller.lock:
            return [replace(r) for r in self.controller.moves]  # snapshots

    @property
    def holds(self) -> list[HoldRecord]:
        """What the controller saw of each watching hold (a press the client stopped)."""
        with self.controller.lock:
            return [replace(r) for r in self.controller.holds]  # snapshots

    def dashboard_reply(self, command: str) -> str:
        """The reply line to one Dashboard command (without the newline)."""
        return self.dashboard.reply(command)

    def output_values(self, names: tuple[str, ...]) -> dict[str, rtde.Value]:
        """The current value of each named output variable."""
        return self.rtde.output_values(names)
