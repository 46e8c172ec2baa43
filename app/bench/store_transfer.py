"""Store-transfer benchmark: would a detector fitted on one mission's examples have found the objects
in another mission's failure images?

A learned mission's clicks are its detector's misses, and each miss is an image where the robot
lost an object. The annotated failure images of other missions in the same scene are exactly
those hard views (the object at the find distance, half under the gripper, seen straight from
above), each with ground-truth boxes, so they make a held-out set for a detector recipe.

`clickbot bench store-transfer --train STORE [--upto ID] --eval STORE [STORE ...] [--fit FIELD=VALUE ...]`
fits once on STORE's annotated and negative images (those with id <= ID), then, for every box of
every annotated image in the --eval stores whose label the detector knows, takes the best score of
a same-label detection with IoU > 0.5. It prints JSON: how many boxes scored at least
detector.confidence (a new target is found) and detector.track_confidence (a tracked one is
kept), by box size (sqrt(w h), px) and by label. --fit overrides one models.detector.FitConfig
field for an ablation, e.g. --fit paste_size_p=0.
"""
from __future__ import annotations

import math
import os
import sys
import time
from dataclasses import asdict, fields
from pathlib import Path

from app.bench import print_result
from app.bench.tfod import BenchError

SIZE_BANDS = ((0.0, 25.0), (25.0, 60.0), (60.0, float("inf")))   # find/servo views, Depth, under the gripper
MATCH_IOU = 0.5


def score_3dp(score: float) -> float:
    """A score to 3 decimals, rounded down: the benches compare these with score cuts, and a score
    that did not reach a cut must not reach it by its rounding (0.9995 is not 1.0)."""
    return math.floor(float(score) * 1000.0 + 1e-9) / 1000.0   # + 1e-9: 0.285 * 1000 is 284.99999999999997


def iou(a, b) -> float:
    x1, y1, x2, y2 = max(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), min(a[3], b[3])
    inter = max(0.0, x2 - x1) * max(0.0, y2 - y1)
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def training_set(store, upto: int | None) -> dict:
    """The store's E (annotated + negative images), cut to image ids <= upto and the classes boxed by then."""
    coco = store.examples().coco
    if upto is not None:
        keep = {i["id"] for i in coco["images"] if i["id"] <= upto}
        annotations = [a for a in coco["annotations"] if a["image_id"] in keep]
        boxed = {a["category_id"] for a in annotations}      # a class first boxed later was not known then
        coco = {**coco, "images": [i for i in coco["images"] if i["id"] in keep], "annotations": annotations,
                "categories": [c for c in coco["categories"] if c["id"] in boxed]}
    if not coco["annotations"]:
        raise BenchError(f"{store.root}: no annotated box among its images" + (f" up to {upto}" if upto else ""))
    return coco


def best_scores(detector, store) -> list[dict]:
    """One row per ground-truth box of the store's annotated images that the detector has a class for."""
    rows = []
    for image in store.images("annotated"):
        boxes = [b for b in store.boxes(image["id"]) if b.label in detector.classes]
        if not boxes:
            continue
        dets = detector.predict(store.read_image(image["id"]), threshold=0.05)
        for b in boxes:
            gt = (b.x1, b.y1, b.x2, b.y2)
            score = max((d.score for d in dets if d.label == b.label and iou(d.box, gt) > MATCH_IOU), default=0.0)
            rows.append({"store": str(store.root), "image": image["id"], "task": image.get("task"),
                         "label": b.label, "size_px": round(((b.x2 - b.x1) * (b.y2 - b.y1)) ** 0.5, 1),
                         "score": score_3dp(score)})
    return rows


def recall_table(rows: list[dict], confidence: float, track_confidence: float) -> dict:
    """Boxes found at `confidence` / kept at `track_confidence`, overall, per size band and per label."""
    def count(sel: list[dict]) -> dict:
        return {"boxes": len(sel), "found": sum(r["score"] >= confidence for r in sel),
                "kept": sum(r["score"] >= track_confidence for r in sel)}

    out = {"all": count(rows), "by_size_px": {}, "by_label": {}}
    for lo, hi in SIZE_BANDS:
        out["by_size_px"][f"{lo:.0f}-{hi:.0f}"] = count([r for r in rows if lo <= r["size_px"] < hi])
    for label in sorted({r["label"] for r in rows}):
        out["by_label"][label] = count([r for r in rows if r["label"] == label])
    return out


def parse_fit_overrides(items: list[str]) -> dict:
    """FIELD=VALUE strings to FitConfig keyword arguments (tuples as comma lists), checked by name."""
    from models.detector import FitConfig

    kinds = {f.name: type(getattr(FitConfig(), f.name)) for f in fields(FitConfig)}
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or name not in kinds:
            raise BenchError(f"--fit {item!r}: expected FIELD=VALUE with FIELD one of {', '.join(sorted(kinds))}")
        kind = kinds[name]
        try:
            out[name] = tuple(float(v) for v in value.split(",")) if kind is tuple else kind(value)
        except ValueError:
            raise BenchError(f"--fit {item!r}: {value!r} is not a {kind.__name__}") from None
    return out


def run(cfg, train: Path, evals: list[Path], upto: int | None = None, fit_overrides: dict | None = None) -> dict:
    from app.annotators import training_examples
    from app.tfod_store import TfodStore
    from models.detector import detector_from, fit_config_from

    for path in (train, *evals):
        if not (path / "store.json").is_file():
            raise BenchError(f"{path}: not a TFOD store (no store.json)")
    train_store = TfodStore(train)
    coco = training_examples(training_set(train_store, upto), cfg)
    detector = detector_from(cfg.detector)
    fit_config = fit_config_from(cfg.detector, **(fit_overrides or {}))
    cpu = time.process_time()
    detector.fit(coco, train_store.image_dir, config=fit_config, show_progress=False)
    cpu = time.process_time() - cpu
    rows = [row for path in evals for row in best_scores(detector, TfodStore(path))]
    return {"train": str(train), "upto": upto, "train_images": len(coco["images"]),
            "train_boxes": len(coco["annotations"]), "classes": list(detector.classes),
            "eval": [str(p) for p in evals], "fit_overrides": fit_overrides or {},
            "fit_cpu_seconds": round(cpu, 1), "confidence": cfg.detector.confidence,
            "track_confidence": cfg.detector.track_confidence,
            "recall": recall_table(rows, cfg.detector.confidence, cfg.detector.track_confidence),
            "fit_config": asdict(fit_config), "boxes": rows, "load_avg": round(os.getloadavg()[0], 2)}


def main(args, cfg) -> int:
    import torch

    torch.set_num_threads(1)   # two threads on a loaded 2-core box run far slower (tfod-detector.md)
    try:
        out = run(cfg, Path(args.train), [Path(p) for p in args.eval], args.upto, parse_fit_overrides(args.fit))
    except BenchError as exc:
        print(f"clickbot bench store-transfer: {exc}", file=sys.stderr)
        return 2
    print_result(out, args.json)
    return 0
