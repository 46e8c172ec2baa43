"""Depth of a detected object from camera motion and its bounding boxes (no depth sensor).

The pinhole model makes box size times depth constant: w_i * z_i = f * W. Moving the camera along
its optical axis by a known amount and watching the box grow or shrink therefore gives the depth.
Box_LS (ODMD, CVPR 2021) solves this in closed form by least squares; `ActiveDepthEstimator` is the
Depth task's use of it: the camera advances, every detection re-estimates, and the latest estimate
per 0.05 m of motion is kept; for grasping either their median (the paper) or the last estimate
(Box_LS on the whole approach, the project's default: the early estimates rest on tiny boxes).

Conventions (those of the ODMD data): boxes are [xc, yc, w, h] in any consistent unit (pixels or
normalised; depth does not depend on it). dz_i is observation i's camera position along the final
camera's optical axis, relative to the final camera (dz_n = 0; negative when observation i was
farther from the object), so the depth at observation i is z_i = z - dz_i.
A missing detection is a row with a non-positive width or height (ODMD writes zeros) or None; it
takes the box of the nearest valid observation (the earlier one on a tie).
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class DepthEstimate:
    """A depth estimate at the last observation, metres."""

    depth_m: float
    method: str
    n_observations: int


@dataclass(frozen=True)
class CannotEstimate:
    """The observations do not determine a depth; `reason` says why (never a made-up number)."""

    reason: str


DepthResult = DepthEstimate | CannotEstimate
# An estimator of the Depth task maps (boxes (n,4), movement (n,3)) to a result; movement[i] is camera
# i's origin in the last camera's optical frame (ODMD's camera_movement), so movement[:, 2] is dz.
DepthMethod = Callable[[np.ndarray, np.ndarray], DepthResult]

_MIN_DZ_SPAN_M = 1e-6


def as_box_array(boxes: Sequence | np.ndarray) -> np.ndarray:
    """(n,4) float array from a sequence of boxes where None means "no detection" (row of zeros)."""
    if isinstance(boxes, np.ndarray):
        arr = np.asarray(boxes, dtype=float)
    else:
        arr = np.array([[0.0, 0.0, 0.0, 0.0] if b is None else list(b) for b in boxes], dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise ValueError(f"boxes: expected shape (n, 4) [xc, yc, w, h], got {arr.shape}")
    return arr


def valid_box_mask(boxes: np.ndarray) -> np.ndarray:
    """True where a row is a detection (positive width and height)."""
    return (boxes[:, 2] > 0) & (boxes[:, 3] > 0)


def fill_missing_boxes(boxes: np.ndarray) -> np.ndarray:
    """Replace each missing box by the nearest valid observation's box (earlier one on a tie)."""
    valid = valid_box_mask(boxes)
    filled = boxes.copy()
    idx = np.flatnonzero(valid)
    for j in np.flatnonzero(~valid):
        filled[j] = boxes[idx[np.argmin(np.abs(idx - j))]]
    return filled


