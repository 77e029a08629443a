"""``ModbusTool`` against the simulated tool over loopback TCP, and against fake raw-socket
peers that misbehave: every fault is a ``DeviceError`` within the configured timeout."""

from __future__ import annotations

import asyncio
import random
import socket
import time
from collections.abc import Callable, Iterator

import pytest

from drivers.asyncloop import LoopThread
from drivers.base import ToolStatus
from drivers.errors import (
    DeviceError,
    DeviceNotConnectedError,
    DeviceTimeoutError,
    ProtocolError,
    ToolFault,
)
from drivers.tool import registers as reg
from drivers.tool.config import ModbusToolConfig
from drivers.tool.modbus import ModbusExceptionError, ModbusTool
from sim.tool_modbus import ModbusToolServer
from tests.conftest import ForceWorld

FAST_TIMEOUT_S = 0.3
SHUTDOWN_TICKS = 3


def config(port: int, **kw: object) -> ModbusToolConfig:
    return ModbusToolConfig.model_validate({"type": "modbus", "port": port, **kw})


@pytest.fixture
def loop() -> Iterator[LoopThread]:
    with LoopThread("test-tool-peer") as lt:
        yield lt


@pytest.fixture
def world() -> ForceWorld:
    return ForceWorld()


@pytest.fixture
def server(loop: LoopThread, world: ForceWorld) -> Iterator[ModbusToolServer]:
    srv = ModbusToolServer(world)
    loop.run(srv.start())
    yield srv
    loop.run(srv.stop())


@pytest.fixture(params=["tcp", "rtu-over-tcp"])
def tool(
    request: pytest.FixtureRequest, loop: LoopThread, world: ForceWorld
) -> Iterator[ModbusTool]:
    transport = request.param
    srv = ModbusToolServer(world, framer="rtu" if transport == "rtu-over-tcp" else "socket")
    port = loop.run(srv.start())
    tl = ModbusTool(config(port, transport=transport))
    tl.connect()
    try:
        yield tl
    finally:
        tl.disconnect()
        loop.run(srv.stop())


# -- against the simulated tool ---------------------------------------------------------------


def test_led_round_trip(tool: ModbusTool, world: ForceWorld) -> None:
    tool.set_led(True, 40)
    assert world.tool.led_on
    assert world.tool.led_brightness_pct == 40
    status = tool.status()
    assert status.led_on
    assert status.led_brightness_pct == 40
    tool.set_led(False, 0)
    assert not world.tool.led_on
    assert not tool.status().led_on


def test_camera_power(tool: ModbusTool, world: ForceWorld) -> None:
    tool.set_camera_power(False)
    assert not world.tool.camera_on
    assert not tool.status().camera_on
    tool.set_camera_power(True)
    assert world.tool.camera_on


def test_force_follows_world(tool: ModbusTool, world: ForceWorld) -> None:
    world.force = 12.34
    assert tool.force_n() == pytest.approx(12.34)
    assert tool.status().contact
    world.force = -3.0
    assert tool.force_n() == pytest.approx(-3.0)
    assert not tool.status().contact


def test_status_block(tool: ModbusTool) -> None:
    status = tool.status()
    assert status == ToolStatus(
        ready=True,
        led_on=False,
        led_brightness_pct=100,
        camera_on=True,
        contact=False,
        fault=False,
        fault_code=0,
        force_n=0.0,
        firmware="1.2.0",
    )


def test_fault_and_clear(tool: ModbusTool, world: ForceWorld) -> None:
    world.tool.fault_code = int(reg.FaultCode.CAMERA_POWER)
    with pytest.raises(ToolFault) as info:
        tool.check()
    assert info.value.code == reg.FaultCode.CAMERA_POWER
    assert not tool.status().ready
    tool.clear_fault()
    assert world.tool.fault_code == 0
    assert tool.check().ready


def test_brightness_over_100_is_illegal_value(tool: ModbusTool, world: ForceWorld) -> None:
    with pytest.raises(ModbusExceptionError) as info:
        tool.set_led(True, 101)
    assert info.value.code == reg.ModbusExceptionCode.ILLEGAL_DATA_VALUE
    assert not world.tool.led_on  # all or nothing
    assert world.tool.led_brightness_pct == 100
    assert tool.is_connected


