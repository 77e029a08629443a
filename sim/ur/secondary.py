"""The simulated controller's secondary interface (port 30002): URScript in, as text; a
program the controller refuses is answered with a primary-protocol runtime exception to
every secondary client (``docs/protocols/ur.md``, "Secondary interface")."""

from __future__ import annotations

import asyncio

from drivers.ur import primary
from sim.ur.controller import Controller

MAX_PROGRAM_LINES = 10_000  # a longer ``def`` block is refused whole (ur_rtde's: 1175 lines)
_OPENS = ("def ", "thread ", "while ", "if ", "for ")


def _depth_change(line: str) -> int:
    """How a line changes the block depth: +1 for a line opening a block (``def``,
    ``while``, ``if`` ... ending in ``:``, a comment after it aside), -1 for ``end``;
    ``elif``/``else`` change nothing."""
    text = line.split("#", 1)[0].strip()
    if text == "end":
        return -1
    return 1 if text.endswith(":") and text.startswith(_OPENS) else 0


class SecondaryServer:
    """Secondary-interface connections to ``controller``. ``rejected``: why each refused
    program was refused, in order."""

    def __init__(self, controller: Controller) -> None:
        self.controller = controller
        self.rejected: list[str] = []
        self._clients: set[asyncio.StreamWriter] = set()

    async def handle(self, reader: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        """Serve one connection: a ``def ... end`` block (nested blocks counted to their
        own ``end``) is one program, any other non-blank line a program of its own."""
        self._clients.add(w)
        try:
            await self._read_programs(reader)
        finally:
            self._clients.discard(w)

    async def handle_realtime(self, reader: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        """Serve one connection to the realtime port: programs as on the secondary, but no
        primary-protocol messages back (a realtime client reads state packets only)."""
        await self._read_programs(reader)

    async def _read_programs(self, reader: asyncio.StreamReader) -> None:
        block: list[str] = []
        depth = 0
        skipping = False  # the rest of a block refused for its length
        while raw := await reader.readline():
            await self.controller.thawed()  # a frozen controller reads nothing
            line = raw.decode(errors="replace").rstrip("\r\n")
            if not block and not skipping and not line.strip():
                continue
            depth += _depth_change(line)
            if skipping:
                skipping = depth > 0
                continue
            block.append(line)
            if depth > 0 and len(block) < MAX_PROGRAM_LINES:
                continue
            if depth > 0:  # too long: refused whole, its remaining lines skipped
                block, skipping = [], True
                self._reject(MAX_PROGRAM_LINES, 1, f"program over {MAX_PROGRAM_LINES} lines")
                continue
            text, block, depth = "\n".join(block) + "\n", [], 0
            if (refused := self.controller.accept_program(text)) is not None:
                self._reject(*refused)

    def _reject(self, line: int, column: int, why: str) -> None:
        """Tell every secondary client that a program was refused (runtime exception)."""
        self.rejected.append(why)
        self.controller.add_log(f"Runtime exception: {why}")
        exc = primary.RuntimeException(line, column, why, int(self.controller.sim_time() * 1e6))
        packet = primary.encode_runtime_exception(exc)
        for writer in list(self._clients):
            writer.write(packet)
