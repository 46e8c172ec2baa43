"""Mission flight recorder: hand-camera frames with the detections the robot acted on.

Why: a mission that fails ("the servo stalls at 50 px", "the bin jumped 150 px") is explained
by what the camera saw. `clickbot run tidy-up --record DIR` keeps one JPEG per `period_s` of
wall time (and every frame of a leaf's first detection), named by sim/robot stamp and the leaf
that asked for detection, with the boxes drawn — a display helper instead of print debugging.
"""
from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np

from app.annotation_server import draw_detections
from drivers.atomic_file import write_bytes_atomic


class FrameRecorder:
    """Writes `DIR/<stamp>_<leaf>.jpg`, at most one per `period_s`, plus the first frame per leaf change."""

    def __init__(self, folder: str | Path, period_s: float = 1.0, quality: int = 80):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.period_s = period_s
        self.quality = quality
        self.written = 0
        self._last = 0.0
        self._last_leaf: str | None = None

    def record(self, frame, detections, leaf: str | None) -> Path | None:
        now = time.monotonic()
        leaf = leaf or "idle"
        if leaf == self._last_leaf and now - self._last < self.period_s:
            return None
        self._last, self._last_leaf = now, leaf
        img = draw_detections(np.asarray(frame.image),
                              [{"box": d.box, "label": d.label, "score": d.score} for d in detections])
        cv2.putText(img, leaf, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 0), 2, cv2.LINE_AA)
        ok, jpg = cv2.imencode(".jpg", cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, self.quality])
        if not ok:
            return None
        self.written += 1
        safe = "".join(c if c.isalnum() or c in "-_[]" else "_" for c in leaf)
        return write_bytes_atomic(self.folder / f"{float(frame.stamp):010.2f}_{safe}.jpg", jpg.tobytes())