def test_outside_the_map_is_illegal_address(tool: ModbusTool) -> None:
    reads: list[tuple[Callable[[int, int], list[int]], int, int]] = [
        (tool.read_input_registers, reg.STATUS_END, 1),
        (tool.read_input_registers, reg.STATUS_BASE, reg.STATUS_COUNT + 1),
        (tool.read_holding_registers, reg.STATUS_BASE, 1),  # input, not holding
        (tool.read_input_registers, reg.COMMAND_BASE, 1),
        (tool.read_holding_registers, 1500, 1),
    ]
    for read, address, count in reads:
        with pytest.raises(ModbusExceptionError) as info:
            read(address, count)
        assert info.value.code == reg.ModbusExceptionCode.ILLEGAL_DATA_ADDRESS
    with pytest.raises(ModbusExceptionError) as write_info:
        tool.write_register(reg.REG_FORCE, 1)
    assert write_info.value.code == reg.ModbusExceptionCode.ILLEGAL_DATA_ADDRESS


def test_unencodable_value_is_refused_locally(tool: ModbusTool) -> None:
    with pytest.raises(ValueError, match="16-bit"):
        tool.set_led(True, -1)


def test_wrong_unit_id(loop: LoopThread, server: ModbusToolServer) -> None:
    assert server.port is not None
    with (
        ModbusTool(config(server.port, device_id=5)) as tl,
        pytest.raises(ModbusExceptionError) as info,
    ):
        tl.status()
    assert info.value.code == reg.ModbusExceptionCode.GATEWAY_TARGET_NO_RESPONSE


def test_server_gone(loop: LoopThread, server: ModbusToolServer) -> None:
    assert server.port is not None
    tl = ModbusTool(config(server.port, timeout_s=FAST_TIMEOUT_S))
    tl.connect()
    try:
        assert tl.force_n() == 0.0
        loop.run(server.stop())
        with pytest.raises((DeviceNotConnectedError, DeviceTimeoutError)):
            tl.force_n()
        with pytest.raises(DeviceNotConnectedError):
            tl.force_n()
        assert not tl.is_connected
    finally:
        tl.disconnect()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_connection_refused() -> None:
    tl = ModbusTool(config(free_port(), timeout_s=FAST_TIMEOUT_S))
    with pytest.raises(DeviceNotConnectedError):
        tl.connect()
    assert not tl.is_connected
    with pytest.raises(DeviceNotConnectedError):
        tl.status()


def test_serial_without_port_is_not_connected() -> None:
    tl = ModbusTool(ModbusToolConfig(type="modbus", transport="serial"))
    with pytest.raises(DeviceNotConnectedError):
        tl.connect()


def test_reconnect(tool: ModbusTool) -> None:
    tool.disconnect()
    tool.disconnect()  # idempotent
    with pytest.raises(DeviceNotConnectedError):
        tool.force_n()
    tool.connect()
    assert tool.status().firmware == "1.2.0"


# -- against misbehaving raw-socket peers -----------------------------------------------------

Reply = Callable[[bytes], tuple[bytes, bool]]
"""A fake peer's answer to one request: bytes to send (maybe none) and whether to close."""


TRICKLE_S = 0.05
"""A slow peer's pause between the bytes of an answer (the whole answer outlasts the call)."""


class FakePeer:
    """A TCP peer that answers each request with ``reply`` (on the test's loop thread),
    a byte every ``trickle_s`` if set; ``half_close``: after the answer, close only its
    write side (the driver can still send, nothing more comes back)."""

    def __init__(self, reply: Reply, *, trickle_s: float | None = None, half_close: bool = False):
        self.reply = reply
        self.trickle_s = trickle_s
        self.half_close = half_close
        self._server: asyncio.Server | None = None
        self._writers: list[asyncio.StreamWriter] = []

    async def start(self) -> int:
        self._server = await asyncio.start_server(self._handle, "127.0.0.1", 0)
        return int(self._server.sockets[0].getsockname()[1])

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._writers.append(writer)
        try:
            while request := await reader.read(512):
                data, close = self.reply(request)
                for part in [data] if self.trickle_s is None else [bytes([b]) for b in data]:
                    writer.write(part)
                    await writer.drain()
                    if self.trickle_s is not None:
                        await asyncio.sleep(self.trickle_s)
                if self.half_close and writer.can_write_eof():
                    writer.write_eof()
                    continue  # keep reading what the driver sends, answer nothing
                if close:
                    break
        except ConnectionError:
            pass
        finally:
            writer.close()

    async def stop(self) -> None:
        if self._server is not None:
            self._server.close()
        for writer in self._writers:
            writer.close()
        for _ in range(SHUTDOWN_TICKS):
            await asyncio.sleep(0)


