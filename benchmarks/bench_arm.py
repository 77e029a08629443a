"""UR arm over loopback: Dashboard round trip, how soon a TCP change reaches the driver,
and the RTDE rate the driver receives, against the simulated controller.

Figures: ``robotmode`` request/reply (median/p95, ms); from ``world.set_tcp`` to
``UrArm.tcp_pose()`` showing it (median/p95/min, ms; set at a random phase, so it includes
waiting for the next RTDE package: about half the period plus delivery, the minimum is
close to delivery alone); the cost of ``tcp_pose()`` itself;
data packages per second received by the driver over a window.

    .venv/bin/python benchmarks/bench_arm.py [--n 200] [--seconds 3] [--frequency 125]
"""

from __future__ import annotations

import argparse
import random
import statistics
import time

from results import write_result

from drivers.asyncloop import LoopThread
from drivers.ur.arm import UrArm
from drivers.ur.config import UrArmConfig
from drivers.ur.states import RobotMode
from eif_exec.core.geometry import Pose
from sim.ur import UrServer
from sim.world import World

POLL_S = 0.0002


def stats_ms(samples: list[float]) -> tuple[float, float, float]:
    """Median, p95 and minimum, ms."""
    ordered = sorted(samples)
    p95 = ordered[min(len(ordered) - 1, int(0.95 * len(ordered)))]
    return 1e3 * statistics.median(ordered), 1e3 * p95, 1e3 * ordered[0]


def ms(samples: list[float]) -> str:
    med, p95, low = stats_ms(samples)
    return f"median {med:7.3f} ms   p95 {p95:7.3f} ms   min {low:7.3f} ms"


def row(what: str, samples: list[float]) -> dict[str, object]:
    med, p95, low = stats_ms(samples)
    return {
        "what": what,
        "n": len(samples),
        "median ms": round(med, 3),
        "p95 ms": round(p95, 3),
        "min ms": round(low, 3),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--frequency", type=float, default=125.0)
    args = ap.parse_args()
    world = World()
    with LoopThread("ur-sim") as loop:
        server = UrServer(world, robot_mode=RobotMode.RUNNING)
        ports = loop.run(server.start())
        config = UrArmConfig(
            type="ur",
            dashboard_port=ports["dashboard"],
            primary_port=ports["primary"],
            rtde_port=ports["rtde"],
            rtde_frequency_hz=args.frequency,
        )
        try:
            with UrArm(config) as arm:
                dashboard = []
                for _ in range(args.n):
                    t0 = time.perf_counter()
                    arm.dashboard("robotmode")
                    dashboard.append(time.perf_counter() - t0)
                to_driver, reads = [], []
                rng = random.Random(0)
                for k in range(args.n):
                    x = float(k % 2 + 1)
                    time.sleep(rng.uniform(0.0, 1.0 / args.frequency))  # a random phase
                    t0 = time.perf_counter()
                    world.set_tcp(Pose(x_mm=x, z_mm=200.0))
                    while True:
                        t1 = time.perf_counter()
                        pose = arm.tcp_pose()
                        reads.append(time.perf_counter() - t1)
                        if abs(pose.x_mm - x) < 1e-6:
                            break
                        time.sleep(POLL_S)
                    to_driver.append(time.perf_counter() - t0)
                start_count, t0 = arm.packages_received, time.perf_counter()
                time.sleep(args.seconds)
                rate = (arm.packages_received - start_count) / (time.perf_counter() - t0)
        finally:
            loop.run(server.stop())
    print(f"dashboard 'robotmode' round trip ({args.n}x)   {ms(dashboard)}")
    print(f"set_tcp -> tcp_pose() sees it ({args.n}x)     {ms(to_driver)}")
    print(f"tcp_pose() call ({len(reads)}x)              {ms(reads)}")
    print(
        f"RTDE packages received over {args.seconds:g} s: {rate:7.1f} /s"
        f" (requested {args.frequency:g} Hz, ratio {rate / args.frequency:.3f})"
    )
    write_result(
        "arm",
        {
            "latency": [
                row("dashboard 'robotmode' round trip", dashboard),
                row("set_tcp until tcp_pose() shows it", to_driver),
                row("tcp_pose() call", reads),
            ],
            "RTDE packages/s": round(rate, 1),
            "RTDE rate / requested": round(rate / args.frequency, 3),
        },
        targets={"RTDE rate / requested": "1.0 (125 Hz held)"},
    )


if __name__ == "__main__":
    main()
