"""Who draws the boxes for TFOD: the sim oracle (ground truth) or a person on the annotation page.

`Annotator.annotate(image_ids, failure)` is awaited by the TFOD learner after a failure's images
are in the store; it returns what was annotated. Both implementations book annotation the way the
paper counts it: one image with task objects annotated per update, a click (7 s) per box, images
without any object optionally added as true negatives.

`OracleAnnotator` plays the person in simulation. It answers from the simulator's ground-truth
boxes of each image's frame stamp (drivers.sim_services.SimServices: the only door to simulator
state, which the mission code never sees). The simulator keeps a short frame history, so the app
lets the oracle `remember(frame)` the ground truth of every frame the detector is run on.
`HumanAnnotator` waits, without blocking the event loop, until a person has handled the images on
the annotation page (app/annotation_server.py), which writes the same store.
"""
from __future__ import annotations

import abc
import asyncio
import logging
from collections import OrderedDict

from behaviours.placement_labels import is_placement_label
from behaviours.tfod import AnnotationResult

log = logging.getLogger(__name__)


class Annotator(abc.ABC):
    @abc.abstractmethod
    async def annotate(self, image_ids: list[int], failure, done_labels=()) -> AnnotationResult:
        """Annotate (some of) the failure images `image_ids` already in the store. done_labels: the
        objects the mission has already tidied or given up (a person boxes a view with one still to do)."""

    def remember(self, frame) -> None:
        """Called for every frame the detector sees (the oracle caches its ground truth)."""


def task_labels(task: str, label: str, place_cfg) -> bool:
    """Which objects count as task objects: placement targets for Place, everything else otherwise."""
    placement = is_placement_label(label, place_cfg)
    return placement if task == "place" else not placement


def with_label_scope(coco: dict, place_cfg) -> dict:
    """E with what each failure image was annotated for: an annotator boxes the task objects of
    an image (task_labels), so a Servo image's unboxed bin and a Place image's unboxed mug are not
    known background. Each image with a task gets LVIS's `neg_category_ids`: the task's classes
    it has no box of (models/coco.py); the fit then teaches it nothing about the other classes.
    Images without a task (plain COCO) stay exhaustive. A malformed E is left for the fit's
    checks (models/coco.py) to name."""
    if not isinstance(coco.get("images"), list):
        return coco
    boxed: dict[int, set[int]] = {}
    for a in coco.get("annotations", []):
        boxed.setdefault(a.get("image_id"), set()).add(a.get("category_id"))
    images = []
    for image in coco["images"]:
        task = image.get("task")
        if task is not None:
            neg = [c["id"] for c in coco.get("categories", [])
                   if task_labels(task, c["name"], place_cfg) and c["id"] not in boxed.get(image["id"], ())]
            image = {**image, "neg_category_ids": neg}
        images.append(image)
    return {**coco, "images": images}


def training_examples(coco: dict, cfg) -> dict:
    """E as the detector is fitted on it: with each image's label scope when detector.label_scope is on."""
    return with_label_scope(coco, cfg.place) if cfg.detector.label_scope else coco


