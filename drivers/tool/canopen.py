"""The EiF tool as a CANopen node (``docs/protocols/tool-canopen.md``).

A python-can bus (``config.interface``/``config.channel``) and a canopen ``Network`` with a
``RemoteNode`` whose object dictionary is the shipped EDS (``drivers/tool/eif_tool.eds``,
or ``config.eds``). Configuration goes by SDO (LED, brightness, camera power, clear fault,
identity and firmware at connect); the live values come from the node's TPDO1 (status word,
fault code, force, brightness, every 10 ms), of which the driver keeps the latest.

``status()`` and ``force_n()`` use the latest TPDO if it is younger than
``config.pdo_max_age_s``, and otherwise wait for the next one. After an SDO write they wait
for the second TPDO received after it (the first may have been built before the write), so
a status read after ``set_led`` sees the change. Failures are the ``DeviceError`` family:

* SDO abort -> ``SdoAbortError`` (a ``DeviceFault``; ``code`` is the 32-bit abort code,
  e.g. 0x06090031 value too high, 0x06020000 no such object);
* no SDO answer within ``config.timeout_s``, or no TPDO within it (a silent node)
  -> ``DeviceTimeoutError``; one SDO transfer (expedited or segmented, the wait for
  another thread's transfer included) has one deadline of ``timeout_s``: canopen's own
  response timeout is per response, and a segmented upload is one response per 7 bytes,
  so a node trickling segments would otherwise hold the call for as long as it likes;
* the bus cannot be opened or a send fails -> ``DeviceNotConnectedError``;
* an unexpected SDO answer, a short TPDO or a foreign identity -> ``ProtocolError``.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

import can
import canopen
from canopen.objectdictionary import ObjectDictionary, ODRecord, ODVariable
from canopen.pdo.base import PdoMap
from canopen.sdo.client import SdoClient
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

from drivers.base import Tool, ToolStatus
from drivers.deadline import Deadline
from drivers.errors import (
    DeviceFault,
    DeviceNotConnectedError,
    DeviceTimeoutError,
    ProtocolError,
)
from drivers.tool import SHIPPED_EDS
from drivers.tool import registers as reg
from drivers.tool.config import CanopenToolConfig

log = logging.getLogger(__name__)

T = TypeVar("T")

NOTIFIER_CYCLE_S = 0.02
"""How often python-can's receive thread wakes to notice ``disconnect`` (seconds)."""
FRESH_PDOS_AFTER_WRITE = 2
TPDO_NUMBER = 1
NMT_OPERATIONAL = "OPERATIONAL"


class SdoAbortError(DeviceFault):
    """The node aborted an SDO transfer; ``code`` is the CiA 301 abort code."""

    def __init__(self, device: str, what: str, code: int) -> None:
        text = SdoAbortedError.CODES.get(code, "unknown abort code")
        super().__init__(device, f"{what}: SDO abort 0x{code:08X} ({text})", code)


class _DeadlineSdoClient(SdoClient):
    """canopen's SDO client, each wait for a response capped at the time left before
    ``deadline`` (the whole transfer's; ``None``: only the per-response timeout)."""

    def __init__(self, rx_cobid: int, tx_cobid: int, od: ObjectDictionary) -> None:
        super().__init__(rx_cobid, tx_cobid, od)  # type: ignore[no-untyped-call]
        self.deadline: Deadline | None = None

    def read_response(self) -> bytes:
        deadline = self.deadline
        if deadline is None:
            return bytes(super().read_response())  # type: ignore[no-untyped-call]
        left = deadline.left()
        if left <= 0:
            raise SdoCommunicationError("No SDO response received (transfer deadline passed)")
        per_response = self.RESPONSE_TIMEOUT
        self.RESPONSE_TIMEOUT = min(per_response, left)
        try:
            return bytes(super().read_response())  # type: ignore[no-untyped-call]
        finally:
            self.RESPONSE_TIMEOUT = per_response


@dataclass(frozen=True)
class _Pdo:
    seq: int
    t: float
    status_word: int
    fault_code: int
    force_counts: int
    brightness_pct: int


