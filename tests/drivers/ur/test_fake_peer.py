"""UrArm against a fake RTDE peer that breaks the protocol: every case is a ProtocolError
(or, for a peer that goes quiet, a timeout), never a hang."""

from __future__ import annotations

import asyncio
import struct
from collections.abc import Iterator

import pytest

from drivers.errors import DeviceTimeoutError, ProtocolError
from drivers.ur import rtde
from drivers.ur.arm import UrArm

from .conftest import Cell

GOOD_TYPES = [
    "DOUBLE",
    "VECTOR6D",
    "VECTOR6D",
    "INT32",
    "INT32",
    "UINT32",
    "INT32",
    "INT32",
    "VECTOR6D",
]


def good_package(recipe_id: int = 1) -> bytes:
    values = (0.0, 0, 0, 0.2, 3.14, 0, 0, 0, 0, 0, 0, 0, 0, 7, 1, 1, 0, 0, 0, 0, 0, 0, 0, 0)
    return rtde.pack_packet(rtde.DATA_PACKAGE, struct.pack(">Bd6d6diiIii6d", recipe_id, *values))


async def fake_rtde(mode: str, reader: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
    """Answer the driver's handshake, misbehaving as ``mode`` says."""
    try:
        while True:
            size, ptype = rtde.HEADER.unpack(await reader.readexactly(rtde.HEADER_SIZE))
            payload = await reader.readexactly(size - rtde.HEADER_SIZE)
            if ptype == rtde.REQUEST_PROTOCOL_VERSION:
                if mode == "bad-version-reply":
                    w.write(rtde.pack_packet(ptype, b"\x01\x00"))
                else:
                    w.write(rtde.encode_accepted(ptype, mode != "refuse-version"))
            elif ptype == rtde.GET_URCONTROL_VERSION:
                w.write(rtde.encode_controller_version(rtde.ControllerVersion(5, 11, 0, 1)))
            elif ptype == rtde.CONTROL_PACKAGE_SETUP_OUTPUTS:
                types = list(GOOD_TYPES)
                if mode == "not-found":
                    types[1] = rtde.NOT_FOUND
                w.write(rtde.encode_setup_reply(ptype, 0 if mode == "not-found" else 1, types))
            elif ptype == rtde.CONTROL_PACKAGE_SETUP_INPUTS:  # the watchdog and the epoch
                w.write(rtde.encode_setup_reply(ptype, 1, ["INT32", "INT32"]))
            elif ptype == rtde.CONTROL_PACKAGE_START:
                w.write(rtde.encode_accepted(ptype, True))
                w.write(MISBEHAVIOUR[mode])
                await w.drain()
                if mode == "closed-mid-packet":
                    return
            del payload
    except (asyncio.IncompleteReadError, ConnectionError):
        pass
    finally:
        w.close()


def short_package() -> bytes:
    """A self-consistent frame 4 bytes shorter than the recipe's data package."""
    full = good_package()
    return struct.pack(">HB", len(full) - 4, rtde.DATA_PACKAGE) + full[3:-4]


MISBEHAVIOUR = {
    "short-data": short_package(),
    "size-below-header": struct.pack(">HB", 2, rtde.DATA_PACKAGE),
    "wrong-recipe": good_package(recipe_id=9),
    "unexpected-type": rtde.encode_accepted(rtde.CONTROL_PACKAGE_PAUSE, True),
    "closed-mid-packet": good_package()[:10],
    "quiet": b"",
    "bad-version-reply": b"",
    "refuse-version": b"",
    "not-found": b"",
}


@pytest.fixture
def fake_port(cell: Cell, request: pytest.FixtureRequest) -> Iterator[int]:
    mode: str = request.param
    writers: list[asyncio.StreamWriter] = []

    async def handler(reader: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        writers.append(w)
        await fake_rtde(mode, reader, w)

    async def start() -> asyncio.Server:
        return await asyncio.start_server(handler, "127.0.0.1", 0)

    server = cell.loop.run(start())

    async def stop() -> None:
        server.close()
        for w in writers:
            w.transport.abort()
        await server.wait_closed()
        await asyncio.sleep(0.01)

    try:
        yield server.sockets[0].getsockname()[1]
    finally:
        cell.loop.run(stop())


@pytest.mark.parametrize(
    ("fake_port", "match"),
    [
        ("short-data", "data package"),
        ("size-below-header", "smaller than its header"),
        ("wrong-recipe", "recipe 9"),
        ("unexpected-type", "unexpected packet type"),
        ("closed-mid-packet", "middle of a packet"),
        ("bad-version-reply", "protocol version|expected 1"),
        ("refuse-version", "refused RTDE protocol version 2"),
        ("not-found", "actual_TCP_pose"),
    ],
    indirect=["fake_port"],
)
def test_protocol_errors(cell: Cell, fake_port: int, match: str) -> None:
    arm = UrArm(cell.config(rtde_port=fake_port, timeout_s=1.0))
    with pytest.raises(ProtocolError, match=match):
        arm.connect()
    assert not arm.is_connected


@pytest.mark.parametrize("fake_port", ["quiet"], indirect=True)
def test_quiet_peer_times_out(cell: Cell, fake_port: int) -> None:
    arm = UrArm(cell.config(rtde_port=fake_port, timeout_s=0.2))
    with pytest.raises(DeviceTimeoutError, match="no RTDE data"):
        arm.connect()
