"""RTDE (Real-Time Data Exchange, TCP port 30004), protocol version 2: packets and recipes.

Every packet is ``uint16 size`` (the whole packet, header included) ``uint8 type`` and a
payload, big-endian. The codec here is shared by the driver and the simulated controller;
decoders raise ``RtdeError`` (a ``ValueError``) on anything malformed or truncated, which
the driver reports as ``drivers.errors.ProtocolError``. ``docs/protocols/ur.md`` has the
subset written out.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import IntEnum

from drivers.ur import rtde_variables

DEFAULT_PORT = 30004

HEADER = struct.Struct(">HB")
HEADER_SIZE = HEADER.size
MAX_PACKET_SIZE = 0xFFFF
MAX_NAMES_BYTES = 2048  # the controller's limit on a recipe's comma-separated names

REQUEST_PROTOCOL_VERSION = ord("V")
GET_URCONTROL_VERSION = ord("v")
TEXT_MESSAGE = ord("M")
DATA_PACKAGE = ord("U")
CONTROL_PACKAGE_SETUP_OUTPUTS = ord("O")
CONTROL_PACKAGE_SETUP_INPUTS = ord("I")
CONTROL_PACKAGE_START = ord("S")
CONTROL_PACKAGE_PAUSE = ord("P")
PACKET_TYPES = frozenset(
    {
        REQUEST_PROTOCOL_VERSION,
        GET_URCONTROL_VERSION,
        TEXT_MESSAGE,
        DATA_PACKAGE,
        CONTROL_PACKAGE_SETUP_OUTPUTS,
        CONTROL_PACKAGE_SETUP_INPUTS,
        CONTROL_PACKAGE_START,
        CONTROL_PACKAGE_PAUSE,
    }
)

PROTOCOL_VERSION_2 = 2
NOT_FOUND = "NOT_FOUND"
IN_USE = "IN_USE"
NO_RECIPE = 0  # the recipe id of a setup that failed

_U8 = struct.Struct(">B")
_U16 = struct.Struct(">H")
_F64 = struct.Struct(">d")
_VERSION = struct.Struct(">IIII")


class MessageLevel(IntEnum):
    """The level of an RTDE text message."""

    EXCEPTION = 0
    ERROR = 1
    WARNING = 2
    INFO = 3


TYPE_FORMATS: Mapping[str, str] = {
    "BOOL": "?",
    "UINT8": "B",
    "UINT32": "I",
    "UINT64": "Q",
    "INT32": "i",
    "DOUBLE": "d",
    "VECTOR3D": "3d",
    "VECTOR6D": "6d",
    "VECTOR6INT32": "6i",
    "VECTOR6UINT32": "6I",
}
_VECTOR_SIZES = {"VECTOR3D": 3, "VECTOR6D": 6, "VECTOR6INT32": 6, "VECTOR6UINT32": 6}

Value = bool | int | float | tuple[float, ...] | tuple[int, ...]

REGISTER_COUNT = 48  # output/input int and double registers 0..47


def output_variable_type(name: str) -> str | None:
    """The RTDE type of an output variable (every one a controller knows:
    ``drivers.ur.rtde_variables``), ``None`` if unknown."""
    return rtde_variables.OUTPUTS.get(name)


def input_variable_type(name: str) -> str | None:
    """The RTDE type of an input variable, ``None`` if unknown."""
    return rtde_variables.INPUTS.get(name)


class RtdeError(ValueError):
    """A packet that breaks the RTDE format: truncated, oversized or with a bad field."""


def pack_packet(ptype: int, payload: bytes = b"") -> bytes:
    """One framed packet: ``>HB`` size (header included) and type, then ``payload``."""
    size = HEADER_SIZE + len(payload)
    if size > MAX_PACKET_SIZE:
        raise RtdeError(f"packet of {size} bytes exceeds {MAX_PACKET_SIZE}")
    return HEADER.pack(size, ptype) + payload


class PacketDecoder:
    """Splits a byte stream into ``(type, payload)`` packets; keeps a partial tail."""

    def __init__(self) -> None:
        self._buf = bytearray()

    def feed(self, data: bytes) -> list[tuple[int, bytes]]:
        """Add received bytes; return the packets now complete. ``RtdeError`` on a size
        field smaller than the header (the stream cannot be resynchronised)."""
        self._buf += data
        packets = []
        while len(self._buf) >= HEADER_SIZE:
            size, ptype = HEADER.unpack_from(self._buf)
            if size < HEADER_SIZE:
                raise RtdeError(f"packet size {size} is smaller than its header")
            if len(self._buf) < size:
                break
            packets.append((ptype, bytes(self._buf[HEADER_SIZE:size])))
            del self._buf[:size]
        return packets

    @property
    def pending(self) -> int:
        """Bytes of an incomplete packet held back."""
        return len(self._buf)


def _exact(payload: bytes, size: int, what: str) -> None:
    if len(payload) != size:
        raise RtdeError(f"{what}: payload of {len(payload)} bytes, expected {size}")


def encode_protocol_version_request(version: int = PROTOCOL_VERSION_2) -> bytes:
    return pack_packet(REQUEST_PROTOCOL_VERSION, _U16.pack(version))


def decode_protocol_version_request(payload: bytes) -> int:
    _exact(payload, _U16.size, "protocol version request")
    return int(_U16.unpack(payload)[0])


def encode_accepted(ptype: int, accepted: bool) -> bytes:
    """The one-byte reply (1 accepted, 0 refused) to ``V``, ``S`` and ``P``."""
    return pack_packet(ptype, _U8.pack(int(accepted)))


def decode_accepted(payload: bytes, what: str = "reply") -> bool:
    _exact(payload, _U8.size, what)
    if payload[0] not in (0, 1):
        raise RtdeError(f"{what}: accepted byte {payload[0]} is neither 0 nor 1")
    return payload[0] == 1


@dataclass(frozen=True)
class ControllerVersion:
    major: int
    minor: int
    bugfix: int
    build: int

    def __str__(self) -> str:
        return f"{self.major}.{self.minor}.{self.bugfix}.{self.build}"


def encode_get_controller_version() -> bytes:
    return pack_packet(GET_URCONTROL_VERSION)


def encode_controller_version(version: ControllerVersion) -> bytes:
    return pack_packet(
        GET_URCONTROL_VERSION,
        _VERSION.pack(version.major, version.minor, version.bugfix, version.build),
    )


def decode_controller_version(payload: bytes) -> ControllerVersion:
    _exact(payload, _VERSION.size, "controller version")
    return ControllerVersion(*_VERSION.unpack(payload))


@dataclass(frozen=True)
class TextMessage:
    """An RTDE text message (protocol 2 layout); ``level`` is a ``MessageLevel``."""

    message: str
    source: str
    level: int


def encode_text_message(msg: TextMessage) -> bytes:
    text, source = msg.message.encode()[:255], msg.source.encode()[:255]
    payload = _U8.pack(len(text)) + text + _U8.pack(len(source)) + source + _U8.pack(msg.level)
    return pack_packet(TEXT_MESSAGE, payload)


def decode_text_message(payload: bytes) -> TextMessage:
    try:
        n = payload[0]
        text = payload[1 : 1 + n]
        m = payload[1 + n]
        source = payload[2 + n : 2 + n + m]
        level = payload[2 + n + m]
    except IndexError:
        raise RtdeError("text message: truncated") from None
    if len(payload) != 3 + n + m or len(text) != n or len(source) != m:
        raise RtdeError("text message: length fields do not match the payload")
    return TextMessage(text.decode(errors="replace"), source.decode(errors="replace"), level)


def _encode_names(names: Sequence[str]) -> bytes:
    data = ",".join(names).encode("ascii")
    if len(data) > MAX_NAMES_BYTES:
        raise RtdeError(f"recipe names take {len(data)} bytes, over {MAX_NAMES_BYTES}")
    return data


def _decode_names(data: bytes, what: str) -> list[str]:
    try:
        text = data.decode("ascii")
    except UnicodeDecodeError:
        raise RtdeError(f"{what}: names are not ASCII") from None
    # ur_rtde ends every list with a comma, and controllers accept that
    names = text.removesuffix(",").split(",")
    if not text or any(not n for n in names):
        raise RtdeError(f"{what}: empty variable name")
    return names


def encode_setup_outputs(frequency_hz: float, names: Sequence[str]) -> bytes:
    """``O``: output frequency (DOUBLE, Hz) then the comma-separated variable names."""
    return pack_packet(
        CONTROL_PACKAGE_SETUP_OUTPUTS, _F64.pack(frequency_hz) + _encode_names(names)
    )


def decode_setup_outputs(payload: bytes) -> tuple[float, list[str]]:
    if len(payload) <= _F64.size:
        raise RtdeError("setup outputs: truncated")
    (frequency,) = _F64.unpack_from(payload)
    return float(frequency), _decode_names(payload[_F64.size :], "setup outputs")


def encode_setup_inputs(names: Sequence[str]) -> bytes:
    """``I``: the comma-separated input variable names."""
    return pack_packet(CONTROL_PACKAGE_SETUP_INPUTS, _encode_names(names))


def decode_setup_inputs(payload: bytes) -> list[str]:
    return _decode_names(payload, "setup inputs")


def encode_setup_reply(ptype: int, recipe_id: int, types: Sequence[str]) -> bytes:
    """The controller's reply to ``O``/``I``: UINT8 recipe id, comma-separated types
    (``NOT_FOUND``/``IN_USE`` in place of a variable it refuses)."""
    return pack_packet(ptype, _U8.pack(recipe_id) + ",".join(types).encode("ascii"))


def decode_setup_reply(payload: bytes) -> tuple[int, list[str]]:
    if len(payload) < 2:
        raise RtdeError("setup reply: truncated")
    try:
        types = payload[1:].decode("ascii").split(",")
    except UnicodeDecodeError:
        raise RtdeError("setup reply: types are not ASCII") from None
    return payload[0], types


def encode_start() -> bytes:
    return pack_packet(CONTROL_PACKAGE_START)


def encode_pause() -> bytes:
    return pack_packet(CONTROL_PACKAGE_PAUSE)


@dataclass(frozen=True)
class Recipe:
    """A configured recipe: its id, variable names and their RTDE types, in order."""

    recipe_id: int
    names: tuple[str, ...]
    types: tuple[str, ...]
    _struct: struct.Struct = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if len(self.names) != len(self.types):
            raise RtdeError("recipe: names and types differ in length")
        try:
            fmt = ">B" + "".join(TYPE_FORMATS[t] for t in self.types)
        except KeyError as e:
            raise RtdeError(f"recipe: unknown type {e.args[0]}") from None
        object.__setattr__(self, "_struct", struct.Struct(fmt))

    @property
    def payload_size(self) -> int:
        """Bytes of a data package's payload (recipe id included)."""
        return self._struct.size

    def pack(self, values: Mapping[str, Value]) -> bytes:
        """A whole ``U`` packet carrying ``values`` (one per name; vectors as tuples)."""
        flat: list[Value] = [self.recipe_id]
        for name, vtype in zip(self.names, self.types, strict=True):
            value = values[name]
            if vtype in _VECTOR_SIZES:
                if not isinstance(value, tuple) or len(value) != _VECTOR_SIZES[vtype]:
                    raise RtdeError(f"{name}: expected {_VECTOR_SIZES[vtype]} values")
                flat.extend(value)
            else:
                flat.append(value)
        return pack_packet(DATA_PACKAGE, self._struct.pack(*flat))

    def unpack(self, payload: bytes) -> dict[str, Value]:
        """The values of a ``U`` payload; ``RtdeError`` on a wrong size or recipe id."""
        _exact(payload, self._struct.size, f"data package (recipe {self.recipe_id})")
        flat = self._struct.unpack(payload)
        if flat[0] != self.recipe_id:
            raise RtdeError(f"data package for recipe {flat[0]}, expected {self.recipe_id}")
        out: dict[str, Value] = {}
        i = 1
        for name, vtype in zip(self.names, self.types, strict=True):
            n = _VECTOR_SIZES.get(vtype, 0)
            if n:
                out[name] = tuple(flat[i : i + n])
                i += n
            else:
                out[name] = flat[i]
                i += 1
        return out
