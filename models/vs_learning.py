"""Learning the visual-servo controller L+ (6x2) from camera motion and detection.

The robot moves its camera by Δx (measured by kinematics and odometry), observes the change in
detection error Δe, and updates its estimate of the pseudoinverse feature Jacobian L+. One
function per update formulation compared in the paper's table:

- `clickbot_update`     the paper's eq. (hb): rank-one update toward Δx with the mask H, L+_0 = 0
- `broyden_4_12_update` the same without H (Broyden 1965, eq. 4.12)
- `vosvs_update`        VOSVS eq. (11), the "good Broyden" inverse update with H, L+_0 = H * 1e-3
- `broyden_4_5_update`  the same without H (Broyden 1965, eq. 4.5), L+_0 = H * 1e-3

About H: the paper's H = [[0,1,0,0,0,0],[1,0,0,0,0,0]]^T is written in the HSR hand camera's link
frame, whose x axis runs along the image's y. Here twists are in the camera *optical* frame
(x right, y down in the image), where the same coupling ("s_x with the camera axis that moves the
image along x, s_y likewise") is `H_OPTICAL` = [[1,0,0,0,0,0],[0,1,0,0,0,0]]^T. `H_PAPER` is kept for
a driver whose twists are in the link frame.

`ServoLearner` runs the paper's procedure: the 8 non-zero motions of {-5, 0, 5} cm in x and y,
repeated (their sum is zero, so each cycle returns to the start pose), one update per motion,
until ||L+_{t+1} - L+_t||_1 < 1e-6. The Servo task's 150 px jump test is off while learning: a
commanded 5 cm diagonal step already moves the box by more than 150 px (L1) at the paper's scale
(about 83 px per axis); a lost detection (20 frames) still ends learning with LearningLost.
"""
from __future__ import annotations

import logging
import math
import time
from collections.abc import Awaitable, Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from models.servo import FeatureTracker, feature_error

log = logging.getLogger(__name__)

H_OPTICAL = np.array([[1, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0]], dtype=float).T
H_PAPER = np.array([[0, 1, 0, 0, 0, 0], [1, 0, 0, 0, 0, 0]], dtype=float).T
VOSVS_INIT_SCALE = 1e-3
# Relative motions (x, y) in units of step_m: the 8 non-zero combinations of {-1, 0, 1}, ordered
# so that the camera stays within one step of the start and returns to it every 4th motion.
MOTION_CYCLE = ((1, 0), (0, 1), (-1, 0), (0, -1), (1, 1), (-1, -1), (1, -1), (-1, 1))
# Names of L+ entries (rows: camera axes x, y; columns: s_x, s_y) as in the paper's table.
ENTRY_NAMES = {"dx/ds_x": (0, 0), "dx/ds_y": (0, 1), "dy/ds_x": (1, 0), "dy/ds_y": (1, 1)}


def _vectors(lplus, dx, de) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    lplus = np.asarray(lplus, dtype=float)
    if lplus.shape != (6, 2):
        raise ValueError(f"L+ must be 6x2, got {lplus.shape}")
    dx = np.asarray(dx, dtype=float).reshape(6)
    de = np.asarray(de, dtype=float).reshape(2)
    return lplus, dx, de


def clickbot_update(lplus, dx, de, alpha: float = 0.5, h: np.ndarray = H_OPTICAL) -> np.ndarray:
    """Eq. (hb): L+ + alpha * ((Δx - L+ Δe) Δe^T / (Δe^T Δe)) o H. Δe = 0 carries no information."""
    lplus, dx, de = _vectors(lplus, dx, de)
    denom = float(de @ de)
    if denom == 0.0:
        return lplus.copy()
    return lplus + alpha * (np.outer(dx - lplus @ de, de) / denom) * h


def broyden_4_12_update(lplus, dx, de, alpha: float = 0.5) -> np.ndarray:
    """Broyden (4.12): eq. (hb) without the mask H."""
    return clickbot_update(lplus, dx, de, alpha, h=np.ones((6, 2)))


def vosvs_update(lplus, dx, de, alpha: float = 0.5, h: np.ndarray = H_OPTICAL) -> np.ndarray:
    """VOSVS eq. (11): L+ + alpha * H o ((Δx - L+ Δe) Δx^T L+) / (Δx^T L+ Δe) ("good Broyden").

    Undefined for L+ = 0 (start from H * 1e-3); a zero denominator leaves L+ unchanged.
    """
    lplus, dx, de = _vectors(lplus, dx, de)
    denom = float(dx @ lplus @ de)
    if denom == 0.0:
        return lplus.copy()
    return lplus + alpha * h * (np.outer(dx - lplus @ de, dx @ lplus) / denom)


def broyden_4_5_update(lplus, dx, de, alpha: float = 0.5) -> np.ndarray:
    """Broyden (4.5): the VOSVS update without the mask H."""
    return vosvs_update(lplus, dx, de, alpha, h=np.ones((6, 2)))


def lplus_change(a: np.ndarray, b: np.ndarray) -> float:
    """||a - b||_1, entrywise: the convergence measure."""
    return float(np.abs(np.asarray(a) - np.asarray(b)).sum())


def updates_to_converge(history, convergence: float) -> int | None:
    """The number of updates after which the stop rule ||L+_{t+1} - L+_t||_1 < convergence ends a run
    whose L+ after every update is `history` (L+_0 first); None if it never does.

    A run made under a tight stop also holds every looser stop's count: up to that update the motions
    and observations are the same, so the count is read off the history rather than rerun."""
    for t in range(1, len(history)):
        if lplus_change(history[t], history[t - 1]) < convergence:
            return t
    return None


