"""The simulated controller's Dashboard server (port 29999): one text line in, one reply
line out, after a greeting; the command and reply strings are ``drivers.ur.dashboard``'s
(``docs/protocols/ur.md``, "Dashboard server")."""

from __future__ import annotations

import asyncio

from drivers.ur import dashboard as dash
from drivers.ur.states import RuntimeState
from sim.ur.controller import Controller

POLYSCOPE_VERSION = "URSoftware 5.11.0.108249 (Mar 25 2021)"
ROBOT_MODEL = "UR5"


class DashboardServer:
    """Dashboard connections to ``controller``."""

    def __init__(self, controller: Controller) -> None:
        self.controller = controller

    async def handle(self, reader: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        """Serve one connection until the client quits or goes away."""
        w.write((dash.GREETING + dash.NEWLINE).encode())
        while line := await reader.readline():
            await self.controller.thawed()  # a frozen controller answers nothing
            command = line.decode(dash.ENCODING, errors="replace").strip()
            reply = self.reply(command)
            w.write((reply + dash.NEWLINE).encode())
            await w.drain()
            if reply == dash.REPLY_DISCONNECTED:
                return

    def reply(self, command: str) -> str:
        """The reply line to one Dashboard command (without the newline). Commands are
        case-insensitive; the whole command is one step of the controller (its lock held)."""
        ctl = self.controller
        cmd = command.lower()
        with ctl.lock:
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
        if cmd == dash.PLAY:
            return dash.REPLY_STARTING if ctl.play() else dash.REPLY_FAILED + command
        if cmd == dash.STOP:
            return dash.REPLY_STOPPED if ctl.stop_program() else dash.REPLY_FAILED + command
        if cmd == dash.PAUSE:
            return dash.REPLY_PAUSING if ctl.pause() else dash.REPLY_FAILED + command
        if cmd == dash.RUNNING:
            playing = ctl.runtime == RuntimeState.PLAYING
            return dash.REPLY_RUNNING + ("true" if playing else "false")
        if cmd == dash.IS_IN_REMOTE_CONTROL:
            return "true"
        if cmd == dash.POLYSCOPE_VERSION.lower():
            return POLYSCOPE_VERSION
        if cmd == dash.GET_ROBOT_MODEL:
            return ROBOT_MODEL
        if cmd == dash.QUIT:
            return dash.REPLY_DISCONNECTED
        return dash.REPLY_NOT_UNDERSTOOD.format(command)
