"""Writing plans as YAML people can read: one brick per line, in flow style."""

from __future__ import annotations

from typing import Any

import yaml

from eif_exec.plan.model import Plan


class _Flow(dict[str, Any]):
    pass


class _Dumper(yaml.SafeDumper):
    pass


def _flow(dumper: yaml.SafeDumper, data: _Flow) -> yaml.nodes.MappingNode:
    return dumper.represent_mapping("tag:yaml.org,2002:map", data.items(), flow_style=True)


def _seq(dumper: yaml.SafeDumper, data: tuple[Any, ...]) -> yaml.nodes.SequenceNode:
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=True)


_Dumper.add_representer(_Flow, _flow)
_Dumper.add_representer(tuple, _seq)

_ITEM_LISTS = ("bricks", "existing", "items")


def _flowify(value: Any, key: str | None = None) -> Any:
    if isinstance(value, dict):
        out = {k: _flowify(v, k) for k, v in value.items()}
        return _Flow(out) if ("type" in out and "at" in out) else out
    if isinstance(value, list):
        items = [_flowify(v) for v in value]
        return (
            items
            if key in (*_ITEM_LISTS, "slots")
            or not all(isinstance(v, int | float | str) for v in value)
            else tuple(items)
        )
    return value


def dump_plan(plan: Plan) -> str:
    """YAML text of ``plan`` that loads back to an equal plan; defaults are left out."""
    data = plan.model_dump(mode="json", exclude_defaults=True, exclude_none=True)
    data = {"version": plan.version, **data}
    text: str = yaml.dump(
        _flowify(data), Dumper=_Dumper, sort_keys=False, allow_unicode=True, width=100
    )
    return text
