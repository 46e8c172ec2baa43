"""What a detection-based task hands to TFOD when its failure criterion F fires.

A task raises `TaskFailure` from its motion coroutine; the leaf keeps it and returns FAILURE; the
TFOD decorator above it reads it, saves the images I_F and starts learning. A task that fails for
a reason that is not a detection failure (the gripper closed on nothing, the robot timed out)
raises `TaskAborted`: no example is made, the mission simply retries from Find.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

TASKS = ("find", "servo", "depth", "grasp", "place")


@dataclass(frozen=True)
class FailureImage:
    """One saved failure image I_F with the robot state it was taken in."""

    image: np.ndarray            # HxWx3 uint8 RGB
    stamp: float                 # robot time of the exposure
    camera_pose: np.ndarray      # 4x4 camera -> odom
    camera: str = "hand"         # which camera took it


class TaskFailure(Exception):
    """A task's failure criterion F fired: `images` are I_F, `labels` the labels the task wanted.

    missed: F fired because the detector saw none of `labels` in any of the images (a Find sweep
    with nothing, a target lost), not because of the boxes it did see (a jump, boxes that disagree)."""

    def __init__(self, task: str, reason: str, images: list[FailureImage], labels: tuple[str, ...] = (),
                 missed: bool = False):
        if task not in TASKS:
            raise ValueError(f"unknown task {task!r}; expected one of {TASKS}")
        if not images:
            raise ValueError(f"{task}: a failure must save at least one image")
        super().__init__(f"{task} failed: {reason}")
        self.task = task
        self.reason = reason
        self.images = list(images)
        self.labels = tuple(labels)
        self.missed = missed


class TaskAborted(Exception):
    """The task failed without a detection failure (no TFOD example); retry from Find."""

    def __init__(self, task: str, reason: str):
        super().__init__(f"{task} aborted: {reason}")
        self.task = task
        self.reason = reason


@dataclass
class LearningOutcome:
    """What one TFOD update did: examples added per state, and whether D was re-fitted."""

    task: str
    reason: str
    image_ids: list = field(default_factory=list)
    annotated: int = 0           # images annotated with boxes (positive examples)
    negatives: int = 0           # images added as true negatives
    boxes: int = 0               # clicks
    unanswered: int = 0          # images the annotator could not judge
    labels: list = field(default_factory=list)   # labels of the boxes drawn
    nothing_new: bool = False    # a Find failure whose boxes are all of tidied / given-up objects
    target_unseen: bool = False  # a missed target that the person did not box either: the detector was right
    refitted: bool = False
    detector_version: int | None = None
    started: float | None = None  # time.monotonic() the update began and ended (the report's timeline)
    ended: float | None = None
