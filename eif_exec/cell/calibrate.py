"""Writing a job's learned plate poses back into a cell config (``eif-exec calibrate``).

A job's estimate (``executor.calibration``) is the correction of each plate's calibrated
pose as the job's program had it: ``x + dx``, ``y + dy``, ``yaw + yaw``. ``corrected_poses``
applies it; ``write_poses`` puts the new poses into the cell config's text in place: only
the ``pose`` node of each plate changes (comments, order and every other line stay), a
comment above it says where the values came from and what they were, and the old file is
kept beside it (``<file>.bak``). The new text is validated as a cell config before it
replaces the file (written to a temporary file and renamed: never half written), and a
file whose plate poses are no longer the ones the job ran with is refused, since the
correction is relative to those.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from collections.abc import Mapping
from pathlib import Path

import yaml

from eif_exec.cell.config import load_cell_config, parse_cell_config
from eif_exec.core.errors import EifError
from eif_exec.core.geometry import Pose, wrap_deg

PLATES = ("board", "stock")


class CalibrateError(EifError):
    """The estimate cannot be written into this cell config (the file is untouched)."""


SAME_MM, SAME_DEG = 1e-6, 1e-6


def corrected_poses(
    nominal: Mapping[str, Pose], estimates: Mapping[str, Mapping[str, float | int | None]]
) -> dict[str, Pose]:
    """Each estimated plate's pose corrected by its estimate (``job_calibration`` form)."""
    out = {}
    for plate, est in estimates.items():
        pose = nominal[plate]
        out[plate] = pose.model_copy(update={
            "x_mm": round(pose.x_mm + float(est["dx_mm"] or 0.0), 4),
            "y_mm": round(pose.y_mm + float(est["dy_mm"] or 0.0), 4),
            "yaw_deg": round(wrap_deg(pose.yaw_deg + float(est["yaw_deg"] or 0.0)), 4),
        })  # fmt: skip
    return out


def _same(a: Pose, b: Pose) -> bool:
    return all(
        math.isclose(
            getattr(a, f), getattr(b, f), abs_tol=SAME_DEG if f.endswith("deg") else SAME_MM
        )
        for f in Pose.model_fields
    )


def _number(v: float) -> str:
    return f"{v:.4f}".rstrip("0").rstrip(".") or "0"


def _flow(pose: Pose) -> str:
    return "{" + ", ".join(f"{f}: {_number(getattr(pose, f))}" for f in Pose.model_fields) + "}"


def _last_line(node: yaml.Node) -> int:
    """The last line (0-based) holding any of ``node``'s text."""
    if isinstance(node, yaml.MappingNode) and not node.flow_style and node.value:
        return _last_line(node.value[-1][1])
    if isinstance(node, yaml.SequenceNode) and not node.flow_style and node.value:
        return _last_line(node.value[-1])
    end = node.end_mark
    return end.line - 1 if end.column == 0 and end.line > node.start_mark.line else end.line


def updated_text(text: str, poses: Mapping[str, Pose], note: str) -> str:
    """``text`` with each plate of ``poses`` given its new pose: the plate's top-level
    entry (``pose`` is all a plate holds) is rewritten, a ``note`` comment above it saying
    what it was; a plate the file does not name is added at the end."""
    for plate, pose in poses.items():  # one at a time: each edit moves the lines after it
        root = yaml.compose(text)
        if root is not None and (not isinstance(root, yaml.MappingNode) or root.flow_style):
            raise CalibrateError("the cell config is not a block mapping: cannot edit it in place")
        lines = text.splitlines(keepends=True)
        entry = [(k, v) for k, v in (root.value if root is not None else []) if k.value == plate]
        new = [f"# {note}\n", f"{plate}:\n", f"  pose: {_flow(pose)}\n"]
        if entry:
            key, value = entry[0]
            first, last = key.start_mark.line, _last_line(value)
            was = [f"#   {line.rstrip()}\n" for line in lines[first : last + 1]]
            lines[first : last + 1] = [f"# {note}; it was:\n", *was, *new[1:]]
        else:
            if lines and not lines[-1].endswith("\n"):
                lines[-1] += "\n"
            lines += new
        text = "".join(lines)
    return text


def write_poses(
    path: Path, ran_with: Mapping[str, Pose], poses: Mapping[str, Pose], note: str
) -> Path:
    """Put ``poses`` into the cell config at ``path``; the backup's path. ``CalibrateError``
    when the file's plates are not where the job ran with them (``ran_with``) or it cannot
    be edited in place, ``ConfigError`` when it is not a valid cell config (before or
    after the edit); the file is then untouched."""
    text = path.read_text(encoding="utf-8")
    config = load_cell_config(path)
    for plate in poses:
        current: Pose = getattr(config, plate).pose
        if not _same(current, ran_with[plate]):
            raise CalibrateError(
                f"{path}: the {plate} pose is {_flow(current)}, but the job ran with "
                f"{_flow(ran_with[plate])}: its estimate corrects that pose, not this one "
                f"(run a job with this config and calibrate from it)"
            )
    new_text = updated_text(text, poses, note)
    checked = parse_cell_config(new_text, str(path))
    for plate, pose in poses.items():
        if not _same(getattr(checked, plate).pose, pose):
            raise CalibrateError(f"{path}: could not write the {plate} pose in place")
    backup = path.with_name(path.name + ".bak")
    shutil.copy2(path, backup)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(new_text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return backup