class CanopenTool(Tool):
    """The EiF tool as CANopen node ``config.node_id``."""

    def __init__(self, config: CanopenToolConfig) -> None:
        self.config = config
        self._network: canopen.Network | None = None
        self._node: canopen.RemoteNode | None = None
        self._firmware: tuple[int, ...] = ()
        self._sdo_lock = threading.Lock()
        self._cond = threading.Condition()
        self._pdo: _Pdo | None = None
        self._seq = 0
        self._fresh_seq = 0
        self._bad_pdo: str | None = None

    # -- lifecycle --------------------------------------------------------------------------

    @property
    def is_connected(self) -> bool:
        network = self._network
        return network is not None and network.bus is not None and self._node is not None

    def connect(self) -> None:
        """Open the bus, check the node's identity (SDO 0x1018:02 against the EDS), read
        its firmware (0x2104) and start it (NMT *start*, so it sends TPDOs).
        ``DeviceNotConnectedError`` if the bus cannot be opened or the EDS not read,
        ``DeviceTimeoutError`` if the node does not answer SDO, ``ProtocolError`` if it is
        not the EiF tool."""
        if self.is_connected:
            return
        self.disconnect()
        eds = self.config.eds or str(SHIPPED_EDS)
        try:
            node = canopen.RemoteNode(self.config.node_id, eds)
        except (OSError, ValueError, KeyError) as exc:
            raise DeviceNotConnectedError(self.name, f"cannot load EDS {eds}: {exc}") from exc
        # the node's SDO channel, replaced (before it joins the network, which subscribes
        # the channel) by one that keeps a transfer's deadline
        sdo = _DeadlineSdoClient(node.sdo.rx_cobid, node.sdo.tx_cobid, node.object_dictionary)
        node.sdo_channels[node.sdo_channels.index(node.sdo)] = sdo
        node.sdo = sdo
        sdo.RESPONSE_TIMEOUT = self.config.timeout_s
        sdo.MAX_RETRIES = 1
        network = canopen.Network()
        network.NOTIFIER_CYCLE = NOTIFIER_CYCLE_S
        network.add_node(node)
        try:
            network.connect(
                interface=self.config.interface,
                channel=self.config.channel,
                bitrate=self.config.bitrate,
            )
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            network.disconnect()
            raise DeviceNotConnectedError(
                self.name, f"cannot open CAN {self.config.interface}/{self.config.channel}: {exc}"
            ) from exc
        self._network, self._node = network, node
        with self._cond:
            self._pdo, self._seq, self._fresh_seq, self._bad_pdo = None, 0, 0, None
        try:
            tpdo = node.tpdo[TPDO_NUMBER]
            tpdo.read(from_od=True)
            tpdo.add_callback(self._on_tpdo)
            self._check_identity(node)
            self._firmware = tuple(
                self._read_int(reg.OD_FIRMWARE, sub) for sub in reg.FIRMWARE_SUBINDICES
            )
            self._guard("NMT start", lambda: setattr(node.nmt, "state", NMT_OPERATIONAL))
        except BaseException:
            self.disconnect()
            raise

    def _check_identity(self, node: canopen.RemoteNode) -> None:
        identity = node.object_dictionary[reg.OD_IDENTITY]
        assert isinstance(identity, ODRecord)
        expected = identity[reg.OD_IDENTITY_PRODUCT].default
        product = self._read_int(reg.OD_IDENTITY, reg.OD_IDENTITY_PRODUCT)
        if product != expected:
            raise ProtocolError(
                self.name,
                f"node {self.config.node_id} has product code {product:#x}, "
                f"not the EiF tool's {expected:#x}",
            )

    def disconnect(self) -> None:
        """Leave the bus: stop python-can's notifier thread and shut the bus down. Idempotent."""
        network, self._network = self._network, None
        self._node = None
        if network is not None:
            try:
                network.disconnect()
            except Exception as exc:  # a receive-thread error surfaces here; closing wins
                log.debug("closing the CAN network: %s", exc)
        with self._cond:
            self._cond.notify_all()

    # -- SDO --------------------------------------------------------------------------------

    def _guard(self, what: str, fn: Callable[[], T]) -> T:
        """``fn``, one SDO transfer, within one deadline of ``timeout_s``."""
        self.require_connected()
        deadline = Deadline(self.config.timeout_s)
        if not self._sdo_lock.acquire(timeout=self.config.timeout_s):
            raise DeviceTimeoutError(self.name, f"{what}: another SDO transfer is still running")
        node = self._node
        sdo = node.sdo if node is not None else None
        try:
            if isinstance(sdo, _DeadlineSdoClient):
                sdo.deadline = deadline
            return fn()
        except SdoAbortedError as exc:
            raise SdoAbortError(self.name, what, exc.code) from exc
        except SdoCommunicationError as exc:
            if "No SDO response" in str(exc):
                raise DeviceTimeoutError(
                    self.name,
                    f"{what}: node {self.config.node_id} did not answer within "
                    f"{self.config.timeout_s:g} s",
                ) from exc
            raise ProtocolError(self.name, f"{what}: {exc}") from exc
        except can.CanError as exc:
            raise DeviceNotConnectedError(self.name, f"{what}: {exc}") from exc
        finally:
            if isinstance(sdo, _DeadlineSdoClient):
                sdo.deadline = None
            self._sdo_lock.release()

    def _variable(self, index: int, subindex: int) -> ODVariable:
        node = self._node
        if node is None:
            raise DeviceNotConnectedError(self.name, "not connected")
        var = node.object_dictionary.get_variable(index, subindex)
        if var is None:
            raise ValueError(f"object 0x{index:04X}:{subindex:02X} is not in the EDS")
        return var

    def read_object(self, index: int, subindex: int = 0) -> int:
        """SDO upload of an integer object of the EDS (e.g. ``0x2102`` the force in 0.01 N).
        ``ValueError`` if the object is not in the EDS; see the module for the rest."""
        return self._read_int(index, subindex)

    def _read_int(self, index: int, subindex: int = 0) -> int:
        var = self._variable(index, subindex)
        what = f"read 0x{index:04X}:{subindex:02X}"

        def upload() -> bytes:
            node = self._node
            if node is None:
                raise DeviceNotConnectedError(self.name, "not connected")
            return bytes(node.sdo.upload(index, subindex))

        data = self._guard(what, upload)
        try:
            value = var.decode_raw(data)
        except Exception as exc:
            raise ProtocolError(self.name, f"{what}: undecodable answer {data!r}") from exc
        if not isinstance(value, int):
            raise ProtocolError(self.name, f"{what}: not an integer ({value!r})")
        return value

    def write_object(self, index: int, subindex: int, value: int) -> None:
        """SDO download of an integer to an object of the EDS; ``ValueError`` if the value
        does not fit the object's type, ``SdoAbortError`` if the node refuses it."""
        var = self._variable(index, subindex)
        try:
            data = var.encode_raw(value)
        except Exception as exc:
            raise ValueError(f"{value} does not fit object 0x{index:04X}") from exc
        what = f"write 0x{index:04X}:{subindex:02X} = {value}"

        def download() -> None:
            node = self._node
            if node is None:
                raise DeviceNotConnectedError(self.name, "not connected")
            node.sdo.download(index, subindex, data)

        self._guard(what, download)
        with self._cond:
            self._fresh_seq = self._seq + FRESH_PDOS_AFTER_WRITE

    # -- TPDO -------------------------------------------------------------------------------

    def _on_tpdo(self, pdo_map: PdoMap) -> None:
        """Runs on python-can's notifier thread for every TPDO1."""
        now = time.monotonic()
        if len(pdo_map.data) * 8 < pdo_map.length:
            with self._cond:
                self._bad_pdo = f"TPDO of {len(pdo_map.data)} byte(s), expected more"
            return
        try:
            values = {var.index: var.raw for var in pdo_map.map}
            fields = [
                values[reg.OD_STATUS_WORD],
                values[reg.OD_FAULT_CODE],
                values[reg.OD_FORCE],
                values[reg.OD_BRIGHTNESS_ACTUAL],
            ]
        except Exception as exc:
            with self._cond:
                self._bad_pdo = f"undecodable TPDO: {exc}"
            return
        ints = [int(v) if isinstance(v, int) else 0 for v in fields]
        with self._cond:
            self._seq += 1
            self._pdo = _Pdo(self._seq, now, *ints)
            self._cond.notify_all()

    def _latest(self) -> _Pdo:
        self.require_connected()
        deadline = time.monotonic() + self.config.timeout_s
        with self._cond:
            while True:
                pdo, now = self._pdo, time.monotonic()
                if (
                    pdo is not None
                    and pdo.seq >= self._fresh_seq
                    and now - pdo.t <= self.config.pdo_max_age_s
                ):
                    return pdo
                if not self.is_connected:
                    raise DeviceNotConnectedError(self.name, "disconnected while waiting")
                if now >= deadline:
                    if self._bad_pdo is not None:
                        raise ProtocolError(self.name, self._bad_pdo)
                    raise DeviceTimeoutError(
                        self.name,
                        f"node {self.config.node_id} sent no TPDO within "
                        f"{self.config.timeout_s:g} s",
                    )
                self._cond.wait(deadline - now)

    # -- the Tool interface -----------------------------------------------------------------

    def set_led(self, on: bool, brightness_pct: int = 100) -> None:
        """Set the brightness in % (0x2001), then switch the LED ring (0x2000). The node
        aborts brightness > 100 with 0x06090031 (``SdoAbortError``); ``ValueError`` if the
        value does not fit UNSIGNED8."""
        self.write_object(reg.OD_LED_BRIGHTNESS, 0, brightness_pct)
        self.write_object(reg.OD_LED_ON, 0, int(on))

    def set_camera_power(self, on: bool) -> None:
        """Switch the endoscope camera's power (0x2002)."""
        self.write_object(reg.OD_CAMERA_POWER, 0, int(on))

    def status(self) -> ToolStatus:
        """The latest fresh TPDO1 plus the firmware read at connect."""
        pdo = self._latest()
        return reg.decode_status(
            pdo.status_word,
            pdo.fault_code,
            pdo.force_counts,
            pdo.brightness_pct,
            self._firmware,
        )

    def force_n(self) -> float:
        """The load cell's force along the tool axis in N (pressing positive) from the
        latest fresh TPDO1 (0.01 N resolution)."""
        return reg.raw_to_force(self._latest().force_counts)

    def clear_fault(self) -> None:
        """Clear the latched fault (write 1 to 0x2003)."""
        self.write_object(reg.OD_CLEAR_FAULT, 0, 1)
