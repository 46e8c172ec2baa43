"""The sim oracle: the person who draws boxes, played from simulator ground truth.

`OracleAnnotator` answers a failure's images from the simulator's ground-truth boxes of each
image's frame stamp (sim_services.SimServices). The simulator keeps a short frame history, so the
mission lets the oracle `remember(frame)` the ground truth of every frame the detector is run on.
It books annotation the way the paper counts it: one image with task objects annotated per
update, a click (tfod.seconds_per_box) per box, images without any object optionally added as
true negatives.

`OracleBoxesDetector` is a benchmark ablation (mission.detector: oracle): the ground-truth boxes
of a frame as its detections, which isolates the manipulation tasks from detector quality.
"""
from __future__ import annotations

import asyncio
import logging
from collections import OrderedDict

from app.annotators import Annotator, task_labels
from behaviours.tfod import AnnotationResult
from models.detector import Detection

log = logging.getLogger(__name__)

NOT_BOXED = ("support", "person")   # what objects stand on, and people, are no task objects or targets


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
        stamp, camera = float(frame.stamp), getattr(frame, "camera", "hand")
        if (camera, stamp) in self._cache:
            return
        task = asyncio.get_running_loop().create_task(self._fetch(stamp, camera))
        self._pending.add(task)
        task.add_done_callback(self._pending.discard)

    async def _fetch(self, stamp: float, camera: str) -> list | None:
        try:
            result = await asyncio.to_thread(self.sim.boxes, stamp, camera)
        except Exception as exc:
            self.misses += 1
            log.debug("oracle: no %s ground truth for stamp %.3f: %s", camera, stamp, exc)
            return None
        boxes = list(result.boxes)
        self._cache[(camera, stamp)] = boxes
        while len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return boxes

    async def _truth(self, stamp: float, camera: str) -> list | None:
        if self._pending:
            await asyncio.gather(*list(self._pending), return_exceptions=True)
        if (camera, stamp) in self._cache:
            return self._cache[(camera, stamp)]
        return await self._fetch(stamp, camera)

    def _task_boxes(self, truth: list, task: str) -> list[tuple]:
        min_visible = self.cfg.mission.oracle_min_visible
        out = []
        for b in truth:
            if _field(b, "kind", "object") in NOT_BOXED:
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

    def _not_the_task(self, labels) -> set[str]:
        """Of `labels` in view, those the person was not asked about: with `find.targets` set (a
        benchmark's trial objects), every other object is clutter: never worth a click, and named in
        the image's `unboxed` (with detector.label_scope on, the fit then takes it for no class's
        background; with it off, the default, every unboxed object is background)."""
        targets = set(self.cfg.find.targets)
        return {label for label in labels if targets and label not in targets}

    async def annotate(self, image_ids: list[int], failure, done_labels=(), placed_labels=()) -> AnnotationResult:
        """Box the task objects of the failure's most informative image(s), those of `placed_labels`
        only with mission.oracle_boxes_placed (else they are left unboxed: the image's `unboxed`, and
        a view of placed objects alone is neither annotated nor negative), clutter (`_not_the_task`)
        never; views without any task object become negatives. Why: late in a clutter mission the
        views round the bin hold the objects already in it, and each update boxed five to seven of
        them (seed 22: 112 clicks)."""
        per_update = self.cfg.tfod.images_per_update
        annotated, negatives, boxes_drawn = [], [], 0
        unanswered = 0
        judged = []                                        # (image id, task boxes)
        for k, image_id in enumerate(image_ids):
            if k < len(failure.images):
                stamp, camera = failure.images[k].stamp, getattr(failure.images[k], "camera", "hand")
            else:
                entry = self.store.image(image_id)
                stamp, camera = entry["stamp"], entry.get("camera", "hand")
            truth = await self._truth(float(stamp), camera)
            if truth is None:
                unanswered += 1                            # stamp too old for the sim's history: left pending
                continue
            judged.append((image_id, self._task_boxes(truth, failure.task)))
        skipped = set() if self.cfg.mission.oracle_boxes_placed else set(placed_labels)
        if failure.task != "place":                        # the bin is Place's task whatever Find was told
            skipped |= self._not_the_task(b[4] for _, boxes in judged for b in boxes)
        unboxed = {image_id: sorted({b[4] for b in boxes} & skipped) for image_id, boxes in judged}
        everything = dict(judged)                          # every task object in view, boxed or not
        judged = [(image_id, [b for b in boxes if b[4] not in skipped]) for image_id, boxes in judged]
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
            await asyncio.to_thread(self.store.annotate, image_id, boxes, self.cfg.tfod.seconds_per_box * len(boxes),
                                    unboxed[image_id])
            annotated.append(image_id)
            boxes_drawn += len(boxes)
        # ... and adds the views without any task object as true negatives
        if self.cfg.tfod.add_negatives:
            for image_id, boxes in everything.items():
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


def _area(boxes) -> float:
    return float(sum((b[2] - b[0]) * (b[3] - b[1]) for b in boxes))


def _field(obj, name, default=None):
    if isinstance(obj, dict):
        return obj.get(name, default)
    return getattr(obj, name, default)


class OracleBoxesDetector:
    """Ablation for benchmarks: the simulator's ground-truth boxes of a frame as detections.

    It isolates the manipulation tasks (Servo, Depth, Grasp, Place) from detector quality. Only
    benchmark runs use it (mission.detector: oracle); the mission sees it as any DetectorSource.
    """

    def __init__(self, sim_services, min_visible: float = 0.3):
        self.sim = sim_services
        self.min_visible = min_visible
        self.version = 1
        self.classes: list[str] = sorted({o.label for o in sim_services.object_poses().objects
                                          if o.kind not in NOT_BOXED})

    def predict(self, image, threshold=None):
        raise RuntimeError("OracleBoxesDetector needs the frame's stamp: use predict_frame")

    def predict_frame(self, frame) -> list:
        try:
            fb = self.sim.boxes(float(frame.stamp), getattr(frame, "camera", "hand"))
        except Exception:
            return []
        dets = [Detection(tuple(float(v) for v in b.box), b.label, 1.0) for b in fb.boxes
                if b.kind not in NOT_BOXED and b.visible_fraction >= self.min_visible]
        for d in dets:                  # an object put into the scene later (bench soak) is known once seen
            if d.label not in self.classes:
                self.classes = sorted({*self.classes, d.label})
        return dets

