"""The EiF tool over Modbus: TCP, RTU framing over a TCP byte stream, or serial RTU.

The register map is ``drivers.tool.registers`` (``docs/protocols/tool-modbus.md``). The
synchronous ``Tool`` face runs pymodbus's async client on a private ``LoopThread``, one
request at a time. Every call finishes within ``config.timeout_s`` (plus a small grace):
pymodbus gets ``timeout_s / (retries + 1)`` per attempt (its wait is for the whole answer,
however slowly it trickles), and the whole call, the wait for another thread's request
included, is one deadline around it. Failures are the ``DeviceError`` family, never a
pymodbus exception:

* an exception response -> ``ModbusExceptionError`` (a ``DeviceFault``; ``code`` is the
  Modbus exception code, e.g. 2 illegal data address, 3 illegal data value);
* no (matching) answer in time -> ``DeviceTimeoutError``;
* refused, not connected, or the connection dropped mid-call -> ``DeviceNotConnectedError``
  (the device stays disconnected until ``connect()`` is called again);
* a malformed answer (undecodable, wrong length, wrong echo) or a connection closed in the
  middle of a frame -> ``ProtocolError``.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import logging
import threading
import time
from collections.abc import Awaitable, Callable, Sequence
from typing import Any

from pymodbus import ExceptionResponse, FramerType
from pymodbus.client import AsyncModbusSerialClient, AsyncModbusTcpClient
from pymodbus.client.base import ModbusBaseClient
from pymodbus.exceptions import ConnectionException, ModbusException, ModbusIOException
from pymodbus.pdu import ModbusPDU

from drivers.asyncloop import LoopThread
from drivers.base import Tool, ToolStatus
from drivers.deadline import Deadline
from drivers.errors import (
    DeviceError,
    DeviceFault,
    DeviceNotConnectedError,
    DeviceTimeoutError,
    ProtocolError,
)
from drivers.tool import registers as reg
from drivers.tool.config import ModbusToolConfig

log = logging.getLogger(__name__)

GRACE_S = 0.25
"""Slack on top of the configured timeout before the outer bound gives up on a call."""
CLOSE_TICKS = 3
"""Loop iterations granted after closing the client for its transport to release the socket."""
MAX_REGISTERS_PER_READ = 125

EXCEPTION_NAMES = {
    0x01: "illegal function",
    0x02: "illegal data address",
    0x03: "illegal data value",
    0x04: "server device failure",
    0x05: "acknowledge",
    0x06: "server device busy",
    0x08: "memory parity error",
    0x0A: "gateway path unavailable",
    0x0B: "gateway target device failed to respond",
}

Request = Callable[[ModbusBaseClient], Awaitable[ModbusPDU]]


class ModbusExceptionError(DeviceFault):
    """The tool answered a request with a Modbus exception response. ``code`` is the
    exception code (``registers.ModbusExceptionCode``), ``function_code`` the request's."""

    def __init__(self, device: str, function_code: int, code: int, what: str) -> None:
        self.function_code = function_code
        name = EXCEPTION_NAMES.get(code, "unknown exception")
        super().__init__(device, f"{what}: Modbus exception {code:#04x} ({name})", code)


