"""UrArm against fake RTDE and Dashboard peers that break the protocol: every case is a
ProtocolError (or, for a peer that goes quiet or trickles, a timeout), never a hang."""

from __future__ import annotations

import asyncio
import itertools
import random
import struct
import time
from collections.abc import Awaitable, Callable, Iterator

import pytest

from drivers.errors import DeviceError, DeviceNotConnectedError, DeviceTimeoutError, ProtocolError
from drivers.ur import dashboard as dash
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
    "DOUBLE",  # target_speed_fraction
    "DOUBLE",  # payload
]


def good_package(recipe_id: int = 1) -> bytes:
    values = (0.0, 0, 0, 0.2, 3.14, 0, 0, 0, 0, 0, 0, 0, 0, 7, 1, 1, 0, 0, 0, 0, 0, 0, 0, 0)
    slider_payload = (1.0, 0.0)  # the speed slider at 100 %, no payload
    packed = struct.pack(">Bd6d6diiIii6ddd", recipe_id, *values, *slider_payload)
    return rtde.pack_packet(rtde.DATA_PACKAGE, packed)


TRICKLE_S = 0.25
"""A slow peer's pause between bytes: well inside the socket timeout of a read."""
PEER_LIFETIME_S = 30.0
"""A misbehaving peer gives up by itself after this long (the test has failed by then)."""
PEER_TIMEOUT_S = 1.0


def returned_in_time(elapsed_s: float, timeout_s: float) -> bool:
    """Generous for a loaded machine: the point is that the call returns at all."""
    return elapsed_s <= 3 * timeout_s + 1.0


async def trickle(w: asyncio.StreamWriter, data: bytes) -> None:
    for byte in data:
        w.write(bytes([byte]))
        await w.drain()
        await asyncio.sleep(TRICKLE_S)


