"""Any plan source to a resolved plan: YAML plans, lab task JSON, BrickGPT text, LDraw;
the in-memory library of the plans they may include."""

from __future__ import annotations

import logging
import os
import posixpath
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

from eif_exec.core.errors import PlanError, SourcePos
from eif_exec.core.gcpause import paused_gc
from eif_exec.importers.brickgpt import load_brickgpt
from eif_exec.importers.lab import LabSource, load_lab
from eif_exec.importers.ldraw import load_ldraw
from eif_exec.plan.expand import (
    MAX_BRICKS,
    IncludeReader,
    ResolvedPlan,
    filesystem_reader,
    resolve,
)
from eif_exec.plan.loader import LoadedPlan, parse_plan, read_plan_text

Format = Literal["yaml", "lab", "brickgpt", "ldraw"]
FORMATS: tuple[Format, ...] = ("yaml", "lab", "brickgpt", "ldraw")
_EXTENSIONS: dict[str, Format] = {
    ".yaml": "yaml",
    ".yml": "yaml",
    ".json": "lab",
    ".txt": "brickgpt",
    ".ldr": "ldraw",
    ".mpd": "ldraw",
}
log = logging.getLogger(__name__)

MAX_LIBRARY_FILES = 1000
_BRICKGPT_LINE = re.compile(r"^\s*\d+\s*x\s*\d+\s*\(", re.MULTILINE)
_LDRAW_LINE = re.compile(r"^\s*[0-5]\s", re.MULTILINE)


def detect_format(name: str, text: str) -> Format:
    """The format of a source: by file extension, else by its content."""
    ext = os.path.splitext(name)[1].lower()
    if ext in _EXTENSIONS:
        return _EXTENSIONS[ext]
    head = text.lstrip()[:4096]
    if head.startswith("{"):
        return "lab"
    if _BRICKGPT_LINE.search(head):
        return "brickgpt"
    if _LDRAW_LINE.match(head):
        return "ldraw"
    return "yaml"


def _near(path: str, names: Sequence[str]) -> str | None:
    """The first of ``names`` found beside ``path`` or in its parent folder."""
    folder = os.path.dirname(os.path.abspath(path))
    for d in (folder, os.path.dirname(folder)):
        for n in names:
            candidate = os.path.join(d, n)
            if os.path.isfile(candidate):
                return candidate
    return None


def load_source(
    text: str,
    name: str,
    fmt: Format | None = None,
    *,
    env: str | None = None,
    library: str | None = None,
    existing: Sequence[str] = (),
    ground: bool = False,
    env_base: bool = False,
) -> LoadedPlan:
    """Parse a source of any format. Lab imports look for ``env_setup_<task>.json`` and
    ``lego_library.json`` beside the task (or one folder up) unless given."""
    fmt = fmt or detect_format(name, text)
    with paused_gc():
        if fmt == "yaml":
            return parse_plan(text, name)
        if fmt == "brickgpt":
            return load_brickgpt(text, name)
        if fmt == "ldraw":
            return load_ldraw(text, name)
        stem = os.path.splitext(os.path.basename(name))[0]
        env = env or _near(name, [f"env_setup_{stem}.json"])
        library = library or _near(name, ["lego_library.json"])
        return load_lab(
            LabSource(text, name),
            env=LabSource.read(env) if env else None,
            library=LabSource.read(library) if library else None,
            existing=[LabSource.read(p) for p in existing],
            ground=ground,
            env_base=env_base,
        )


def load_file(
    path: str,
    fmt: Format | None = None,
    *,
    env: str | None = None,
    library: str | None = None,
    existing: Sequence[str] = (),
    ground: bool = False,
    env_base: bool = False,
    reader: IncludeReader = filesystem_reader,
) -> ResolvedPlan:
    """Read, parse and flatten a plan file of any format (``PlanError`` on any problem)."""
    text = read_plan_text(path)
    loaded = load_source(
        text, path, fmt, env=env, library=library, existing=existing, ground=ground,
        env_base=env_base,
    )  # fmt: skip
    return resolve(loaded, reader)


class PlanLibrary:
    """Plans that submitted plans may include, by name (``parts/pillar.yaml``), in memory:
    the HTTP service's plan library, and the files a queued job was submitted with
    (``included``: whoever runs the job resolves its includes from those, never a file)."""

    def __init__(
        self,
        files: dict[str, str] | None = None,
        *,
        max_bricks: int = MAX_BRICKS,
        limit_name: str | None = None,
    ) -> None:
        self.files: dict[str, str] = dict(files or {})
        self.max_bricks = max_bricks
        """The most bricks a plan ``load`` flattens may expand to (counted first)."""
        self.limit_name = limit_name
        """The setting that bounds it, as the refusal names it."""

    @classmethod
    def from_folder(
        cls, folder: Path | None, *, max_bricks: int = MAX_BRICKS, limit_name: str | None = None
    ) -> PlanLibrary:
        """Every ``*.yaml``/``*.yml`` under ``folder`` (at most ``MAX_LIBRARY_FILES``) whose
        real path is inside it: a link leading out of the library is skipped, so a plan
        can never include a file from elsewhere (``/etc/passwd``)."""
        if folder is None:
            return cls(max_bricks=max_bricks, limit_name=limit_name)
        root = folder.resolve()
        files: dict[str, str] = {}
        for path in sorted(folder.rglob("*")):
            if path.suffix.lower() not in (".yaml", ".yml") or not path.is_file():
                continue
            if not path.resolve().is_relative_to(root):
                log.warning("plan library: %s leads out of %s: skipped", path, folder)
                continue
            files[path.relative_to(folder).as_posix()] = path.read_text(encoding="utf-8")
            if len(files) >= MAX_LIBRARY_FILES:
                break
        return cls(files, max_bricks=max_bricks, limit_name=limit_name)

    def reader(self, ref: str, at: SourcePos) -> tuple[str, str]:
        """The ``IncludeReader``: ``ref`` relative to the including plan's name."""
        key = posixpath.normpath(posixpath.join(posixpath.dirname(at.file), ref))
        text = self.files.get(key)
        if text is None or key.startswith("../") or posixpath.isabs(key):
            raise PlanError.at(
                at.file, at.line, at.column, f"include {ref!r}: not in the service's plan library"
            )
        return text, key

    def load(self, text: str, name: str, fmt: Format | None = None) -> ResolvedPlan:
        """The ``CellService`` loader: parse and flatten without touching the filesystem
        (a lab task gets no env_setup or library file beside it: there is no "beside")."""
        fmt = fmt or detect_format(name, text)
        lab = fmt == "lab"
        loaded = load_lab(LabSource(text, name)) if lab else load_source(text, name, fmt)
        return resolve(loaded, self.reader, max_bricks=self.max_bricks, limit_name=self.limit_name)

    def included(self, rp: ResolvedPlan) -> dict[str, str]:
        """The library's files that ``rp`` includes, by name (a library of its own)."""
        return {key: self.files[key] for key in rp.files[1:] if key in self.files}