class ModbusTool(Tool):
    """The EiF tool on Modbus (``config.transport``: ``tcp``, ``rtu-over-tcp``, ``serial``)."""

    def __init__(self, config: ModbusToolConfig) -> None:
        self.config = config
        self._loop: LoopThread | None = None
        self._client: ModbusBaseClient | None = None
        self._lost: asyncio.Event | None = None
        self._protocol_error: BaseException | None = None
        self._rx_partial = False
        self._lock = threading.Lock()

    # -- lifecycle --------------------------------------------------------------------------

    @property
    def _attempt_timeout_s(self) -> float:
        return self.config.timeout_s / (self.config.retries + 1)

    @property
    def _where(self) -> str:
        if self.config.transport == "serial":
            return f"serial {self.config.serial_port}"
        return f"{self.config.transport} {self.config.host}:{self.config.port}"

    @property
    def is_connected(self) -> bool:
        client, lost = self._client, self._lost
        return client is not None and client.connected and lost is not None and not lost.is_set()

    def connect(self) -> None:
        """Open the connection (TCP connect / open the serial port); no request is sent.
        ``DeviceNotConnectedError`` if refused (or pyserial is missing for ``serial``),
        ``DeviceTimeoutError`` if the connect takes longer than the attempt timeout."""
        if self.is_connected:
            return
        self.disconnect()
        loop = LoopThread(name="tool-modbus")
        loop.loop.set_exception_handler(self._on_loop_exception)
        self._loop = loop
        try:
            loop.run(self._open(), timeout_s=self.config.timeout_s + GRACE_S)
        except concurrent.futures.TimeoutError:
            self.disconnect()
            raise DeviceTimeoutError(self.name, f"connect to {self._where} timed out") from None
        except BaseException:
            self.disconnect()
            raise

    def _make_client(self) -> ModbusBaseClient:
        common: dict[str, Any] = {
            "timeout": self._attempt_timeout_s,
            "retries": self.config.retries,
            "reconnect_delay": 0,
            "trace_packet": self._trace_packet,
            "trace_pdu": self._trace_pdu,
            "trace_connect": self._trace_connect,
        }
        if self.config.transport == "serial":
            if not self.config.serial_port:
                raise DeviceNotConnectedError(self.name, "transport serial needs serial_port")
            try:
                return AsyncModbusSerialClient(
                    self.config.serial_port,
                    framer=FramerType.RTU,
                    baudrate=self.config.baudrate,
                    **common,
                )
            except RuntimeError as exc:  # pymodbus: "Serial client requires pyserial"
                raise DeviceNotConnectedError(self.name, str(exc)) from exc
        framer = FramerType.RTU if self.config.transport == "rtu-over-tcp" else FramerType.SOCKET
        return AsyncModbusTcpClient(
            self.config.host, port=self.config.port, framer=framer, **common
        )

    async def _open(self) -> None:
        self._lost = asyncio.Event()
        client = self._make_client()
        self._client = client
        started = time.monotonic()
        if not await client.connect():
            client.close()
            if time.monotonic() - started >= self._attempt_timeout_s:
                raise DeviceTimeoutError(
                    self.name,
                    f"connect to {self._where}: no answer in {self._attempt_timeout_s:g} s",
                )
            raise DeviceNotConnectedError(self.name, f"connect to {self._where} refused or failed")

    async def _close(self) -> None:
        if self._client is not None:
            self._client.close()
        for _ in range(CLOSE_TICKS):
            await asyncio.sleep(0)

    def disconnect(self) -> None:
        """Close the connection and stop the private loop thread. Idempotent."""
        loop, self._loop = self._loop, None
        if loop is not None:
            try:
                loop.run(self._close(), timeout_s=self.config.timeout_s + GRACE_S)
            except Exception as exc:  # closing must not fail the caller
                log.debug("closing the Modbus client: %s", exc)
            finally:
                loop.close()
        self._client = None
        self._lost = None

    # -- pymodbus hooks (run on the private loop) -------------------------------------------

    def _trace_connect(self, connected: bool) -> None:
        if not connected and self._lost is not None:
            self._lost.set()

    def _trace_packet(self, sending: bool, data: bytes) -> bytes:
        if not sending and data:
            self._rx_partial = True
        return data

    def _trace_pdu(self, sending: bool, pdu: ModbusPDU) -> ModbusPDU:
        if not sending:
            self._rx_partial = False
        return pdu

    def _on_loop_exception(self, loop: asyncio.AbstractEventLoop, context: dict[str, Any]) -> None:
        # pymodbus raises from data_received on an undecodable frame; asyncio then closes
        # the transport (-> connection lost) and reports the exception here.
        exc = context.get("exception")
        self._protocol_error = exc if exc is not None else RuntimeError(context.get("message"))
        log.debug("Modbus transport error: %s", self._protocol_error)

    # -- one request ------------------------------------------------------------------------

    def _call(self, request: Request, what: str) -> ModbusPDU:
        """One request, within one deadline of ``timeout_s`` plus grace, waiting for
        another thread's request (they are serialised) included."""
        self.require_connected()
        deadline = Deadline(self.config.timeout_s + 2 * GRACE_S)
        if not self._lock.acquire(timeout=deadline.left()):
            raise DeviceTimeoutError(
                self.name, f"{what}: another request still waits for its answer"
            )
        try:
            loop = self._loop
            if loop is None:
                raise DeviceNotConnectedError(self.name, "not connected")
            future = loop.submit(self._execute(request, what))
            try:
                return future.result(deadline.left())
            except concurrent.futures.TimeoutError:
                future.cancel()
                raise DeviceTimeoutError(
                    self.name, f"{what}: no answer within {self.config.timeout_s:g} s"
                ) from None
        finally:
            self._lock.release()

    async def _execute(self, request: Request, what: str) -> ModbusPDU:
        client, lost = self._client, self._lost
        if client is None or lost is None or lost.is_set():
            raise DeviceNotConnectedError(self.name, f"{what}: connection lost")
        self._protocol_error = None
        self._rx_partial = False
        task = asyncio.ensure_future(request(client))
        watch = asyncio.ensure_future(lost.wait())
        try:
            done, _ = await asyncio.wait(
                {task, watch},
                timeout=self.config.timeout_s + GRACE_S,
                return_when=asyncio.FIRST_COMPLETED,
            )
        finally:
            watch.cancel()
            if not task.done():
                task.cancel()
            await asyncio.gather(task, watch, return_exceptions=True)
        if task in done:
            exc = task.exception()
            if exc is None:
                return task.result()
            raise self._map_exception(exc, what) from exc
        if watch in done:
            raise self._lost_error(what)
        raise DeviceTimeoutError(self.name, f"{what}: no answer within {self.config.timeout_s:g} s")

    def _lost_error(self, what: str) -> DeviceError:
        if self._protocol_error is not None:
            return ProtocolError(
                self.name, f"{what}: malformed response ({self._protocol_error}); connection closed"
            )
        if self._rx_partial:
            return ProtocolError(self.name, f"{what}: connection closed in the middle of a frame")
        return DeviceNotConnectedError(self.name, f"{what}: connection to {self._where} lost")

    def _map_exception(self, exc: BaseException, what: str) -> BaseException:
        if isinstance(exc, DeviceError):
            return exc
        if isinstance(exc, ConnectionException):
            return DeviceNotConnectedError(self.name, f"{what}: {exc}")
        if self._protocol_error is not None:
            return ProtocolError(self.name, f"{what}: malformed response ({self._protocol_error})")
        if isinstance(exc, ModbusIOException):
            # pymodbus raises this both when retries ran out ("No response received ...")
            # and when an answer carried the wrong device or transaction id.
            if "No response" in str(exc):
                return DeviceTimeoutError(
                    self.name,
                    f"{what}: no answer within {self.config.timeout_s:g} s "
                    f"({self.config.retries + 1} attempt(s))",
                )
            return ProtocolError(self.name, f"{what}: {exc}")
        if isinstance(exc, ModbusException):
            return ProtocolError(self.name, f"{what}: {exc}")
        if isinstance(exc, TimeoutError):
            return DeviceTimeoutError(self.name, f"{what}: timed out")
        if isinstance(exc, OSError):
            return DeviceNotConnectedError(self.name, f"{what}: {exc}")
        return exc

    def _check(self, response: ModbusPDU, function_code: int, what: str) -> ModbusPDU:
        if isinstance(response, ExceptionResponse):
            code = response.exception_code
            raise ModbusExceptionError(self.name, function_code, code, what)
        if response.function_code != function_code:
            raise ProtocolError(
                self.name, f"{what}: answer has function code {response.function_code}"
            )
        return response

    # -- register access (also the diagnostic API) ------------------------------------------

    @staticmethod
    def _check_span(address: int, count: int) -> None:
        if not 0 <= address <= reg.REGISTER_MAX or not 1 <= count <= MAX_REGISTERS_PER_READ:
            raise ValueError(f"register span {address}+{count} is not addressable")

    @staticmethod
    def _check_value(value: int) -> None:
        if not 0 <= value <= reg.REGISTER_MAX:
            raise ValueError(f"{value} does not fit a 16-bit register")

    def _read(self, function_code: int, address: int, count: int) -> list[int]:
        self._check_span(address, count)
        device_id = self.config.device_id
        what = f"read {count} register(s) at {address} (FC {function_code})"

        async def request(client: ModbusBaseClient) -> ModbusPDU:
            if function_code == reg.FC_READ_INPUT:
                return await client.read_input_registers(address, count=count, device_id=device_id)
            return await client.read_holding_registers(address, count=count, device_id=device_id)

        response = self._check(self._call(request, what), function_code, what)
        registers = list(response.registers)
        if len(registers) != count:
            raise ProtocolError(self.name, f"{what}: answer has {len(registers)} register(s)")
        return registers

    def read_input_registers(self, address: int, count: int = 1) -> list[int]:
        """Input registers ``address ..`` (FC 4), e.g. the status block at 2000.
        ``ValueError`` for an unaddressable span; otherwise see the module's failure modes."""
        return self._read(reg.FC_READ_INPUT, address, count)

    def read_holding_registers(self, address: int, count: int = 1) -> list[int]:
        """Holding registers ``address ..`` (FC 3), e.g. the command block at 1000."""
        return self._read(reg.FC_READ_HOLDING, address, count)

    def write_register(self, address: int, value: int) -> None:
        """Write one holding register (FC 6); the device's echo is checked."""
        self._check_span(address, 1)
        self._check_value(value)
        device_id = self.config.device_id
        what = f"write register {address} = {value}"

        async def request(client: ModbusBaseClient) -> ModbusPDU:
            return await client.write_register(address, value, device_id=device_id)

        response = self._check(self._call(request, what), reg.FC_WRITE_SINGLE, what)
        if response.address != address or list(response.registers) != [value]:
            raise ProtocolError(self.name, f"{what}: echo does not match the request")

    def write_registers(self, address: int, values: Sequence[int]) -> None:
        """Write consecutive holding registers in one request (FC 16, all or nothing)."""
        self._check_span(address, len(values))
        for value in values:
            self._check_value(value)
        device_id = self.config.device_id
        words = list(values)
        what = f"write {len(words)} register(s) at {address}"

        async def request(client: ModbusBaseClient) -> ModbusPDU:
            return await client.write_registers(address, words, device_id=device_id)

        response = self._check(self._call(request, what), reg.FC_WRITE_MULTIPLE, what)
        if response.address != address or response.count != len(words):
            raise ProtocolError(self.name, f"{what}: echo does not match the request")

    # -- the Tool interface -----------------------------------------------------------------

    def set_led(self, on: bool, brightness_pct: int = 100) -> None:
        """Switch the LED ring and set its brightness in % (registers 1000-1001, one FC 16
        request). The device rejects brightness > 100 with exception 3
        (``ModbusExceptionError``, ``code == 3``) and changes nothing."""
        self.write_registers(reg.REG_LED_ON, [int(on), brightness_pct])

    def set_camera_power(self, on: bool) -> None:
        """Switch the endoscope camera's power (register 1002)."""
        self.write_register(reg.REG_CAMERA_POWER, int(on))

    def status(self) -> ToolStatus:
        """The status block (input registers 2000-2007, one FC 4 request)."""
        return reg.StatusBlock.from_registers(
            self.read_input_registers(reg.STATUS_BASE, reg.STATUS_COUNT)
        ).to_status()

    def force_n(self) -> float:
        """The load cell's force along the tool axis in N (pressing positive), read at call
        time from input register 2002 (0.01 N resolution, saturating at +-327.67 N)."""
        return reg.raw_to_force(self.read_input_registers(reg.REG_FORCE, 1)[0])

    def clear_fault(self) -> None:
        """Clear the latched fault (write 1 to register 1003)."""
        self.write_register(reg.REG_CLEAR_FAULT, 1)
