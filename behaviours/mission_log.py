"""The mission's own account of what happened to each object, and where robot time went.

Leaves record stage outcomes per object label ("found", "servoed", ...) as the robot believes them;
the app turns this into the report (and, in simulation, a scorer checks the same stages against the
simulator). Robot seconds are the wall time task leaves spend moving the robot, excluding time spent
waiting for annotation and training.
"""
from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger(__name__)

STAGES = ("found", "servoed", "depth", "grasped", "placed")


@dataclass
class ObjectRecord:
    name: str
    found: bool = False
    servoed: bool = False
    depth: bool = False
    grasped: bool = False
    placed: bool = False
    attempts: int = 0
    revisited: bool = False             # skipped once, then given a second round (MissionLoop.revisit_skipped)
    robot_seconds: float = 0.0
    first_seen_wall: float = field(default_factory=time.monotonic)
    done_wall: float | None = None

    def as_report(self) -> dict:
        out = {s: bool(getattr(self, s)) for s in STAGES}
        out.update(name=self.name, attempts=self.attempts, revisited=self.revisited,
                   robot_seconds=round(self.robot_seconds, 2))
        out["wall_seconds"] = None if self.done_wall is None else round(self.done_wall - self.first_seen_wall, 2)
        return out


@dataclass
class MissionLog:
    objects: dict[str, ObjectRecord] = field(default_factory=dict)
    robot_seconds: float = 0.0
    task_seconds: dict[str, float] = field(default_factory=dict)   # robot seconds per leaf (Find, Servo, ...)
    training_seconds: float = 0.0
    updates: list = field(default_factory=list)      # LearningOutcome per TFOD update
    events: list = field(default_factory=list)       # (wall time, event, label) for scorers and the monitor
    depth_runs: list = field(default_factory=list)   # each Depth's observations (`record_depth`)
    grasp_views: list = field(default_factory=list)  # each Grasp's rotation views (`record_grasp_views`)
    current: str | None = None                       # label being manipulated
    # who wants the leaves' live signals (servo error, depth estimate): `listener(name, stamp, value)`
    listeners: list[Callable[[str, float, float], None]] = field(default_factory=list)

    def obj(self, label: str) -> ObjectRecord:
        if label not in self.objects:
            self.objects[label] = ObjectRecord(name=label)
        return self.objects[label]

    def mark(self, label: str, stage: str) -> None:
        if stage not in STAGES:
            raise ValueError(f"unknown stage {stage!r}")
        setattr(self.obj(label), stage, True)
        self.events.append((time.monotonic(), stage, label))

    def record_depth(self, label: str, boxes, movement, camera_pose, depth_m: float, method: str) -> None:
        """One finished Depth: its boxes [xc, yc, w, h] (px), the camera movement in the last pose's
        optical frame, that pose (odom) and the estimate. Why: `clickbot bench depth-replay` re-runs
        every depth method on what the robot saw and scores it against the simulator afterwards."""
        self.depth_runs.append({"label": label, "boxes": [[round(float(v), 2) for v in b] for b in boxes],
                                "movement": [[round(float(v), 5) for v in m] for m in movement],
                                "camera_pose": [[round(float(v), 6) for v in r] for r in camera_pose],
                                "depth_m": round(float(depth_m), 4), "method": method})

    def record_grasp_views(self, label: str, boxes, camera_poses, point) -> None:
        """One Grasp's rotation views: each box (x1, y1, x2, y2 px) with its camera pose (odom) and the
        top they triangulated to (odom, None when not located). Why: `clickbot replay` re-locates the top
        with other settings and scores it against the simulator afterwards."""
        self.grasp_views.append({"label": label, "boxes": [[round(float(v), 2) for v in b] for b in boxes],
                                 "camera_poses": [np.round(np.asarray(c, dtype=float), 6).tolist()
                                                  for c in camera_poses],
                                 "point": None if point is None else [round(float(v), 5) for v in point]})

    def signal(self, name: str, stamp: float, value: float) -> None:
        """A leaf's live signal at robot time `stamp` (`servo_error_px`, `depth_estimate_m`, ...), for the
        monitor's strip chart and the run log. A listener that raises is dropped, never the leaf."""
        for listener in list(self.listeners):
            try:
                listener(name, float(stamp), float(value))
            except Exception as exc:
                self.listeners.remove(listener)
                log.warning("signal listener %r removed: it raised %r", listener, exc)

    def add_robot_time(self, seconds: float, task: str) -> None:
        """Book `seconds` of robot time to the mission, the current object and leaf `task`."""
        self.robot_seconds += seconds
        self.task_seconds[task] = self.task_seconds.get(task, 0.0) + seconds
        if self.current is not None:
            self.obj(self.current).robot_seconds += seconds
