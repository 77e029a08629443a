"""The RTDE and secondary-interface codecs."""

from __future__ import annotations

import struct

import pytest

from drivers.ur import primary, rtde


def test_framing_and_split_stream() -> None:
    packets = rtde.encode_protocol_version_request(2) + rtde.encode_start()
    assert packets[:3] == struct.pack(">HB", 5, ord("V"))
    decoder = rtde.PacketDecoder()
    out = []
    for byte in packets:  # one byte at a time
        out += decoder.feed(bytes([byte]))
    assert out == [(rtde.REQUEST_PROTOCOL_VERSION, b"\x00\x02"), (rtde.CONTROL_PACKAGE_START, b"")]
    assert decoder.pending == 0


def test_size_below_header_is_an_error() -> None:
    with pytest.raises(rtde.RtdeError, match="smaller than its header"):
        rtde.PacketDecoder().feed(struct.pack(">HB", 1, rtde.DATA_PACKAGE))


def test_oversized_packet_is_refused() -> None:
    with pytest.raises(rtde.RtdeError):
        rtde.pack_packet(rtde.TEXT_MESSAGE, bytes(rtde.MAX_PACKET_SIZE))


def test_replies_round_trip() -> None:
    assert rtde.decode_protocol_version_request(rtde.encode_protocol_version_request()[3:]) == 2
    assert rtde.decode_accepted(rtde.encode_accepted(rtde.CONTROL_PACKAGE_START, True)[3:])
    assert not rtde.decode_accepted(b"\x00")
    with pytest.raises(rtde.RtdeError):
        rtde.decode_accepted(b"\x02")
    version = rtde.ControllerVersion(5, 11, 0, 108249)
    assert rtde.decode_controller_version(rtde.encode_controller_version(version)[3:]) == version
    with pytest.raises(rtde.RtdeError):
        rtde.decode_controller_version(b"\x00" * 15)


def test_text_message_round_trip_and_truncation() -> None:
    msg = rtde.TextMessage("hello", "RTDE", rtde.MessageLevel.WARNING)
    payload = rtde.encode_text_message(msg)[3:]
    assert payload == b"\x05hello\x04RTDE\x02"
    assert rtde.decode_text_message(payload) == msg
    for cut in range(len(payload)):
        with pytest.raises(rtde.RtdeError):
            rtde.decode_text_message(payload[:cut])


def test_setup_outputs_round_trip() -> None:
    packet = rtde.encode_setup_outputs(125.0, ["timestamp", "actual_TCP_pose"])
    assert packet[3:11] == struct.pack(">d", 125.0)
    assert rtde.decode_setup_outputs(packet[3:]) == (125.0, ["timestamp", "actual_TCP_pose"])
    with pytest.raises(rtde.RtdeError):
        rtde.decode_setup_outputs(struct.pack(">d", 125.0))  # no names
    with pytest.raises(rtde.RtdeError):
        rtde.decode_setup_outputs(struct.pack(">d", 1.0) + b"a,,b")
    reply = rtde.encode_setup_reply(rtde.CONTROL_PACKAGE_SETUP_OUTPUTS, 1, ["DOUBLE", "NOT_FOUND"])
    assert rtde.decode_setup_reply(reply[3:]) == (1, ["DOUBLE", "NOT_FOUND"])
    assert rtde.decode_setup_inputs(rtde.encode_setup_inputs(["input_int_register_3"])[3:]) == [
        "input_int_register_3"
    ]


def test_variable_types() -> None:
    assert rtde.output_variable_type("actual_TCP_pose") == "VECTOR6D"
    assert rtde.output_variable_type("output_int_register_47") == "INT32"
    assert rtde.output_variable_type("output_int_register_48") is None
    assert rtde.output_variable_type("output_bit_register_64") == "BOOL"
    assert rtde.output_variable_type("output_bit_register_3") is None
    assert rtde.output_variable_type("input_int_register_0") is None
    assert rtde.input_variable_type("input_double_register_5") == "DOUBLE"
    assert rtde.output_variable_type("no_such_thing") is None


def test_recipe_pack_unpack() -> None:
    recipe = rtde.Recipe(
        3,
        ("timestamp", "actual_TCP_pose", "robot_mode", "runtime_state", "flag"),
        ("DOUBLE", "VECTOR6D", "INT32", "UINT32", "BOOL"),
    )
    values: dict[str, rtde.Value] = {
        "timestamp": 1.5,
        "actual_TCP_pose": (0.1, 0.2, 0.3, 3.0, 0.0, 0.0),
        "robot_mode": -1,
        "runtime_state": 2,
        "flag": True,
    }
    packet = recipe.pack(values)
    assert len(packet) == 3 + 1 + 8 + 48 + 4 + 4 + 1 == 3 + recipe.payload_size
    assert recipe.unpack(packet[3:]) == values
    with pytest.raises(rtde.RtdeError, match="payload of"):
        recipe.unpack(packet[3:-1])
    with pytest.raises(rtde.RtdeError, match="recipe 4"):
        recipe.unpack(b"\x04" + packet[4:])
    with pytest.raises(rtde.RtdeError, match="unknown type"):
        rtde.Recipe(1, ("x",), ("NOT_FOUND",))


def test_runtime_exception_round_trip() -> None:
    exc = primary.RuntimeException(2, 3, "line 2, column 3: unsupported", 1234)
    packet = primary.encode_runtime_exception(exc)
    size, ptype = struct.unpack_from(">iB", packet)
    assert size == len(packet)
    assert ptype == primary.ROBOT_MESSAGE
    [(t, payload)] = primary.PrimaryDecoder().feed(packet)
    assert t == primary.ROBOT_MESSAGE
    assert primary.decode_runtime_exception(payload) == exc
    other = struct.pack(">QbB", 0, -2, 0) + b"text message"
    assert primary.decode_runtime_exception(other) is None
    with pytest.raises(primary.PrimaryError):
        primary.PrimaryDecoder().feed(struct.pack(">iB", 2, 20))


def test_a_names_list_may_end_in_a_comma() -> None:
    """ur_rtde ends every recipe's list with a comma; a controller accepts it (one only)."""
    assert rtde.decode_setup_inputs(b"input_int_register_23,") == ["input_int_register_23"]
    with pytest.raises(rtde.RtdeError):
        rtde.decode_setup_inputs(b"input_int_register_23,,")
    with pytest.raises(rtde.RtdeError):
        rtde.decode_setup_inputs(b",")
