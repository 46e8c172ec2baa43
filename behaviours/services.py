"""What every leaf receives in `setup`: the robot, perception and learning services of one mission.

Built by the app (app/missions.py) and handed to `tree.setup(services=...)`. Nothing in here gives
access to simulator state: the driver is the robot interface (drivers/interface.py), perception is
the detector, learning is the TFOD store + annotator + trainer.
"""
from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from behaviours.target import inside
from drivers.interface import Frame, RobotDriver
from models.servo import box_centre, box_size_px
from models.zoom import detect_zoomed, zoom_window


class DetectorSource(Protocol):
    """The detector as the mission sees it: predictions, its version, its classes (hot-reloading)."""

    def predict(self, image: np.ndarray, threshold: float | None = None) -> list: ...
    @property
    def version(self) -> int: ...
    @property
    def classes(self) -> list[str]: ...


FrameObserver = Callable[[Frame, list], Any]


class Perception:
    """Runs the detector off the event loop and keeps the latest detections for the monitor.

    `latest` holds only detections at or above `confidence` (the detector's cut): the weaker ones a
    tracker asks for (min_score) reach that tracker alone, not the monitor, the recorder or Place's
    look at the held object. `observers` are called with every frame the detector ran on and those
    detections (a recorder, the sim oracle that remembers each frame's ground truth)."""

    def __init__(self, detector: DetectorSource, confidence: float = 0.0, zoom: float = 1.0,
                 zoom_below_px: float = 0.0):
        self.detector = detector
        self.confidence = float(confidence)
        self.zoom = float(zoom)                    # a tracked target smaller than zoom_below_px, missed in the
        self.zoom_below_px = float(zoom_below_px)  # full frame, is looked for on a 1/zoom crop around its last box
        self.latest: tuple[Frame | None, list] = (None, [])
        self.observers: list[FrameObserver] = []
        self.calls = 0
        self.seconds = 0.0
        self._lock = asyncio.Lock()

    async def detect(self, frame: Frame, labels: Iterable[str] | None = None,
                     min_score: float | None = None, near=None) -> list:
        """Detections in `frame` above the configured confidence (or above `min_score`, for a tracker
        that keeps a target on weaker detections near its last box), optionally only of `labels`.
        near: the tracked target's last box; when it is small and the full frame has no box of
        `labels` around it, the zoomed crop there is searched too (models/zoom.py; its boxes are
        in the frame's pixels)."""
        wanted = None if labels is None else set(labels)
        async with self._lock:           # one inference at a time: 2 cores
            t0 = time.perf_counter()
            predict_frame = getattr(self.detector, "predict_frame", None)   # detectors that need the stamp
            if predict_frame is not None:
                dets = await asyncio.to_thread(predict_frame, frame)
            else:
                dets = await asyncio.to_thread(self.detector.predict, frame.image, min_score)
                if self._needs_zoom(frame, dets, wanted, near):
                    dets = list(dets) + await asyncio.to_thread(detect_zoomed, self.detector.predict, frame.image,
                                                                box_centre(near), self.zoom, min_score)
            self.seconds += time.perf_counter() - t0
            self.calls += 1
        self.latest = (frame, [d for d in dets if d.score >= self.confidence])
        for observe in self.observers:
            observe(*self.latest)
        if wanted is not None:
            dets = [d for d in dets if d.label in wanted]
        return list(dets)

    def _needs_zoom(self, frame: Frame, dets: list, wanted: set | None, near) -> bool:
        """A small tracked target with no box of its label in the full frame around it."""
        if near is None or self.zoom <= 1 or box_size_px(near) >= self.zoom_below_px:
            return False
        height, width = frame.image.shape[:2]
        x0, y0, w, h = zoom_window(box_centre(near), width, height, self.zoom)
        return not any(inside(box_centre(d.box), (x0, y0, x0 + w, y0 + h)) for d in dets
                       if wanted is None or d.label in wanted)

    @property
    def version(self) -> int:
        return int(self.detector.version)

    @property
    def classes(self) -> list[str]:
        return list(self.detector.classes)


@dataclass
class MissionServices:
    cfg: Any                                  # app.config.Config
    driver: RobotDriver
    perception: Perception
    learner: Any = None                       # behaviours.tfod.TfodLearner (store + annotator + trainer)
    lplus_path: Path | None = None            # learned L+ is saved here and loaded on the next mission
    on_event: Callable[[str, str], Any] | None = None   # (stage, label): scorers/monitor hook
    placement_variant: str = "bin"
    extra: dict = field(default_factory=dict)

    def emit(self, stage: str, label: str):
        """Tell observers a stage happened; returns an awaitable when the observer is async."""
        if self.on_event is not None:
            return self.on_event(stage, label)
        return None
