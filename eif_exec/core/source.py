"""Where each value of a plan came from: paths into the document mapped to file positions."""

from __future__ import annotations

from collections.abc import Hashable

from yaml.nodes import MappingNode, Node, SequenceNode

from eif_exec.core.errors import SourcePos

Path = tuple[Hashable, ...]


class SourceMap:
    """Positions of the keys and values of one parsed document.

    Paths are tuples of mapping keys and sequence indices, as in pydantic's error ``loc``.
    Positions are either recorded outright (importers) or found on demand in the YAML node
    tree (``node``: only containers are registered while parsing, their scalars are looked
    up when an error needs them). A path that has no entry of its own (a default, a union
    tag) answers with its nearest recorded ancestor, so every error gets a position.
    """

    def __init__(self, file: str) -> None:
        self.file = file
        self._values: dict[Path, SourcePos] = {}
        self._keys: dict[Path, SourcePos] = {}
        self._nodes: dict[Path, Node] = {}
        self._index: dict[int, dict[object, tuple[Node, Node]]] = {}
        """Key lookup tables of the mapping nodes searched so far (by node identity)."""

    def record(self, path: Path, value: SourcePos, key: SourcePos | None = None) -> None:
        self._values[path] = value
        if key is not None:
            self._keys[path] = key

    def node(self, path: Path, node: Node) -> None:
        """Register the YAML container node at ``path``."""
        self._nodes[path] = node

    def _mark(self, node: Node) -> SourcePos:
        return SourcePos(self.file, node.start_mark.line + 1, node.start_mark.column + 1)

    def _find(self, path: Path, want_key: bool) -> SourcePos | None:
        p = tuple(path)
        if want_key and p in self._keys:
            return self._keys[p]
        # a key is found through its parent mapping; a value can also be a container itself
        top = len(p) - 1 if want_key and p else len(p)
        for n in range(top, -1, -1):
            head = p[:n]
            if head in self._values:
                return None if want_key else self._values[head]
            if head in self._nodes:
                return self._descend(self._nodes[head], p[n:], want_key)
        return None

    def _descend(self, node: Node, rest: Path, want_key: bool) -> SourcePos:
        key_node: Node | None = None
        for elem in rest:
            if isinstance(node, MappingNode):
                index = self._index.get(id(node))
                if index is None:
                    index = self._index[id(node)] = {k.value: (k, v) for k, v in node.value}
                match = index.get(elem)
                if match is None:
                    break
                key_node, node = match
            elif isinstance(node, SequenceNode) and isinstance(elem, int):
                if not 0 <= elem < len(node.value):
                    break
                key_node, node = None, node.value[elem]
            else:
                break
        else:
            if want_key and key_node is not None:
                return self._mark(key_node)
        return self._mark(node)

    def value(self, path: Path) -> SourcePos:
        """Position of the value at ``path`` (or of its nearest recorded ancestor)."""
        return self._find(path, want_key=False) or SourcePos(self.file, 1, 1)

    def key(self, path: Path) -> SourcePos:
        """Position of the mapping key that names ``path``, else of its value."""
        return self._find(path, want_key=True) or self.value(path)