def box_ls_system(w: np.ndarray, h: np.ndarray, dz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Box_LS (ODMD eq.): the least-squares system of w_i z + c_w = w_i dz_i, h_i z + c_h = h_i dz_i in
    x = [z, c_w, c_h], for one sequence ((n,) arrays) or a batch ((N, n)): A (..., 2n, 3) and b (..., 2n)."""
    w, h, dz = (np.asarray(v, dtype=float) for v in (w, h, dz))
    lead, n = w.shape[:-1], w.shape[-1]
    a = np.zeros(lead + (2 * n, 3))
    a[..., 0::2, 0], a[..., 0::2, 1] = w, 1.0
    a[..., 1::2, 0], a[..., 1::2, 2] = h, 1.0
    b = np.empty(lead + (2 * n,))
    b[..., 0::2], b[..., 1::2] = w * dz, h * dz
    return a, b


def box_ls_solve(w: np.ndarray, h: np.ndarray, dz: np.ndarray) -> np.ndarray:
    """Box_LS of one sequence: x = [z, c_w, c_h]; z is the depth at the last observation. No checks (see `box_ls`)."""
    return np.linalg.lstsq(*box_ls_system(w, h, dz), rcond=None)[0]


def box_ls_one_size(sizes: np.ndarray, dz: np.ndarray) -> float:
    """Box_LS on one box dimension alone (the widths or the heights): least squares of
    s_i z + c = s_i dz_i. The depth at the last observation; nan when the sizes do not change."""
    sizes, dz = np.asarray(sizes, dtype=float), np.asarray(dz, dtype=float)
    if len(sizes) < 2 or np.ptp(sizes) == 0:
        return float("nan")
    return float(np.linalg.lstsq(np.c_[sizes, np.ones_like(sizes)], sizes * dz, rcond=None)[0][0])


def check_observations(boxes: np.ndarray, dz: np.ndarray) -> CannotEstimate | None:
    """The reason these observations cannot give a depth, or None when they can."""
    if len(boxes) != len(dz):
        return CannotEstimate(f"{len(boxes)} boxes but {len(dz)} camera positions")
    if not np.all(np.isfinite(dz)):
        return CannotEstimate("camera motion contains NaN or inf")
    if not np.all(np.isfinite(boxes)):
        return CannotEstimate("boxes contain NaN or inf")
    valid = valid_box_mask(boxes)
    if not valid.any():
        return CannotEstimate("no observation has a detection")
    if valid.sum() < 2:
        return CannotEstimate("only one observation with a detection; depth needs two or more")
    if np.ptp(dz) < _MIN_DZ_SPAN_M:
        return CannotEstimate("no camera motion along the optical axis")
    return None


def box_ls(boxes: np.ndarray, dz: np.ndarray) -> DepthResult:
    """Box_LS with missing boxes filled, and explicit CannotEstimate for degenerate input."""
    boxes = as_box_array(boxes)
    dz = np.asarray(dz, dtype=float).reshape(-1)
    problem = check_observations(boxes, dz)
    if problem:
        return problem
    filled = fill_missing_boxes(boxes)
    w, h = filled[:, 2], filled[:, 3]
    if np.ptp(w) == 0 and np.ptp(h) == 0:
        return CannotEstimate("box size does not change with motion (object too far or not moving)")
    z = float(box_ls_solve(w, h, dz)[0])
    if not math.isfinite(z) or z <= 0:
        return CannotEstimate(f"least squares gave a non-positive depth ({z:.3g} m): inconsistent boxes")
    return DepthEstimate(z, "box_ls", int(valid_box_mask(boxes).sum()))


def box_ls_on_movement(boxes: np.ndarray, movement: np.ndarray) -> DepthResult:
    """Box_LS as a DepthMethod: it uses only the motion along the optical axis."""
    return box_ls(boxes, np.asarray(movement, dtype=float).reshape(-1, 3)[:, 2])


def floor_depth(camera_pose: np.ndarray, clearance_m: float = 0.0) -> float | None:
    """How far along the camera's optical axis the plane clearance_m above the floor (odom z = 0)
    lies: nothing the camera sees, and nothing it reaches for, is below it. None when the camera
    does not look down (optical axis less than ~6 deg below horizontal)."""
    down = -float(camera_pose[2, 2])               # the optical axis's downward component (odom z is up)
    if down <= 0.1:
        return None
    return (float(camera_pose[2, 3]) - clearance_m) / down


def relative_movement(camera_poses: Sequence[np.ndarray]) -> np.ndarray:
    """(n,3) from 4x4 camera->odom poses: camera i's origin in the last camera's optical frame."""
    last_inv = np.linalg.inv(np.asarray(camera_poses[-1], dtype=float))
    return np.array([(last_inv @ np.asarray(t, dtype=float))[:3, 3] for t in camera_poses]).reshape(-1, 3)


def relative_dz(camera_poses: Sequence[np.ndarray]) -> np.ndarray:
    """dz_i from 4x4 camera->odom poses: z of camera i's origin in the last camera's optical frame."""
    return relative_movement(camera_poses)[:, 2]


AGGREGATES = ("median", "final")


class ActiveDepthEstimator:
    """The Depth task's estimator: one `add` per detection while the camera advances.

    Every detection (with its kinematic camera pose) re-estimates the depth from all observations.
    The latest estimate in each 0.05 m bin of camera travel is kept; `grasp_depth` is their median
    (aggregate="median", the paper) or the last of them (aggregate="final").
    An estimate is stored as the object's point on the optical axis in odom, so estimates made at
    different camera positions aggregate consistently and give a depth from any later pose.
    """

    def __init__(self, stop_m: float = 0.2, aggregate_every_m: float = 0.05,
                 method: DepthMethod = box_ls_on_movement, aggregate: str = "median") -> None:
        if stop_m <= 0 or aggregate_every_m <= 0:
            raise ValueError("stop_m and aggregate_every_m must be positive")
        if aggregate not in AGGREGATES:
            raise ValueError(f"aggregate: expected one of {AGGREGATES}, got {aggregate!r}")
        self.stop_m = stop_m
        self.aggregate_every_m = aggregate_every_m
        self.method = method
        self.aggregate = aggregate
        self._boxes: list[np.ndarray] = []
        self._poses: list[np.ndarray] = []
        self._travel_m = 0.0
        self._history: list[tuple[float, np.ndarray]] = []   # (travel, object point in odom) of every estimate
        self.latest: DepthResult = CannotEstimate("no observation yet")

    def add(self, box: Sequence[float] | None, camera_pose: np.ndarray) -> DepthResult:
        """Add one observation (box [xc, yc, w, h] or None when not detected) and re-estimate."""
        pose = np.asarray(camera_pose, dtype=float)
        if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
            raise ValueError(f"camera_pose: expected a finite 4x4 transform, got shape {pose.shape}")
        row = np.zeros(4) if box is None else np.asarray(box, dtype=float).reshape(4)
        if self._poses:
            self._travel_m += float(np.linalg.norm(pose[:3, 3] - self._poses[-1][:3, 3]))
        self._boxes.append(row)
        self._poses.append(pose)
        result = self.method(np.array(self._boxes), relative_movement(self._poses))
        self.latest = result
        if isinstance(result, DepthEstimate):
            axis = pose[:3, 2]
            self._history.append((self._travel_m, pose[:3, 3] + result.depth_m * axis))
        return result

    @property
    def n_observations(self) -> int:
        return len(self._poses)

    @property
    def done(self) -> bool:
        """True once the latest estimate puts the object within stop_m of the camera."""
        return isinstance(self.latest, DepthEstimate) and self.latest.depth_m <= self.stop_m

    def growth_supports(self, min_fraction: float, window: int = 3) -> bool:
        """True when the boxes grew at least `min_fraction` of the growth the latest estimate implies.

        Why: an estimate "within stop_m" from boxes of 12-17 px that barely grew (a standing
        domino from above: 13 -> 15 px over 0.16 m) came out at 0.14 m for 0.43 m, Depth
        stopped, and the fingers closed above the object. Pinhole: box size s_i is proportional to
        1 / (z - dz_i), so the latest z predicts s_last / s_first = (z - dz_first) / (z - dz_last);
        the sizes are sqrt(w h), the median of the first and of the last `window` detections.
        min_fraction 0 disables the check."""
        if min_fraction <= 0:
            return True
        if not isinstance(self.latest, DepthEstimate):
            return False
        boxes, dz = self.observations()
        valid = np.flatnonzero(valid_box_mask(boxes))
        if len(valid) < 2 * window:
            return False
        size = np.sqrt(boxes[valid, 2] * boxes[valid, 3])
        first, last = valid[:window], valid[-window:]
        observed = float(np.median(size[-window:]) / np.median(size[:window]))
        z = self.latest.depth_m
        predicted = float((z - np.mean(dz[first])) / (z - np.mean(dz[last])))
        return observed - 1.0 >= min_fraction * (predicted - 1.0)

    def near_by_each_size(self, within_m: float) -> bool:
        """True when Box_LS on the widths alone and on the heights alone both put the object
        in front of the camera and within `within_m`.

        Why: a standing domino's learned boxes grew from 13 to 19 px wide while their height jumped
        from 5-6 px to 10-13 px after 0.1 m of approach. Box_LS on both sizes put it 0.12 m away
        after 0.15 m of approach when it was 0.43 m away; the widths alone said 0.29 m and the
        heights alone 0.05 m. Depth stopped on that estimate, and the fingers closed 0.34 m above the
        domino. Boxes that really do grow as the camera nears give about the same depth from
        either size."""
        boxes, dz = self.observations()
        valid = valid_box_mask(boxes)
        depths = [box_ls_one_size(boxes[valid, i], dz[valid]) for i in (2, 3)]
        return all(0.0 < z <= within_m for z in depths)

    def settled(self, tolerance_m: float, window_m: float = 0.05) -> bool:
        """True when the estimated object point moved less than tolerance_m along the optical axis
        since the latest estimate made at least window_m of camera travel ago.

        Why: on a learned detector's noisy small boxes, Box_LS still rises toward the truth while the
        boxes grow; a Depth that stops then puts the fingers above the object, closing on nothing
        (the runs: docs/experiments/config-rationale.md, depth.settle_m)."""
        if not self._history:
            return False
        travel, point = self._history[-1]
        earlier = [p for t, p in self._history if t <= travel - window_m]
        if not earlier:
            return False
        axis = self._poses[-1][:3, 2]
        return abs(float((point - earlier[-1]) @ axis)) < tolerance_m

    def observations(self) -> tuple[np.ndarray, np.ndarray]:
        """(boxes (n,4), dz (n,)) added so far, dz relative to the last pose (for logs and diagnosis)."""
        return np.array(self._boxes).reshape(-1, 4), relative_dz(self._poses) if self._poses else np.zeros(0)

    @property
    def last_pose(self) -> np.ndarray | None:
        """The camera pose of the last observation (the frame of `movement` and of the estimates)."""
        return self._poses[-1] if self._poses else None

    def movement(self) -> np.ndarray:
        """(n,3) camera positions in the last pose's optical frame (what the method saw last)."""
        return relative_movement(self._poses) if self._poses else np.zeros((0, 3))

    def aggregated_points(self) -> np.ndarray:
        """(k,3) object points, the latest estimate of each travel bin."""
        bins = {int(t // self.aggregate_every_m): p for t, p in self._history}   # the latest per bin wins
        return np.array([bins[k] for k in sorted(bins)]).reshape(-1, 3)

    def grasp_depth(self, camera_pose: np.ndarray | None = None) -> DepthResult:
        """The depth for grasping along the optical axis of `camera_pose` (default: the last
        observation's pose): the median of the aggregated estimates (paper), or with
        aggregate="final" the latest estimate, i.e. the method on every observation of the approach."""
        if not self._history:
            return self.latest if isinstance(self.latest, CannotEstimate) else CannotEstimate("no estimate")
        pose = np.asarray(self._poses[-1] if camera_pose is None else camera_pose, dtype=float)
        depths = (self.aggregated_points() - pose[:3, 3]) @ pose[:3, 2]
        if self.aggregate == "final":
            last = self._history[-1][1]         # the latest estimate: the last one of the last bin
            z = float((last - pose[:3, 3]) @ pose[:3, 2])
            method = self.latest.method if isinstance(self.latest, DepthEstimate) else "estimate"
            return (DepthEstimate(z, "final_" + method, self.n_observations) if z > 0 else
                    CannotEstimate(f"the object is estimated behind the camera ({z:.3g} m)"))
        z = float(np.median(depths))
        if z <= 0:
            return CannotEstimate(f"the object is estimated behind the camera ({z:.3g} m)")
        return DepthEstimate(z, "median_of_" + (self.latest.method if isinstance(self.latest, DepthEstimate)
                                                 else "estimates"), len(depths))


@dataclass(frozen=True)
class Triangulated:
    """A point seen from several camera poses: where it is (in the last camera's optical frame) and
    how far apart the views were across the line of sight (the baseline that backs the depth)."""

    point: np.ndarray              # (3,) metres; point[2] is the depth along the last optical axis
    baseline_m: float
    rms_px: float                  # reprojection residual


def triangulate_from_motion(pixels: Sequence, camera_poses: Sequence[np.ndarray], fx: float, fy: float,
                            cx: float, cy: float) -> Triangulated | CannotEstimate:
    """Depth from lateral motion and detection: linear (DLT) triangulation of one image point.

    Why: Place servos the bin sideways under the gripper, which leaves its box size unchanged (no
    Box_LS) but shifts its centre by f dx / Z per camera move dx. With camera i at (R_i, t_i) in the
    last camera's frame, P_i = R_i^T (P - t_i) and u_i - cx = fx P_i,x / P_i,z, so every observation
    gives two equations linear in P: ((u_i - cx) r3_i - fx r1_i) . (P - t_i) = 0 (r_k: columns of R_i),
    and the same in v with fy, r2_i.
    """
    uv = np.asarray(pixels, dtype=float).reshape(-1, 2)
    poses = [np.asarray(p, dtype=float) for p in camera_poses]
    if len(poses) != len(uv):
        raise ValueError(f"{len(uv)} pixels but {len(poses)} camera poses")
    if len(uv) < 2:
        return CannotEstimate(f"{len(uv)} observation(s): triangulation needs two views")
    last_inv = np.linalg.inv(poses[-1])
    rels = [last_inv @ pose for pose in poses]                  # camera i in the last camera's frame
    rows, rhs = [], []
    for (u, v), rel in zip(uv, rels):
        r, t = rel[:3, :3], rel[:3, 3]
        for a in ((u - cx) * r[:, 2] - fx * r[:, 0], (v - cy) * r[:, 2] - fy * r[:, 1]):
            rows.append(a)
            rhs.append(a @ t)
    point, *_ = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)
    centres = np.array([rel[:3, 3] for rel in rels])
    rays = point - centres
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    offsets = centres - centres.mean(0)
    across = offsets - (offsets * rays).sum(1, keepdims=True) * rays         # camera spread across the rays
    baseline = float(2.0 * np.linalg.norm(across, axis=1).max())
    if point[2] <= 0:
        return CannotEstimate(f"triangulated point is behind the camera (z = {point[2]:.3f} m)")
    res = []
    for (u, v), rel in zip(uv, rels):
        p = rel[:3, :3].T @ (point - rel[:3, 3])                 # the point in camera i's frame
        res.append(np.hypot(cx + fx * p[0] / p[2] - u, cy + fy * p[1] / p[2] - v))
    return Triangulated(point=point, baseline_m=baseline, rms_px=float(np.sqrt(np.mean(np.square(res)))))
