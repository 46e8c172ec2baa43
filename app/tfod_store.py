"""The TFOD store: failure images and their annotations, the training set E of the paper.

When a detection-based task fails, the mission saves the failure image(s) here (state `pending`);
a person (the annotation page) or the sim oracle draws boxes (`annotated`) or declares that the
image holds no task object (`negative`); the trainer fits the detector on `examples()`, which is
every annotated and negative image.

On disk (one folder):
    images/NNNNNN_<task>.png   the failure images, written (temp + fsync + os.replace) BEFORE the
                               JSON refers to them
    store.json                 ONE COCO file (images, annotations with bbox [x, y, w, h],
                               categories) whose image entries carry the TFOD fields (state, task,
                               reason, stamp, robot_pose, detector_version, seconds); rewritten
                               atomically (temp + fsync + os.replace + fsync of the folder)
    .lock                      fcntl lock around every read-modify-write, so the web server and
                               the mission may live in different processes

A process killed at any instant leaves either the old or the new store.json, and every image it
names is complete on disk. Readers need no lock: they see a whole file or the previous one.
`version` grows with every write; `changed_since` / `wait_for_change` let an asyncio program
wait for an annotation without blocking its event loop.

The COCO file imports into Label Studio and CVAT (standard keys; the extra keys are ignored by
them), and `import_coco` takes their COCO exports back (matched by file name).
"""
from __future__ import annotations

import asyncio
import contextlib
import copy
import fcntl
import json
import math
import os
import shutil
import threading
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import cv2
import numpy as np

from drivers.atomic_file import finite_json, write_bytes_atomic

TASKS = ("find", "servo", "depth", "grasp", "place")
STATES = ("pending", "annotated", "negative")
STORE_FILE = "store.json"
IMAGE_DIR = "images"
LOCK_FILE = ".lock"
SCHEMA = 1


class StoreError(ValueError):
    """A request to the store was refused; the store is unchanged. The message says why."""


class UnknownImage(StoreError, KeyError):
    """The image id is not in the store."""

    def __str__(self) -> str:  # KeyError would quote the message
        return self.args[0] if self.args else "unknown image"


class InvalidBox(StoreError):
    """A box lies outside its image, has zero size, or is malformed."""


class UnknownClass(StoreError):
    """A label is not one of the store's classes and new classes are not allowed."""


class CorruptStore(StoreError):
    """store.json cannot be read or does not have the expected shape."""


class Examples(NamedTuple):
    """The training set E: a COCO dict (annotated + negative images) and the folder its file names are in."""

    coco: dict
    image_root: Path


@dataclass(frozen=True)
class Box:
    """One drawn box in pixels (x1, y1) top-left, (x2, y2) bottom-right; seconds = time spent drawing it."""

    x1: float
    y1: float
    x2: float
    y2: float
    label: str
    seconds: float | None = None


def _write_store_json(path: Path, obj: Any) -> None:
    """The store's JSON files: strict (no value silently turned into text, no NaN or infinity, which
    JSON does not have), compact indent. A value that is not valid JSON raises before anything is
    written."""
    try:
        text = json.dumps(obj, indent=1, allow_nan=False)
    except ValueError as exc:
        raise StoreError(f"refusing to write {path.name}: {exc}") from None
    write_bytes_atomic(path, text.encode())


def refuse_constant(name: str):
    """json.loads' parse_constant: JSON has no NaN or Infinity."""
    raise ValueError(f"{name} is not a JSON number")


def _coco_int(value: Any, what: str, minimum: int | None = None) -> int:
    """A COCO id or size: an integer (not a boolean, not a fraction), else StoreError naming `what`."""
    integral = isinstance(value, (int, float)) and math.isfinite(value) and value == int(value)
    if isinstance(value, bool) or not integral:
        raise StoreError(f"COCO import: {what} must be an integer, got {value!r}")
    if minimum is not None and value < minimum:
        raise StoreError(f"COCO import: {what} must be >= {minimum}, got {value!r}")
    return int(value)


def _file_name(value: Any) -> str:
    """A COCO image file name: a non-empty string without control characters (NUL included)."""
    if not isinstance(value, str) or not value or any(ord(ch) < 32 for ch in value):
        raise StoreError(f"COCO import: file_name must be a non-empty printable string, got {value!r:.80}")
    return value


