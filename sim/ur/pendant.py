"""The simulated controller's teach pendant: what an operator does on PolyScope (and its
hardware: the e-stop button, a safeguard's light curtain), over a small text protocol of
the simulator's own, so another process (``eif-exec sim pendant --cell CELL.yaml
ACTION``) can put a running ``sim serve`` in each state a real controller can be in
(``docs/protocols/ur.md``, "The simulator's pendant").

One line in, ``ACTION [ARGUMENT]``, one line out: ``ok <state>`` (the state a JSON object
after the action: robot mode, safety status, runtime state, remote control, the disabled
services, the speed slider) or ``error <why>``. The pendant's own port is not one of the
controller's services: disabling every one of them leaves it up, so they can be enabled
again.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import socket
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from sim.ur.server import SERVICES, UrServer

ENCODING = "utf-8"
TIMEOUT_S = 5.0


@dataclass(frozen=True)
class Action:
    name: str
    argument: str | None  # what the argument is, for the help; None: takes none
    help: str


ACTIONS = (
    Action("state", None, "print the controller's state"),
    Action("local", None, "local control: the Dashboard refuses commands, scripts are ignored"),
    Action("remote", None, "remote control (the simulator starts in it)"),
    Action("protective-stop", None, "a protective stop (unlock no sooner than 5 s after it)"),
    Action("safeguard-stop", None, "a safeguard stop: the program pauses while it lasts"),
    Action("safeguard-clear", None, "the safeguard clears: the paused program resumes"),
    Action("estop", None, "press the emergency stop: the program ends, the arm powers off"),
    Action("estop-release", None, "release the emergency stop (then power on, brake release)"),
    Action("power-off", None, "power the arm off"),
    Action("power-on", None, "power on and release the brakes (the arm RUNNING)"),
    Action("disable-service", "NAME", "Settings > Security > Services: refuse connections"),
    Action("enable-service", "NAME", "the service accepts connections again"),
    Action("speed", "FRACTION", "the speed slider, 0 to 1"),
)
_BY_NAME = {a.name: a for a in ACTIONS}


def state(server: UrServer) -> dict[str, object]:
    """The controller's state as the pendant shows it."""
    ctl = server.controller
    with ctl.lock:
        return {
            "robot_mode": ctl.mode.name,
            "safety_status": ctl.safety.name,
            "runtime_state": ctl.runtime.name,
            "remote_control": ctl.remote_control,
            "disabled_services": sorted(server.disabled_services),
            "speed_fraction": ctl.speed_fraction,
        }


async def apply(server: UrServer, line: str) -> str:
    """Do one pendant action (a line of the protocol), on the server's loop; the reply."""
    words = line.split()
    if not words:
        return "error empty action"
    name, args = words[0].lower(), words[1:]
    action = _BY_NAME.get(name)
    if action is None:
        return f"error unknown action {name!r}: one of {', '.join(_BY_NAME)}"
    if len(args) != (0 if action.argument is None else 1):
        usage = name if action.argument is None else f"{name} {action.argument}"
        return f"error usage: {usage}"
    ctl = server.controller
    try:
        if name == "speed":
            ctl.set_speed_fraction(_fraction(args[0]))
        elif name in ("disable-service", "enable-service"):
            service = args[0].lower()
            if service not in SERVICES:
                return f"error unknown service {service!r}: one of {', '.join(SERVICES)}"
            await server.set_service_enabled(service, name == "enable-service")
        else:
            _SIMPLE[name](server)
    except ValueError as e:
        return f"error {e}"
    return "ok " + json.dumps(state(server))


def _fraction(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"speed: not a number: {text!r}") from None
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"speed: {value:g} is not between 0 and 1")
    return value


_SIMPLE: dict[str, Callable[[UrServer], None]] = {
    "state": lambda s: None,
    "local": lambda s: s.controller.set_remote_control(False),
    "remote": lambda s: s.controller.set_remote_control(True),
    "protective-stop": lambda s: s.controller.protective_stop(),
    "safeguard-stop": lambda s: s.controller.safeguard_stop(),
    "safeguard-clear": lambda s: s.controller.safeguard_clear(),
    "estop": lambda s: s.controller.emergency_stop(),
    "estop-release": lambda s: s.controller.emergency_release(),
    "power-off": lambda s: s.controller.power_off(),
    "power-on": lambda s: s.controller.brake_release(),
}