@dataclass(frozen=True)
class Formulation:
    name: str
    update: Callable[..., np.ndarray]
    masked: bool           # uses H (then passed as h=)
    init_scale: float      # L+_0 = H * init_scale (0: zeros)

    def initial(self, h: np.ndarray) -> np.ndarray:
        return np.zeros((6, 2)) if self.init_scale == 0 else h * self.init_scale

    def apply(self, lplus, dx, de, alpha: float, h: np.ndarray) -> np.ndarray:
        if self.masked:
            return self.update(lplus, dx, de, alpha, h=h)
        return self.update(lplus, dx, de, alpha)


FORMULATIONS: dict[str, Formulation] = {
    "clickbot": Formulation("clickbot", clickbot_update, True, 0.0),
    "vosvs": Formulation("vosvs", vosvs_update, True, VOSVS_INIT_SCALE),
    "broyden_4_12": Formulation("broyden_4_12", broyden_4_12_update, False, 0.0),
    "broyden_4_5": Formulation("broyden_4_5", broyden_4_5_update, False, VOSVS_INIT_SCALE),
}


class LearningLost(RuntimeError):
    """The target was lost (or jumped) while learning; the Servo task's failure F."""


@dataclass
class LearningRecord:
    """What one learning run produced: L+ after every update, and whether it converged."""

    formulation: str
    history: list[np.ndarray] = field(default_factory=list)   # L+_0, L+_1, ...
    displacements: list[np.ndarray] = field(default_factory=list)
    error_changes: list[np.ndarray] = field(default_factory=list)
    converged: bool = False
    seconds: float = 0.0

    @property
    def updates(self) -> int:
        return max(len(self.history) - 1, 0)

    @property
    def lplus(self) -> np.ndarray:
        return self.history[-1]


Observe = Callable[[], Awaitable[Iterable[Any]]]


class ServoLearner:
    """Learns L+ with one formulation by the paper's 8-motion cycle on a (real or simulated) robot."""

    def __init__(self, formulation: str = "clickbot", alpha: float = 0.5, convergence: float = 1e-6,
                 step_m: float = 0.05, max_updates: int = 32, h: np.ndarray = H_OPTICAL,
                 discontinuity_px: float = math.inf, max_missing: int = 20, speed: float = 0.05) -> None:
        if formulation not in FORMULATIONS:
            raise ValueError(f"formulation: one of {sorted(FORMULATIONS)}, got {formulation!r}")
        self.formulation = FORMULATIONS[formulation]
        self.alpha, self.convergence, self.step_m = alpha, convergence, step_m
        self.max_updates, self.h = max_updates, np.asarray(h, dtype=float)
        self.discontinuity_px, self.max_missing, self.speed = discontinuity_px, max_missing, speed
        self.lplus = self.formulation.initial(self.h)
        self.record = LearningRecord(self.formulation.name, [self.lplus.copy()])

    @classmethod
    def from_config(cls, cfg, formulation: str = "clickbot") -> ServoLearner:
        v = cfg.vs_learning
        return cls(formulation, v.alpha, v.convergence, v.step_m, v.max_updates,
                   max_missing=cfg.servo.max_missing, speed=getattr(v, "speed_m_s", 0.05))

    @property
    def updates(self) -> int:
        return self.record.updates

    def motion(self, k: int) -> np.ndarray:
        """The k-th camera displacement (6-DoF, camera frame) of the repeated 8-motion cycle."""
        mx, my = MOTION_CYCLE[k % len(MOTION_CYCLE)]
        return np.array([mx * self.step_m, my * self.step_m, 0.0, 0.0, 0.0, 0.0])

    def step(self, dx: np.ndarray, de: np.ndarray) -> bool:
        """Apply one update with measured Δx and observed Δe; True when L+ has converged."""
        new = self.formulation.apply(self.lplus, dx, de, self.alpha, self.h)
        if not np.all(np.isfinite(new)):
            raise FloatingPointError(f"{self.formulation.name}: update gave a non-finite L+")
        change = lplus_change(new, self.lplus)
        self.lplus = new
        self.record.history.append(new.copy())
        self.record.displacements.append(np.asarray(dx, dtype=float).copy())
        self.record.error_changes.append(np.asarray(de, dtype=float).copy())
        self.record.converged = change < self.convergence
        log.debug("%s update %d: change %.3g, L+ diag %s", self.formulation.name, self.updates, change,
                  np.diag(new[:2]).tolist())
        return self.record.converged

    async def _features(self, tracker: FeatureTracker, observe: Observe) -> np.ndarray:
        """s from fresh detections; retries a missing detection, LearningLost on F."""
        while True:
            obs = tracker.update(await observe())
            if obs.failure is not None:
                raise LearningLost(obs.failure)
            if obs.detection is not None:
                return obs.s

    async def learn(self, driver, observe: Observe, label: str, s_star=(320.5, 240.5),
                    s_init=None) -> np.ndarray:
        """Run the motion cycle on `driver` until convergence (or max_updates); returns L+.

        observe() returns the detections of a frame taken after the last motion finished.
        Δx is what driver.move_camera_by reports as made, not what was asked.
        """
        t0 = time.perf_counter()
        s_star = np.asarray(s_star, dtype=float)
        tracker = FeatureTracker(label, s_star if s_init is None else s_init,
                                 self.discontinuity_px, self.max_missing)
        e_prev = feature_error(await self._features(tracker, observe), s_star)
        k = 0
        try:
            while self.updates < self.max_updates:
                made = np.asarray(await driver.move_camera_by(self.motion(k), speed=self.speed), dtype=float)
                k += 1
                e = feature_error(await self._features(tracker, observe), s_star)
                if self.step(made.reshape(6), e - e_prev):
                    break
                e_prev = e
        finally:
            self.record.seconds = time.perf_counter() - t0
        return self.lplus
