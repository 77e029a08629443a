"""Safe YAML parsing that remembers where every key and value stands.

libyaml (through PyYAML's C composer) builds the node tree; this module turns nodes into
plain data while recording marks in a ``SourceMap``. It refuses what a plan never needs
and an attacker likes: anchors/aliases (no alias bombs), duplicate keys, non-string keys,
merge keys, custom tags, deep nesting and oversized documents.
"""

from __future__ import annotations

import re
from typing import Any

import yaml
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

from eif_exec.core.errors import PlanError, SourcePos
from eif_exec.core.gcpause import paused_gc
from eif_exec.core.source import SourceMap

MAX_BYTES = 16 * 1024 * 1024
MAX_DEPTH = 64

_Base: type[yaml.SafeLoader] = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_TAGS: dict[tuple[str, tuple[bool, bool]], str] = {}


class _Loader(_Base):  # type: ignore[misc, valid-type]
    """The C loader with scalar tag resolution memoised: plans repeat the same few
    scalars (types, small integers) thousands of times."""

    def resolve(self, kind: type[Node], value: Any, implicit: tuple[bool, bool]) -> str:
        if kind is not ScalarNode:
            return str(super().resolve(kind, value, implicit))
        key = (value, implicit)
        tag = _TAGS.get(key)
        if tag is None:
            tag = str(super().resolve(kind, value, implicit))
            if len(_TAGS) > 4096:
                _TAGS.clear()
            _TAGS[key] = tag
        return tag


_STR = "tag:yaml.org,2002:str"
_INT = "tag:yaml.org,2002:int"
_FLOAT = "tag:yaml.org,2002:float"
_BOOL = "tag:yaml.org,2002:bool"
_NULL = "tag:yaml.org,2002:null"
_SEQ = "tag:yaml.org,2002:seq"
_MAP = "tag:yaml.org,2002:map"
_constructor = yaml.constructor.SafeConstructor()
_DECIMAL = re.compile(r"[-+]?(?:0|[1-9][0-9]{0,17})\Z")


def _pos(file: str, node: Node) -> SourcePos:
    return SourcePos(file, node.start_mark.line + 1, node.start_mark.column + 1)


def parse_yaml(text: str, file: str) -> tuple[Any, SourceMap]:
    """Parse one YAML document into plain data and the positions of its parts.

    Raises ``PlanError`` with the position for every syntax error and refused construct.
    """
    if len(text.encode("utf-8", errors="replace")) > MAX_BYTES:
        raise PlanError.at(file, 1, 1, f"plan is larger than {MAX_BYTES // (1024 * 1024)} MiB")
    with paused_gc():
        return _parse(text, file)


def _parse(text: str, file: str) -> tuple[Any, SourceMap]:
    source = SourceMap(file)
    try:
        loader = _Loader(text)
        try:
            root = loader.get_single_node()
        finally:
            loader.dispose()
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line, col = (mark.line + 1, mark.column + 1) if mark is not None else (1, 1)
        problem = exc.problem or exc.context or "invalid YAML"
        raise PlanError.at(file, line, col, f"YAML syntax error: {problem}") from None
    except yaml.YAMLError as exc:
        raise PlanError.at(file, 1, 1, f"YAML error: {exc}") from None
    except RecursionError:
        raise PlanError.at(file, 1, 1, f"YAML nests deeper than {MAX_DEPTH} levels") from None
    if root is None:
        raise PlanError.at(file, 1, 1, "the plan is empty: expected a mapping with 'version: 1'")
    walker = _Walker(file, source)
    source.node((), root)
    if isinstance(root, ScalarNode):
        return walker.scalar(root), source
    data = walker.build(root, 0)
    return data, source


class _Walker:
    def __init__(self, file: str, source: SourceMap) -> None:
        self.file = file
        self.source = source
        self.seen: set[int] = set()

    def fail(self, node: Node, message: str) -> PlanError:
        p = _pos(self.file, node)
        return PlanError.at(p.file, p.line, p.column, message)

    def build(self, node: Node, depth: int) -> Any:
        """Plain data for a container node. Positions are not copied out: the source map
        keeps the root node and finds any path's position in the tree when asked."""
        if depth > MAX_DEPTH:
            raise self.fail(node, f"YAML nests deeper than {MAX_DEPTH} levels")
        if id(node) in self.seen:
            raise self.fail(node, "YAML anchors and aliases are not supported in plans")
        self.seen.add(id(node))
        if isinstance(node, SequenceNode):
            if node.tag != _SEQ:
                raise self.fail(node, f"YAML tag {node.tag!r} is not supported")
            return [
                self.scalar(item) if isinstance(item, ScalarNode) else self.build(item, depth + 1)
                for item in node.value
            ]  # fmt: skip
        if isinstance(node, MappingNode):
            if node.tag != _MAP:
                raise self.fail(node, f"YAML tag {node.tag!r} is not supported")
            out: dict[str, Any] = {}
            for knode, vnode in node.value:
                if not isinstance(knode, ScalarNode) or knode.tag not in (_STR, _INT):
                    raise self.fail(knode, "mapping keys must be plain names")
                if knode.tag == _INT or knode.value == "<<":
                    raise self.fail(knode, f"mapping key {knode.value!r} is not a name")
                name = knode.value
                if name in out:
                    raise self.fail(knode, f"duplicate key {name!r}")
                if isinstance(vnode, ScalarNode):
                    out[name] = vnode.value if vnode.tag == _STR else self.scalar(vnode)
                else:
                    out[name] = self.build(vnode, depth + 1)
            return out
        raise self.fail(node, "unsupported YAML node")  # the composer makes no other kinds

    def scalar(self, node: ScalarNode) -> Any:
        tag = node.tag
        if tag == _STR:
            return node.value
        if tag == _INT and _DECIMAL.match(node.value):
            return int(node.value)  # the common case, without PyYAML's general int parser
        if tag in (_INT, _FLOAT, _BOOL, _NULL):
            try:
                return _constructor.construct_object(node)
            except (ValueError, yaml.YAMLError) as exc:
                kind = tag.rsplit(":", 1)[-1]
                raise self.fail(node, f"bad {kind} {node.value!r}: {exc}") from None
        raise self.fail(node, f"YAML tag {tag!r} is not supported in plans")
