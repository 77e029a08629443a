"""The simulated RTDE server: handshake, recipes, the streaming rate, inputs, text messages."""

from __future__ import annotations

import struct
import time
from pathlib import Path

import pytest

from .support import (
    CONTROLLER,
    DATA,
    INPUTS,
    OUTPUTS,
    PAUSE,
    START,
    TEXT,
    VERSION,
    Rtde,
    Sim,
    wait_for,
)


def test_rtde_handshake_recipes_and_rate(running: Sim) -> None:
    r = Rtde(running.ports["rtde"])
    try:
        r.send(OUTPUTS, struct.pack(">d", 125.0) + b"timestamp")  # before V: a text message
        assert r.recv()[0] == TEXT
        assert r.ask(VERSION, struct.pack(">H", 1)) == b"\x00"
        assert r.ask(VERSION, struct.pack(">H", 2)) == b"\x01"
        assert struct.unpack(">IIII", r.ask(CONTROLLER)) == (5, 11, 0, 108249)
        reply = r.ask(OUTPUTS, struct.pack(">d", 125.0) + b"timestamp,no_such_variable,robot_mode")
        assert reply[0] == 0
        assert reply[1:].decode().split(",") == ["DOUBLE", "NOT_FOUND", "INT32"]
        assert r.ask(OUTPUTS, struct.pack(">d", 500.0) + b"timestamp")[0] == 0  # above 125 Hz
        assert r.ask(START) == b"\x00"  # no recipe yet
        names = b"timestamp,actual_TCP_pose,robot_mode,safety_status,output_int_register_0"
        reply = r.ask(OUTPUTS, struct.pack(">d", 125.0) + names)
        assert reply[0] == 1
        assert reply[1:] == b"DOUBLE,VECTOR6D,INT32,INT32,INT32"
        slow = Rtde(running.ports["rtde"])  # the same recipe at a fifth of the rate
        assert slow.ask(VERSION, struct.pack(">H", 2)) == b"\x01"
        assert slow.ask(OUTPUTS, struct.pack(">d", 25.0) + names)[0] == 1
        controller = running.server.controller
        sim_before, requested = controller.sim_time(), time.monotonic()
        assert r.ask(START) == b"\x01"
        assert slow.ask(START) == b"\x01"
        arrived: list[float] = []
        fast_stamps: list[float] = []
        while len(fast_stamps) < 150:  # about 1.2 s; the socket's timeout guards a hang
            ptype, payload = r.recv()
            assert ptype == DATA
            values = struct.unpack(">Bd6diii", payload)
            assert values[0] == 1
            assert values[8:11] == (7, 1, 0)  # RUNNING, NORMAL, register 0
            assert values[4] == pytest.approx(0.2)  # z of the world's TCP, metres
            arrived.append(time.monotonic())
            fast_stamps.append(values[1])
        sim_after = controller.sim_time()
        slow.send(PAUSE)
        slow_stamps: list[float] = []
        while (got := slow.recv()) != (PAUSE, b"\x01"):
            assert got[0] == DATA
            slow_stamps.append(struct.unpack(">Bd6diii", got[1])[1])
        slow.close()
        # Never faster than asked, whatever the load: the server sleeps until each package
        # is due, one period after the one before (a late loop catches up, never ahead), so
        # package k cannot arrive before k periods after the START request.
        for k, t in enumerate(arrived):
            assert t - requested >= k / 125.0 - 1e-3, (k, t - requested)
        # Not slower than asked, as a ratio within this run on the controller's own clock:
        # between the same two timestamps the 125 Hz stream sent 5 times the 25 Hz one's
        # packages (a stalled loop skips more of the faster stream's, so only a floor: a
        # server that ignored the frequency would give 1).
        lo, hi = max(fast_stamps[0], slow_stamps[0]), min(fast_stamps[-1], slow_stamps[-1])
        fast_n = sum(lo <= t <= hi for t in fast_stamps)
        slow_n = sum(lo <= t <= hi for t in slow_stamps)
        assert slow_n >= 10, (slow_n, slow_stamps)
        assert fast_n > 2 * slow_n, (fast_n, slow_n)
        # the timestamp is the controller's sim time (time_scale times the wall's), in order
        assert fast_stamps == sorted(fast_stamps)
        assert sim_before <= fast_stamps[0] <= fast_stamps[-1] <= sim_after
        r.send(PAUSE)
        while r.recv() != (PAUSE, b"\x01"):
            pass
        r.sock.settimeout(0.1)
        with pytest.raises(TimeoutError):
            r.recv()  # paused: nothing more
    finally:
        r.close()


