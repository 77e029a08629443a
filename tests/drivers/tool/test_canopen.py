"""``CanopenTool`` against the simulated CANopen node on python-can's in-process virtual
bus: SDO configuration, the TPDO's live values, SDO aborts and silent nodes; and a rogue
SDO server that trickles, garbles or abandons a transfer."""

from __future__ import annotations

import random
import threading
import time
import uuid
from collections.abc import Callable, Iterator

import can
import pytest

from drivers.errors import (
    DeviceError,
    DeviceNotConnectedError,
    DeviceTimeoutError,
    ProtocolError,
    ToolFault,
)
from drivers.tool import registers as reg
from drivers.tool.canopen import CanopenTool, SdoAbortError
from drivers.tool.config import CanopenToolConfig
from sim.tool_canopen import CanopenToolNode
from tests.conftest import ForceWorld

FAST_TIMEOUT_S = 0.3
EVENTUALLY_S = 2.0
SDO_ABORT_READ_ONLY = 0x06010002


def eventually(read: Callable[[], float], expected: float) -> float:
    """Poll ``read`` until it gives ``expected`` (a TPDO in flight may predate a change of
    the world); returns the last value for the caller's assertion."""
    deadline = time.monotonic() + EVENTUALLY_S
    value = read()
    while value != pytest.approx(expected) and time.monotonic() < deadline:
        time.sleep(0.005)
        value = read()
    return value


@pytest.fixture
def channel() -> str:
    return f"eif-test-{uuid.uuid4().hex[:8]}"


@pytest.fixture
def world() -> ForceWorld:
    return ForceWorld()


@pytest.fixture
def node(world: ForceWorld, channel: str) -> Iterator[CanopenToolNode]:
    with CanopenToolNode(world, channel=channel) as nd:
        yield nd


def config(channel: str, **kw: object) -> CanopenToolConfig:
    return CanopenToolConfig.model_validate({"type": "canopen", "channel": channel, **kw})


@pytest.fixture
def tool(node: CanopenToolNode, channel: str) -> Iterator[CanopenTool]:
    with CanopenTool(config(channel)) as tl:
        yield tl


def test_status_at_connect(tool: CanopenTool) -> None:
    status = tool.status()
    assert status.ready
    assert status.camera_on
    assert not status.led_on
    assert status.firmware == "1.2.0"
    assert tool.is_connected


def test_led_round_trip(tool: CanopenTool, world: ForceWorld) -> None:
    tool.set_led(True, 40)
    assert world.tool.led_on
    assert world.tool.led_brightness_pct == 40
    status = tool.status()  # waits for a TPDO sent after the write
    assert status.led_on
    assert status.led_brightness_pct == 40
    tool.set_led(False, 100)
    assert not tool.status().led_on


def test_camera_power(tool: CanopenTool, world: ForceWorld) -> None:
    tool.set_camera_power(False)
    assert not world.tool.camera_on
    assert not tool.status().camera_on


def test_force_follows_world(tool: CanopenTool, world: ForceWorld) -> None:
    world.force = 12.34
    assert eventually(tool.force_n, 12.34) == pytest.approx(12.34)
    assert tool.status().contact
    world.force = -2.5
    assert eventually(tool.force_n, -2.5) == pytest.approx(-2.5)
    assert tool.read_object(reg.OD_FORCE) == -250  # SDO, read at request time


def test_fault_and_clear(tool: CanopenTool, world: ForceWorld) -> None:
    world.tool.fault_code = int(reg.FaultCode.LOAD_CELL_OVERLOAD)
    assert eventually(lambda: tool.status().fault_code, reg.FaultCode.LOAD_CELL_OVERLOAD)
    with pytest.raises(ToolFault) as info:
        tool.check()
    assert info.value.code == reg.FaultCode.LOAD_CELL_OVERLOAD
    assert tool.read_object(reg.OD_ERROR_REGISTER) == reg.ERROR_REGISTER_GENERIC
    tool.clear_fault()
    assert world.tool.fault_code == 0
    assert tool.check().ready


def test_sdo_abort_value_too_high(tool: CanopenTool, world: ForceWorld) -> None:
    with pytest.raises(SdoAbortError) as info:
        tool.set_led(True, 150)
    assert info.value.code == reg.SDO_ABORT_VALUE_TOO_HIGH
    assert world.tool.led_brightness_pct == 100
    assert not world.tool.led_on
    assert tool.is_connected


def test_sdo_abort_read_only(tool: CanopenTool) -> None:
    with pytest.raises(SdoAbortError) as info:
        tool.write_object(reg.OD_STATUS_WORD, 0, 1)
    assert info.value.code == SDO_ABORT_READ_ONLY


def test_unencodable_and_unknown_objects(tool: CanopenTool) -> None:
    with pytest.raises(ValueError, match="does not fit"):
        tool.set_led(True, 300)
    with pytest.raises(ValueError, match="not in the EDS"):
        tool.read_object(0x2FFF)


def test_no_node_on_the_bus(channel: str) -> None:
    tl = CanopenTool(config(channel, timeout_s=FAST_TIMEOUT_S))
    with pytest.raises(DeviceTimeoutError):
        tl.connect()
    assert not tl.is_connected


def test_node_silent_no_pdo(world: ForceWorld, channel: str) -> None:
    with (
        CanopenToolNode(world, channel=channel, tpdo_period_s=None),
        CanopenTool(config(channel, timeout_s=FAST_TIMEOUT_S)) as tl,
    ):
        tl.set_camera_power(False)  # SDO still works
        with pytest.raises(DeviceTimeoutError, match="no TPDO"):
            tl.status()
        with pytest.raises(DeviceTimeoutError):
            tl.force_n()