class PendantServer:
    """Pendant connections to ``server`` (run on its event loop)."""

    def __init__(self, server: UrServer) -> None:
        self.server = server
        self._listener: asyncio.Server | None = None

    async def start(self, host: str = "127.0.0.1", port: int = 0) -> int:
        self._listener = await asyncio.start_server(self._handle, host, port)
        bound: int = self._listener.sockets[0].getsockname()[1]
        return bound

    async def stop(self) -> None:
        if self._listener is not None:
            self._listener.close()
            await self._listener.wait_closed()
            self._listener = None

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            while line := await reader.readline():
                reply = await apply(self.server, line.decode(ENCODING, errors="replace").strip())
                writer.write((reply + "\n").encode(ENCODING))
                await writer.drain()
        except (ConnectionError, ValueError):
            pass
        finally:
            writer.close()


# --- the client side (``eif-exec sim pendant``) -------------------------------------------


def address_file(cell_config: str | Path) -> Path:
    """Where ``sim serve`` writes the pendant's address for the cell config it wrote."""
    return Path(f"{cell_config}.pendant.json")


def write_address(cell_config: str | Path, host: str, port: int) -> Path:
    path = address_file(cell_config)
    path.write_text(json.dumps({"host": host, "port": port}) + "\n", encoding=ENCODING)
    return path


def read_address(cell_config: str | Path) -> tuple[str, int]:
    """The pendant's address for ``cell_config``; ``ValueError`` saying what is wrong."""
    path = address_file(cell_config)
    try:
        data = json.loads(path.read_text(encoding=ENCODING))
        return str(data["host"]), int(data["port"])
    except FileNotFoundError:
        raise ValueError(
            f"{path}: not found: is {cell_config} a cell config 'eif-exec sim serve "
            "--cell-out' wrote, and is that simulator running?"
        ) from None
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{path}: not a pendant address ({e})") from None


def send(host: str, port: int, line: str, timeout_s: float = TIMEOUT_S) -> str:
    """One action; the reply line (``ok ...`` / ``error ...``). ``OSError`` if the
    simulator cannot be reached."""
    with socket.create_connection((host, port), timeout=timeout_s) as sock:
        sock.sendall((line.strip() + "\n").encode(ENCODING))
        reply = b""
        while not reply.endswith(b"\n"):
            chunk = sock.recv(4096)
            if not chunk:
                break
            reply += chunk
    return reply.decode(ENCODING, errors="replace").strip()


def add_arguments(sp: argparse.ArgumentParser) -> None:
    """``eif-exec sim pendant``'s arguments."""
    sp.add_argument(
        "--cell",
        required=True,
        metavar="CELL.yaml",
        help="the cell config 'eif-exec sim serve --cell-out' wrote (its pendant's address "
        "is next to it, in CELL.yaml.pendant.json)",
    )
    sp.add_argument(
        "action",
        metavar="ACTION",
        help="; ".join(
            f"{a.name}{' ' + a.argument if a.argument else ''}: {a.help}" for a in ACTIONS
        ),
    )
    sp.add_argument("argument", nargs="?", metavar="ARG", help="the action's argument")


def run(args: argparse.Namespace, out: TextIO, err: TextIO = sys.stderr) -> int:
    """Send one action; print the state after it (JSON). 0 done, 1 refused or unreachable."""
    line = args.action if args.argument is None else f"{args.action} {args.argument}"
    try:
        host, port = read_address(args.cell)
        reply = send(host, port, line)
    except ValueError as e:
        err.write(f"eif-exec sim pendant: {e}\n")
        return 1
    except OSError as e:
        err.write(f"eif-exec sim pendant: the simulator's pendant at {host}:{port}: {e}\n")
        return 1
    verdict, _, rest = reply.partition(" ")
    if verdict != "ok":
        err.write(f"eif-exec sim pendant: {line}: {rest or reply}\n")
        return 1
    out.write(rest + "\n")
    return 0