def mbap(request: bytes, pdu: bytes, *, tid: bytes | None = None) -> bytes:
    """A Modbus TCP answer to ``request``: its transaction and unit id, then ``pdu``."""
    head = tid if tid is not None else request[:2]
    return head + b"\x00\x00" + (len(pdu) + 1).to_bytes(2, "big") + request[6:7] + pdu


def good_status(request: bytes) -> bytes:
    words = reg.encode_status(
        led_on=False,
        brightness_pct=1,
        camera_on=True,
        fault_code=0,
        force_n=1.0,
        firmware=(9, 9, 9),
    ).registers()
    body = bytes([reg.FC_READ_INPUT, 2 * len(words)]) + b"".join(
        w.to_bytes(2, "big") for w in words
    )
    return mbap(request, body)


REPLIES: dict[str, tuple[Reply, type[DeviceError]]] = {
    "silent": (lambda r: (b"", False), DeviceTimeoutError),
    "drops the connection": (lambda r: (b"", True), DeviceNotConnectedError),
    "unknown function code": (lambda r: (mbap(r, b"\x55\x00\x00"), False), ProtocolError),
    "byte count past the frame": (
        lambda r: (mbap(r, bytes([reg.FC_READ_INPUT, 16, 0, 1])), False),
        ProtocolError,
    ),
    "too few registers": (
        lambda r: (mbap(r, bytes([reg.FC_READ_INPUT, 2, 0, 1])), False),
        ProtocolError,
    ),
    "other transaction id": (
        lambda r: (mbap(r, b"\x04\x02\x00\x01", tid=b"\xbe\xef"), False),
        DeviceTimeoutError,
    ),
    "truncated, then silent": (lambda r: (good_status(r)[:11], False), DeviceTimeoutError),
    "truncated, then closed": (lambda r: (good_status(r)[:11], True), ProtocolError),
    "trickled answer": (lambda r: (good_status(r), False), DeviceTimeoutError),
    "random bytes": (lambda r: (random.Random(13).randbytes(64), False), DeviceTimeoutError),
    # pymodbus skips what is not a Modbus frame: the call ends at its deadline
    "wrong protocol": (lambda r: (b"HTTP/1.1 400 Bad Request\r\n\r\n", False), DeviceTimeoutError),
    "half-closed mid-frame": (lambda r: (good_status(r)[:11], False), ProtocolError),
}
PEER_OPTIONS: dict[str, dict[str, float | bool]] = {
    "trickled answer": {"trickle_s": TRICKLE_S},
    "half-closed mid-frame": {"half_close": True},
}


def returned_in_time(elapsed_s: float, timeout_s: float) -> bool:
    """Generous for a loaded machine: the point is that the call returns at all."""
    return elapsed_s <= 3 * timeout_s + 1.0


@pytest.mark.parametrize("case", list(REPLIES))
@pytest.mark.parametrize("retries", [0, 1])
def test_misbehaving_peer(loop: LoopThread, case: str, retries: int) -> None:
    reply, error = REPLIES[case]
    peer = FakePeer(reply, **PEER_OPTIONS.get(case, {}))  # type: ignore[arg-type]
    port = loop.run(peer.start())
    tl = ModbusTool(config(port, timeout_s=FAST_TIMEOUT_S, retries=retries))
    try:
        tl.connect()
        started = time.monotonic()
        with pytest.raises(error):
            tl.status()
        elapsed = time.monotonic() - started
        assert returned_in_time(elapsed, FAST_TIMEOUT_S), f"status took {elapsed:.1f} s"
        # whatever happened, the next call fails cleanly too (or works if still connected)
        with pytest.raises(DeviceError):
            tl.status()
    finally:
        tl.disconnect()
        loop.run(peer.stop())


def test_fake_peer_good_answer(loop: LoopThread) -> None:
    """The fake peer's well-formed answer decodes: the failures above are the faults'."""
    peer = FakePeer(lambda r: (good_status(r), False))
    port = loop.run(peer.start())
    tl = ModbusTool(config(port, timeout_s=FAST_TIMEOUT_S))
    try:
        tl.connect()
        status = tl.status()
        assert status.firmware == "9.9.9"
        assert status.force_n == pytest.approx(1.0)
    finally:
        tl.disconnect()
        loop.run(peer.stop())
