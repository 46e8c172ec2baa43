"""Stand-in for models/servo.py, models/vs_learning.py and models/grasp.py until those land.

The mission imports these names from models/ when the modules there provide them and falls back
to this file otherwise (see the imports in behaviours/servo.py, learn_servo.py, grasp.py). Each
equation of the paper is one function here, named after it.

Camera frame note: the paper's mask H couples e_x with v_y and e_y with v_x (HSR's hand-camera
axes). In this project the camera twist is in the optical frame (x right, y down, like the image),
so the mask that couples each image axis with its own camera axis is the diagonal one (`H_OPTICAL`).
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

H_OPTICAL = np.array([[1, 0], [0, 1], [0, 0], [0, 0], [0, 0], [0, 0]], dtype=float)


# -- features, error, control ------------------------------------------------------------------
@dataclass
class Observation:
    s: np.ndarray                      # features (s_x, s_y)
    box: tuple | None                  # the box used (None when the label was missing)
    failure: str | None = None         # failure criterion F, when it fired


def box_centre(box) -> np.ndarray:
    x1, y1, x2, y2 = box
    return np.array([(x1 + x2) / 2.0, (y1 + y2) / 2.0])


class FeatureTracker:
    """Eq. boxfeat: s(D(I), l, s_{t-1}) with the Servo task's failure criteria."""

    def __init__(self, label: str, s_init, discontinuity_px: float = 150.0, max_missing: int = 20):
        self.label = label
        self.s = np.asarray(s_init, dtype=float)
        self.discontinuity_px = discontinuity_px
        self.max_missing = max_missing
        self.missing = 0
        self.first = True

    def update(self, detections) -> Observation:
        boxes = [d.box for d in detections if d.label == self.label]
        if not boxes:
            self.missing += 1
            failure = (f"no detection of {self.label} for {self.missing} consecutive steps"
                       if self.missing >= self.max_missing else None)
            return Observation(self.s.copy(), None, failure)
        box = min(boxes, key=lambda b: float(np.abs(box_centre(b) - self.s).sum()))
        s = box_centre(box)
        jump = float(np.abs(s - self.s).sum())
        failure = None
        if not self.first and jump > self.discontinuity_px:
            failure = f"discontinuity ||s - s_t-1||_1 = {jump:.0f} px > {self.discontinuity_px:g} px"
        self.first = False
        self.missing = 0
        self.s = s
        return Observation(s.copy(), tuple(box), failure)


def feature_error(s, s_star) -> np.ndarray:
    """Eq. e: e = s - s*."""
    return np.asarray(s, dtype=float) - np.asarray(s_star, dtype=float)


def control(lplus, e) -> np.ndarray:
    """Eq. vs: v = -L+ e (a 6-DoF camera twist)."""
    return -np.asarray(lplus, dtype=float) @ np.asarray(e, dtype=float)


# -- learning L+ --------------------------------------------------------------------------------
def clickbot_update(lplus, dx, de, alpha=0.5, mask=H_OPTICAL) -> np.ndarray:
    """Eq. hb: L+ <- L+ + alpha ((dx - L+ de) de^T / (de^T de)) o H."""
    de = np.asarray(de, dtype=float)
    denom = float(de @ de)
    if denom < 1e-9:
        return np.asarray(lplus, dtype=float)
    step = np.outer(np.asarray(dx, dtype=float) - lplus @ de, de) / denom
    return lplus + alpha * step * mask


class LearningLost(RuntimeError):
    """The target's detection was lost while learning."""


class ServoLearner:
    """The 8-motion cycle of {-5, 0, 5} cm in x and y with eq. hb, Delta-x measured by the driver."""

    def __init__(self, alpha=0.5, convergence=1e-6, step_m=0.05, max_updates=200, mask=H_OPTICAL):
        self.alpha, self.convergence, self.step_m, self.max_updates = alpha, convergence, step_m, max_updates
        self.mask = mask
        self.updates = 0
        self.history: list[np.ndarray] = []

    @classmethod
    def from_config(cls, cfg) -> "ServoLearner":
        v = cfg.vs_learning
        return cls(v.alpha, v.convergence, v.step_m, v.max_updates)

    @staticmethod
    def motions(step_m: float) -> list[np.ndarray]:
        out = []
        for a, b in itertools.product((-1, 0, 1), repeat=2):
            if a or b:
                out.append(np.array([a * step_m, b * step_m, 0, 0, 0, 0]))
        return out

    async def learn(self, driver, observe, label: str, s_star) -> np.ndarray:
        """observe() -> detections of the current frame. Returns the learned 6x2 L+."""
        lplus = np.zeros((6, 2))

        async def features(prev):
            dets = [d for d in await observe() if d.label == label]
            if not dets:
                raise LearningLost(f"{label} not detected")
            box = min(dets, key=lambda d: float(np.abs(box_centre(d.box) - prev).sum())).box
            return box_centre(box)

        s = await features(np.asarray(s_star, dtype=float))
        while self.updates < self.max_updates:
            for motion in self.motions(self.step_m):
                made = await driver.move_camera_by(motion)
                s_new = await features(s)
                new = clickbot_update(lplus, made, s_new - s, self.alpha, self.mask)
                self.updates += 1
                change = float(np.abs(new - lplus).sum())
                lplus, s = new, s_new
                self.history.append(lplus.copy())
                if change < self.convergence or self.updates >= self.max_updates:
                    return lplus
        return lplus


# -- grasp planning -----------------------------------------------------------------------------
@dataclass(frozen=True)
class GraspPlan:
    gripper_angle: float       # camera rotation (about the gripper axis) at which to close, rad
    width_m: float             # object width across the fingers
    centre_px: tuple[float, float]


@dataclass(frozen=True)
class NotGraspable:
    reason: str


def plan_grasp(views, depth_m: float, fx: float, fy: float, max_opening_m: float = 0.135):
    """Narrowest box side over the rotation views -> antipodal grasp at the box centre.

    views: [(camera angle rad, (x1, y1, x2, y2))]. The fingers close along the image x axis, so a
    narrowest width is grasped at that view's angle and a narrowest height a quarter turn away.
    """
    if not views:
        return NotGraspable("no view of the object while rotating")
    best = None
    for angle, (x1, y1, x2, y2) in views:
        w_m, h_m = (x2 - x1) * depth_m / fx, (y2 - y1) * depth_m / fy
        for side, size in (("w", w_m), ("h", h_m)):
            if best is None or size < best[0]:
                best = (size, side, angle, ((x1 + x2) / 2, (y1 + y2) / 2))
    size, side, angle, centre = best
    if side == "h":
        angle = angle - np.pi / 2 if angle >= np.pi / 4 else angle + np.pi / 2
    if size > max_opening_m:
        return NotGraspable(f"narrowest side {size * 1000:.0f} mm exceeds the {max_opening_m * 1000:.0f} mm gripper")
    return GraspPlan(gripper_angle=float(angle), width_m=float(size), centre_px=centre)
