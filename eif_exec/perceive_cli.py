"""``eif-exec perceive``: measure frames from image files (kept apart so that the plan
commands do not import OpenCV)."""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import TextIO

import cv2

from eif_exec.errors import PerceptionError
from perception.camera import CameraConfig, load_camera_config
from perception.pipeline import Perception, annotate, read_frame


def _config(args: argparse.Namespace) -> CameraConfig:
    config = load_camera_config(args.config) if args.config else CameraConfig()
    changes: dict[str, object] = {}
    if args.backend:
        changes["backend"] = args.backend
    if args.model:
        changes["model"] = args.model
    if changes:
        seg = config.segmentation.model_copy(update=changes)
        config = config.model_copy(update={"segmentation": seg})
    return config


def perceive(args: argparse.Namespace, out: TextIO) -> int:
    """Measure every image; a bad image is reported and the others still measured."""
    config = _config(args)
    perception = Perception(config)
    if args.annotate:
        os.makedirs(args.annotate, exist_ok=True)
    status = 0
    for path in args.images:
        try:
            frame = read_frame(path)
        except PerceptionError as exc:
            print(str(exc), file=sys.stderr)
            out.write(json.dumps({"image": path, "error": str(exc)}) + "\n")
            status = 1
            continue
        m = perception.measure(frame, path)
        if m.error is not None:
            print(f"{path}: {m.error}", file=sys.stderr)
            status = 1
        result = m.as_json()
        out.write(json.dumps(result) + "\n" if args.json else json.dumps(result, indent=2) + "\n")
        if args.annotate:
            name = os.path.splitext(os.path.basename(path))[0] + ".png"
            cv2.imwrite(os.path.join(args.annotate, name), annotate(frame, m, config))
    return status
