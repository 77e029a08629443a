"""What ``eif-exec serve --help``, the settings and docs/api.md say ``--sim`` runs, held to
what it does: the simulated cell in a worker process (``api.app.build_state``; that the job
runs in another process is tested by ``tests/api/test_embedded.py``), in the API's own only
with ``--one-process``."""

from __future__ import annotations

import io
from contextlib import redirect_stdout

import pytest

from api.settings import Settings
from eif_exec.app.cli import main
from tests.conftest import REPO


def _help(*argv: str) -> str:
    out = io.StringIO()
    with redirect_stdout(out), pytest.raises(SystemExit) as info:
        main([*argv, "--help"], io.StringIO())
    assert info.value.code == 0
    return " ".join(out.getvalue().split())  # argparse's line breaks undone


def test_serve_help_says_the_simulated_cell_runs_in_a_worker_process() -> None:
    text = _help("serve")
    assert "in-process" not in text
    assert "runs in a worker process the service starts" in text
    assert "--sim drive the simulated cell (run, with its simulated devices, in the worker" in text
    assert "--one-process run the cell in this process" in text
    sim = Settings.model_fields["sim"].description
    assert sim is not None
    assert "worker process" in sim
    assert "in-process" not in sim


def test_the_docs_say_what_the_help_says() -> None:
    api_md = (REPO / "docs" / "api.md").read_text()
    serve_sim = next(
        line for line in api_md.splitlines() if line.startswith("eif-exec serve --sim ")
    )
    assert "worker process" in serve_sim
    assert "| `sim` | `EIF_SIM` | `false` | simulated cell (in the worker process;" in api_md
