"""``eif-exec worker``: one cell's executor and perception, taking jobs from a shared store.

A worker holds its cell in the store (one worker per cell), claims the queued jobs submitted
for its cell or for any cell, exactly once however many workers share the store, runs them
(recorded as MCAP under ``--data``), resumes by itself the jobs an earlier worker of its
cell left unfinished, and reports what it does every second (``GET /api/v1/cells``). It
runs until SIGINT or SIGTERM, then stops the running job at its next safe point (left
``interrupted``: the next worker of the cell resumes it). The API is a separate process:
``eif-exec serve --store URL``.

``eif-exec serve --sim | --cell`` starts one itself (``--link FD``: the socket pair of
``eif_exec.executor.link``): its events and the cell's requests go over that link, the
interrupted jobs of its cell wait for the user's resume, and it stops when the link closes
or its parent dies.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import socket
import sys
import threading
from pathlib import Path
from typing import TextIO

from eif_exec.cell.open import LocalCell, open_cell
from eif_exec.core.errors import EifError
from eif_exec.core.signals import StopSignals
from eif_exec.executor.cellservice import LEASE_S, CellService
from eif_exec.executor.link import CellInfo, ServiceCell, WorkerEnd, send_failure
from eif_exec.store import open_store


def add_arguments(sp: argparse.ArgumentParser) -> None:
    where = sp.add_mutually_exclusive_group(required=True)
    where.add_argument("--cell", metavar="FILE", help="cell config YAML of the cell to drive")
    where.add_argument("--sim", action="store_true", help="run a simulated cell in-process")
    sp.add_argument(
        "--store",
        required=True,
        metavar="URL",
        help="the shared store: postgresql://user@host:port/db (or an SQLite file)",
    )
    sp.add_argument(
        "--name",
        help="the cell's name in the fleet (POST /jobs?cell=NAME; default: the cell config's)",
    )
    sp.add_argument(
        "--lease", type=float, metavar="S", default=LEASE_S,
        help=f"seconds the cell's lease lasts after each renewal (default {LEASE_S:g}); the arm "
        "stops after two thirds of it without a renewal",
    )  # fmt: skip
    sp.add_argument("--data", default="eif-data", metavar="DIR", help="recordings (./eif-data)")
    sp.add_argument("--no-record", action="store_true", help="do not record jobs as MCAP")
    sp.add_argument("--time-scale", type=float, help="with --sim: simulated seconds per second")
    sp.add_argument("--seed", type=int, help="with --sim: the physics' seed")
    sp.add_argument(
        "--calibration-error", type=float, metavar="MM", help="with --sim: the plates' error"
    )
    sp.add_argument(
        "--calibration-yaw", type=float, metavar="DEG", help="with --sim: the plates' yaw error"
    )
    sp.add_argument(
        "--link",
        type=int,
        metavar="FD",
        help="(eif-exec serve) an inherited socket to the API process that started this worker",
    )


def _die_with_parent() -> None:
    """Linux: SIGTERM when the process that started this one dies (the link's end of file
    says the same, a moment later)."""
    import ctypes

    pr_set_pdeathsig = 1
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGTERM)


def worker_id(name: str) -> str:
    """This process as a worker of cell ``name``: ``name@host:pid``."""
    return f"{name}@{socket.gethostname()}:{os.getpid()}"


def run_worker(args: argparse.Namespace, out: TextIO, stop: threading.Event | None = None) -> int:
    """Run until SIGINT/SIGTERM (or ``stop``, for tests; or the link's end); exit 0, 1 on
    a store error."""
    stop = stop or threading.Event()
    with StopSignals().install() as signals:
        link = None
        if args.link is not None:
            _die_with_parent()
            link = socket.socket(fileno=args.link)
        try:
            return _run(args, out, stop, signals, link)
        except EifError as exc:
            if link is not None:
                send_failure(link, str(exc))
            raise
        finally:
            if link is not None:
                link.close()


def _run(
    args: argparse.Namespace,
    out: TextIO,
    stop: threading.Event,
    signals: StopSignals,
    link: socket.socket | None,
) -> int:
    sim = None
    source: LocalCell | Path
    if args.sim:
        from sim.cell import SimCell
        from sim.config import SimConfig

        update = {
            "time_scale": args.time_scale, "seed": args.seed,
            "calibration_error_mm": args.calibration_error,
            "calibration_yaw_deg": args.calibration_yaw,
        }  # fmt: skip
        sim = SimCell(SimConfig(**{k: v for k, v in update.items() if v is not None}))
        source = sim
    else:
        source = Path(args.cell)
    data = Path(args.data)
    with open_store(args.store) as store, open_cell(source, require_connected=False) as opened:
        if args.name is not None:
            opened.cell.name = args.name
        name = opened.cell.name
        service = CellService(
            store, opened.cell, data, stage=sim.stage if sim is not None else None,
            record=not args.no_record, worker=worker_id(name),
            resume_left=link is None, lease_s=args.lease,
        )  # fmt: skip
        face = ServiceCell(service, sim is not None, opened.fault)
        service.start()
        end = None
        try:
            if link is not None:
                end = WorkerEnd(link, face, on_close=stop.set)
                cell = opened.cell
                view = cell.perception.config.peek_view()
                info = CellInfo(name, cell.board, cell.stock, view, sim is not None, os.getpid())
                end.start(info)
            print(f"eif-exec worker: cell {name} as {service.worker}", file=out, flush=True)
            signals.wait(stop)
        finally:
            service.stop()
            if end is not None:
                end.close()
    print(f"eif-exec worker: cell {name} stopped", file=sys.stderr)
    return 0
