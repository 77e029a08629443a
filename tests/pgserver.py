"""A throwaway PostgreSQL server for the tests: ``initdb`` + ``pg_ctl`` in a temporary
folder, listening on a free port of 127.0.0.1 only, stopped (and the folder removed) by
``stop``. PostgreSQL refuses to run as root, so as root the server runs as the
``postgres`` user (``runuser``) in a folder that user owns.

``find_bin()`` is the folder of Debian's binaries (``/usr/lib/postgresql/<v>/bin``, the
newest) or of ``pg_ctl`` on ``PATH``; ``None`` when PostgreSQL is not installed (the tests
that need it skip, saying so; ``.ci/run`` installs Debian's ``postgresql``).
"""

from __future__ import annotations

import contextlib
import os
import pwd
import shutil
import socket
import subprocess
import tempfile
import uuid
from pathlib import Path

START_TIMEOUT_S = 60
NOT_INSTALLED = "PostgreSQL is not installed (no initdb/pg_ctl; Debian: apt-get install postgresql)"


def find_bin() -> Path | None:
    debian = sorted(
        Path("/usr/lib/postgresql").glob("*/bin"), key=lambda p: float(p.parent.name or 0)
    )
    for folder in reversed(debian):
        if (folder / "pg_ctl").is_file() and (folder / "initdb").is_file():
            return folder
    found = shutil.which("pg_ctl")
    return Path(found).parent if found else None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


class PgServer:
    """One server; ``url(db)`` for a database on it, ``new_database()`` for a fresh one."""

    def __init__(self, bindir: Path) -> None:
        self.bindir = bindir
        self.root = Path(tempfile.mkdtemp(prefix="eif-pg-"))
        self.data = self.root / "data"
        self.port = _free_port()
        self.user = "eif"
        self._as: list[str] = []
        if os.geteuid() == 0:
            pw = pwd.getpwnam("postgres")
            os.chown(self.root, pw.pw_uid, pw.pw_gid)
            self._as = ["runuser", "-u", "postgres", "--"]

    def _run(self, *args: str) -> None:
        subprocess.run(
            [*self._as, *args], check=True, capture_output=True, text=True, timeout=START_TIMEOUT_S
        )

    def start(self) -> PgServer:
        try:
            self._run(
                str(self.bindir / "initdb"), "-D", str(self.data), "-U", self.user,
                "--auth=trust", "-E", "UTF8", "--locale=C", "--no-sync",
            )  # fmt: skip
            self._pg_ctl("start")
        except subprocess.CalledProcessError as exc:
            log = self.root / "server.log"
            detail = log.read_text(errors="replace") if log.exists() else ""
            self.stop()
            raise RuntimeError(f"PostgreSQL did not start: {exc.stderr}{detail}") from exc
        return self

    def _pg_ctl(self, action: str, *extra: str) -> None:
        options = (
            f"-c listen_addresses=127.0.0.1 -c port={self.port} "
            f"-c unix_socket_directories={self.root} -c fsync=off "
            "-c synchronous_commit=off -c full_page_writes=off -c max_connections=200"
        )
        self._run(
            str(self.bindir / "pg_ctl"), "-D", str(self.data), "-o", options, "-w",
            "-t", str(START_TIMEOUT_S), "-l", str(self.root / "server.log"), *extra, action,
        )  # fmt: skip

    # -- faults (the store-outage tests) ---------------------------------------------------

    def restart_fast(self) -> None:
        """``pg_ctl restart -m fast``: every session ended, the server up again."""
        self._pg_ctl("restart", "-m", "fast")

    def halt(self) -> None:
        """``pg_ctl stop -m fast``: down until ``resume``."""
        self._pg_ctl("stop", "-m", "fast")

    def resume(self) -> None:
        self._pg_ctl("start")

    def terminate_all(self) -> int:
        """``pg_terminate_backend`` of every other client connection; how many."""
        import psycopg

        with psycopg.connect(self.url(), autocommit=True) as conn:
            row = conn.execute(
                "SELECT count(*) FROM (SELECT pg_terminate_backend(pid) FROM pg_stat_activity"
                " WHERE pid <> pg_backend_pid() AND backend_type = 'client backend') t"
            ).fetchone()
        return int(row[0]) if row else 0

    def url(self, database: str = "postgres") -> str:
        return f"postgresql://{self.user}@127.0.0.1:{self.port}/{database}"

    def new_database(self) -> str:
        """A new empty database; its URL."""
        import psycopg

        name = f"t_{uuid.uuid4().hex[:12]}"
        with psycopg.connect(self.url(), autocommit=True) as conn:
            conn.execute(f'CREATE DATABASE "{name}" TEMPLATE template0')
        return self.url(name)

    def stop(self) -> None:
        if (self.data / "postmaster.pid").exists():
            with contextlib.suppress(subprocess.SubprocessError):
                self._run(str(self.bindir / "pg_ctl"), "-D", str(self.data), "-m", "fast",
                          "-w", "stop")  # fmt: skip
        shutil.rmtree(self.root, ignore_errors=True)