async def fake_rtde(mode: str, reader: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
    """Answer the driver's handshake, misbehaving as ``mode`` says."""
    try:
        while True:
            size, ptype = rtde.HEADER.unpack(await reader.readexactly(rtde.HEADER_SIZE))
            payload = await reader.readexactly(size - rtde.HEADER_SIZE)
            if mode == "silent":
                await asyncio.sleep(PEER_LIFETIME_S)
                return
            if mode == "garbage":  # random bytes whose size field claims a long packet
                w.write(random.Random(13).randbytes(4096))
                await asyncio.sleep(PEER_LIFETIME_S)
                return
            if ptype == rtde.REQUEST_PROTOCOL_VERSION and mode == "trickled-handshake":
                await trickle(w, rtde.encode_accepted(ptype, True))
            elif ptype == rtde.REQUEST_PROTOCOL_VERSION and mode == "half-closed-mid-reply":
                w.write(rtde.encode_accepted(ptype, True)[:2])
                w.write_eof()  # our write side only
                await asyncio.sleep(PEER_LIFETIME_S)
                return
            elif ptype == rtde.REQUEST_PROTOCOL_VERSION:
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
                if mode == "trickled-data":  # data packages, a byte at a time
                    await trickle(w, b"".join(itertools.repeat(good_package(), 100)))
                    return
                w.write(MISBEHAVIOUR.get(mode, b""))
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


Peer = Callable[[str, asyncio.StreamReader, asyncio.StreamWriter], Awaitable[None]]


@pytest.fixture
def fake_port(cell: Cell, request: pytest.FixtureRequest) -> Iterator[int]:
    """A fake RTDE peer (``request.param``: its mode) or, for ``dashboard:MODE``, a fake
    Dashboard server; its port on 127.0.0.1."""
    mode: str = request.param
    peer: Peer = fake_rtde
    if mode.startswith("dashboard:"):
        peer, mode = fake_dashboard, mode.removeprefix("dashboard:")
    writers: list[asyncio.StreamWriter] = []

    async def handler(reader: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        writers.append(w)
        await peer(mode, reader, w)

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


def assert_connect_fails_in_time(arm: UrArm, error: type[DeviceError], match: str) -> None:
    """``connect`` raises ``error`` (matching ``match``) in time and leaves it closed."""
    started = time.monotonic()
    with pytest.raises(error, match=match):
        arm.connect()
    elapsed = time.monotonic() - started
    assert returned_in_time(elapsed, PEER_TIMEOUT_S), f"connect took {elapsed:.1f} s"
    assert not arm.is_connected


@pytest.mark.parametrize(
    ("fake_port", "error", "match"),
    [
        ("silent", DeviceTimeoutError, "no reply to packet"),
        ("trickled-handshake", DeviceTimeoutError, "no reply to packet"),
        ("garbage", DeviceTimeoutError, "no reply to packet"),
        ("half-closed-mid-reply", ProtocolError, "middle of a packet"),
        ("trickled-data", DeviceTimeoutError, "no RTDE data"),
    ],
    indirect=["fake_port"],
)
def test_rtde_peer_that_stalls_ends_connect_in_time(
    cell: Cell, fake_port: int, error: type[DeviceError], match: str
) -> None:
    arm = UrArm(cell.config(rtde_port=fake_port, timeout_s=PEER_TIMEOUT_S))
    assert_connect_fails_in_time(arm, error, match)


# -- a fake Dashboard server ------------------------------------------------------------------

GREETING = (dash.GREETING + "\n").encode()


async def fake_dashboard(mode: str, reader: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
    """Greet and answer each command line, misbehaving as ``mode`` says: the greeting
    (``greeting-*``) or the reply to the first command (``reply-*``)."""
    stage, _, how = mode.partition("-")
    try:
        if stage == "reply":
            w.write(GREETING)
        if stage == "greeting" or await reader.readline():
            answer = b"Robotmode: RUNNING\n" if stage == "reply" else GREETING
            if how == "trickled":
                await trickle(w, answer)
            elif how == "garbage":
                w.write(random.Random(13).randbytes(64).replace(b"\n", b"") + b"\n")
            elif how == "half-closed":
                w.write(answer[:5])
                w.write_eof()
            elif how != "silent":
                raise AssertionError(mode)
            await asyncio.sleep(PEER_LIFETIME_S)
    except ConnectionError:
        pass
    finally:
        w.close()


@pytest.mark.parametrize(
    ("fake_port", "error", "match"),
    [
        ("dashboard:greeting-silent", DeviceTimeoutError, "'greeting': no reply line"),
        ("dashboard:greeting-trickled", DeviceTimeoutError, "'greeting': no reply line"),
        ("dashboard:greeting-garbage", ProtocolError, "dashboard greeting"),
        ("dashboard:greeting-half-closed", ProtocolError, "middle of a line"),
    ],
    indirect=["fake_port"],
)
def test_dashboard_greeting_in_time(
    cell: Cell, fake_port: int, error: type[DeviceError], match: str
) -> None:
    arm = UrArm(cell.config(dashboard_port=fake_port, timeout_s=PEER_TIMEOUT_S))
    assert_connect_fails_in_time(arm, error, match)


@pytest.mark.parametrize(
    ("fake_port", "error", "match"),
    [
        ("dashboard:reply-silent", DeviceTimeoutError, "'robotmode': no reply line"),
        ("dashboard:reply-trickled", DeviceTimeoutError, "'robotmode': no reply line"),
        ("dashboard:reply-half-closed", ProtocolError, "middle of a line"),
    ],
    indirect=["fake_port"],
)
def test_dashboard_reply_in_time(
    cell: Cell, fake_port: int, error: type[DeviceError], match: str
) -> None:
    # RTDE and secondary from the simulated controller (running already), Dashboard fake
    arm = UrArm(
        cell.config(dashboard_port=fake_port, timeout_s=PEER_TIMEOUT_S, power_on_on_connect=False)
    )
    arm.connect()
    try:
        started = time.monotonic()
        with pytest.raises(error, match=match):
            arm.dashboard(dash.ROBOTMODE)
        elapsed = time.monotonic() - started
        assert returned_in_time(elapsed, PEER_TIMEOUT_S), f"reply took {elapsed:.1f} s"
        # the connection is closed: a late reply can never pass for the next command's
        with pytest.raises(DeviceNotConnectedError, match="dashboard not connected"):
            arm.dashboard(dash.ROBOTMODE)
    finally:
        arm.disconnect()
