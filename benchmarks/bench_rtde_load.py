"""The simulated cell's RTDE rate while its HTTP camera serves frames.

Every peer of the simulated cell shares one event loop; the camera renders off it (in a
worker thread). This measures the RTDE package rate the UR driver receives over a window,
first with the camera idle, then with camera clients fetching snapshots back to back and one
MJPEG stream open, in one run; the ratio is the figure (the requirement: hold 125 Hz).
All on 127.0.0.1; stops by itself.

    .venv/bin/python benchmarks/bench_rtde_load.py [--seconds 5] [--clients 2]
"""

from __future__ import annotations

import argparse
import threading
import time

import httpx
from results import write_result

from drivers.ur.arm import UrArm
from drivers.ur.config import UrArmConfig
from sim.cell import SimCell
from sim.config import SimConfig


def rate(arm: UrArm, seconds: float) -> float:
    start, t0 = arm.packages_received, time.perf_counter()
    time.sleep(seconds)
    return (arm.packages_received - start) / (time.perf_counter() - t0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--clients", type=int, default=2, help="snapshot clients back to back")
    args = p.parse_args()
    with SimCell(SimConfig()) as sim:
        sim.world.tool.led_on = True
        cfg = sim.cell_config()
        assert isinstance(cfg.arm, UrArmConfig)
        base = f"http://127.0.0.1:{sim.ports['camera_http']}"
        with UrArm(cfg.arm) as arm:
            idle = rate(arm, args.seconds)
            stop = threading.Event()
            frames = [0]

            def snapshots() -> None:
                with httpx.Client(timeout=10.0) as client:
                    while not stop.is_set():
                        client.get(f"{base}/snapshot.jpg").raise_for_status()
                        frames[0] += 1

            def stream() -> None:
                with (
                    httpx.Client(timeout=10.0) as client,
                    client.stream("GET", f"{base}/stream.mjpg") as r,
                ):
                    for _ in r.iter_bytes():
                        if stop.is_set():
                            break

            threads = [threading.Thread(target=snapshots) for _ in range(args.clients)]
            threads.append(threading.Thread(target=stream))
            for t in threads:
                t.start()
            time.sleep(0.5)
            f0, t0 = frames[0], time.perf_counter()
            loaded = rate(arm, args.seconds)
            fps = (frames[0] - f0) / (time.perf_counter() - t0)
            stop.set()
            for t in threads:
                t.join()
    print(f"RTDE rate, camera idle:    {idle:6.1f} /s (requested 125)")
    print(f"RTDE rate, camera loaded:  {loaded:6.1f} /s while serving {fps:.1f} snapshots/s"
          f" to {args.clients} clients and an MJPEG stream")  # fmt: skip
    print(f"ratio loaded / idle: {loaded / idle:.3f}")
    write_result(
        "rtde_load",
        {
            "RTDE packages/s, camera idle": round(idle, 1),
            "RTDE packages/s, camera loaded": round(loaded, 1),
            "snapshots/s served": round(fps, 1),
            "snapshot clients": args.clients,
            "loaded / idle": round(loaded / idle, 3),
        },
        targets={"loaded / idle": "1.0 (125 Hz held while the camera serves)"},
    )


if __name__ == "__main__":
    main()
