"""Train the knob segmentation model and export it to ONNX, deterministically, on CPU.

One command (about 12 minutes on two quiet CPU cores)::

    .venv/bin/python -m perception.train.train --out perception/models/knobseg.onnx

Data (``perception.train.data``): the real ``legoscope-studs`` frames split by source frame
with ``split_by_source(frames, VAL_FRACTION, VAL_SEED)`` (the validation sources are never
trained on and are printed), plus ``--rendered`` frames of random scenes and ``--peek``
frames near the aligned peek (``perception.train.data.peek_view``) from
``sim.eif_render``. Each batch holds ``--batch`` samples
(``perception.train.data.draw_sample``) of a ``Mix`` (default ``RECIPE``): each real with
probability ``--real-fraction``, a peek frame with ``--peek-fraction``, else a random
render, freshly augmented: a real frame or a random render in another camera and light with
probability ``--look-share``, a peek frame with ``--peek-look-share`` and at a scale
between ``--peek-scale-min`` and ``--peek-scale-max``. Loss (``soft_loss``): cross-entropy
over the three classes with ``CLASS_WEIGHTS`` against soft targets (an edge pixel's knob
share is its coverage, see ``perception.train.data.soft_targets``), the edge band weighted
``EDGE_BAND_WEIGHT`` (and its quarters that Algorithm 1 reads ``--trusted-edge-factor``
times more, default ``TRUSTED_EDGE_FACTOR``); AdamW with a one-cycle learning rate over
``--steps`` steps.

Determinism: Python, NumPy and torch are seeded from ``--seed``, torch runs with
``use_deterministic_algorithms(True)`` and ``--threads`` intra-op threads (default 2),
OpenCV single threaded; the rendered frames depend only on their index (not on
``--workers``). The same command on the same machine and versions gives the same weights.

``--selection`` trains on the first part of ``perception.labels.selection_split`` (the
training split split again by source) and reports on its second, so two recipes can be
compared (``benchmarks/bench_robust.py --selection --model ...``) without the held-out
frames.

Export: ONNX opset 17, static input ``(1, 3, 160, 160)`` named ``image``, output
``logits``; the onnxruntime output is checked against torch on a batch of validation
inputs (max abs difference under ``EXPORT_TOLERANCE``), then the held-out metrics of
the exported model are printed (reported only, never used to choose anything).
Failure: a missing data set or a failed export check raise ``SystemExit`` with a message.
"""

from __future__ import annotations

import argparse
import random
import statistics
import time
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort
import torch

from perception.labels import list_labelled, load_yolo_polygons, selection_split, split_by_source
from perception.metrics import matched_centroid_errors, mean_matched_iou
from perception.segment.onnx_model import INPUT_SIZE, OnnxKnobSegmenter, preprocess
from perception.train.data import (
    RECIPE,
    TRUSTED_EDGE_FACTOR,
    Mix,
    Sample,
    draw_sample,
    load_real,
    render_samples,
)
from perception.train.model import KnobUNet

DATASET = Path(__file__).resolve().parents[3] / "shared" / "datasets" / "legoscope-studs"
VAL_FRACTION = 0.25
VAL_SEED = 0
CLASS_WEIGHTS = (1.0, 1.0, 2.0)
EXPORT_TOLERANCE = 1e-3
OPSET = 17


def seed_everything(seed: int, threads: int) -> None:
    """Seed Python, NumPy and torch; deterministic torch kernels on ``threads`` threads."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    torch.use_deterministic_algorithms(True)
    torch.set_num_threads(threads)
    cv2.setNumThreads(1)


def batch(
    real: list[Sample],
    rendered: list[Sample],
    peek: list[Sample],
    size: int,
    rng: np.random.Generator,
    trusted_factor: float = TRUSTED_EDGE_FACTOR,
    mix: Mix = RECIPE,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``size`` samples of ``perception.train.data.draw_sample`` as tensors: inputs
    ``(N, 3, h, w)`` and soft targets ``(N, 4, h, w)``."""
    pairs = [draw_sample(real, rendered, peek, rng, trusted_factor, mix) for _ in range(size)]
    return (
        torch.from_numpy(np.stack([x for x, _ in pairs])),
        torch.from_numpy(np.stack([y for _, y in pairs])),
    )


def soft_loss(logits: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """Class-weighted cross-entropy against soft class targets, each pixel weighted by its
    edge-band weight: ``targets`` is ``(N, 4, h, w)`` (three probabilities, one weight);
    normalised by the total weight, as ``nn.CrossEntropyLoss(weight=...)`` is."""
    weights = torch.tensor(CLASS_WEIGHTS).view(1, -1, 1, 1) * targets[:, :3]
    band = targets[:, 3]
    per_pixel = -(weights * torch.log_softmax(logits, dim=1)).sum(dim=1) * band
    return per_pixel.sum() / (weights.sum(dim=1) * band).sum()


def train(
    model: KnobUNet,
    real: list[Sample],
    rendered: list[Sample],
    peek: list[Sample],
    args: argparse.Namespace,
    mix: Mix,
) -> None:
    """Fit ``model`` in place for ``args.steps`` steps of batches of ``mix``, printing the
    loss every 50."""
    rng = np.random.default_rng(args.seed)
    opt = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=args.lr, total_steps=args.steps)
    model.train()
    start = time.perf_counter()
    running = 0.0
    for step in range(1, args.steps + 1):
        x, y = batch(real, rendered, peek, args.batch, rng, args.trusted_edge_factor, mix)
        opt.zero_grad()
        loss = soft_loss(model(x), y)
        torch.autograd.backward(loss)
        opt.step()
        sched.step()
        running += loss.item()
        if step % 50 == 0:
            elapsed = time.perf_counter() - start
            print(f"step {step}/{args.steps} loss {running / 50:.4f} {elapsed:.0f} s", flush=True)
            running = 0.0


