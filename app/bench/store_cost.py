"""What one benchmark run added to a TFOD store that carries over between runs (read-only).

A store shared by trials (`bench vosvs`) or copied from a prior one (`bench pick-place --config
prior`) holds earlier annotation; a run's clicks, annotation seconds and examples are what it added.
"""
from __future__ import annotations

import json
from pathlib import Path

TASKS = ("find", "servo", "depth", "grasp", "place")


def store_state(store: str | Path) -> dict:
    """The store's images and boxes as they are now (empty for a store not created yet)."""
    path = Path(store) / "store.json"
    if not path.is_file():
        return {"images": [], "annotations": [], "categories": []}
    return json.loads(path.read_text())


def added(before: dict, after: dict, labels=()) -> dict:
    """What was added between two states: clicks (boxes) and annotation seconds, examples (annotated
    images) per task, and clicks per label of `labels`."""
    old = {i["id"] for i in before["images"]}
    images = {i["id"]: i for i in after["images"] if i["id"] not in old and i["state"] == "annotated"}
    names = {c["id"]: c["name"] for c in after["categories"]}
    boxes = [a for a in after["annotations"] if a["image_id"] in images]
    seconds = sum(float(i.get("seconds") or 0.0) for i in images.values())
    return {"clicks": len(boxes), "annotation_seconds": round(seconds, 1),
            "examples": {t: sum(1 for i in images.values() if i["task"] == t) for t in TASKS},
            "clicks_by_label": {label: sum(1 for a in boxes if names.get(a["category_id"]) == label)
                                for label in labels}}