def test_short_tpdo_is_a_protocol_error(world: ForceWorld, channel: str) -> None:
    with (
        CanopenToolNode(world, channel=channel, tpdo_period_s=None),
        CanopenTool(config(channel, timeout_s=FAST_TIMEOUT_S)) as tl,
    ):
        with can.Bus(interface="virtual", channel=channel) as rogue:
            rogue.send(can.Message(arbitration_id=reg.TPDO1_COB_BASE + 9, data=b"\x01\x00"))
        with pytest.raises(ProtocolError, match="TPDO"):
            tl.status()


def test_node_gone_mid_session(world: ForceWorld, channel: str) -> None:
    node = CanopenToolNode(world, channel=channel)
    node.start()
    try:
        tl = CanopenTool(config(channel, timeout_s=FAST_TIMEOUT_S))
        tl.connect()
        try:
            node.stop()
            with pytest.raises(DeviceTimeoutError):
                tl.set_led(True)
            with pytest.raises(DeviceTimeoutError):
                tl.status()  # the last TPDO goes stale
        finally:
            tl.disconnect()
    finally:
        node.stop()


def test_not_connected(channel: str) -> None:
    tl = CanopenTool(config(channel))
    with pytest.raises(DeviceNotConnectedError):
        tl.status()
    tl.disconnect()  # idempotent on a never-connected tool


def test_unknown_interface() -> None:
    tl = CanopenTool(config("x", interface="no-such-interface"))
    with pytest.raises(DeviceNotConnectedError):
        tl.connect()


def test_missing_eds(channel: str) -> None:
    tl = CanopenTool(config(channel, eds="/nonexistent/tool.eds"))
    with pytest.raises(DeviceNotConnectedError, match="EDS"):
        tl.connect()


# -- a rogue SDO server: one deadline per transfer ---------------------------------------------

NODE_ID = 9
SDO_REQUEST, SDO_RESPONSE = 0x600 + NODE_ID, 0x580 + NODE_ID
CCS_INITIATE_UPLOAD, CCS_UPLOAD_SEGMENT = 2, 3
SEGMENTED_UPLOAD_OF_SIZE = 0x41  # scs 2, size indicated, not expedited
PEER_TIMEOUT_S = 1.0
TRICKLE_S = 0.25
"""The rogue's pause before each segment: inside canopen's per-response timeout."""
PEER_LIFETIME_S = 30.0
"""The rogue stops by itself after this long: 30 of the read's timeouts, the trickled
upload's whole 143 s cut short; a read still going then has failed the test."""


class RogueSdoServer:
    """Answers node 9's SDO uploads on the virtual bus, misbehaving as ``mode`` says:
    ``trickled`` (a 4000-byte segmented upload, a segment every ``TRICKLE_S``),
    ``abandoned`` (the upload starts, no segment ever comes), ``garbage`` (an answer
    with no valid command specifier), ``silent``."""

    def __init__(self, channel: str, mode: str) -> None:
        self.mode = mode
        self.segments = 0
        """Segments served so far."""
        self.expired = False
        """Set when the rogue stopped by itself (its lifetime ran out) rather than by the test."""
        self._bus = can.Bus(interface="virtual", channel=channel)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="rogue-sdo", daemon=True)

    def __enter__(self) -> RogueSdoServer:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self._bus.shutdown()

    def _answer(self, data: bytes) -> None:
        self._bus.send(can.Message(arbitration_id=SDO_RESPONSE, data=data, is_extended_id=False))

    def _run(self) -> None:
        end = time.monotonic() + PEER_LIFETIME_S
        while not self._stop.is_set():
            if time.monotonic() >= end:
                self.expired = True
                return
            msg = self._bus.recv(0.05)
            if msg is None or msg.arbitration_id != SDO_REQUEST or self.mode == "silent":
                continue
            request = bytes(msg.data)
            if request[0] >> 5 == CCS_INITIATE_UPLOAD:
                if self.mode == "garbage":
                    self._answer(b"\xff" + random.Random(13).randbytes(7))
                else:
                    size = (4000).to_bytes(4, "little")
                    self._answer(bytes([SEGMENTED_UPLOAD_OF_SIZE]) + request[1:4] + size)
            elif (
                request[0] >> 5 == CCS_UPLOAD_SEGMENT
                and self.mode == "trickled"
                and not self._stop.wait(TRICKLE_S)
            ):
                self._answer(bytes([request[0] & 0x10]) + bytes(7))  # 7 bytes, more to come
                self.segments += 1


@pytest.mark.parametrize(
    ("mode", "error"),
    [
        ("trickled", DeviceTimeoutError),
        ("abandoned", DeviceTimeoutError),
        ("garbage", ProtocolError),
        ("silent", DeviceTimeoutError),
    ],
)
def test_rogue_sdo_server_ends_the_read_in_time(
    world: ForceWorld, channel: str, mode: str, error: type[DeviceError]
) -> None:
    node = CanopenToolNode(world, channel=channel)
    node.start()
    tl = CanopenTool(config(channel, timeout_s=PEER_TIMEOUT_S))
    try:
        tl.connect()  # the simulated node answers connect's SDO; then the rogue takes over
        node.stop()
        with RogueSdoServer(channel, mode) as rogue:
            with pytest.raises(error, match="read 0x2102"):
                tl.read_object(reg.OD_FORCE)
            # the read ended on its own deadline, with the peer still misbehaving: not because
            # the peer gave up after 30 timeouts (no wall-clock bound: an event order)
            assert not rogue.expired, "the SDO read outlived the rogue peer"
            if mode == "trickled":  # cut short, well before the 572 segments of the upload
                assert 0 < rogue.segments < 4000 // 7 // 2, rogue.segments
    finally:
        tl.disconnect()
        node.stop()