def export(model: KnobUNet, out: Path, check: torch.Tensor) -> None:
    """Write ``model`` as ONNX to ``out`` and check onnxruntime against torch on ``check``."""
    model.eval()
    w, h = INPUT_SIZE
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.onnx.export(
        model,
        (torch.zeros(1, 3, h, w),),
        str(out),
        input_names=["image"],
        output_names=["logits"],
        opset_version=OPSET,
        dynamo=False,
    )
    session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    with torch.no_grad():
        expected = model(check).numpy()
    got = np.concatenate([session.run(None, {"image": x[None].numpy()})[0] for x in check])
    diff = float(np.abs(got - expected).max())
    print(f"onnxruntime vs torch on {len(check)} inputs: max abs diff {diff:.2e}")
    if diff > EXPORT_TOLERANCE:
        raise SystemExit(f"export check failed: max abs diff {diff} > {EXPORT_TOLERANCE}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="ONNX file to write")
    ap.add_argument("--steps", type=int, default=900)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--lr", type=float, default=4e-3)
    ap.add_argument("--rendered", type=int, default=400, help="rendered frames to generate")
    ap.add_argument("--peek", type=int, default=800, help="rendered peek-position frames")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--trusted-edge-factor",
        type=float,
        default=TRUSTED_EDGE_FACTOR,
        help="extra loss weight of the edge quarters Algorithm 1 reads "
        f"(default {TRUSTED_EDGE_FACTOR:g}; 1: no extra weight)",
    )
    ap.add_argument(
        "--real-fraction",
        type=float,
        default=RECIPE.real,
        help=f"share of a batch drawn from the real frames (default {RECIPE.real:g})",
    )
    ap.add_argument(
        "--peek-fraction",
        type=float,
        default=RECIPE.peek,
        help=f"share drawn from the peek frames (default {RECIPE.peek:g}; the rest: random "
        "renders)",
    )
    ap.add_argument(
        "--look-share",
        type=float,
        default=RECIPE.look_share,
        help="share of samples given another camera and light (the rest keep their own look "
        f"but for a hue rotation; default {RECIPE.look_share:g})",
    )
    ap.add_argument(
        "--peek-look-share",
        type=float,
        default=RECIPE.peek_look_share,
        help="share of the peek frames given another camera and light "
        f"(default {RECIPE.peek_look_share:g}: they keep the renderer's)",
    )
    ap.add_argument("--peek-scale-min", type=float, default=RECIPE.peek_scale[0])
    ap.add_argument("--peek-scale-max", type=float, default=RECIPE.peek_scale[1])
    ap.add_argument(
        "--selection",
        action="store_true",
        help="train on the selection split's first part (perception.labels.selection_split) "
        "and report on its second: to compare recipes without the held-out frames",
    )
    ap.add_argument("--threads", type=int, default=2, help="torch threads")
    ap.add_argument("--workers", type=int, default=2, help="render processes")
    args = ap.parse_args()
    try:
        mix = Mix(
            args.real_fraction,
            args.peek_fraction,
            args.look_share,
            args.peek_look_share,
            (args.peek_scale_min, args.peek_scale_max),
        )
    except ValueError as exc:
        ap.error(str(exc))

    if not DATASET.is_dir():
        raise SystemExit(f"{DATASET}: real training frames not found")
    seed_everything(args.seed, args.threads)
    begin = time.perf_counter()
    split = selection_split if args.selection else split_by_source
    train_frames, val_frames = split(list_labelled(DATASET), VAL_FRACTION, VAL_SEED)
    print(f"real: {len(train_frames)} train images, {len(val_frames)} validation images")
    print("validation sources:", " ".join(sorted({f.source for f in val_frames})))
    real = load_real(train_frames)
    rendered = render_samples(args.rendered, args.seed + 1, workers=args.workers)
    peek = render_samples(args.peek, args.seed + 1, workers=args.workers, peek=True)
    print(
        f"rendered: {len(rendered)} random and {len(peek)} peek frames "
        f"in {time.perf_counter() - begin:.0f} s",
        flush=True,
    )

    model = KnobUNet()
    print(f"parameters: {sum(p.numel() for p in model.parameters())}")
    train(model, real, rendered, peek, args, mix)

    images = [np.asarray(cv2.imread(str(f.image)), dtype=np.uint8) for f in val_frames]
    export(model, args.out, torch.from_numpy(np.concatenate([preprocess(i) for i in images])))
    segmenter = OnnxKnobSegmenter(args.out)
    ious, errors = [], []
    for frame, image in zip(val_frames, images, strict=True):
        truth = load_yolo_polygons(frame.label, image.shape[1], image.shape[0])
        pred = segmenter.segment(image)
        ious.append(mean_matched_iou(pred, truth))
        errors += matched_centroid_errors(pred, truth)
    name = "selection validation" if args.selection else "held-out"
    print(f"{name} mean matched IoU {statistics.mean(ious):.3f}")
    print(f"{name} median centroid error {statistics.median(errors):.2f} px")
    print(f"total {time.perf_counter() - begin:.0f} s; model {args.out.stat().st_size} bytes")


if __name__ == "__main__":
    main()
