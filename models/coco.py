"""Few-shot examples E as COCO JSON: parsed, checked, and fingerprinted.

E is what the detector is fitted on: images with boxes drawn by a person (or the sim oracle), plus
true negatives (images with no annotation). An image may be annotated for some classes only (a
Servo image has its pick objects boxed, not the bin beside them): LVIS's per-image
`neg_category_ids` says which classes are known absent, and an image that carries it is exhaustive
for those classes and its boxes' classes only (`Example.known`). Without it, plain COCO: every
class is exhaustively annotated. A bad box must stop the fit with the annotation's id,
not silently train on garbage; the fingerprint ties a checkpoint to the exact E it came from.
"""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

# a box may overhang the image by this much (annotation tools round to the nearest pixel)
EDGE_TOLERANCE_PX = 1.0


class ExamplesError(ValueError):
    """The few-shot examples are malformed; the message names the file and the offending item."""


@dataclass(frozen=True)
class Example:
    """One annotated image of E; boxes are (x1, y1, x2, y2) pixels, labels are class names."""

    image_id: int
    path: Path
    width: int
    height: int
    boxes: np.ndarray            # (N, 4) float32 xyxy
    labels: tuple[str, ...]
    known: frozenset[str] | None = None   # classes whose every instance is boxed; None = all (plain COCO)


@dataclass(frozen=True)
class ExampleSet:
    """E, checked: class names in category-id order, the images, and a digest of the COCO content."""

    classes: tuple[str, ...]
    examples: tuple[Example, ...]
    digest: str                  # sha256 of the canonical COCO JSON
    source: str                  # where it came from, for messages

    @property
    def image_ids(self) -> list[int]:
        return [e.image_id for e in self.examples]

    @property
    def n_boxes(self) -> int:
        return sum(len(e.labels) for e in self.examples)