def test_rtde_inputs_and_text_messages(running: Sim) -> None:
    r = Rtde(running.ports["rtde"])
    try:
        assert r.ask(VERSION, struct.pack(">H", 2)) == b"\x01"
        reply = r.ask(INPUTS, b"input_int_register_0,input_double_register_1")
        recipe = reply[0]
        assert recipe >= 1
        assert reply[1:] == b"INT32,DOUBLE"
        r.send(DATA, struct.pack(">Bid", recipe, -5, 2.5))
        r.send(TEXT, b"\x02hi\x06client\x03")
        r.send(ord("X"))  # unknown type: a text message back
        ptype, payload = r.recv()
        assert ptype == TEXT
        n = payload[0]
        source = payload[2 + n : 2 + n + payload[1 + n]]
        assert source == b"RTDE"
        assert payload[-1] == 1  # ERROR
        assert running.server.inputs == {"input_int_register_0": -5, "input_double_register_1": 2.5}
        assert running.server.messages[0].message == "hi"
    finally:
        r.close()


def test_every_variable_of_the_rtde_guide_is_known(running: Sim, datasets: Path) -> None:
    """Every name and type of UR's list (the shared dataset, what the vendored table came
    from), set up in chunks under the 2048-byte limit, ur_rtde's trailing comma included."""
    rows = (datasets / "ur-rtde-variables" / "variables.csv").read_text().splitlines()[1:]
    want = {(d, n): t for d, n, t in (row.split(",") for row in rows)}
    r = Rtde(running.ports["rtde"])
    try:
        assert r.ask(VERSION, struct.pack(">H", 2)) == b"\x01"
        for direction, ptype in (("output", OUTPUTS), ("input", INPUTS)):
            names = [n for d, n in want if d == direction]
            for i in range(0, len(names), 40):
                chunk = names[i : i + 40]
                head = struct.pack(">d", 125.0) if ptype == OUTPUTS else b""
                reply = r.ask(ptype, head + ",".join(chunk).encode() + b",")
                assert reply[0] != 0
                assert reply[1:].decode().split(",") == [want[direction, n] for n in chunk]
    finally:
        r.close()


def test_input_recipe_ids_count_per_connection(running: Sim) -> None:
    """ur_rtde sends its data packages with recipe ids it hard-codes from 1: each connection
    numbers its own input recipes (on variables no other client holds)."""
    clients = [Rtde(running.ports["rtde"]) for _ in range(2)]
    try:
        for i, r in enumerate(clients):
            assert r.ask(VERSION, struct.pack(">H", 2)) == b"\x01"
            assert r.ask(INPUTS, f"input_int_register_{30 + i}".encode())[0] == 1
            assert r.ask(INPUTS, b"standard_digital_output_mask,standard_digital_output")[0] == (
                2 if i == 0 else 0  # the second client: IN_USE
            )
        clients[0].send(DATA, struct.pack(">BBB", 2, 0b100, 0b100))
        wait_for(lambda: running.server.controller.digital_outputs == 0b100)
        names = b"actual_digital_output_bits,target_speed_fraction"
        assert clients[0].ask(OUTPUTS, struct.pack(">d", 125.0) + names)[0] == 1
        assert clients[0].ask(START) == b"\x01"
        ptype, payload = clients[0].recv()
        assert ptype == DATA
        assert struct.unpack(">BQd", payload) == (1, 0b100, 1.0)
    finally:
        for r in clients:
            r.close()


def test_an_input_held_by_another_client_is_in_use_until_it_disconnects(running: Sim) -> None:
    a, b = Rtde(running.ports["rtde"]), Rtde(running.ports["rtde"])
    try:
        for r in (a, b):
            assert r.ask(VERSION, struct.pack(">H", 2)) == b"\x01"
        reply = a.ask(INPUTS, b"input_int_register_30,speed_slider_mask")
        assert reply == b"\x01INT32,UINT32"
        assert a.ask(INPUTS, b"input_int_register_30")[0] == 2  # the holder may again
        reply = b.ask(INPUTS, b"input_int_register_31,input_int_register_30")
        assert reply == b"\x00INT32,IN_USE"  # no recipe: one variable is held
        assert b.ask(INPUTS, b"input_int_register_31")[0] == 1  # the free one alone
        a.close()  # releases what it held
        wait_for(lambda: b.ask(INPUTS, b"input_int_register_30,speed_slider_mask")[0] != 0)
    finally:
        a.close()
        b.close()