class OracleAnnotator(Annotator):
    """Annotates from simulator ground truth; books cfg.tfod.seconds_per_box per box."""

    def __init__(self, store, sim_services, cfg, cache_size: int = 3000):
        self.store = store
        self.sim = sim_services
        self.cfg = cfg
        self.clicks = 0
        self.seconds = 0.0
        self._cache: OrderedDict[float, list] = OrderedDict()
        self._cache_size = cache_size
        self._pending: set[asyncio.Task] = set()
        self.misses = 0

    def remember(self, frame) -> None:
        stamp = float(frame.stamp)
        if stamp in self._cache:
            return
        task = asyncio.get_running_loop().create_task(self._fetch(stamp))
        self._pending.add(task)
        task.add_done_callback(self._pending.discard)

    async def _fetch(self, stamp: float) -> list | None:
        try:
            result = await asyncio.to_thread(self.sim.boxes, stamp, "hand")
        except Exception as exc:
            self.misses += 1
            log.debug("oracle: no ground truth for stamp %.3f: %s", stamp, exc)
            return None
        boxes = list(result.boxes)
        self._cache[stamp] = boxes
        while len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return boxes

    async def _truth(self, stamp: float) -> list | None:
        if self._pending:
            await asyncio.gather(*list(self._pending), return_exceptions=True)
        if stamp in self._cache:
            return self._cache[stamp]
        return await self._fetch(stamp)

    def _task_boxes(self, truth: list, task: str) -> list[tuple]:
        min_visible = self.cfg.mission.oracle_min_visible
        out = []
        for b in truth:
            if _field(b, "kind", "object") == "support":       # what objects stand on is no task object
                continue
            label, box = _field(b, "label"), _field(b, "box")
            vis = float(_field(b, "visible_fraction", 1.0))
            if vis < min_visible or not task_labels(task, label, self.cfg.place):
                continue
            x1, y1, x2, y2 = (float(v) for v in box)
            if x2 - x1 < 2 or y2 - y1 < 2:
                continue
            out.append((x1, y1, x2, y2, label))
        return out

    async def annotate(self, image_ids: list[int], failure, done_labels=()) -> AnnotationResult:
        per_update = self.cfg.tfod.images_per_update
        annotated, negatives, boxes_drawn = [], [], 0
        unanswered = 0
        judged = []                                        # (image id, task boxes)
        for k, image_id in enumerate(image_ids):
            stamp = failure.images[k].stamp if k < len(failure.images) else self.store.image(image_id)["stamp"]
            truth = await self._truth(float(stamp))
            if truth is None:
                unanswered += 1                            # stamp too old for the sim's history: left pending
                continue
            judged.append((image_id, self._task_boxes(truth, failure.task)))
        # the person annotates the most informative images (most objects still to do, most task objects,
        # then most area); a view of only tidied objects first would end the mission with one still out ...
        done = set(done_labels)
        ranked = sorted((j for j in judged if j[1]),
                        key=lambda j: (-sum(b[4] not in done for b in j[1]), -len(j[1]), -_area(j[1])))
        if failure.task == "find" and done and not any(b[4] not in done for _, boxes in judged for b in boxes):
            # the Find views show only objects already tidied or given up: nothing new, and the person
            # says so without drawing a box (the mission then ends 'scene clear')
            ranked = []
        for image_id, boxes in ranked[:per_update]:
            await asyncio.to_thread(self.store.annotate, image_id, boxes, self.cfg.tfod.seconds_per_box * len(boxes))
            annotated.append(image_id)
            boxes_drawn += len(boxes)
        # ... and adds the views without any task object as true negatives
        if self.cfg.tfod.add_negatives:
            for image_id, boxes in judged:
                if not boxes:
                    await asyncio.to_thread(self.store.mark_negative, image_id, 0.0)
                    negatives.append(image_id)
        seconds = self.cfg.tfod.seconds_per_box * boxes_drawn
        self.clicks += boxes_drawn
        self.seconds += seconds
        log.info("oracle: %s failure -> %d annotated (%d boxes), %d negative, %d left pending",
                 failure.task, len(annotated), boxes_drawn, len(negatives),
                 len(image_ids) - len(annotated) - len(negatives))
        labels = [b[4] for image_id, boxes in ranked[:per_update] for b in boxes]
        return AnnotationResult(annotated=annotated, negatives=negatives, boxes=boxes_drawn, seconds=seconds,
                                unanswered=unanswered, labels=labels)


class HumanAnnotator(Annotator):
    """Waits on the store until a person has judged the failure's images on the annotation page.

    Returns as soon as every image of the failure is annotated or marked negative. A person who
    boxes the one view with the object and leaves the other views pending is not waited on for
    ever: once at least one image is annotated and none of the failure's images changed for
    `settle_s`, the update goes on with what is there. (Returning on the first annotated image
    made the mission refit while the person was still marking the other views negative, and each
    of those started another refit.)
    """

    def __init__(self, store, poll_s: float = 0.5, timeout_s: float | None = None, settle_s: float = 60.0):
        self.store = store
        self.poll_s = poll_s
        self.timeout_s = timeout_s
        self.settle_s = settle_s

    async def annotate(self, image_ids: list[int], failure, done_labels=()) -> AnnotationResult:
        ids = [int(i) for i in image_ids]
        log.info("waiting for annotation of %s failure images %s on the annotation page", failure.task, ids)
        loop = asyncio.get_running_loop()
        deadline = None if self.timeout_s is None else loop.time() + self.timeout_s
        version, seen, changed_at = -1, None, loop.time()
        while True:
            if self.store.version != version:
                version = self.store.version
                entries = [self.store.image(i) for i in ids]
                states = [e["state"] for e in entries]
                if states != seen:
                    seen, changed_at = states, loop.time()
                annotated = [e["id"] for e in entries if e["state"] == "annotated"]
                done = all(s != "pending" for s in states)
            settled = annotated and loop.time() - changed_at >= self.settle_s
            if done or settled:
                if not done:
                    log.info("images %s of the %s failure left pending (no change for %.0f s)",
                             [e["id"] for e in entries if e["state"] == "pending"], failure.task, self.settle_s)
                negatives = [e["id"] for e in entries if e["state"] == "negative"]
                drawn = [b for i in annotated for b in self.store.boxes(i)]
                seconds = sum(float(e.get("seconds") or 0.0) for e in entries if e["state"] != "pending")
                return AnnotationResult(annotated=annotated, negatives=negatives, boxes=len(drawn),
                                        seconds=seconds, labels=[b.label for b in drawn])
            if deadline is not None and loop.time() > deadline:
                raise asyncio.TimeoutError(f"no annotation of images {ids} within {self.timeout_s} s")
            await asyncio.sleep(self.poll_s)


def _area(boxes) -> float:
    return float(sum((b[2] - b[0]) * (b[3] - b[1]) for b in boxes))


def _field(obj, name, default=None):
    if isinstance(obj, dict):
        return obj.get(name, default)
    return getattr(obj, name, default)
