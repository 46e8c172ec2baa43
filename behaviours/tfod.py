"""TFOD failure decorators: a failed detection-based task becomes few-shot examples, then a retry.

`TfodOnFailure(task, child)` wraps one task (a leaf or a subtree). When the child fails with a
`TaskFailure` (the task's failure criterion F fired), the decorator saves the failure images I_F to
the TFOD store with task, reason, time, robot pose and detector version, requests annotation,
and once the images are annotated and the detector has been re-fitted on all of E, returns FAILURE
so the mission loop retries from Find. While this runs the decorator stays RUNNING without ticking
its child; annotation and training are awaited as asyncio tasks, so the event loop keeps going.

A child that fails without F (`TaskAborted`, a robot error) fails straight through: no example.
With TFOD off (`tfod.updates: false`, the paper's ablation) F fails straight through too, and a
Find failure ends the mission (nothing it could find is left).
If a Find failure's images hold no task object that is not already tidied or given up (every
image a true negative, or boxes only of those), the decorator sets `scene_clear`: the robot has
looked everywhere and nothing is left to tidy.
A failure that missed its target (no detection of it in its images) on images in which the person
boxes none of it either is not a detection failure: the examples are stored and annotated, but D is
not re-fitted for them (`target_unseen`; the next fit uses them). Why: Place lost a bin hidden by the
held object 12 times in a clutter mission, each failure image without a bin, and refitted each time
(about 80 s) with nothing new to learn.
"""
from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field

import py_trees
from py_trees.common import Access, Status

from behaviours import keys
from behaviours.async_task import AsyncTask
from behaviours.failure import TASKS, LearningOutcome, TaskFailure

log = logging.getLogger(__name__)


@dataclass
class AnnotationResult:
    """What the annotator did with a batch of failure images."""

    annotated: list            # store image ids annotated with boxes
    negatives: list            # store image ids added as true negatives
    boxes: int                 # boxes drawn (clicks)
    seconds: float             # annotation time booked (7 s per box for the oracle)
    unanswered: int = 0        # images the annotator could not judge (left pending)
    labels: list = field(default_factory=list)   # labels of the boxes drawn


class TfodLearner:
    """One TFOD update: save I_F -> annotate -> re-fit D on all of E.

    `save(failure, robot_pose, detector_version) -> ids`, `annotate(ids, failure) -> AnnotationResult`
    (async) and `refit() -> (version, seconds)` (async) are supplied by the app, which owns the store,
    the annotator and the trainer.
    """

    def __init__(self, save: Callable, annotate: Callable[..., Awaitable[AnnotationResult]],
                 refit: Callable[[], Awaitable[tuple[int, float]]], detector_version: Callable[[], int],
                 robot_pose: Callable[[], object], enabled: bool = True):
        self.enabled = enabled          # False: ClickBot without TFOD, failures teach nothing
        self._save = save
        self._annotate = annotate
        self._refit = refit
        self._detector_version = detector_version
        self._robot_pose = robot_pose
        self.updates: list[LearningOutcome] = []
        self.training_seconds = 0.0

    async def learn(self, failure: TaskFailure, done_labels=(), placed_labels=()) -> LearningOutcome:
        """done_labels: objects already tidied or given up; a Find failure whose boxes are all of
        those brings nothing new (the mission is over), so D is not re-fitted for it. placed_labels:
        those of them placed, for the annotator (which may leave them unboxed)."""
        outcome = LearningOutcome(task=failure.task, reason=failure.reason, started=time.monotonic())
        ids = await asyncio.to_thread(self._save, failure, self._robot_pose(), self._detector_version())
        outcome.image_ids = list(ids)
        result = await self._annotate(ids, failure, tuple(done_labels), tuple(placed_labels))
        outcome.annotated = len(result.annotated)
        outcome.negatives = len(result.negatives)
        outcome.boxes = result.boxes
        outcome.unanswered = result.unanswered
        outcome.labels = sorted(set(result.labels))
        outcome.nothing_new = failure.task == "find" and not (set(result.labels) - set(done_labels))
        outcome.target_unseen = target_unseen(failure, result.labels)
        if outcome.target_unseen:
            log.info("TFOD: %s: no %s in the %d failure image(s) for the person either: the detector missed "
                     "nothing, so no re-fit (the examples wait in the store for the next one)",
                     failure.task, "/".join(failure.labels), len(ids))
        if (result.annotated or result.negatives) and not (outcome.nothing_new or outcome.target_unseen):
            version, seconds = await self._refit()
            self.training_seconds += seconds
            outcome.refitted = True
            outcome.detector_version = version
        outcome.ended = time.monotonic()
        self.updates.append(outcome)
        log.info("TFOD update: %s (%s): %d annotated, %d negative, %d boxes, detector v%s",
                 outcome.task, outcome.reason, outcome.annotated, outcome.negatives, outcome.boxes,
                 outcome.detector_version)
        return outcome


