"""``eif-exec serve``: the HTTP service (the API and the dashboard) with uvicorn."""

from __future__ import annotations

import argparse
import sys
from typing import TextIO


def add_arguments(sp: argparse.ArgumentParser) -> None:
    where = sp.add_mutually_exclusive_group()
    where.add_argument(
        "--sim",
        action="store_true",
        default=None,
        help="drive the simulated cell (run, with its simulated devices, in the worker process "
        "the service starts; --one-process: in this one)",
    )
    where.add_argument("--cell", metavar="FILE", help="cell config YAML of the cell to drive")
    sp.add_argument("--host", help="address to bind (default 127.0.0.1; others need API keys)")
    sp.add_argument("--port", type=int, help="port (default 8000)")
    sp.add_argument("--data", metavar="DIR", help="store and recordings (default ./eif-data)")
    sp.add_argument(
        "--store",
        metavar="URL",
        help="job store: postgresql://user@host:port/db (shared: without --sim/--cell this "
        "process is the API of the workers on it) or an SQLite file (default DATA/eif.sqlite)",
    )
    sp.add_argument("--config", metavar="FILE", help="settings YAML (EIF_* variables override)")
    sp.add_argument("--plans", metavar="DIR", help="plan library that submitted plans may include")
    sp.add_argument(
        "--one-process",
        action="store_true",
        default=None,
        help="run the cell in this process, not in a worker process of its own",
    )


def serve(args: argparse.Namespace, out: TextIO) -> int:
    """Exit 2 when the settings are refused (a public address without API keys)."""
    from api.server import BindRefusedError, serve
    from api.settings import load_settings
    from eif_exec.store.postgres import is_postgres_url

    def is_shared(store: str | None) -> bool:
        return store is not None and is_postgres_url(store)

    settings = load_settings(
        args.config, sim=args.sim, cell_config=args.cell, host=args.host, port=args.port,
        data_dir=args.data, plan_library=args.plans, store=args.store,
        one_process=args.one_process,
    )  # fmt: skip
    if not settings.sim and settings.cell_config is None and not is_shared(settings.store):
        print(
            "eif-exec serve: give --sim, --cell FILE, or --store postgresql://... (the API of "
            "the workers on a shared store)",
            file=sys.stderr,
        )
        return 2
    try:
        serve(settings)
    except BindRefusedError as exc:
        print(f"eif-exec serve: {exc}", file=sys.stderr)
        return 2
    return 0
