"""Visual servo control from detection: features, error, control law and failure signals.

The image features s are the centre of the target label's box (paper eq. boxfeat). Several boxes
of the label: the one nearest s_{t-1}; none: s_{t-1} is reused. The first step starts from s* so
the servo locks onto the object closest to the desired position (the jump test starts after that
first lock). Once locked, a target with no detection above the confidence is kept on a weaker
one of its label near s_{t-1} (`track_candidates`, hysteresis on the score). Two failure signals stop the
Servo task (and save the last image for annotation): a physically improbable jump
||s - s_{t-1}||_1 > 150 px, and 20 consecutive steps without the label. e = s - s* (eq. e) and
the control is v = -L+ e (eq. vs), a 6-DoF camera twist in the camera optical frame.

Pure numpy: detections are any objects with .box = (x1, y1, x2, y2), .label and .score.
"""
from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np


def box_centre(box) -> np.ndarray:
    """Centre (x, y) of an (x1, y1, x2, y2) box, pixels."""
    x1, y1, x2, y2 = (float(v) for v in box)
    return np.array([(x1 + x2) / 2.0, (y1 + y2) / 2.0])


def box_size_px(box) -> float:
    """sqrt(w h) of an (x1, y1, x2, y2) box: its size in pixels, which scales with 1/depth."""
    x1, y1, x2, y2 = (float(v) for v in box)
    return float(np.sqrt(max(x2 - x1, 0.0) * max(y2 - y1, 0.0)))


def cut_by_border(box, image_size) -> bool:
    """The box touches the border of an image of `image_size` (h, w): the object goes on outside the
    view, so the box is not its whole outline and its centre is not the object's."""
    (x1, y1, x2, y2), (h, w) = box, image_size
    return x1 <= 1 or y1 <= 1 or x2 >= w - 1 or y2 >= h - 1


def label_boxes(detections: Iterable[Any], label: str) -> list[Any]:
    """The detections of `label`; others are ignored (eq. boxfeat)."""
    return [d for d in detections if d.label == label]


def nearest_detection(detections: list[Any], s_prev: np.ndarray) -> Any | None:
    """The detection whose box centre is nearest s_{t-1} (L1), or None when there is none."""
    if not detections:
        return None
    return min(detections, key=lambda d: float(np.abs(box_centre(d.box) - s_prev).sum()))


def track_candidates(detections: Iterable[Any], label: str, s_prev: np.ndarray, confidence: float,
                     gate_px: float | None) -> list[Any]:
    """The detections of `label` a tracked target may use: those scoring >= `confidence` (the
    paper's cut) and the weaker ones centred within `gate_px` of s_{t-1} (max-norm; None: no
    weaker ones, e.g. before the first lock). The nearest of them is s_t (image_features), so a
    weak box where the target was beats a confident one across the image, which would be a jump.

    Why: on the learned detector's failure images many lost targets still had a weaker box of
    their label where they had been, and each loss costs one more example, a click and a refit
    (`clickbot bench lost-targets`; the runs: docs/experiments/config-rationale.md,
    detector.track_confidence)."""
    s_prev = np.asarray(s_prev, dtype=float)
    return [d for d in label_boxes(detections, label) if d.score >= confidence
            or (gate_px is not None and float(np.abs(box_centre(d.box) - s_prev).max()) <= gate_px)]


def track_gate_px(box, min_gate_px: float) -> float:
    """How far from s_{t-1} a weaker detection may lie: half the last box's longer side, at least
    `min_gate_px` (between frames a box centre moves a fraction of its size)."""
    x1, y1, x2, y2 = (float(v) for v in box)
    return max(float(min_gate_px), 0.5 * max(x2 - x1, y2 - y1))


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


def learned_depth(lplus: np.ndarray, f_px: float) -> float:
    """The depth (m) a learned L+ holds in its lateral rows: a point's image Jacobian for a lateral
    camera translation is -f/Z, so a learned -L+ is about Z/f there (its mean singular value * f)."""
    return float(np.mean(np.linalg.svd(np.asarray(lplus, dtype=float)[:2], compute_uv=False))) * f_px


def lplus_at_depth(lplus: np.ndarray, depth_m: float, f_px: float, limits=(0.05, 2.0)) -> np.ndarray:
    """L+ learned at one depth, used at `depth_m`: its translation rows scale with Z (a point's
    image Jacobian for a camera translation goes with 1/Z), its rotation rows do not. The scale is
    clipped to `limits`.

    Why: L+ is learned at the Find distance (about 0.7 m); Grasp servos the object under the
    gripper at 0.16 m, where the same L+ turns 77 px into 3 cm per 0.36 s detector step, about the
    whole error: the camera swung +-30 px about the gripper pixel, stopped while moving, and the
    fingers closed 3-6 cm beside the object or lost it behind them (learned-detector run, 18:25)."""
    out = np.asarray(lplus, dtype=float).copy()
    out[:3] *= float(np.clip(depth_m / learned_depth(lplus, f_px), *limits))
    return out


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

    def __init__(self, label: str, s_init, discontinuity_px: float = 150.0, max_missing: int = 20,
                 confidence: float = 0.0, min_gate_px: float = 20.0, seed_box=None) -> None:
        """confidence: detections below it count only near the last box (track_candidates); 0 takes
        every detection given, as the paper's pre-filtered ones. seed_box: where the previous task
        left the target: the tracker starts locked on it (s_0 = its centre) instead of on s_init."""
        if discontinuity_px <= 0 or max_missing < 1:
            raise ValueError("discontinuity_px must be > 0 and max_missing >= 1")
        self.label = label
        self.confidence = float(confidence)
        self.min_gate_px = float(min_gate_px)
        self.last_box = None if seed_box is None else tuple(float(v) for v in seed_box)
        self.s = np.asarray(s_init, dtype=float).reshape(2).copy()
        self.discontinuity_px = float(discontinuity_px)
        self.max_missing = int(max_missing)
        self.missing = 0
        self.locked = False          # no discontinuity check before the first detection (s_0 = s*)
        if self.last_box is not None:
            self.s, self.locked = box_centre(self.last_box), True

    @classmethod
    def from_config(cls, cfg, label: str, s_init=None) -> FeatureTracker:
        return cls(label, cfg.servo.s_star if s_init is None else s_init,
                   cfg.servo.discontinuity_px, cfg.servo.max_missing,
                   cfg.detector.confidence, cfg.servo.track_gate_px)

    def update(self, detections: Iterable[Any]) -> Observation:
        """Features for this step's detections; `failure` is set when F fires."""
        s_prev = self.s
        gate = track_gate_px(self.last_box, self.min_gate_px) if self.locked and self.last_box else None
        s, det = image_features(track_candidates(detections, self.label, s_prev, self.confidence, gate),
                                self.label, s_prev)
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
        self.last_box = det.box
        return Observation(s, det, 0, None)
