"""Visual servo control from detection: features, error, control law and failure signals.

The image features s are the centre of the target label's box (paper eq. boxfeat). Several boxes
of the label: the one nearest s_{t-1}; none: s_{t-1} is reused. The first step starts from s* so
the servo locks onto the object closest to the desired position (the jump test starts after that
first lock). Two failure signals stop the
Servo task (and save the last image for annotation): a physically improbable jump
||s - s_{t-1}||_1 > 150 px, and 20 consecutive steps without the label. e = s - s* (eq. e) and
the control is v = -L+ e (eq. vs), a 6-DoF camera twist in the camera optical frame.

Pure numpy: detections are any objects with .box = (x1, y1, x2, y2), .label and .score.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterable

import numpy as np


def box_centre(box) -> np.ndarray:
    """Centre (x, y) of an (x1, y1, x2, y2) box, pixels."""
    x1, y1, x2, y2 = (float(v) for v in box)
    return np.array([(x1 + x2) / 2.0, (y1 + y2) / 2.0])


def label_boxes(detections: Iterable[Any], label: str) -> list[Any]:
    """The detections of `label`; others are ignored (eq. boxfeat)."""
    return [d for d in detections if d.label == label]


def nearest_detection(detections: list[Any], s_prev: np.ndarray) -> Any | None:
    """The detection whose box centre is nearest s_{t-1} (L1), or None when there is none."""
    if not detections:
        return None
    return min(detections, key=lambda d: float(np.abs(box_centre(d.box) - s_prev).sum()))


def image_features(detections: Iterable[Any], label: str, s_prev: np.ndarray) -> tuple[np.ndarray, Any | None]:
    """s(D(I), l, s_{t-1}) (eq. boxfeat): the nearest `label` box centre, or s_{t-1} when absent."""
    det = nearest_detection(label_boxes(detections, label), np.asarray(s_prev, dtype=float))
    if det is None:
        return np.asarray(s_prev, dtype=float).copy(), None
    return box_centre(det.box), det


def feature_error(s: np.ndarray, s_star: np.ndarray) -> np.ndarray:
    """e = s - s* (eq. e)."""
    return np.asarray(s, dtype=float) - np.asarray(s_star, dtype=float)


def control(lplus: np.ndarray, e: np.ndarray) -> np.ndarray:
    """v = -L+ e (eq. vs): the 6-DoF camera twist (vx, vy, vz, wx, wy, wz) that reduces e."""
    lplus = np.asarray(lplus, dtype=float)
    if lplus.shape != (6, 2):
        raise ValueError(f"L+ must be 6x2, got shape {lplus.shape}")
    return -lplus @ np.asarray(e, dtype=float).reshape(2)


@dataclass(frozen=True)
class Observation:
    """One servo step's features: s, the detection used (None = missing), and a failure reason."""

    s: np.ndarray
    detection: Any | None
    missing_steps: int
    failure: str | None = None

    @property
    def box(self):
        """The (x1, y1, x2, y2) box used this step, None when the label was not detected."""
        return None if self.detection is None else tuple(float(v) for v in self.detection.box)


class FeatureTracker:
    """s_t from successive detections with the paper's two failure signals (F)."""

    def __init__(self, label: str, s_init, discontinuity_px: float = 150.0, max_missing: int = 20) -> None:
        if discontinuity_px <= 0 or max_missing < 1:
            raise ValueError("discontinuity_px must be > 0 and max_missing >= 1")
        self.label = label
        self.s = np.asarray(s_init, dtype=float).reshape(2).copy()
        self.discontinuity_px = float(discontinuity_px)
        self.max_missing = int(max_missing)
        self.missing = 0
        self.locked = False          # no discontinuity check before the first detection (s_0 = s*)

    @classmethod
    def from_config(cls, cfg, label: str, s_init=None) -> "FeatureTracker":
        return cls(label, cfg.servo.s_star if s_init is None else s_init,
                   cfg.servo.discontinuity_px, cfg.servo.max_missing)

    def update(self, detections: Iterable[Any]) -> Observation:
        """Features for this step's detections; `failure` is set when F fires."""
        s_prev = self.s
        s, det = image_features(detections, self.label, s_prev)
        if det is None:
            self.missing += 1
            failure = (f"{self.label} not detected for {self.missing} consecutive steps"
                       if self.missing >= self.max_missing else None)
            return Observation(s, None, self.missing, failure)
        self.missing = 0
        jump = float(np.abs(s - s_prev).sum())
        if self.locked and jump > self.discontinuity_px:
            return Observation(s, det, 0, f"{self.label} jumped {jump:.0f} px (> {self.discontinuity_px:.0f} px)")
        self.s = s
        self.locked = True
        return Observation(s, det, 0, None)
