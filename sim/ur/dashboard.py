"""The simulated controller's Dashboard server (port 29999): one text line in, one reply
line out, after a greeting; the command and reply strings are ``drivers.ur.dashboard``'s
(``docs/protocols/ur.md``, "Dashboard server")."""

from __future__ import annotations

import asyncio
from pathlib import Path, PurePosixPath

from drivers.ur import dashboard as dash
from drivers.ur.states import RuntimeState
from sim.ur.controller import Controller

POLYSCOPE_VERSION = "URSoftware 5.11.0.108249 (Mar 25 2021)"
ROBOT_MODEL = "UR5"  # what a UR5e answers: the model without the series letter
SERIAL_NUMBER = "20215500001"  # year, model (55: a UR5e), number; UR's clients expect "20..."
PROGRAMS_DIR = "/programs/"  # where PolyScope looks for a relative program path


class DashboardServer:
    """Dashboard connections to ``controller``."""

    def __init__(self, controller: Controller) -> None:
        self.controller = controller

    async def handle(self, reader: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        """Serve one connection until the client quits or goes away."""
        w.write((dash.GREETING + dash.NEWLINE).encode())
        with self.controller.lock:
            opened_remote = self.controller.remote_control  # decided as the connection opens
        while line := await reader.readline():
            await self.controller.thawed()  # a frozen controller answers nothing
            command = line.decode(dash.ENCODING, errors="replace").strip()
            reply = self.reply(command, opened_remote=opened_remote)
            w.write((reply + dash.NEWLINE).encode())
            await w.drain()
            if reply == dash.REPLY_DISCONNECTED:
                return

    def reply(self, command: str, *, opened_remote: bool = True) -> str:
        """The reply line to one Dashboard command (without the newline). Commands are
        case-insensitive; the whole command is one step of the controller (its lock held).
        In local control, or on a connection opened in local control (``opened_remote``
        False), a command that acts is refused (``REPLY_NOT_REMOTE``)."""
        ctl = self.controller
        cmd = command.lower()
        with ctl.lock:
            acts = cmd in dash.REMOTE_ONLY or (
                cmd.startswith(dash.LOAD + " ") and not cmd.startswith("load installation")
            )
            if acts and not (ctl.remote_control and opened_remote):
                return dash.REPLY_NOT_REMOTE
            if cmd == dash.POWER_ON:
                ctl.power_on()
                return dash.REPLY_POWERING_ON
            if cmd == dash.POWER_OFF:
                ctl.power_off()
                return dash.REPLY_POWERING_OFF
            if cmd == dash.BRAKE_RELEASE:
                ctl.brake_release()
                return dash.REPLY_BRAKE_RELEASING
            if cmd == dash.ROBOTMODE:
                return dash.REPLY_ROBOTMODE + ctl.mode.name
            if cmd == dash.SAFETYSTATUS:
                return dash.REPLY_SAFETYSTATUS + ctl.safety.name
            if cmd == dash.SAFETYMODE:
                return dash.REPLY_SAFETYMODE + ctl.safety.name
            if cmd == dash.UNLOCK_PROTECTIVE_STOP:
                if not ctl.unlock_protective_stop():
                    return dash.REPLY_UNLOCK_TOO_SOON
                return dash.REPLY_UNLOCKING
            if cmd == dash.CLOSE_SAFETY_POPUP:
                return dash.REPLY_CLOSING_SAFETY_POPUP
            if cmd == dash.CLOSE_POPUP:
                return dash.REPLY_CLOSING_POPUP
            return self._program_command(cmd, command)

    def _program_command(self, cmd: str, command: str) -> str:
        ctl = self.controller
        verb, _, arg = command.strip().partition(" ")
        arg = arg.strip()
        if verb.lower() == dash.ADD_TO_LOG.lower():
            if not arg:
                return dash.REPLY_NO_LOG
            ctl.add_log(arg)
            return dash.REPLY_ADDED_LOG
        if verb.lower() == dash.POPUP:
            return dash.REPLY_SHOWING_POPUP
        if verb.lower() == dash.LOAD and arg and not cmd.startswith("load installation"):
            return self._load(arg)
        if cmd == dash.PROGRAM_STATE.lower():
            return f"{ctl.runtime.name} {self._program_name()}"
        if cmd == dash.GET_LOADED_PROGRAM:
            if ctl.loaded_program is None:
                return dash.REPLY_NO_PROGRAM_LOADED
            return dash.REPLY_LOADED_PROGRAM + ctl.loaded_program
        if cmd == dash.IS_PROGRAM_SAVED.lower():
            saved = ctl.loaded_program is not None  # an unnamed program was never saved
            return f"{'true' if saved else 'false'} {self._program_name()}"
        if cmd == dash.GET_SERIAL_NUMBER:
            return SERIAL_NUMBER
        if cmd == dash.RESTART_SAFETY:
            ctl.restart_safety()
            return dash.REPLY_RESTARTING_SAFETY
        if cmd == dash.SHUTDOWN:
            ctl.power_off()  # the simulator itself runs on
            return dash.REPLY_SHUTTING_DOWN
        if cmd == dash.PLAY:
            ok = ctl.play_loaded() is None
            return dash.REPLY_STARTING if ok else dash.REPLY_FAILED + command
        if cmd == dash.STOP:
            return dash.REPLY_STOPPED if ctl.stop_program() else dash.REPLY_FAILED + command
        if cmd == dash.PAUSE:
            return dash.REPLY_PAUSING if ctl.pause() else dash.REPLY_FAILED + command
        if cmd == dash.RUNNING:
            playing = ctl.runtime == RuntimeState.PLAYING
            return dash.REPLY_RUNNING + ("true" if playing else "false")
        if cmd == dash.IS_IN_REMOTE_CONTROL:
            return "true" if ctl.remote_control else "false"
        if cmd == dash.POLYSCOPE_VERSION.lower():
            return POLYSCOPE_VERSION
        if cmd == dash.GET_ROBOT_MODEL:
            return ROBOT_MODEL
        if cmd == dash.QUIT:
            return dash.REPLY_DISCONNECTED
        return dash.REPLY_NOT_UNDERSTOOD.format(command)

    def _program_name(self) -> str:
        loaded = self.controller.loaded_program
        return dash.UNNAMED_PROGRAM if loaded is None else loaded.rsplit("/", 1)[-1]

    def _load(self, path: str) -> str:
        """``load``: a ``.urp`` under ``/programs/`` (a relative path is there) that is a
        file in the controller's ``programs_dir``; anything else is not found. The running
        program is stopped."""
        full = path if path.startswith("/") else PROGRAMS_DIR + path
        file = self._program_file(full)
        if file is None:
            return dash.REPLY_FILE_NOT_FOUND + full
        self.controller.stop_program()
        self.controller.loaded_program, self.controller.loaded_file = full, file
        return dash.REPLY_LOADING + full

    def _program_file(self, full: str) -> Path | None:
        root = self.controller.programs_dir
        if root is None or not full.endswith(".urp") or not full.startswith(PROGRAMS_DIR):
            return None
        parts = PurePosixPath(full[len(PROGRAMS_DIR) :]).parts
        if not parts or any(p in ("..", ".") for p in parts):
            return None
        file = root.joinpath(*parts)
        return file if file.is_file() else None
