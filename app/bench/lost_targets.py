"""Lost-target benchmark: how many of a mission's lost targets would a lower track cut have kept?

A Servo, Depth, Grasp or Place failure "X not detected" is a tracked target the detector lost; each
one became an example, a click and a refit. Its failure image holds the view where it was lost and
the store holds the checkpoint that lost it (the image's `detector_version`), so the tracker's rule
can be replayed on that very view: the best score of a box of X's label centred within the track
gate of X's annotated box (`models/servo.py track_candidates` with the gate `track_gate_px` of that
box), on the full frame and, for a small target the full frame missed, on the zoomed crop the way
Perception looks again (`models/zoom.py`). The annotated box stands in for the tracker's last one.

The risk of a lower cut is a box where no object is. Counted on the same images: boxes of a label
that overlap no annotated box of it (IoU < 0.1), per image, at each threshold; and, the ones that
matter to a tracker, those within the gate of a lost target that are not it.

`clickbot bench lost-targets STORE [STORE ...] [--thresholds 0.3,0.35,...]` prints JSON.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np

from app.bench import print_result
from app.bench.store_transfer import iou, score_3dp
from app.bench.tfod import BenchError

TRACKED_TASKS = ("servo", "depth", "grasp", "place")
NO_OBJECT_IOU = 0.1          # a box overlapping no annotated box of its label more than this is a false box
THRESHOLDS = (0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5)


def lost_target_scores(cfg, detector, frame, target, boxes) -> dict:
    """The tracker's rule replayed on one failure image: the best score of a box of the target's
    label in its gate (full frame; and the zoomed crop for a small one) and the false boxes."""
    from models.servo import box_centre, box_size_px, track_gate_px
    from models.zoom import detect_zoomed

    gt = (target.x1, target.y1, target.x2, target.y2)
    centre, gate = box_centre(gt), track_gate_px(gt, cfg.servo.track_gate_px)
    full = detector.predict(frame, threshold=0.0)
    zoomed = []
    if cfg.detector.zoom > 1 and box_size_px(gt) < cfg.detector.zoom_below_px:
        zoomed = detect_zoomed(detector.predict, frame, centre, cfg.detector.zoom, 0.0)
    def gated(dets):  # the target's label within the gate: (on the annotated box, elsewhere)
        dets = [d for d in dets if d.label == target.label and float(np.abs(box_centre(d.box) - centre).max()) <= gate]
        on = [d for d in dets if iou(d.box, gt) >= NO_OBJECT_IOU]
        return on, [d for d in dets if iou(d.box, gt) < NO_OBJECT_IOU]

    (on_full, off_full), (on_zoomed, off_zoomed) = gated(full), gated(zoomed)
    false_boxes = [d.score for d in full
                   if all(iou(d.box, (b.x1, b.y1, b.x2, b.y2)) < NO_OBJECT_IOU for b in boxes if b.label == d.label)]
    return {"size_px": round(box_size_px(gt), 1),
            "best_full": score_3dp(max((d.score for d in on_full), default=0.0)),
            "best": score_3dp(max((d.score for d in on_full + on_zoomed), default=0.0)),
            "best_false_in_gate": score_3dp(max((d.score for d in off_full + off_zoomed), default=0.0)),
            "false_scores": [score_3dp(s) for s in sorted(false_boxes, reverse=True) if s >= min(THRESHOLDS)]}


def lost_target_rows(cfg, store) -> list[dict]:
    """One row per annotated tracked-task failure image whose target has an annotated box."""
    from models.checkpoint import checkpoint_name, load_checkpoint
    from models.detector import FewShotDetector

    detectors: dict[int, FewShotDetector] = {}
    rows = []
    for image in store.images("annotated"):
        labels = (image.get("extra") or {}).get("labels") or []
        version = image.get("detector_version")
        if image.get("task") not in TRACKED_TASKS or not labels or version is None:
            continue
        path = store.root / "checkpoints" / checkpoint_name(int(version))
        if not path.is_file():
            raise BenchError(f"{store.root}: image {image['id']} was lost by detector v{version}, "
                             f"but {path} is missing")
        if version not in detectors:
            detectors[version] = load_checkpoint(path)
        boxes = store.boxes(image["id"])
        target = next((b for b in boxes if b.label == labels[0]), None)
        if target is None:
            continue                                   # the annotator saw no target there (a true loss)
        scores = lost_target_scores(cfg, detectors[version], store.read_image(image["id"]), target, boxes)
        rows.append({"store": str(store.root), "image": image["id"], "task": image["task"], "label": target.label,
                     "detector_version": int(version), **scores})
    return rows


def summary(rows: list[dict], thresholds) -> list[dict]:
    """Per threshold: lost targets it would have kept, false boxes within their gates, false boxes per image."""
    n = max(len(rows), 1)
    return [{"threshold": t, "lost": len(rows), "kept": sum(r["best"] >= t for r in rows),
             "false_in_gate": sum(r["best_false_in_gate"] >= t for r in rows),
             "false_boxes_per_image": round(sum(sum(s >= t for s in r["false_scores"]) for r in rows) / n, 2)}
            for t in thresholds]


def parse_thresholds(text: str | None) -> tuple[float, ...]:
    if not text:
        return THRESHOLDS
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise BenchError(f"--thresholds {text!r}: expected comma-separated scores, e.g. 0.3,0.5") from None
    if not all(0.0 <= v <= 1.0 for v in values):
        raise BenchError(f"--thresholds {text!r}: scores lie in [0, 1]")
    return values


def run(cfg, stores: list[Path], thresholds=THRESHOLDS) -> dict:
    from app.tfod_store import TfodStore

    for path in stores:
        if not (path / "store.json").is_file():
            raise BenchError(f"{path}: not a TFOD store (no store.json)")
    rows = [row for path in stores for row in lost_target_rows(cfg, TfodStore(path))]
    return {"stores": [str(p) for p in stores], "track_confidence": cfg.detector.track_confidence,
            "track_gate_px": cfg.servo.track_gate_px, "zoom": cfg.detector.zoom,
            "zoom_below_px": cfg.detector.zoom_below_px, "by_threshold": summary(rows, thresholds),
            "lost_targets": rows, "load_avg": round(os.getloadavg()[0], 2)}


def main(args, cfg) -> int:
    import torch

    torch.set_num_threads(1)   # two threads on a loaded 2-core box run far slower (tfod-detector.md)
    try:
        out = run(cfg, [Path(p) for p in args.stores], parse_thresholds(args.thresholds))
    except BenchError as exc:
        print(f"clickbot bench lost-targets: {exc}", file=sys.stderr)
        return 2
    print_result(out, args.json)
    return 0
