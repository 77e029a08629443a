"""The options that say how to read a plan source (its format, a lab task's environment,
library, the structure already in place, a rebase onto the plate), shared by the commands
that read one (``validate``, ``compile``, ``import``, ``run``)."""

from __future__ import annotations

import argparse

from eif_exec.sources import FORMATS


def add_source_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--format", choices=FORMATS, help="source format (default: detected)")
    sp.add_argument("--env", help="lab env_setup JSON (plates and stock) for a lab task")
    sp.add_argument("--library", help="lab lego_library.json (default: found beside the task)")
    sp.add_argument(
        "--existing",
        action="append",
        default=[],
        metavar="TASK",
        help="lab task whose bricks are already in place (repeatable)",
    )
    sp.add_argument("--ground", action="store_true", help="rebase the lowest layer onto the plate")
    sp.add_argument(
        "--env-base",
        action="store_true",
        help="the env's bricks the task stands on (on the assemble plate) are already in place",
    )
