"""Tool register round trip: one force read over loopback Modbus TCP (FC 4, register 2002)
and over CANopen SDO on python-can's virtual bus (upload of 0x2102), each against the
simulated tool in this process. Prints median and p95 latency in ms over N reads.

    .venv/bin/python benchmarks/bench_tool.py [--reads 500]
"""

from __future__ import annotations

import argparse
import statistics
import time
import uuid
from collections.abc import Callable

from results import write_result

from drivers.asyncloop import LoopThread
from drivers.tool import registers as reg
from drivers.tool.canopen import CanopenTool
from drivers.tool.config import CanopenToolConfig, ModbusToolConfig
from drivers.tool.modbus import ModbusTool
from sim.tool_canopen import CanopenToolNode
from sim.tool_modbus import ModbusToolServer
from sim.world import World

WARMUP = 20
P95 = 0.95


def timings_ms(read: Callable[[], object], n: int) -> list[float]:
    for _ in range(WARMUP):
        read()
    times = []
    for _ in range(n):
        start = time.perf_counter()
        read()
        times.append((time.perf_counter() - start) * 1e3)
    return times


def report(label: str, times: list[float]) -> dict[str, object]:
    ordered = sorted(times)
    p95 = ordered[min(len(ordered) - 1, int(P95 * len(ordered)))]
    print(f"{label:36s} median {statistics.median(times):7.3f} ms   p95 {p95:7.3f} ms")
    return {
        "read": label,
        "median ms": round(statistics.median(times), 3),
        "p95 ms": round(p95, 3),
    }


def bench_modbus(world: World, n: int, framer: str) -> list[float]:
    with LoopThread("bench-tool-sim") as loop:
        server = ModbusToolServer(world, framer="rtu" if framer == "rtu" else "socket")
        port = loop.run(server.start())
        transport = "rtu-over-tcp" if framer == "rtu" else "tcp"
        try:
            with ModbusTool(
                ModbusToolConfig(type="modbus", transport=transport, port=port)
            ) as tool:
                return timings_ms(tool.force_n, n)
        finally:
            loop.run(server.stop())


def bench_canopen(world: World, n: int) -> list[float]:
    channel = f"bench-{uuid.uuid4().hex[:8]}"
    with (
        CanopenToolNode(world, channel=channel),
        CanopenTool(CanopenToolConfig(type="canopen", channel=channel)) as tool,
    ):
        return timings_ms(lambda: tool.read_object(reg.OD_FORCE), n)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reads", type=int, default=500)
    args = ap.parse_args()
    world = World()
    print(f"reads: {args.reads} per transport (after {WARMUP} warm-up reads)")
    rows = [
        report("Modbus TCP, FC 4 force (loopback)", bench_modbus(world, args.reads, "socket")),
        report("Modbus RTU over TCP, FC 4 force", bench_modbus(world, args.reads, "rtu")),
        report("CANopen SDO upload 0x2102 (virtual)", bench_canopen(world, args.reads)),
    ]
    write_result("tool", {"reads": args.reads, "round trips": rows})


if __name__ == "__main__":
    main()
