"""Where each value of a plan came from: paths into the document mapped to file positions."""

from __future__ import annotations

from collections.abc import Hashable

from eif_exec.errors import SourcePos

Path = tuple[Hashable, ...]


class SourceMap:
    """Positions of the keys and values of one parsed document.

    Paths are tuples of mapping keys and sequence indices, as in pydantic's error ``loc``.
    A lookup of a path that has no entry of its own (a default, a union tag) answers with
    its nearest recorded ancestor, so every error gets a position.
    """

    def __init__(self, file: str) -> None:
        self.file = file
        self._values: dict[Path, SourcePos | tuple[int, int]] = {}
        self._keys: dict[Path, SourcePos | tuple[int, int]] = {}

    def record(self, path: Path, value: SourcePos, key: SourcePos | None = None) -> None:
        self._values[path] = value
        if key is not None:
            self._keys[path] = key

    def mark(self, path: Path, line: int, column: int, key: tuple[int, int] | None) -> None:
        """``record`` for this map's own file, without building positions up front."""
        self._values[path] = (line, column)
        if key is not None:
            self._keys[path] = key

    def _pos(self, found: SourcePos | tuple[int, int]) -> SourcePos:
        return found if isinstance(found, SourcePos) else SourcePos(self.file, *found)

    def value(self, path: Path) -> SourcePos:
        """Position of the value at ``path`` (or of its nearest recorded ancestor)."""
        p = tuple(path)
        while p:
            pos = self._values.get(p)
            if pos is not None:
                return self._pos(pos)
            p = p[:-1]
        return self._pos(self._values.get((), (1, 1)))

    def key(self, path: Path) -> SourcePos:
        """Position of the mapping key that names ``path``, else of its value."""
        found = self._keys.get(tuple(path))
        return self.value(path) if found is None else self._pos(found)

    def has(self, path: Path) -> bool:
        return tuple(path) in self._values