def _finite_number(value: Any, what: str, minimum: float | None = None) -> float:
    """`value` as a finite float (at least `minimum`), else StoreError naming `what`."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise StoreError(f"{what} must be a number, got {value!r}") from None
    if isinstance(value, bool) or not math.isfinite(number) or (minimum is not None and number < minimum):
        bound = "" if minimum is None else f" >= {minimum:g}"
        raise StoreError(f"{what} must be a finite number{bound}, got {value!r}")
    return number


def encode_png(image: np.ndarray) -> bytes:
    """RGB uint8 HxWx3 (or HxW grey) -> PNG bytes."""
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim not in (2, 3) or (
            image.ndim == 3 and image.shape[2] != 3) or image.size == 0:
        shape = getattr(image, "shape", None)
        raise StoreError(f"image must be a non-empty HxWx3 uint8 RGB array, got {type(image).__name__} {shape}")
    bgr = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 1])  # 1: ~1.5x faster than 3, ~6 % larger
    if not ok:
        raise StoreError("PNG encoding failed")
    return buf.tobytes()


def _jsonable(value: Any) -> Any:
    """Robot poses and the like -> plain JSON (numpy arrays become nested lists)."""
    array = isinstance(value, (np.ndarray, np.generic))
    if (isinstance(value, float) or (array and np.asarray(value).dtype.kind == "f")) and not np.all(np.isfinite(value)):
        raise StoreError(f"cannot store a NaN or infinite number (robot_pose/extra): {value!r:.80}")
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, np.ndarray) or isinstance(value, np.generic):
        return np.asarray(value, dtype=float).tolist() if np.asarray(value).dtype.kind in "fiub" else str(value)
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    raise StoreError(f"cannot store a value of type {type(value).__name__} (robot_pose/extra must be JSON-like)")


def _empty_store() -> dict:
    return {
        "info": {"description": "ClickBot TFOD store", "version": str(SCHEMA)},
        "licenses": [],
        "images": [],
        "annotations": [],
        "categories": [],
        "clickbot": {"schema": SCHEMA, "version": 0, "next_image_id": 1, "next_annotation_id": 1},
    }


# ---------------------------------------------------------------------------------------------


class TfodStore:
    """Failure images + ONE COCO JSON in `root`; safe across threads and processes.

    seconds_per_box: annotation time booked per box when `annotate` is not told the time (paper: 7 s).
    allow_new_classes: whether a label not yet in `classes` may be added by annotating.
    """

    def __init__(self, root: str | os.PathLike, *, seconds_per_box: float = 7.0,
                 allow_new_classes: bool = True, classes: Iterable[str] = ()):
        self.root = Path(root).resolve()
        self.image_dir = self.root / IMAGE_DIR
        self.path = self.root / STORE_FILE
        self.seconds_per_box = _finite_number(seconds_per_box, "seconds_per_box", 0.0)
        self.allow_new_classes = bool(allow_new_classes)
        self.image_dir.mkdir(parents=True, exist_ok=True)
        self._thread_lock = threading.RLock()
        self._cache: dict | None = None
        self._cache_key: tuple | None = None
        with self._transaction() as data:
            self._ensure_classes(data, list(classes))
        self._remove_stale_temp_files()

    def _remove_stale_temp_files(self, older_than_s: float = 300.0) -> None:
        """Temp files a killed writer left behind (never the one a live writer is filling now)."""
        cutoff = time.time() - older_than_s
        for folder in (self.root, self.image_dir):
            for tmp in folder.glob(".*.tmp"):
                with contextlib.suppress(OSError):
                    if tmp.stat().st_mtime < cutoff:
                        tmp.unlink()

    # -- locking and loading ---------------------------------------------------------------

    @contextlib.contextmanager
    def _locked(self) -> Iterator[None]:
        with self._thread_lock:
            fd = os.open(self.root / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX)
                yield
            finally:
                fcntl.flock(fd, fcntl.LOCK_UN)
                os.close(fd)

    def _stat_key(self) -> tuple | None:
        try:
            st = os.stat(self.path)
        except FileNotFoundError:
            return None
        if time.time_ns() - st.st_mtime_ns < 200_000_000:
            return None  # just written: inode and coarse mtime may repeat, so do not trust the cache
        return (st.st_ino, st.st_mtime_ns, st.st_size)

    def _load(self) -> dict:
        """The current store content (cached until store.json changes on disk). Do not mutate."""
        with self._thread_lock:
            key = self._stat_key()
            if key is None and not self.path.exists():
                return _empty_store()
            if key is None or key != self._cache_key or self._cache is None:
                try:
                    data = json.loads(self.path.read_text())
                except (OSError, json.JSONDecodeError) as exc:
                    raise CorruptStore(f"{self.path}: cannot read the store: {exc}") from None
                if not isinstance(data, dict) or not all(k in data for k in ("images", "annotations", "categories")):
                    raise CorruptStore(f"{self.path}: not a COCO store (needs images, annotations, categories)")
                data.setdefault("clickbot", _empty_store()["clickbot"])
                self._cache, self._cache_key = data, key
            return self._cache

    @contextlib.contextmanager
    def _transaction(self) -> Iterator[dict]:
        """Lock, hand out a private copy of the store, write it back atomically if the block succeeds.
        A file that cannot be written (a full disk, a read-only folder) is a StoreError and changes
        nothing: store.json is replaced only once the new one is completely on disk."""
        with self._locked():
            data = copy.deepcopy(self._load())
            before = json.dumps(data, sort_keys=True)
            try:
                yield data
                if json.dumps(data, sort_keys=True) != before or not self.path.exists():
                    data["clickbot"]["version"] = int(data["clickbot"].get("version", 0)) + 1
                    _write_store_json(self.path, data)
                    self._cache, self._cache_key = data, self._stat_key()
            except OSError as exc:
                raise StoreError(f"cannot write the TFOD store {self.root}: {exc.strerror or exc}") from exc

    # -- classes ---------------------------------------------------------------------------

    @property
    def classes(self) -> list[str]:
        """Class names in category-id order (COCO ids 1..n)."""
        return [c["name"] for c in sorted(self._load()["categories"], key=lambda c: c["id"])]

    def add_classes(self, names: Iterable[str]) -> None:
        """Declare classes up front (e.g. the placement labels), whatever allow_new_classes says."""
        with self._transaction() as data:
            self._ensure_classes(data, list(names))

    @staticmethod
    def _clean_label(label: Any) -> str:
        if not isinstance(label, str) or not label.strip():
            raise InvalidBox(f"label must be a non-empty string, got {label!r}")
        label = label.strip()
        if len(label) > 64 or any(ord(ch) < 32 for ch in label):
            raise InvalidBox(f"label {label[:70]!r}: at most 64 printable characters")
        return label

    def _ensure_classes(self, data: dict, names: list[str]) -> dict[str, int]:
        ids = {c["name"]: c["id"] for c in data["categories"]}
        for name in names:
            name = self._clean_label(name)
            if name not in ids:
                new_id = max(ids.values(), default=0) + 1
                data["categories"].append({"id": new_id, "name": name, "supercategory": "object"})
                ids[name] = new_id
        return ids

    # -- writing ---------------------------------------------------------------------------

    def add_failure(self, images: Sequence[np.ndarray] | np.ndarray, task: str, reason: str, stamp: float,
                    robot_pose: Any = None, detector_version: int | str | None = None,
                    camera: str = "hand", extra: dict | None = None) -> list[int]:
        """Save the failure image(s) of a task as `pending`; returns their image ids.

        images: RGB uint8 HxWx3 arrays (or objects with an `.image` array, such as drivers' Frame).
        task: one of find/servo/depth/grasp/place; reason: why it failed (shown to the annotator);
        stamp: robot time of the failure; robot_pose: JSON-like (4x4 array, dict, ...).
        """
        if isinstance(images, np.ndarray) and images.ndim == 3 and images.shape[-1] == 3:
            images = [images]
        arrays = [getattr(im, "image", im) for im in images]
        if not arrays:
            raise StoreError("add_failure: no images given")
        if task not in TASKS:
            raise StoreError(f"task {task!r}: expected one of {', '.join(TASKS)}")
        pngs = [encode_png(a) for a in arrays]            # validates every image before touching disk
        meta = {"reason": str(reason), "stamp": _finite_number(stamp, "stamp"), "robot_pose": _jsonable(robot_pose),
                "detector_version": _jsonable(detector_version), "camera": str(camera),
                "extra": _jsonable(extra or {})}
        with self._transaction() as data:
            state = data["clickbot"]
            ids = []
            for array, png in zip(arrays, pngs):
                image_id = int(state["next_image_id"])
                state["next_image_id"] = image_id + 1
                file_name = f"{image_id:06d}_{task}.png"
                write_bytes_atomic(self.image_dir / file_name, png)   # image on disk before the JSON names it
                data["images"].append({
                    "id": image_id, "file_name": file_name, "width": int(array.shape[1]),
                    "height": int(array.shape[0]), "state": "pending", "task": task, **meta,
                    "created": time.time(), "annotated_at": None, "seconds": 0.0,
                })
                ids.append(image_id)
        return ids

    def _validate_boxes(self, data: dict, image: dict, boxes: Iterable[Any]) -> list[Box]:
        out = []
        known = {c["name"] for c in data["categories"]}
        w, h = image["width"], image["height"]
        for i, raw in enumerate(boxes):
            try:
                if isinstance(raw, Box):
                    box = raw
                elif isinstance(raw, dict):
                    box = Box(float(raw["x1"]), float(raw["y1"]), float(raw["x2"]), float(raw["y2"]),
                              raw["label"], None if raw.get("seconds") is None else float(raw["seconds"]))
                else:
                    x1, y1, x2, y2, label, *rest = raw
                    box = Box(float(x1), float(y1), float(x2), float(y2), label,
                              float(rest[0]) if rest and rest[0] is not None else None)
            except (TypeError, ValueError, KeyError) as exc:
                raise InvalidBox(f"box {i}: expected (x1, y1, x2, y2, label[, seconds]): {exc}") from None
            label = self._clean_label(box.label)
            coords = (box.x1, box.y1, box.x2, box.y2)
            if not all(np.isfinite(coords)):
                raise InvalidBox(f"box {i}: coordinates must be finite numbers, got {coords}")
            if box.x2 - box.x1 < 1 or box.y2 - box.y1 < 1:
                raise InvalidBox(f"box {i}: zero or negative size ({box.x1:g},{box.y1:g})-({box.x2:g},{box.y2:g}); "
                                 "need x2 > x1 and y2 > y1 by at least 1 px")
            if box.x1 < 0 or box.y1 < 0 or box.x2 > w or box.y2 > h:
                raise InvalidBox(f"box {i}: ({box.x1:g},{box.y1:g})-({box.x2:g},{box.y2:g}) lies outside the "
                                 f"{w}x{h} image {image['id']}")
            if label not in known and not self.allow_new_classes:
                raise UnknownClass(f"box {i}: unknown class {label!r} (known: {', '.join(sorted(known)) or 'none'}; "
                                   "new classes are not allowed)")
            if box.seconds is not None and not (np.isfinite(box.seconds) and box.seconds >= 0):
                raise InvalidBox(f"box {i}: seconds must be a non-negative number")
            out.append(Box(*coords, label, box.seconds))
        return out

    @staticmethod
    def _image(data: dict, image_id: Any) -> dict:
        try:
            key = int(image_id)
        except (TypeError, ValueError):
            raise UnknownImage(f"image id {image_id!r} is not in the store") from None
        for image in data["images"]:
            if image["id"] == key:
                return image
        raise UnknownImage(f"image id {image_id!r} is not in the store")

    def annotate(self, image_id: int, boxes: Iterable[Any], seconds: float | None = None,
                 unboxed: Iterable[str] = ()) -> dict:
        """Set the boxes of one image (replacing any it had); the image becomes `annotated`.

        boxes: (x1, y1, x2, y2, label[, seconds]) tuples, dicts with those keys, or Box.
        seconds: time the person spent on this image; None books seconds_per_box per box (or the
        sum of the boxes' own seconds when all of them carry one). unboxed: labels in view the person
        left unboxed (objects already placed): the image's `unboxed_labels`, which a fit treats as
        unknown there, not as absent (app/annotators.py training_examples). Returns the image entry.
        Raises UnknownImage / InvalidBox / UnknownClass and leaves the store unchanged.
        """
        boxes = list(boxes)
        if not boxes:
            raise InvalidBox("no boxes given: use mark_negative for an image without task objects")
        if seconds is not None:
            seconds = _finite_number(seconds, "seconds", 0.0)
        unboxed = sorted(set(unboxed))
        if not all(isinstance(label, str) and label for label in unboxed):
            raise InvalidBox(f"unboxed labels must be non-empty strings, got {unboxed!r}")
        with self._transaction() as data:
            image = self._image(data, image_id)
            checked = self._validate_boxes(data, image, boxes)
            ids = self._ensure_classes(data, [b.label for b in checked])
            data["annotations"] = [a for a in data["annotations"] if a["image_id"] != image["id"]]
            for b in checked:
                ann_id = int(data["clickbot"]["next_annotation_id"])
                data["clickbot"]["next_annotation_id"] = ann_id + 1
                w, h = b.x2 - b.x1, b.y2 - b.y1
                data["annotations"].append({
                    "id": ann_id, "image_id": image["id"], "category_id": ids[b.label],
                    "bbox": [round(b.x1, 2), round(b.y1, 2), round(w, 2), round(h, 2)],
                    "area": round(w * h, 2), "iscrowd": 0, "seconds": b.seconds})
            if seconds is None:
                per_box = [b.seconds for b in checked]
                seconds = sum(per_box) if all(s is not None for s in per_box) else self.seconds_per_box * len(checked)
            image.update(state="annotated", seconds=float(seconds), annotated_at=time.time())
            image.pop("unboxed_labels", None)
            if unboxed:
                image["unboxed_labels"] = unboxed
            return dict(image)

    def mark_negative(self, image_id: int, seconds: float = 0.0) -> dict:
        """Declare that an image holds no task object (a true negative example); removes its boxes."""
        seconds = _finite_number(seconds, "seconds", 0.0)
        with self._transaction() as data:
            image = self._image(data, image_id)
            data["annotations"] = [a for a in data["annotations"] if a["image_id"] != image["id"]]
            image.update(state="negative", seconds=seconds, annotated_at=time.time())
            image.pop("unboxed_labels", None)
            return dict(image)

    # -- reading ---------------------------------------------------------------------------

    @property
    def version(self) -> int:
        """Grows by one with every change written to the store (any process)."""
        return int(self._load()["clickbot"].get("version", 0))

    def changed_since(self, version: int) -> bool:
        return self.version != version

    async def wait_for_change(self, version: int, timeout: float | None = None, poll_s: float = 0.2) -> int:
        """Await (polling, never blocking the event loop) a version other than `version`; returns it.

        Raises asyncio.TimeoutError after `timeout` seconds.
        """
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            now = self.version
            if now != version:
                return now
            if deadline is not None and time.monotonic() >= deadline:
                raise TimeoutError(f"store {self.root} unchanged for {timeout} s")
            await asyncio.sleep(poll_s)

    async def wait_done(self, image_ids: Iterable[int], timeout: float | None = None,
                        poll_s: float = 0.2) -> list[dict]:
        """Await until none of `image_ids` is pending (annotated or negative); returns their entries."""
        ids = [int(i) for i in image_ids]
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            entries = [self.image(i) for i in ids]
            if all(e["state"] != "pending" for e in entries):
                return entries
            if deadline is not None and time.monotonic() >= deadline:
                raise TimeoutError(f"images {ids} still pending after {timeout} s")
            await asyncio.sleep(poll_s)

    def image(self, image_id: int) -> dict:
        """One image entry (a copy): id, file_name, width, height, state, task, reason, stamp, ..."""
        return dict(self._image(self._load(), image_id))

    def images(self, state: str | None = None) -> list[dict]:
        if state is not None and state not in STATES:
            raise StoreError(f"state {state!r}: expected one of {', '.join(STATES)}")
        return [dict(i) for i in self._load()["images"] if state is None or i["state"] == state]

    def pending(self) -> list[dict]:
        """Images waiting for a person, oldest first."""
        return self.images("pending")

    def boxes(self, image_id: int) -> list[Box]:
        data = self._load()
        image = self._image(data, image_id)
        names = {c["id"]: c["name"] for c in data["categories"]}
        out = []
        for a in data["annotations"]:
            if a["image_id"] == image["id"]:
                x, y, w, h = a["bbox"]
                out.append(Box(x, y, x + w, y + h, names[a["category_id"]], a.get("seconds")))
        return out

    def image_path(self, image_id_or_name: int | str) -> Path:
        """Absolute path of a stored image, by id or by file name; refuses any name not in the store."""
        data = self._load()
        if isinstance(image_id_or_name, str) and not image_id_or_name.isdigit():
            names = {i["file_name"] for i in data["images"]}
            if image_id_or_name not in names:
                raise UnknownImage(f"file {image_id_or_name!r} is not in the store")
            name = image_id_or_name
        else:
            name = self._image(data, image_id_or_name)["file_name"]
        path = (self.image_dir / name).resolve()
        if path.parent != self.image_dir:
            raise UnknownImage(f"file {name!r} is outside the store")
        return path

    def read_image(self, image_id: int) -> np.ndarray:
        """The stored image as RGB uint8."""
        bgr = cv2.imread(str(self.image_path(image_id)), cv2.IMREAD_COLOR)
        if bgr is None:
            raise CorruptStore(f"image {image_id}: cannot decode {self.image_path(image_id)}")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def examples(self) -> Examples:
        """The training set E: COCO dict of the annotated + negative images (negatives have no boxes)."""
        return Examples(self._coco(("annotated", "negative")), self.image_dir)

    def _coco(self, states: Sequence[str], tfod_fields: bool = True) -> dict:
        data = self._load()
        images = [i for i in data["images"] if i["state"] in states]
        keep = {i["id"] for i in images}
        std_image = ("id", "file_name", "width", "height")
        std_ann = ("id", "image_id", "category_id", "bbox", "area", "iscrowd")
        return {
            "info": dict(data.get("info", {})),
            "licenses": [],
            "images": [dict(i) if tfod_fields else {k: i[k] for k in std_image} for i in images],
            "annotations": [dict(a) if tfod_fields else {k: a[k] for k in std_ann}
                            for a in data["annotations"] if a["image_id"] in keep],
            "categories": [dict(c) for c in sorted(data["categories"], key=lambda c: c["id"])],
        }

    def counters(self) -> dict:
        """clicks (boxes drawn), annotation_seconds, examples per task, image counts per state, classes."""
        data = self._load()
        by_task = {t: 0 for t in TASKS}
        states = {s: 0 for s in STATES}
        seconds = 0.0
        for image in data["images"]:
            states[image["state"]] += 1
            if image["state"] != "pending":
                by_task[image["task"]] = by_task.get(image["task"], 0) + 1
                seconds += float(image.get("seconds") or 0.0)
        return {"clicks": len(data["annotations"]), "annotation_seconds": round(seconds, 3),
                "examples": by_task, "images": states, "classes": len(data["categories"]),
                "version": int(data["clickbot"].get("version", 0))}

    def verify(self) -> list[str]:
        """Problems found in the store (empty when consistent): missing/undecodable images, dangling boxes,
        numbers that are NaN or infinite (JSON has neither; a store written elsewhere may hold them)."""
        data = self._load()
        problems = []
        ids = set()
        cats = {c["id"] for c in data["categories"]}
        for image in data["images"]:
            ids.add(image["id"])
            path = self.image_dir / image["file_name"]
            if not path.is_file():
                problems.append(f"image {image['id']}: {image['file_name']} missing")
                continue
            if cv2.imread(str(path), cv2.IMREAD_UNCHANGED) is None:
                problems.append(f"image {image['id']}: {image['file_name']} does not decode")
            if image["state"] not in STATES:
                problems.append(f"image {image['id']}: bad state {image['state']!r}")
        for a in data["annotations"]:
            if a["image_id"] not in ids:
                problems.append(f"annotation {a['id']}: image {a['image_id']} not in the store")
            if a["category_id"] not in cats:
                problems.append(f"annotation {a['id']}: category {a['category_id']} unknown")
        problems += [f"{where}: not a finite number" for where in finite_json(data)[1]]
        return problems

    def orphans(self) -> list[str]:
        """Image files store.json does not name: a writer died between the image and the JSON.

        Harmless (the next image with that id overwrites it); listed for inspection.
        """
        named = {i["file_name"] for i in self._load()["images"]}
        return sorted(p.name for p in self.image_dir.glob("*.png") if p.name not in named)

    # -- COCO exchange (Label Studio, CVAT) ------------------------------------------------

    def export_coco(self, states: Sequence[str] = STATES, tfod_fields: bool = False) -> dict:
        """Standard COCO (images, annotations with bbox [x,y,w,h], categories 1..n) of the given states.

        File names are relative to `image_dir`. With tfod_fields=False only the standard keys are
        written (what Label Studio and CVAT import); pending images come with no annotations.
        """
        for s in states:
            if s not in STATES:
                raise StoreError(f"state {s!r}: expected one of {', '.join(STATES)}")
        return self._coco(tuple(states), tfod_fields=tfod_fields)

    def export_to(self, folder: str | os.PathLike, states: Sequence[str] = STATES) -> Path:
        """Write `annotations.json` + `images/` into folder (the layout CVAT's and Label Studio's COCO use)."""
        folder = Path(folder)
        (folder / "images").mkdir(parents=True, exist_ok=True)
        coco = self.export_coco(states)
        for image in coco["images"]:
            shutil.copyfile(self.image_dir / image["file_name"], folder / "images" / image["file_name"])
            image["file_name"] = f"images/{image['file_name']}"
        _write_store_json(folder / "annotations.json", coco)
        return folder / "annotations.json"

    def import_coco_file(self, path: str | os.PathLike, image_root: str | os.PathLike | None = None,
                         task: str = "find", negatives: bool = False) -> dict:
        """`import_coco` of a COCO JSON file, its images under `image_root` (default: the file's folder)."""
        path = Path(path)
        try:
            coco = json.loads(path.read_text(encoding="utf-8"), parse_constant=refuse_constant)
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise StoreError(f"{path.name}: cannot read COCO JSON: {exc}") from None
        root = path.parent if image_root is None else image_root
        return self.import_coco(coco, root, task=task, negatives=negatives)

    def import_coco(self, coco: dict, image_root: str | os.PathLike | None = None,
                    task: str = "find", negatives: bool = False) -> dict:
        """Take a COCO file (e.g. a Label Studio / CVAT export) into the store.

        Images whose base file name (or Label Studio's "<hash>-<name>") is already in the store
        get their boxes from it (an exported queue annotated elsewhere comes back); other images are
        copied in from image_root (file names may not leave image_root) as new examples of `task`.
        An image without boxes becomes negative only when negatives=True (otherwise an existing
        image keeps its state and a new one is pending). Everything is validated first; on any error nothing changes.
        Returns {"updated": n, "added": n, "negative": n, "boxes": n}.
        """
        if not isinstance(coco, dict) or not isinstance(coco.get("images"), list) or not isinstance(
                coco.get("categories", []), list) or not isinstance(coco.get("annotations", []), list):
            raise StoreError("COCO import: expected a dict with lists 'images', 'annotations', 'categories'")
        if task not in TASKS:
            raise StoreError(f"task {task!r}: expected one of {', '.join(TASKS)}")
        try:
            cat_names = {_coco_int(c["id"], "category id"): self._clean_label(c["name"])
                         for c in coco.get("categories", [])}
            boxes_of: dict[int, list[tuple]] = {}
            for a in coco.get("annotations", []):
                if _coco_int(a["category_id"], "annotation category_id") not in cat_names:
                    raise StoreError(f"COCO import: annotation {a.get('id')}: unknown category_id {a['category_id']}")
                x, y, w, h = (_finite_number(v, f"annotation {a.get('id')} bbox") for v in a["bbox"])
                box = (x, y, x + w, y + h, cat_names[int(a["category_id"])])
                boxes_of.setdefault(_coco_int(a["image_id"], "annotation image_id"), []).append(box)
            entries = [(_coco_int(i["id"], "image id"), _file_name(i["file_name"]),
                        _coco_int(i["width"], "image width", 1), _coco_int(i["height"], "image height", 1))
                       for i in coco["images"]]
        except (KeyError, TypeError, ValueError, OverflowError) as exc:
            if isinstance(exc, StoreError):
                raise
            raise StoreError(f"COCO import: malformed entry: {exc!r}") from None
        known_ids = {e[0] for e in entries}
        for image_id in boxes_of:
            if image_id not in known_ids:
                raise StoreError(f"COCO import: annotations refer to image_id {image_id}, not in 'images'")
        root = Path(image_root).resolve() if image_root is not None else None
        counts = {"updated": 0, "added": 0, "negative": 0, "boxes": 0}
        with self._transaction() as data:
            by_name = {i["file_name"]: i for i in data["images"]}
            staged = []  # (existing entry or None, coco entry, source path, boxes)
            for image_id, file_name, w, h in entries:
                base = Path(file_name.replace("\\", "/")).name
                # Label Studio stores uploads as "<8 hex>-<original name>"
                existing = by_name.get(base) or (by_name.get(base.split("-", 1)[1]) if "-" in base else None)
                source = None
                if existing is None:
                    if root is None:
                        raise StoreError(f"COCO import: image {file_name!r} is not in the store "
                                         "and no image root given")
                    source = (root / file_name).resolve()
                    if not source.is_relative_to(root):
                        raise StoreError(f"COCO import: file name {file_name!r} leaves the image folder")
                    if not source.is_file():
                        raise StoreError(f"COCO import: image file {file_name!r} not found under {root}")
                target = existing or {"id": -1, "width": w, "height": h}
                boxes = self._validate_boxes(data, target, boxes_of.get(image_id, []))
                staged.append((existing, (image_id, file_name, w, h), source, boxes))
            for existing, (_, file_name, w, h), source, boxes in staged:
                if existing is None:
                    bgr = cv2.imread(str(source), cv2.IMREAD_COLOR)
                    if bgr is None:
                        raise StoreError(f"COCO import: {file_name!r} is not a readable image")
                    if bgr.shape[:2] != (h, w):
                        raise StoreError(f"COCO import: {file_name!r} is {bgr.shape[1]}x{bgr.shape[0]}, "
                                         f"JSON says {w}x{h}")
                    new_id = int(data["clickbot"]["next_image_id"])
                    data["clickbot"]["next_image_id"] = new_id + 1
                    name = f"{new_id:06d}_{task}.png"
                    write_bytes_atomic(self.image_dir / name, encode_png(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)))
                    existing = {"id": new_id, "file_name": name, "width": w, "height": h, "state": "pending",
                                "task": task, "reason": f"imported from {Path(file_name).name}", "stamp": 0.0,
                                "robot_pose": None, "detector_version": None, "camera": "hand", "extra": {},
                                "created": time.time(), "annotated_at": None, "seconds": 0.0}
                    data["images"].append(existing)
                    counts["added"] += 1
                else:
                    counts["updated"] += 1
                ids = self._ensure_classes(data, [b.label for b in boxes])
                if boxes or negatives:
                    data["annotations"] = [a for a in data["annotations"] if a["image_id"] != existing["id"]]
                for b in boxes:
                    ann_id = int(data["clickbot"]["next_annotation_id"])
                    data["clickbot"]["next_annotation_id"] = ann_id + 1
                    bw, bh = b.x2 - b.x1, b.y2 - b.y1
                    data["annotations"].append({"id": ann_id, "image_id": existing["id"], "category_id": ids[b.label],
                                                "bbox": [b.x1, b.y1, bw, bh], "area": bw * bh, "iscrowd": 0,
                                                "seconds": None})
                if boxes:
                    existing.update(state="annotated", annotated_at=time.time(),
                                    seconds=self.seconds_per_box * len(boxes))
                    counts["boxes"] += len(boxes)
                elif negatives:
                    existing.update(state="negative", annotated_at=time.time(), seconds=0.0)
                    counts["negative"] += 1
        return counts