def target_unseen(failure: TaskFailure, boxed_labels) -> bool:
    """A failure that missed its target (no detection of `failure.labels` in its images) on images in
    which the person boxed none of them either: the target was not in view (hidden by the held object,
    out of sight), the detector was right on every image, and re-fitting on them cannot fix the task.
    Not for the pick Find, which learns the objects it has no label for yet (`nothing_new`)."""
    return (failure.task != "find" and failure.missed and bool(failure.labels)
            and not set(boxed_labels) & set(failure.labels))


def failure_in(subtree: py_trees.behaviour.Behaviour) -> TaskFailure | None:
    """The TaskFailure a leaf of `subtree` raised in its last run, if any."""
    for node in subtree.iterate():
        if isinstance(node, AsyncTask) and node.failure is not None and node.status == Status.FAILURE:
            return node.failure
    return None


class TfodOnFailure(py_trees.decorators.Decorator):
    """Wrap a task: on its failure criterion, learn from the failure images, then fail for a retry."""

    def __init__(self, task: str, child: py_trees.behaviour.Behaviour, name: str | None = None):
        if task not in TASKS:
            raise ValueError(f"unknown TFOD task {task!r}; expected one of {TASKS}")
        super().__init__(name=name or f"TFOD({task})", child=child)
        self.task = task
        self.bb = self.attach_blackboard_client(name=self.name, namespace=keys.NAMESPACE)
        self.bb.register_key(key=keys.SCENE_CLEAR, access=Access.WRITE)
        self.bb.register_key(key=keys.LOG, access=Access.WRITE)
        self.bb.register_key(key=keys.SKIP_LABELS, access=Access.READ)
        self.learner: TfodLearner | None = None
        self._learning: asyncio.Task | None = None
        self.last_outcome: LearningOutcome | None = None
        self._learn_started = 0.0

    def setup(self, **kwargs) -> None:
        services = kwargs.get("services")
        if services is None or services.learner is None:
            raise ValueError(f"{self.name}: setup needs services with a TFOD learner")
        self.learner = services.learner

    def tick(self):
        if self._learning is not None:       # learning: the child stays stopped
            new_status = self.update()
            if new_status != Status.RUNNING:
                self.stop(new_status)
            self.status = new_status
            yield self
            return
        yield from super().tick()

    def update(self) -> Status:
        if self._learning is not None:
            if not self._learning.done():
                return Status.RUNNING
            task, self._learning = self._learning, None
            if task.cancelled():
                return Status.FAILURE
            exc = task.exception()
            if exc is not None:
                log.error("%s: learning failed: %s: %s", self.name, type(exc).__name__, exc, exc_info=exc)
                raise exc              # a broken store/trainer must stop the mission, not loop
            outcome = task.result()
            self.last_outcome = outcome
            if self.task == "find" and outcome.nothing_new and outcome.unanswered == 0:
                self.bb.set(keys.SCENE_CLEAR, True)
            return Status.FAILURE
        status = self.decorated.status
        if status != Status.FAILURE:
            return status
        failure = failure_in(self.decorated)
        if failure is None:
            return Status.FAILURE
        if not self.learner.enabled:        # without TFOD: a plain failure; Find seeing nothing ends the mission
            log.info("%s: %s (TFOD off: no update)", self.name, failure.reason)
            if self.task == "find":
                self.bb.set(keys.SCENE_CLEAR, True)
            return Status.FAILURE
        if failure.task != self.task:
            log.warning("%s: child failed as task %r; booked under %r", self.name, failure.task, self.task)
        self._learn_started = time.monotonic()
        skip = dict(self.bb.get(keys.SKIP_LABELS) or {})        # label -> why: "done" once placed
        self._learning = asyncio.get_running_loop().create_task(
            self.learn_and_book(failure, tuple(skip), tuple(label for label, why in skip.items() if why == "done")),
            name=self.name)
        return Status.RUNNING

    async def learn_and_book(self, failure: TaskFailure, done_labels, placed_labels=()) -> LearningOutcome:
        """Learn, and book the outcome in the mission log in the same step: a mission stopped between
        the update's end and the next tick still reports the update it paid for (clicks, a fit)."""
        outcome = await self.learner.learn(failure, done_labels, placed_labels)
        mission_log = self.bb.get(keys.LOG)
        mission_log.updates.append(outcome)
        mission_log.training_seconds = self.learner.training_seconds
        return outcome

    def terminate(self, new_status: Status) -> None:
        if new_status == Status.INVALID and self._learning is not None:
            self._learning.cancel()
            self._learning = None

    @property
    def learning(self) -> bool:
        return self._learning is not None
