"""Import time of generated LDraw and BrickGPT models of 10k and 100k bricks.

.venv/bin/python benchmarks/bench_import.py [--sizes 10000,100000]
"""

from __future__ import annotations

import argparse
import time

from results import write_result

from eif_exec.sources import load_source

SIDE = 90


def ldraw(n: int) -> str:
    ident = "1 0 0 0 1 0 0 0 1"
    return "\n".join(
        f"1 4 {20 * (i % SIDE) + 10} {-24 * (i // SIDE**2)} {20 * ((i // SIDE) % SIDE) + 10} "
        f"{ident} 3005.dat"
        for i in range(n)
    )


def brickgpt(n: int) -> str:
    return "\n".join(f"1x1 ({i % SIDE},{(i // SIDE) % SIDE},{i // SIDE**2})" for i in range(n))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="10000,100000")
    args = ap.parse_args()
    print(f"{'format':>9} {'bricks':>8} {'seconds':>8} {'us/brick':>9}")
    rows: list[dict[str, object]] = []
    for name, make, ext in (("ldraw", ldraw, "ldr"), ("brickgpt", brickgpt, "txt")):
        for n in (int(s) for s in args.sizes.split(",")):
            text = make(n)
            t0 = time.perf_counter()
            loaded = load_source(text, f"generated.{ext}")
            took = time.perf_counter() - t0
            assert len(loaded.plan.bricks) == n
            print(f"{name:>9} {n:>8} {took:>8.3f} {took / n * 1e6:>9.1f}")
            rows.append(
                {"format": name, "bricks": n, "seconds": round(took, 3),
                 "us/brick": round(took / n * 1e6, 1)}
            )  # fmt: skip
    write_result("import", {"sizes": rows})


if __name__ == "__main__":
    main()
