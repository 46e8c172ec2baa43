"""Who draws the boxes for TFOD: the `Annotator` interface and the person on the annotation page.

`Annotator.annotate(image_ids, failure)` is awaited by the TFOD learner after a failure's images
are in the store; it returns what was annotated, booked the way the paper counts it: one image
with task objects annotated per update, a click (7 s) per box, images without any object
optionally added as true negatives.

`HumanAnnotator` waits, without blocking the event loop, until a person has handled the images on
the annotation page (app/annotation_server.py), which writes the same store. In simulation the
person can be played by the oracle (app/evaluation/oracle.py), which answers from ground truth.
"""
from __future__ import annotations

import abc
import asyncio
import logging

from behaviours.placement_labels import is_placement_label
from behaviours.tfod import AnnotationResult

log = logging.getLogger(__name__)


class Annotator(abc.ABC):
    @abc.abstractmethod
    async def annotate(self, image_ids: list[int], failure, done_labels=(), placed_labels=()) -> AnnotationResult:
        """Annotate (some of) the failure images `image_ids` already in the store. done_labels: the
        objects the mission has already tidied or given up (a person boxes a view with one still to do);
        placed_labels: those of them placed (a person may leave them unboxed: the store's `unboxed`)."""


def task_labels(task: str, label: str, place_cfg) -> bool:
    """Which objects count as task objects: placement targets for Place, everything else otherwise."""
    placement = is_placement_label(label, place_cfg)
    return placement if task == "place" else not placement


def with_label_scope(coco: dict, place_cfg, by_task: bool = True) -> dict:
    """E with what each failure image was annotated for: an annotator boxes the task objects of
    an image (task_labels), so a Servo image's unboxed bin and a Place image's unboxed mug are not
    known background. Each image with a task gets LVIS's `neg_category_ids`: the task's classes
    it has no box of (models/coco.py); the fit then teaches it nothing about the other classes.
    Images without a task (plain COCO) stay exhaustive. Whether by task or not (`by_task`), the
    labels an image's person left unboxed (its `unboxed_labels`: objects already placed) are no
    known background either. E comes back as it is when no image needs a scope; a malformed E is
    left for the fit's checks (models/coco.py) to name."""
    if not isinstance(coco.get("images"), list):
        return coco
    boxed: dict[int, set[int]] = {}
    for a in coco.get("annotations", []):
        boxed.setdefault(a.get("image_id"), set()).add(a.get("category_id"))
    images, scoped = [], False
    for image in coco["images"]:
        task = image.get("task") if by_task else None
        unboxed = set(image.get("unboxed_labels", ()))
        if task is not None or unboxed:
            neg = [c["id"] for c in coco.get("categories", [])
                   if c["id"] not in boxed.get(image["id"], ()) and c["name"] not in unboxed
                   and (task is None or task_labels(task, c["name"], place_cfg))]
            image, scoped = {**image, "neg_category_ids": neg}, True
        images.append(image)
    return {**coco, "images": images} if scoped else coco


def training_examples(coco: dict, cfg) -> dict:
    """E as the detector is fitted on it: each image's label scope by task when detector.label_scope
    is on, and without the objects its person left unboxed (with_label_scope)."""
    return with_label_scope(coco, cfg.place, by_task=cfg.detector.label_scope)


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

    async def annotate(self, image_ids: list[int], failure, done_labels=(), placed_labels=()) -> AnnotationResult:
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
                raise TimeoutError(f"no annotation of images {ids} within {self.timeout_s} s")
            await asyncio.sleep(self.poll_s)