def coco_digest(coco: dict) -> str:
    """sha256 of the COCO dict in canonical form (sorted keys, no whitespace)."""
    return hashlib.sha256(json.dumps(coco, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def _read(coco: dict | str | Path) -> tuple[dict, str, Path | None]:
    if isinstance(coco, dict):
        return coco, "examples", None
    path = Path(coco)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ExamplesError(f"{path}: COCO file not found") from None
    except json.JSONDecodeError as exc:
        raise ExamplesError(f"{path}: not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ExamplesError(f"{path}: top level must be a COCO object")
    return data, str(path), path.parent


def _box_xyxy(ann: dict, image: dict, src: str) -> np.ndarray:
    aid = ann.get("id")
    bbox = ann.get("bbox")
    if (not isinstance(bbox, (list, tuple)) or len(bbox) != 4
            or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in bbox)):
        raise ExamplesError(f"{src}: annotation id {aid}: bbox must be 4 finite numbers [x, y, w, h], got {bbox!r}")
    x, y, w, h = (float(v) for v in bbox)
    if w <= 0 or h <= 0:
        raise ExamplesError(f"{src}: annotation id {aid}: bbox {bbox} has non-positive size (w={w}, h={h})")
    W, H = image["width"], image["height"]
    t = EDGE_TOLERANCE_PX
    if x < -t or y < -t or x + w > W + t or y + h > H + t:
        raise ExamplesError(f"{src}: annotation id {aid}: bbox {bbox} lies outside its {W}x{H} image "
                            f"(image id {image['id']})")
    return np.array([max(x, 0.0), max(y, 0.0), min(x + w, W), min(y + h, H)], dtype=np.float32)


def load_examples(coco: dict | str | Path, image_root: str | Path | None = None,
                  check_files: bool = True) -> ExampleSet:
    """Parse and check a COCO dict or file. Image file names resolve against `image_root`
    (default: the COCO file's folder). Raises ExamplesError naming what is wrong."""
    data, src, folder = _read(coco)
    root = Path(image_root) if image_root is not None else folder
    for key in ("images", "annotations", "categories"):
        if not isinstance(data.get(key), list):
            raise ExamplesError(f"{src}: '{key}' must be a list")

    names: dict[int, str] = {}
    for cat in data["categories"]:
        if not isinstance(cat, dict) or not isinstance(cat.get("id"), int) or not isinstance(cat.get("name"), str) \
                or not cat["name"]:
            raise ExamplesError(f"{src}: category {cat!r}: needs an integer 'id' and a non-empty 'name'")
        if cat["id"] in names:
            raise ExamplesError(f"{src}: category id {cat['id']} appears twice")
        if cat["name"] in names.values():
            raise ExamplesError(f"{src}: category name {cat['name']!r} appears twice")
        names[cat["id"]] = cat["name"]

    images: dict[int, dict] = {}
    for img in data["images"]:
        if not isinstance(img, dict) or not isinstance(img.get("id"), int):
            raise ExamplesError(f"{src}: image {img!r}: needs an integer 'id'")
        iid = img["id"]
        if iid in images:
            raise ExamplesError(f"{src}: image id {iid} appears twice")
        for key in ("width", "height"):
            if not isinstance(img.get(key), int) or img[key] <= 0:
                raise ExamplesError(f"{src}: image id {iid}: '{key}' must be a positive integer")
        if not isinstance(img.get("file_name"), str) or not img["file_name"]:
            raise ExamplesError(f"{src}: image id {iid}: 'file_name' missing")
        neg = img.get("neg_category_ids", [])
        if not isinstance(neg, list) or any(c not in names for c in neg):
            raise ExamplesError(f"{src}: image id {iid}: 'neg_category_ids' must list known category ids, got {neg!r}")
        images[iid] = img

    per_image: dict[int, list[tuple[np.ndarray, str]]] = {iid: [] for iid in images}
    seen: set = set()
    for ann in data["annotations"]:
        if not isinstance(ann, dict):
            raise ExamplesError(f"{src}: annotation {ann!r} is not an object")
        aid = ann.get("id")
        if aid in seen:
            raise ExamplesError(f"{src}: annotation id {aid} appears twice")
        seen.add(aid)
        if ann.get("image_id") not in images:
            raise ExamplesError(f"{src}: annotation id {aid}: unknown image_id {ann.get('image_id')!r}")
        if ann.get("category_id") not in names:
            raise ExamplesError(f"{src}: annotation id {aid}: unknown category_id {ann.get('category_id')!r}")
        if ann.get("iscrowd", 0):
            continue
        image = images[ann["image_id"]]
        per_image[image["id"]].append((_box_xyxy(ann, image, src), names[ann["category_id"]]))

    examples = []
    for iid, img in images.items():
        path = Path(img["file_name"])
        if not path.is_absolute():
            if root is None:
                raise ExamplesError(f"{src}: image id {iid}: relative file_name {img['file_name']!r} needs an "
                                    "image_root")
            path = root / path
        if check_files and not path.is_file():
            raise ExamplesError(f"{src}: image id {iid}: file not found: {path}")
        items = per_image[iid]
        boxes = np.stack([b for b, _ in items]) if items else np.zeros((0, 4), np.float32)
        labels = tuple(n for _, n in items)
        known = frozenset(labels) | {names[c] for c in img["neg_category_ids"]} if "neg_category_ids" in img else None
        examples.append(Example(iid, path, img["width"], img["height"], boxes, labels, known))

    classes = tuple(names[c] for c in sorted(names))
    return ExampleSet(classes, tuple(examples), coco_digest(data), src)


def read_rgb(path: Path, width: int | None = None, height: int | None = None) -> np.ndarray:
    """HxWx3 uint8 RGB; refuses a file that cannot be decoded or whose size disagrees with the COCO."""
    import cv2

    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ExamplesError(f"{path}: cannot decode image")
    if width is not None and (bgr.shape[1], bgr.shape[0]) != (width, height):
        raise ExamplesError(f"{path}: image is {bgr.shape[1]}x{bgr.shape[0]}, COCO says {width}x{height}")
    return np.ascontiguousarray(bgr[:, :, ::-1])
